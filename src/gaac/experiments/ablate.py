"""The paper's Section V experiments as grid jobs: ablations, the eta sweep, the episode mix.

Ablations (SPEC "Evaluation, ablations and comparisons"):

* **GAAC** -- the preset as it is;
* **AC+BEO** -- stage 3 trained directly on W_1 (GA off), on the *same* stage-1 data as GAAC
  (the GAAC run's stage-1 artifacts are reused);
* **AC+GA** -- one uninterrupted round of E episodes, all its data into stage 2 (no BEO);
* **AC** -- one continuous actor-critic run (no reset); its episodes after the budget E up to
  ``total_episodes`` (100) are its evaluation episodes, as in the paper, and the run goes on to
  ``curve_episodes`` (200) for the learning curve of the paper's Fig. 5.

The eta sweep reuses one stage-1 dataset per seed and reruns stages 2-3 per eta (Fig. 9).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gaac.envs import check_env_id, fit_scaler
from gaac.evaluate import evaluate
from gaac.experiments.grid import GridOptions, Job
from gaac.experiments.jobs import VARIANTS, gaac_config, online_summary, run_or_resume
from gaac.experiments.stats import bootstrap_ci, iqm
from gaac.stage1.collect import collect

RECORD = 5
"""Evaluation episodes whose trajectories are kept for the figures."""


def _trajectories(res) -> dict[str, Any]:
    """States (and MuJoCo x-y positions) of a few stochastic evaluation episodes."""
    ev = evaluate(res.policy, res.spec, RECORD, res.config.seed, deterministic=False, record=True)
    out: dict[str, Any] = {"states": [t.tolist() for t in ev.trajectories]}
    if ev.positions is not None:
        out["xy"] = [p.tolist() for p in ev.positions]
    return out


def gaac_variant_job(
    job_dir: Path,
    preset: str,
    env_id: str,
    seed: int,
    variant: str,
    eval_episodes: int,
    stage1_from: str | None = None,
    overrides: dict[str, Any] | None = None,
    tag: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Grid job: GAAC, AC+BEO or AC+GA (or any overridden preset) on one seed."""

    over = dict(overrides or {})
    cfg = gaac_config(preset, env_id, seed, over)
    budget = cfg.collect.episodes
    if variant == "AC+BEO":
        cfg = dataclasses.replace(cfg, ga=dataclasses.replace(cfg.ga, enabled=False))
    elif variant == "AC+GA":
        cfg = dataclasses.replace(
            cfg,
            collect=dataclasses.replace(cfg.collect, rounds=1, episodes_per_round=budget),
            select=dataclasses.replace(cfg.select, mode="all"),
        )
    cfg = dataclasses.replace(
        cfg, evaluation=dataclasses.replace(cfg.evaluation, episodes=eval_episodes)
    )
    res = run_or_resume(cfg, Path(job_dir) / "run", stage1_from and Path(stage1_from))
    s = res.summary()
    s.update({"kind": "ablate", "variant": variant, "budget_episodes": budget})
    s.update(tag or {})
    s["curve"] = res.stage1.returns.ravel().tolist()
    s["eval_returns"] = {m: e.returns.tolist() for m, e in res.evaluation.items()}
    s["trajectories"] = _trajectories(res)
    return s


def ac_job(
    job_dir: Path,
    preset: str,
    env_id: str,
    seed: int,
    total_episodes: int,
    eval_episodes: int | None = None,
    curve_episodes: int | None = None,
) -> dict[str, Any]:
    """Grid job: the conventional AC, one continuous run of ``max(total_episodes,
    curve_episodes)`` episodes; episodes E+1 .. ``total_episodes`` are its evaluation (paper
    Sec. V), all of them its learning curve (paper Fig. 5)."""
    cfg = gaac_config(preset, env_id, seed)
    budget = cfg.collect.episodes
    spec = check_env_id(env_id, cfg.collect.max_episode_steps)
    scaler, scaler_steps = fit_scaler(spec, cfg.collect.scaler_steps, seed)
    episodes = max(total_episodes, curve_episodes or 0)
    one = dataclasses.replace(cfg.collect, rounds=1, episodes_per_round=episodes)
    res = collect(spec, one, scaler, seed)
    curve = res.returns[0]
    online = curve[budget:total_episodes]
    success = res.successes[0][budget:total_episodes]
    fails = int((~success).sum()) if spec.has_success else None
    summary = online_summary(online, fails)
    return {
        "kind": "ablate",
        "variant": "AC",
        "env_id": env_id,
        "preset": preset,
        "seed": seed,
        "budget_episodes": budget,
        "total_episodes": total_episodes,
        "curve": curve.tolist(),
        "evaluation": {"online": summary},
        "env_steps": scaler_steps + res.env_steps,
    }


