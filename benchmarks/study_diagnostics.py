"""Diagnostics of the faithful ``mcc-paper`` preset: five hypotheses, tested with numbers.

    .venv/bin/python benchmarks/study_diagnostics.py [--seeds 0-4] [--rounds 10] [--episodes 80]

H1  Stage 1 at actor lr 1e-5 barely learns in N = 3 episodes: the success rate of episode 1
    vs episodes 2-3 of each round, and the goal-reaching rate of frozen (freshly initialised,
    lr 1e-12) actors with the state scaler on and off.
H2  The goal transitions (terminated rows) carry most of the variance of delta in D_1; the
    PFM's pooled cross-validated R^2 (and per fold).
H3  The GA pushes mu to the upper edge of the box B: share of D' whose mu lies within 5 % of
    the box width of theta_max / theta_min, before vs after the GA; share of D' improved.
H4  softmax over raw delta is nearly uniform over the J = 50 initial candidates.
H5  The stage-3 policy: mean sigma over evaluation states; stochastic vs deterministic return.

Each seed's numbers are cached in benchmarks/results/diagnostics/seed{N}.json, so a rerun
skips finished seeds; the report is benchmarks/results/diagnostics.md (+ diagnostics.json).
Seeds run one after another on one torch thread (the machine is shared).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

from gaac import apply_overrides, make_preset, streams
from gaac.collect import Stage1Result, collect
from gaac.envs import fit_scaler
from gaac.evaluate import evaluate
from gaac.experiments.bench import base_parser, parse_args
from gaac.experiments.grid import parse_seeds
from gaac.fitness import fit_fitness
from gaac.ga import initial_population, selection_probs
from gaac.optimise import choose_subset
from gaac.pipeline import run

ROOT = Path(__file__).parent
CACHE = ROOT / "results" / "diagnostics"
REPORT = ROOT / "results" / "diagnostics.md"
REPORT_JSON = ROOT / "results" / "diagnostics.json"
FROZEN_LR = 1e-12
EDGE = 0.05  # "near an edge": within 5 % of the box width


def _rates(successes: np.ndarray) -> dict:
    """[M, N] success flags -> episode-1 rate, episodes 2..N rate, per-episode rates."""
    s = np.asarray(successes, bool)
    return {
        "ep1": float(s[:, 0].mean()),
        "ep2plus": float(s[:, 1:].mean()) if s.shape[1] > 1 else float("nan"),
        "all": float(s.mean()),
        "per_episode": [float(v) for v in s.mean(0)],
        "count": int(s.sum()),
        "episodes": int(s.size),
    }


def _weight_change(learned: Stage1Result, frozen: Stage1Result) -> float:
    """||W_learned - W_init|| / ||W_init|| of the actors after stage 1 (frozen ~ init)."""
    num = sum(
        float(((learned.actor_state[k] - frozen.actor_state[k]) ** 2).sum())
        for k in frozen.actor_state
    )
    den = sum(float((v**2).sum()) for v in frozen.actor_state.values())
    return float(np.sqrt(num / max(den, 1e-30)))


def _edge_shares(mu: np.ndarray, lo: float, hi: float) -> dict:
    width = max(hi - lo, 1e-12)
    if len(mu) == 0:
        return {"upper": float("nan"), "lower": float("nan"), "n": 0}
    return {
        "upper": float(np.mean(hi - mu <= EDGE * width)),
        "lower": float(np.mean(mu - lo <= EDGE * width)),
        "n": int(len(mu)),
    }


def diagnose_seed(seed: int, rounds: int, episodes: int) -> dict:
    t0 = time.perf_counter()
    base = make_preset("mcc-paper")
    cfg = apply_overrides(
        base, {"seed": seed, "collect": {"rounds": rounds}, "evaluation": {"episodes": episodes}}
    )
    res = run(cfg, progress=False)
    spec, A = res.spec, res.spec.act_dim
    out: dict = {"seed": seed, "summary": res.summary()}

    # ---- H1: learning within a round vs frozen actors (same seeds, same noise)
    frozen_cfg = apply_overrides(
        cfg, {"collect": {"actor_lr": FROZEN_LR, "critic_lr": FROZEN_LR}}
    ).collect
    frozen_on = collect(spec, frozen_cfg, res.scaler, seed)
    ident, _ = fit_scaler(spec, cfg.collect.scaler_steps, seed, enabled=False)
    frozen_off = collect(spec, frozen_cfg, ident, seed)
    learned_s = res.stage1.successes
    out["h1"] = {
        "learned": _rates(learned_s),
        "frozen_scaler_on": _rates(frozen_on.successes),
        "frozen_scaler_off": _rates(frozen_off.successes),
        "outcome_differs_learned_vs_frozen": float(np.mean(learned_s != frozen_on.successes)),
        "actor_rel_weight_change": _weight_change(res.stage1, frozen_on),
        "learned_returns_mean": float(np.nanmean(res.stage1.returns)),
        "frozen_on_returns_mean": float(np.mean(frozen_on.returns)),
        "frozen_off_returns_mean": float(np.mean(frozen_off.returns)),
        "learned_mean_sigma": float(res.stage1.data.theta[:, A:].mean()),
        "frozen_on_mean_sigma": float(frozen_on.data.theta[:, A:].mean()),
        "frozen_off_mean_sigma": float(frozen_off.data.theta[:, A:].mean()),
        "frozen_off_mu_std": float(frozen_off.data.theta[:, :A].std()),
        "frozen_on_mu_std": float(frozen_on.data.theta[:, :A].std()),
    }

    # ---- H2: variance of delta in D_1 and the PFM's cross-validated R^2
    d1 = res.stage1.data.select(res.beo.mask)
    delta = d1.delta.astype(np.float64)
    dev2 = (delta - delta.mean()) ** 2
    goal = d1.terminated
    sst = float(dev2.sum())
    no_goal = fit_fitness(d1.select(~goal), cfg.fitness, seed) if goal.any() else None
    out["h2"] = {
        "d1_rows": int(len(d1)),
        "goal_rows": int(goal.sum()),
        "goal_share_of_ss": float(dev2[goal].sum() / max(sst, 1e-30)),
        "delta_std": float(delta.std()),
        "goal_delta_mean": float(delta[goal].mean()) if goal.any() else float("nan"),
        "other_delta_abs_mean": float(np.abs(delta[~goal]).mean()),
        "cv_r2": float(res.fitness.cv_r2),
        "fold_r2": [float(v) for v in res.fitness.fold_r2],
        "pfm_epochs": int(res.fitness.epochs),
        "cv_r2_without_goal_rows": float(no_goal.cv_r2) if no_goal else float("nan"),
    }

    # ---- H3: where the GA puts mu inside B
    s2 = res.stage2
    sel, imp_all = s2.selected, s2.improved
    before = d1.theta[sel]
    after = s2.w2.theta[sel]
    imp = imp_all[sel]
    lo, hi = s2.lo, s2.hi
    out["h3"] = {
        "d_prime": int(sel.sum()),
        "improved_share": float(imp.mean()),
        "mu_box": [float(lo[0]), float(hi[0])],
        "sigma_box": [float(lo[A]), float(hi[A])],
        "mu_before_all": _edge_shares(before[:, 0], lo[0], hi[0]),
        "mu_before_improved": _edge_shares(before[imp, 0], lo[0], hi[0]),
        "mu_after_improved": _edge_shares(after[imp, 0], lo[0], hi[0]),
        "sigma_before_improved": _edge_shares(before[imp, A], lo[A], hi[A]),
        "sigma_after_improved": _edge_shares(after[imp, A], lo[A], hi[A]),
        "mu_mean_before_after_improved": [
            float(before[imp, 0].mean()) if imp.any() else float("nan"),
            float(after[imp, 0].mean()) if imp.any() else float("nan"),
        ],
        "fitness_gain_median": float(np.median(s2.final_fitness - s2.original_fitness)),
        "generations_mean": float(np.mean(s2.generations)),
        "generations_hist": {
            str(int(g)): int(c)
            for g, c in zip(*np.unique(s2.generations, return_counts=True), strict=True)
        },
    }

    # ---- H4: the initial GA population exactly as optimise_dataset draws it
    model = res.fitness.model.cpu().eval()
    mask = choose_subset(len(d1), cfg.ga.eta, seed)
    assert np.array_equal(mask, sel), "D' reconstruction differs from stage 2's"
    states = torch.as_tensor(d1.obs[mask])
    theta = torch.as_tensor(d1.theta[mask])
    gen = streams.GA_SEARCH.torch(seed)
    with torch.no_grad():
        _ = model(states, theta)  # evolve scores the originals first (no random draws)
        pop = initial_population(theta, torch.as_tensor(lo), torch.as_tensor(hi), cfg.ga, gen)
        P, J, D = pop.shape
        fit = model(states.repeat_interleave(J, dim=0), pop.reshape(P * J, D)).reshape(P, J)
        p = selection_probs(fit)
    ratio = (p.max(1).values / p.min(1).values).numpy()
    spread = (fit.max(1).values - fit.min(1).values).numpy()
    entropy = -(p * torch.log(p.clamp_min(1e-45))).sum(1).numpy() / np.log(J)
    # sanity: the GA's best-ever can never be below the best initial candidate
    consistent = bool(np.all(s2.final_fitness >= fit.max(1).values.numpy() - 1e-4))
    out["h4"] = {
        "samples": int(P),
        "J": int(J),
        "ratio_median": float(np.median(ratio)),
        "ratio_p90": float(np.quantile(ratio, 0.9)),
        "ratio_max": float(ratio.max()),
        "spread_median": float(np.median(spread)),
        "spread_p90": float(np.quantile(spread, 0.9)),
        "pmax_median": float(np.median(p.max(1).values.numpy())),
        "norm_entropy_median": float(np.median(entropy)),
        "share_ratio_below_1p5": float(np.mean(ratio < 1.5)),
        "reconstruction_consistent": consistent,
    }

    # ---- H5: the final policy's sigma on evaluation states, stochastic vs deterministic
    policy = res.policy
    rec = evaluate(policy, spec, episodes, seed, deterministic=False, record=True)
    same = bool(np.allclose(rec.returns, res.evaluation["stochastic"].returns))
    visited = torch.as_tensor(np.concatenate(rec.trajectories))
    with torch.no_grad():
        mu_eval, sigma_eval = policy(visited)
        _, sigma_d1 = policy(torch.as_tensor(d1.obs))
    st, de = res.evaluation["stochastic"], res.evaluation["deterministic"]
    out["h5"] = {
        "sigma_eval_mean": float(sigma_eval.mean()),
        "sigma_eval_min": float(sigma_eval.min()),
        "sigma_eval_max": float(sigma_eval.max()),
        "sigma_d1_mean": float(sigma_d1.mean()),
        "sigma_target_w2_mean": float(s2.w2.theta[:, A:].mean()),
        "mu_eval_abs_mean": float(mu_eval.abs().mean()),
        "stochastic": st.summary(),
        "deterministic": de.summary(),
        "stochastic_returns": [float(v) for v in st.returns],
        "deterministic_returns": [float(v) for v in de.returns],
        "recorded_rerun_matches": same,
    }
    out["seconds"] = {"total": time.perf_counter() - t0, "pipeline": res.timings}
    return out


def load_or_run(seed: int, rounds: int, episodes: int) -> dict:
    path = CACHE / f"seed{seed}.json"
    if path.exists():
        data = json.loads(path.read_text())
        if data.get("rounds") == rounds and data.get("episodes") == episodes:
            return data
    data = diagnose_seed(seed, rounds, episodes)
    data.update(rounds=rounds, episodes=episodes)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1))
    return data


# ----------------------------------------------------------------------------- report


def _pct(x: float) -> str:
    return "n/a" if x != x else f"{100 * x:.0f} %"


def _welch(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Difference of means b - a and its standard error."""
    diff = float(b.mean() - a.mean())
    se = float(np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b)))
    return diff, se


