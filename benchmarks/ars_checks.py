"""Issue 17: how many full-length checks of the race winner's last centres to run (tuning seeds only), resumably.

    OMP_NUM_THREADS=1 python benchmarks/ars_checks.py [--seeds 100-159] [--table-only]

Per seed this runs swimmer-ars's race without checks (presets.SWIMMER_ARS_V4: three learners
of 40 episodes, the winner goes on for 120; the collector's own code and seeds) and evaluates
each of the winner's centres from iteration 16 to its final one (iteration 40) on 10 fresh
episodes of the env's 1000 steps, keeping every episode's return.  A scheme "C checks" is then
read off those runs: C 1000-step checks take the place of 4 C of the winner's 250-step
training episodes, so its last centre is that of iteration 40 - C, and the checks are the
centres of iterations 40 - C, 40 - C - s, ... (s = the spacing); each check is one episode
(episode j of the 10), the best check's centre is deployed, and it is scored by the mean of
its other 9 episodes (no episode both picks and scores); every number is the average over
the 10 choices of j.  'oracle C' deploys the truly best of the last C centres (not a scheme:
it sees the evaluation).

Rows append to benchmarks/results/ars-checks.jsonl (a rerun skips finished seeds); the table
goes to benchmarks/results/ars-checks.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from gaac.config import apply_overrides
from gaac.envs import check_env_id
from gaac.evaluate import evaluate_policy
from gaac.experiments.grid import parse_seeds
from gaac.presets import SWIMMER_ARS_V4, make_preset
from gaac.sb3 import SB3Actor

sys.path.insert(0, str(Path(__file__).parent))
from ars_checkpoint import race  # noqa: E402  (the preset's race, its winner's centres)

RESULTS = Path(__file__).parent / "results"
LOG = RESULTS / "ars-checks.jsonl"
TABLE = RESULTS / "ars-checks.md"
FIRST = 16  # the earliest centre evaluated: 12 checks of spacing 2 reach back to it
SCHEMES = [(0, 1), (3, 1), (5, 1), (5, 2), (6, 2), (8, 1), (10, 1), (12, 1)]


def run_seed(seed: int) -> dict:
    over = {
        "seed": seed,
        "evaluation": {"episodes": 10, "modes": ["deterministic"], "primary": "deterministic"},
    }
    cfg = apply_overrides(apply_overrides(make_preset("swimmer-ars"), SWIMMER_ARS_V4), over)
    spec = check_env_id(cfg.env_id, cfg.collect.max_episode_steps)
    model, vecnorm, centres, R, win, final = race(cfg, spec)
    every = np.concatenate([centres.cpu().numpy(), final[None]])  # [iterations + 1, params]
    evals = {}
    for i in range(FIRST, len(every)):
        model.policy.load_from_vector(every[i])
        res = evaluate_policy(SB3Actor(model, vecnorm), spec, cfg)["deterministic"]
        evals[str(i)] = [float(x) for x in res.returns]
    return {"seed": seed, "win": win, "iteration_returns": R.tolist(), "evals": evals}


def scheme(rows: list[dict], C: int, s: int, j: int) -> np.ndarray:
    """Per seed: the deployed centre's score when C checks (spacing s) pick with episode j."""
    last = 40 - C  # the winner's final centre once C checks have taken 4 C training episodes
    out = []
    for r in rows:
        if C == 0:
            out.append(np.mean(r["evals"]["40"]))
            continue
        cand = [last - k * s for k in range(C)]
        best = cand[int(np.argmax([r["evals"][str(i)][j] for i in cand]))]
        out.append(np.mean(np.delete(r["evals"][str(best)], j)))
    return np.array(out)


def write_table(rows: list[dict], command: str) -> None:
    lines = [
        "# ARS on Swimmer-v5: full-length checks of the race winner's last centres (tuning seeds only)\n",
        f"Produced by: `{command}`\n",
        "swimmer-ars's race without checks (3 learners of 40 episodes of 250 steps, the winner"
        " goes on for 120); every centre of the winner from iteration 16 to 40 evaluated on 10"
        " fresh episodes of 1000 steps.  'C checks, spacing s': the checks replace 4 C training"
        " episodes (the winner stops at iteration 40 - C), its centres 40 - C, 40 - C - s, ..."
        " act one episode each (episode j), the best is deployed and scored on its other 9;"
        " averaged over j = 0..9.  'oracle C': the truly best of the last C centres."
        f" Seeds {', '.join(str(r['seed']) for r in rows)}.\n",
        "| scheme | seeds | mean | below 200 (of the seeds) | paired vs no checks | lowest |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    base = scheme(rows, 0, 1, 0)
    for C, s in SCHEMES:
        if 40 - C - (C - 1) * s < FIRST:
            continue
        res = np.array([scheme(rows, C, s, j) for j in range(10)])  # [j, seeds]
        name = "no checks (the final centre)" if C == 0 else f"{C} checks, spacing {s}"
        lines.append(
            f"| {name} | {len(rows)} | {res.mean():.1f} | {(res < 200).sum(1).mean():.1f} | "
            f"{(res.mean(0) - base).mean():+.1f} | {res.mean(0).min():.1f} |"
        )
    for C in (5, 10):
        o = np.array([max(np.mean(r["evals"][str(40 - C - k)]) for k in range(C)) for r in rows])
        lines.append(
            f"| oracle {C} | {len(rows)} | {o.mean():.1f} | {(o < 200).sum()} | "
            f"{(o - base).mean():+.1f} | {o.min():.1f} |"
        )
    TABLE.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", default="100-159")
    ap.add_argument("--table-only", action="store_true")
    args = ap.parse_args()
    seeds = parse_seeds(args.seeds)
    if min(seeds) < 100:
        sys.exit(f"--seeds {args.seeds!r}: tuning seeds only (100 and up)")
    rows = {}
    if LOG.exists():
        rows = {(r := json.loads(line))["seed"]: r for line in LOG.read_text().splitlines()}
    for seed in seeds:
        if seed in rows or args.table_only:
            continue
        t = time.perf_counter()
        rows[seed] = run_seed(seed)
        with LOG.open("a") as f:
            f.write(json.dumps(rows[seed]) + "\n")
        means = [round(float(np.mean(v))) for v in rows[seed]["evals"].values()]
        print(f"seed {seed}: centres {FIRST}-40 {means} ({time.perf_counter() - t:.0f} s)")
    done = [rows[s] for s in seeds if s in rows]
    if done:
        write_table(done, f"OMP_NUM_THREADS=1 python benchmarks/ars_checks.py --seeds {args.seeds}")
        print(TABLE.read_text())


if __name__ == "__main__":
    main()
