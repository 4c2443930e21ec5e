"""Issue 17: which of the race winner's centres to deploy (tuning seeds only), resumably.

    OMP_NUM_THREADS=1 python benchmarks/ars_checkpoint.py [--seeds 100-129] [--race L,K]
                                                          [--table-only]

ARS's centre moves a lot from one iteration to the next on Swimmer (a learner's centre can
score 334, 184, 156, 148 and 329 at 40, 80, ..., 200 episodes: ars-halving.jsonl), so the
final centre, which swimmer-ars deploys, is one draw of a noisy walk.  Every iteration's
2 * n_delta episodes are perturbations ``w +- nu d`` of that iteration's centre ``w`` (their
mean weight), so their returns score the centre at no extra env step.  Per seed this runs
swimmer-ars's own collector round (the race: ``collect.ars.learners`` learners of
``trial_episodes`` each, the winner goes on; the same code, the same seeds), takes the
winner's centres, and evaluates (10 fresh episodes of the env's 1000 steps) the one each rule
picks:

* ``final``: the last centre (what swimmer-ars deploys);
* ``iterW``: the centre whose iteration, with the W - 1 before it, has the highest mean
  return (W iterations of 2 * n_delta episodes each);
* ``late-iterW``: the same over the second half of the winner's iterations only;
* ``avgW``: the mean of the last W centres (the final one included): iterate averaging;
* ``checked``: with ``collect.ars.checks``, the centre the round's full-length checks chose
  (what swimmer-ars then deploys; the other rules see the winner's training only);
* ``pooled``: with the checks and ``race_by`` 'check', the centre with the best of every check
  the round made, the race's included (``collect.ars.pool_checks``).

The race runs without swimmer-ars's full-length checks (``collect.ars.checks`` 0: the preset
as it was when these rules were measured, presets.SWIMMER_ARS_V4) unless ``--ars`` names them.

``--ars JSON --label NAME`` overrides the preset's ARS settings (results ars-checkpoint-NAME).
``--race L,K`` races L learners of K episodes instead of the preset's (the budget kept: the
winner goes on for the round's other 240 - L K episodes); its rows and table go to
ars-checkpoint-raceLxK.jsonl / .md.

Rows append to benchmarks/results/ars-checkpoint.jsonl (a rerun skips finished seeds); the
table goes to benchmarks/results/ars-checkpoint.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from gaac.config import apply_overrides
from gaac.envs import check_env_id
from gaac.evaluate import evaluate_policy
from gaac.experiments.grid import parse_seeds
from gaac.presets import make_preset
from gaac.sb3 import SB3Actor
from gaac.sb3_collect import _returns, ars_checks, ars_race, pooled_pick

RESULTS = Path(__file__).parent / "results"
LOG = RESULTS / "ars-checkpoint.jsonl"
TABLE = RESULTS / "ars-checkpoint.md"
WINDOWS = (1, 2, 3, 5)


def race(cfg, spec):
    """swimmer-ars's round 0, trained by the collector's own race
    (:func:`gaac.sb3_collect.ars_race`): the winner's model, its VecNormalize, every
    iteration's centre and mean episode return, and the winner's index."""
    learners, win, _ = ars_race(spec, cfg.collect, cfg.seed, 0)
    sink, model, vecnorm, _ = learners[win]
    per = 2 * cfg.collect.ars.n_delta * cfg.collect.ars.n_eval_episodes
    n = len(sink.episodes) // per * per  # whole iterations
    W = torch.stack(sink.weights[:n]).reshape(-1, per, sink.weights[0].numel())
    R = np.asarray(_returns(sink.episodes[:n])).reshape(-1, per)
    final = model.policy.parameters_to_vector().copy()
    checks, _ = ars_checks(spec, cfg.collect, cfg.seed, 0, sink, model)  # checks: the best
    pooled = None  # 'pooled' (collect.ars.pool_checks): a learner's race check beat them
    if checks and cfg.collect.ars.race_by == "check":
        j = pooled_pick(learners, checks)
        if j is not None:
            sk, mdl, vn, _ = learners[j]
            pooled = (mdl, vn, sk.race_weights[0].cpu().numpy())
    return model, vecnorm, W.mean(1), R.mean(1), win, final, pooled


AVERAGES = (5, 10, 20)


def picks(R: np.ndarray) -> dict[str, int]:
    """Rule -> the index of the centre it deploys (len(R) = the final centre, after the last update)."""
    out: dict[str, int] = {"final": len(R)}
    for w in WINDOWS:
        smooth = np.array([R[max(0, i - w + 1) : i + 1].mean() for i in range(len(R))])
        out[f"iter{w}"] = int(np.argmax(smooth))
        half = len(R) // 2
        out[f"late-iter{w}"] = half + int(np.argmax(smooth[half:]))
    return out


def run_seed(seed: int, race_lk: tuple[int, int] | None = None, ars: dict | None = None) -> dict:
    over = {
        "seed": seed,
        "evaluation": {"episodes": 10, "modes": ["deterministic"], "primary": "deterministic"},
    }
    # checks only where --ars asks; the checked centre (rule 'checked') never pooled
    over["collect"] = {"ars": {"checks": 0, **(ars or {}), "pool_checks": False}}
    if race_lk is not None:
        over["collect"]["ars"].update(learners=race_lk[0], trial_episodes=race_lk[1])
    cfg = apply_overrides(make_preset("swimmer-ars"), over)
    spec = check_env_id(cfg.env_id, cfg.collect.max_episode_steps)
    model, vecnorm, centres, R, win, final, pooled = race(cfg, spec)
    deployed = model.policy.parameters_to_vector().copy()  # final, or the best check's centre
    scores: dict[int, float] = {}
    chosen = picks(R)
    every = np.concatenate([centres.cpu().numpy(), final[None]])  # [iterations + 1, params]

    def score(vec: np.ndarray, mdl=model, vn=vecnorm) -> float:
        mdl.policy.load_from_vector(vec)
        return evaluate_policy(SB3Actor(mdl, vn), spec, cfg)["deterministic"].summary()["mean"]

    for idx in sorted(set(chosen.values())):
        scores[idx] = score(every[idx])
    out = {k: scores[v] for k, v in chosen.items()}
    if cfg.collect.ars.checks:
        out["checked"] = score(deployed)
        if cfg.collect.ars.race_by == "check":
            out["pooled"] = out["checked"] if pooled is None else score(pooled[2], *pooled[:2])
    for w in AVERAGES:
        out[f"avg{w}"] = score(every[-w:].mean(0))
    return {
        "seed": seed,
        "winner": win,
        "iteration_returns": R.tolist(),
        "picks": chosen,
        "scores": out,
    }


def write_table(
    rows: list[dict], command: str, table: Path, race_lk: tuple[int, int], ars: dict
) -> None:
    L, K = race_lk
    checks, by_check = ars.get("checks", 0), ars.get("race_by") == "check"
    # each 1000-step check replaces four 250-step episodes
    cont = 240 - L * K - 4 * (checks + (L if by_check else 0))
    keys = list(rows[0]["scores"])
    keys.sort(key=lambda k: -np.mean([r["scores"][k] for r in rows]))
    lines = [
        "# ARS on Swimmer-v5: which centre of the race winner to deploy (tuning seeds only)\n",
        f"Produced by: `{command}`\n",
        f"swimmer-ars's own stage-1 round ({L} learners race for {K} episodes"
        + (", each then checked over 1000 steps, the best check wins" if by_check else "")
        + ", the winner goes"
        f" on for {cont}"
        + (f", then its last {checks} centres act for one 1000-step episode each" if checks else "")
        + "); each rule's centre evaluated on 10 fresh episodes of 1000 steps. 'final':"
        " the last centre (what swimmer-ars deploys); 'iterW': the centre whose iteration and"
        " the W-1 before it have the highest mean training return (4 episodes of 250 steps an"
        " iteration, no extra env step); 'late-': over the second half of the iterations only;"
        " 'avgW': the mean of the last W centres' weights; 'checked': the centre whose check"
        " scored highest (what the collector then deploys); 'pooled': the centre with the best"
        " of all the round's checks, every learner's race check included (pool_checks)."
        f" Seeds {', '.join(str(r['seed']) for r in rows)}.\n",
        "| rule | seeds | mean | min | below 200 | paired vs final (mean) | per seed |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    base = np.array([r["scores"]["final"] for r in rows])
    for k in keys:
        v = np.array([r["scores"][k] for r in rows])
        lines.append(
            f"| {k} | {len(v)} | {v.mean():.1f} | {v.min():.1f} | {(v < 200).sum()} | "
            f"{(v - base).mean():+.1f} | {', '.join(f'{x:.0f}' for x in v)} |"
        )
    table.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", default="100-129")
    ap.add_argument("--race", default=None, help="L,K: L learners of K episodes")
    ap.add_argument(
        "--ars", default=None, help='JSON overrides of collect.ars, e.g. {"delta_std": 0.4}'
    )
    ap.add_argument("--label", default=None, help="results name suffix (with --ars)")
    ap.add_argument("--table-only", action="store_true")
    args = ap.parse_args()
    ars = json.loads(args.ars) if args.ars else None
    if ars is not None and not args.label:
        ap.error("--ars needs --label (the results' name)")
    race_lk = tuple(int(x) for x in args.race.split(",")) if args.race else None
    log, table = LOG, TABLE
    if race_lk is not None:
        log = RESULTS / f"ars-checkpoint-race{race_lk[0]}x{race_lk[1]}.jsonl"
        table = log.with_suffix(".md")
    if args.label:
        log = RESULTS / f"{log.stem}-{args.label}.jsonl"
        table = log.with_suffix(".md")
    seeds = parse_seeds(args.seeds)
    if min(seeds) < 100:
        sys.exit(f"--seeds {args.seeds!r}: tuning seeds only (100 and up)")
    rows = {}
    if log.exists():
        rows = {(r := json.loads(line))["seed"]: r for line in log.read_text().splitlines()}
    for seed in seeds:
        if seed in rows or args.table_only:
            continue
        t = time.perf_counter()
        rows[seed] = run_seed(seed, race_lk, ars)
        with log.open("a") as f:
            f.write(json.dumps(rows[seed]) + "\n")
        s = rows[seed]["scores"]
        print(
            f"seed {seed}: "
            + ", ".join(f"{k} {v:.1f}" for k, v in s.items())
            + f" ({time.perf_counter() - t:.0f} s)",
            flush=True,
        )
    done = [rows[s] for s in seeds if s in rows]
    if done:
        cmd = "OMP_NUM_THREADS=1 python benchmarks/ars_checkpoint.py --seeds " + args.seeds
        cmd += f" --race {args.race}" if args.race else ""
        cmd += f" --ars '{args.ars}' --label {args.label}" if args.ars else ""
        preset = make_preset("swimmer-ars").collect.ars
        lk = race_lk or (preset.learners, preset.trial_episodes)
        write_table(done, cmd, table, lk, ars or {})
        print(table.read_text())


if __name__ == "__main__":
    main()