def section_h1(rows: list[dict]) -> list[str]:
    lines = [
        "## H1 — stage 1 at actor lr 1e-5 barely learns in 3 episodes",
        "",
        "Success = the episode terminated (goal reached). *Learned*: the real stage 1 of the "
        f"run. *Frozen*: the same rounds, seeds and action noise with actor and critic lr "
        f"{FROZEN_LR:g} (the freshly initialised actors, no learning), scaler on / off. "
        f"'Differs' is the share of the {rows[0]['h1']['learned']['episodes']} episodes per seed "
        "whose outcome differs between learned and "
        "frozen (scaler on); 'Δw' is ‖W_learned − W_init‖ / ‖W_init‖ of the actors after "
        "the round.",
        "",
        "| seed | learned ep 1 | learned ep 2–3 | frozen (on) ep 1 | frozen (on) ep 2–3 | "
        "frozen (on) all | frozen (off) all | differs | Δw | mean σ learned / frozen on / "
        "frozen off |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        h = r["h1"]
        ln, fo, ff = h["learned"], h["frozen_scaler_on"], h["frozen_scaler_off"]
        lines.append(
            f"| {r['seed']} | {_pct(ln['ep1'])} | {_pct(ln['ep2plus'])} | {_pct(fo['ep1'])} | "
            f"{_pct(fo['ep2plus'])} | {_pct(fo['all'])} | {_pct(ff['all'])} | "
            f"{_pct(h['outcome_differs_learned_vs_frozen'])} | "
            f"{h['actor_rel_weight_change']:.2e} | {h['learned_mean_sigma']:.3f} / "
            f"{h['frozen_on_mean_sigma']:.3f} / {h['frozen_off_mean_sigma']:.3f} |"
        )
    ep1 = np.mean([r["h1"]["learned"]["ep1"] for r in rows])
    ep23 = np.mean([r["h1"]["learned"]["ep2plus"] for r in rows])
    f_on = np.mean([r["h1"]["frozen_scaler_on"]["all"] for r in rows])
    f_off = np.mean([r["h1"]["frozen_scaler_off"]["all"] for r in rows])
    learned_all = np.mean([r["h1"]["learned"]["all"] for r in rows])
    differs = np.mean([r["h1"]["outcome_differs_learned_vs_frozen"] for r in rows])
    lines += [
        "",
        f"Mean over seeds: learned ep 1 {_pct(ep1)}, ep 2–3 {_pct(ep23)}; learned all "
        f"{_pct(learned_all)} vs frozen {_pct(f_on)} (scaler on) / {_pct(f_off)} (scaler off); "
        f"outcomes differ learned vs frozen in {_pct(differs)} of episodes.",
        "",
    ]
    barely = abs(ep23 - ep1) <= 0.10 and abs(learned_all - f_on) <= 0.10
    verdict = "confirmed" if barely and differs <= 0.15 else "partly" if barely else "refuted"
    lines.append(
        f"**Verdict: {verdict}** — rule: confirmed if |ep 2–3 − ep 1| ≤ 10 pts, |learned − "
        f"frozen| ≤ 10 pts and ≤ 15 % of outcomes differ (here {100 * (ep23 - ep1):+.0f} pts, "
        f"{100 * (learned_all - f_on):+.0f} pts, {_pct(differs)}). Scaler: frozen actors reach "
        f"the goal in {_pct(f_on)} of episodes with it vs {_pct(f_off)} without."
    )
    return lines


def section_h2(rows: list[dict]) -> list[str]:
    lines = [
        "## H2 — goal transitions dominate the variance of δ in D_1; PFM cross-validated R²",
        "",
        "Share = Σ over terminated rows of (δ − mean δ)² / Σ over all rows. 'R² w/o goal' "
        "refits the PFM (same config, same seed) on D_1 minus its goal rows.",
        "",
        "| seed | D_1 rows | goal rows | goal share of SS | std δ | mean δ at goal | "
        "mean abs δ elsewhere | PFM CV R² | fold R² | epochs | R² w/o goal |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        h = r["h2"]
        folds = ", ".join(f"{v:.2f}" for v in h["fold_r2"])
        lines.append(
            f"| {r['seed']} | {h['d1_rows']} | {h['goal_rows']} | {_pct(h['goal_share_of_ss'])} | "
            f"{h['delta_std']:.3f} | {h['goal_delta_mean']:.2f} | "
            f"{h['other_delta_abs_mean']:.3f} | {h['cv_r2']:.3f} | {folds} | {h['pfm_epochs']} | "
            f"{h['cv_r2_without_goal_rows']:.3f} |"
        )
    share = float(np.median([r["h2"]["goal_share_of_ss"] for r in rows]))
    r2 = float(np.median([r["h2"]["cv_r2"] for r in rows]))
    ng = [r["h2"]["cv_r2_without_goal_rows"] for r in rows]
    r2_ng = float(np.nanmedian(ng)) if np.isfinite(ng).any() else float("nan")
    goal_frac = float(np.median([r["h2"]["goal_rows"] / max(r["h2"]["d1_rows"], 1) for r in rows]))
    verdict = "confirmed" if share >= 0.5 else "refuted" if share < 0.2 else "partly"
    lines += [
        "",
        f"**Verdict: {verdict}** — rule: confirmed if the median goal share ≥ 50 %, refuted "
        f"if < 20 %. Median goal share {_pct(share)} from {100 * goal_frac:.2f} % of the rows; "
        f"median PFM CV R² {r2:.3f} (without goal rows {r2_ng:.3f}).",
    ]
    return lines


def section_h3(rows: list[dict]) -> list[str]:
    lines = [
        "## H3 — the GA pushes μ to the upper edge of B",
        "",
        f"Near an edge = within {100 * EDGE:.0f} % of the box width of θ_max (upper) or θ_min "
        "(lower). 'before (all D')' is every sample of D'; the before/after columns are the "
        "improved rows only (the others keep θ).",
        "",
        "| seed | D' | improved | μ box | before (all D') up / low | before (improved) up / "
        "low | after (improved) up / low | mean μ before → after | σ after up / low | "
        "generations mean (histogram) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        h = r["h3"]
        ba, bi, ai = h["mu_before_all"], h["mu_before_improved"], h["mu_after_improved"]
        sa = h["sigma_after_improved"]
        hist = ", ".join(f"{k}: {v}" for k, v in h["generations_hist"].items())
        mb, ma = h["mu_mean_before_after_improved"]
        lines.append(
            f"| {r['seed']} | {h['d_prime']} | {_pct(h['improved_share'])} | "
            f"[{h['mu_box'][0]:.3f}, {h['mu_box'][1]:.3f}] | {_pct(ba['upper'])} / "
            f"{_pct(ba['lower'])} | {_pct(bi['upper'])} / {_pct(bi['lower'])} | "
            f"{_pct(ai['upper'])} / {_pct(ai['lower'])} | {mb:.3f} → {ma:.3f} | "
            f"{_pct(sa['upper'])} / {_pct(sa['lower'])} | {h['generations_mean']:.2f} ({hist}) |"
        )
    up_b = float(np.nanmean([r["h3"]["mu_before_improved"]["upper"] for r in rows]))
    up_a = float(np.nanmean([r["h3"]["mu_after_improved"]["upper"] for r in rows]))
    lo_a = float(np.nanmean([r["h3"]["mu_after_improved"]["lower"] for r in rows]))
    imp = float(np.mean([r["h3"]["improved_share"] for r in rows]))
    if up_a >= 0.5 and up_a >= up_b + 0.2 and up_a > lo_a:
        verdict = "confirmed"
    elif up_a <= up_b + 0.05 or up_a <= lo_a:
        verdict = "refuted"
    else:
        verdict = "partly"
    binding = "binding" if imp < 0.9 else "hardly binding"
    n_up = sum(r["h3"]["mu_after_improved"]["upper"] >= 0.5 for r in rows)
    n_low = sum(
        r["h3"]["mu_after_improved"]["lower"] > r["h3"]["mu_after_improved"]["upper"] for r in rows
    )
    lines += [
        "",
        f"**Verdict: {verdict}** — rule: confirmed if ≥ 50 % of improved μ end near the upper "
        f"edge, ≥ 20 pts more than before and more than near the lower edge; refuted if "
        f"≤ +5 pts or not above the lower edge. Mean over seeds: upper {_pct(up_b)} → "
        f"{_pct(up_a)}, lower after {_pct(lo_a)}; {_pct(imp)} of D' improved (the acceptance "
        f"test ρ(s, θ̄) > ρ(s, θ) is {binding}). Per seed: ≥ 50 % at the upper edge in "
        f"{n_up} of {len(rows)} seeds; more at the lower than the upper edge in {n_low}.",
    ]
    return lines


def section_h4(rows: list[dict]) -> list[str]:
    lines = [
        "## H4 — softmax over raw δ is nearly uniform over the initial population",
        "",
        "Per sample of D': the initial population of J candidates as the GA draws it (same "
        "generator), scored by the run's PFM; p = softmax(ρ). Columns are medians over the "
        "samples (p90 in brackets). Uniform would be ratio 1, p_max = 1/J, normalised "
        "entropy 1.",
        "",
        "| seed | samples | max p / min p | spread of ρ (max − min) | p_max (1/J = "
        "0.020) | normalised entropy | share with ratio < 1.5 | reconstruction ok |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        h = r["h4"]
        lines.append(
            f"| {r['seed']} | {h['samples']} | {h['ratio_median']:.3f} ({h['ratio_p90']:.3f}) | "
            f"{h['spread_median']:.4f} ({h['spread_p90']:.4f}) | {h['pmax_median']:.4f} | "
            f"{h['norm_entropy_median']:.4f} | {_pct(h['share_ratio_below_1p5'])} | "
            f"{h['reconstruction_consistent']} |"
        )
    ratio = float(np.median([r["h4"]["ratio_median"] for r in rows]))
    spread = float(np.median([r["h4"]["spread_median"] for r in rows]))
    verdict = "confirmed" if ratio <= 1.5 else "refuted" if ratio >= 10 else "partly"
    pmax = float(np.median([r["h4"]["pmax_median"] for r in rows]))
    ent = float(np.min([r["h4"]["norm_entropy_median"] for r in rows]))
    lines += [
        "",
        f"**Verdict: {verdict}** — rule: confirmed if the median max p / min p ≤ 1.5 (a δ "
        f"spread ≤ ln 1.5 ≈ 0.41), refuted if ≥ 10. Median ratio {ratio:.3f}, median spread "
        f"{spread:.4f}; median p_max {pmax:.4f} (uniform 0.020), lowest per-seed normalised "
        f"entropy {ent:.3f}.",
    ]
    return lines


def section_h5(rows: list[dict]) -> list[str]:
    lines = [
        "## H5 — the stage-3 policy keeps a large σ; a = μ changes the return",
        "",
        "σ of the final policy on the states its stochastic evaluation visited (and on the "
        "D_1 states); σ targets = mean σ of θ̄ in W_2. Returns over the evaluation episodes "
        "(mean ± std, failed = goal not reached).",
        "",
        "| seed | mean σ eval (min–max) | mean σ on D_1 | mean σ target W_2 | mean abs μ eval | "
        "stochastic | deterministic | det − stoch (± SE) | rerun matches |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    all_st, all_de = [], []
    for r in rows:
        h = r["h5"]
        st, de = np.array(h["stochastic_returns"]), np.array(h["deterministic_returns"])
        all_st.append(st)
        all_de.append(de)
        diff, se = _welch(st, de)
        s, d = h["stochastic"], h["deterministic"]
        lines.append(
            f"| {r['seed']} | {h['sigma_eval_mean']:.3f} ({h['sigma_eval_min']:.3f}–"
            f"{h['sigma_eval_max']:.3f}) | {h['sigma_d1_mean']:.3f} | "
            f"{h['sigma_target_w2_mean']:.3f} | {h['mu_eval_abs_mean']:.3f} | "
            f"{s['mean']:.2f} ± {s['std']:.2f} ({s['failures']} failed) | "
            f"{d['mean']:.2f} ± {d['std']:.2f} ({d['failures']} failed) | "
            f"{diff:+.2f} ± {se:.2f} | {h['recorded_rerun_matches']} |"
        )
    sig = float(np.mean([r["h5"]["sigma_eval_mean"] for r in rows]))
    st_all, de_all = np.concatenate(all_st), np.concatenate(all_de)
    diff, se = _welch(st_all, de_all)
    large = sig >= 0.3
    matters = abs(diff) > 2 * se and abs(diff) >= 1.0
    n_det = sum(d.mean() > s.mean() for s, d in zip(all_st, all_de, strict=True))
    verdict = "confirmed" if large and matters else "partly" if large or matters else "refuted"
    lines += [
        "",
        f"Pooled over seeds: stochastic {st_all.mean():.2f}, deterministic {de_all.mean():.2f}; "
        f"det − stoch {diff:+.2f} ± {se:.2f} (SE).",
        "",
        f"**Verdict: {verdict}** — rule: confirmed if the mean σ ≥ 0.3 (15 % of the action "
        f"range [−1, 1]) and |det − stoch| > 2 SE and ≥ 1 return unit. Mean σ {sig:.3f}; "
        f"det − stoch {diff:+.2f} ± {se:.2f}; deterministic is better on {n_det} of "
        f"{len(rows)} seeds.",
    ]
    return lines


def write_report(rows: list[dict], command: str, args: argparse.Namespace) -> None:
    secs = sum(r["seconds"]["total"] for r in rows)
    lines = [
        "```",
        command,
        "```",
        "",
        "# Diagnostics of the faithful mcc-paper preset (MountainCarContinuous-v0)",
        "",
        f"Seeds {', '.join(str(r['seed']) for r in rows)}; {args.rounds} rounds × 3 episodes; "
        f"{args.episodes} evaluation episodes per acting mode; {platform.machine()}, "
        f"{os.cpu_count()} CPU cores, one torch thread, no GPU; {secs:.0f} s of compute "
        "(cached per seed in benchmarks/results/diagnostics/).",
        "",
    ]
    for section in (section_h1, section_h2, section_h3, section_h4, section_h5):
        lines += section(rows) + [""]
    REPORT.write_text("\n".join(lines))
    slim = [{k: v for k, v in r.items() if k != "summary"} for r in rows]
    for r in slim:
        r["h5"] = {k: v for k, v in r["h5"].items() if not k.endswith("_returns")}
    REPORT_JSON.write_text(json.dumps({"command": command, "seeds": slim}, indent=1))


def main() -> None:
    ap = base_parser(__doc__.split("\n")[0], seeds="0-4")
    ap.add_argument("--rounds", type=int, default=10, help="stage-1 rounds M (paper: 10)")
    ap.add_argument("--episodes", type=int, default=80, help="evaluation episodes per mode")
    args = parse_args(ap)
    torch.set_num_threads(1)
    exe = os.path.relpath(sys.executable) if sys.executable.startswith(os.getcwd()) else "python"
    command = shlex.join([exe, *sys.argv])
    rows = []
    for seed in parse_seeds(args.seeds):
        t = time.perf_counter()
        rows.append(load_or_run(seed, args.rounds, args.episodes))
        print(f"seed {seed}: {time.perf_counter() - t:.1f} s", flush=True)
        write_report(rows, command, args)
    print(REPORT.read_text())


if __name__ == "__main__":
    main()