def ablation_jobs(
    env_id: str,
    preset: str,
    seeds: Sequence[int],
    eval_episodes: int,
    total_episodes: int,
    root_hint: Path,
    curve_episodes: int | None = None,
):
    base = {"preset": preset, "env_id": env_id, "eval_episodes": eval_episodes}
    key = lambda v, s: f"{env_id}/ablate/{v}/seed{s}"  # noqa: E731
    phase1 = [
        Job(
            key("GAAC", s),
            "gaac.experiments.ablate:gaac_variant_job",
            {**base, "seed": s, "variant": "GAAC"},
        )
        for s in seeds
    ]
    phase1 += [
        Job(
            key("AC+GA", s),
            "gaac.experiments.ablate:gaac_variant_job",
            {**base, "seed": s, "variant": "AC+GA"},
        )
        for s in seeds
    ]
    phase1 += [
        Job(
            key("AC", s),
            "gaac.experiments.ablate:ac_job",
            {
                "preset": preset,
                "env_id": env_id,
                "seed": s,
                "total_episodes": total_episodes,
                **({"curve_episodes": curve_episodes} if curve_episodes else {}),
            },
        )
        for s in seeds
    ]
    phase2 = [
        Job(
            key("AC+BEO", s),
            "gaac.experiments.ablate:gaac_variant_job",
            {
                **base,
                "seed": s,
                "variant": "AC+BEO",
                "stage1_from": str(Path(root_hint) / key("GAAC", s) / "run"),
            },
        )
        for s in seeds
    ]
    return phase1, phase2


def run_ablation(
    grid: GridOptions,
    env_id: str,
    preset: str,
    *,
    seeds: Sequence[int],
    eval_episodes: int = 80,
    total_episodes: int = 100,
    curve_episodes: int | None = 200,
) -> dict[str, dict[str, Any]]:
    """GAAC, AC+GA and AC, then AC+BEO (it adopts the GAAC job's stage 1)."""
    phase1, phase2 = ablation_jobs(
        env_id, preset, seeds, eval_episodes, total_episodes, grid.out, curve_episodes
    )
    results = grid.run(phase1)
    results.update(grid.run(phase2))
    return results


def sweep_jobs(
    env_id: str,
    preset: str,
    etas: Sequence[float],
    seeds: Sequence[int],
    eval_episodes: int,
    root_hint: Path,
):
    key = lambda eta, s: f"{env_id}/sweep-eta/eta{eta:g}/seed{s}"  # noqa: E731
    base = {"preset": preset, "env_id": env_id, "eval_episodes": eval_episodes, "variant": "GAAC"}
    phase1 = [
        Job(
            f"{env_id}/sweep-eta/stage1/seed{s}",
            "gaac.experiments.ablate:gaac_variant_job",
            {**base, "seed": s, "tag": {"kind": "sweep-base"}},
        )
        for s in seeds
    ]
    phase2 = [
        Job(
            key(eta, s),
            "gaac.experiments.ablate:gaac_variant_job",
            {
                **base,
                "seed": s,
                "overrides": {"ga": {"eta": eta}},
                "stage1_from": str(Path(root_hint) / f"{env_id}/sweep-eta/stage1/seed{s}/run"),
                "tag": {"kind": "sweep", "eta": eta},
            },
        )
        for eta in etas
        for s in seeds
    ]
    return phase1, phase2


def run_sweep(
    grid: GridOptions,
    env_id: str,
    preset: str,
    *,
    etas: Sequence[float],
    seeds: Sequence[int],
    eval_episodes: int = 80,
) -> dict[str, dict[str, Any]]:
    """One stage-1 run per seed, then stages 2-3 on its data per eta."""
    phase1, phase2 = sweep_jobs(env_id, preset, etas, seeds, eval_episodes, grid.out)
    results = grid.run(phase1)
    results.update(grid.run(phase2))
    return results


# ------------------------------------------------------------------------------ tables


def _mode(r: dict[str, Any]) -> str:
    return "online" if "online" in r["evaluation"] else "stochastic"


def ablation_table(results: dict[str, dict[str, Any]]) -> str:
    rows = [r for r in results.values() if r.get("kind") == "ablate"]
    lines = []
    for env_id in sorted({r["env_id"] for r in rows}):
        lines += [
            f"### {env_id}: ablations",
            "",
            "| variant | seeds | mean ± std (stochastic / online) | IQM [95 % CI] | "
            "deterministic mean | failed episodes |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for v in VARIANTS:
            group = sorted(
                (r for r in rows if r["env_id"] == env_id and r["variant"] == v),
                key=lambda r: r["seed"],
            )
            if not group:
                continue
            sc = np.array([r["evaluation"][_mode(r)]["mean"] for r in group])
            lo, hi = bootstrap_ci(sc)
            det = [
                r["evaluation"]["deterministic"]["mean"]
                for r in group
                if "deterministic" in r["evaluation"]
            ]
            fails = [r["evaluation"][_mode(r)]["failures"] for r in group]
            eps = sum(r["evaluation"][_mode(r)]["episodes"] for r in group)
            fail_txt = "n/a" if fails[0] is None else f"{sum(fails)}/{eps}"
            det_txt = f"{np.mean(det):.2f}" if det else "—"
            lines.append(
                f"| {v} | {len(group)} | {sc.mean():.2f} ± {sc.std():.2f} | "
                f"{iqm(sc):.2f} [{lo:.2f}, {hi:.2f}] | {det_txt} | {fail_txt} |"
            )
        lines.append("")
    return "\n".join(lines)


def episode_mix_table(results: dict[str, dict[str, Any]]) -> str:
    """Paper Table I: GAAC runs grouped by how many of the M best episodes were successful."""
    rows = [
        r
        for r in results.values()
        if r.get("kind") in ("ablate", "sweep-base")
        and r.get("variant") == "GAAC"
        and r.get("successful_best_episodes") is not None
    ]
    lines = []
    for env_id in sorted({r["env_id"] for r in rows}):
        group_rows = [r for r in rows if r["env_id"] == env_id]
        lines += [
            f"### {env_id}: episode mix of the best episodes (paper Table I)",
            "",
            "| good : bad | runs | D_1 | D' | failed test episodes | return range |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for k in sorted({r["successful_best_episodes"] for r in group_rows}):
            g = [r for r in group_rows if r["successful_best_episodes"] == k]
            m = g[0]["best_episodes"]
            ev = [r["evaluation"]["stochastic"] for r in g]
            fails = ", ".join(f"{e['failures']}/{e['episodes']}" for e in ev)
            lo, hi = min(e["min"] for e in ev), max(e["max"] for e in ev)
            d1 = ", ".join(str(r["d_1"]) for r in g)
            dp = ", ".join(str(r["d_prime"]) for r in g)
            lines.append(
                f"| {k}:{m - k} | {len(g)} | {d1} | {dp} | {fails} | {lo:.1f} … {hi:.1f} |"
            )
        lines.append("")
    return "\n".join(lines)


def sweep_table(results: dict[str, dict[str, Any]]) -> str:
    rows = [r for r in results.values() if r.get("kind") == "sweep"]
    lines = []
    for env_id in sorted({r["env_id"] for r in rows}):
        lines += [
            f"### {env_id}: eta sweep (paper Fig. 9)",
            "",
            "| eta | repeats | stochastic mean ± std | deterministic mean ± std | "
            "GA improved share |",
            "| --- | --- | --- | --- | --- |",
        ]
        for eta in sorted({r["eta"] for r in rows if r["env_id"] == env_id}):
            g = [r for r in rows if r["env_id"] == env_id and r["eta"] == eta]
            st = np.array([r["evaluation"]["stochastic"]["mean"] for r in g])
            de = np.array(
                [
                    r["evaluation"]["deterministic"]["mean"]
                    for r in g
                    if "deterministic" in r["evaluation"]
                ]
            )
            imp = np.mean([r["ga_improved_share"] for r in g])
            det = f"{de.mean():.2f} ± {de.std():.2f}" if len(de) else "—"
            lines.append(
                f"| {eta:g} | {len(g)} | {st.mean():.2f} ± {st.std():.2f} | {det} | {imp:.0%} |"
            )
        lines.append("")
    return "\n".join(lines)
