"""Issue 8 benchmark: SB3 PPO, TRPO and SAC as stage-1 collectors at GAAC's budget, resumably.

    python benchmarks/collectors.py [--envs mcc,swimmer] [--collectors ppo,trpo,sac] [--hp zoo]
                                    [--seeds 0-4] [--workers 1]

For each (env, collector, hp, seed): (a) the collector's own policy after E episodes, (b) stage 3
on its best episodes without the GA, (c) with the GA -- the jobs of `gaac benchmark --collectors`
(cached under benchmarks/runs/collectors/).  Every finished job rewrites
benchmarks/results/collectors.md, so the table fills up over several sittings.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gaac.cli_grid import parse_seeds
from gaac.experiments.collectors import collector_jobs, collector_table
from gaac.experiments.grid import run_grid

ROOT = Path(__file__).parent
RUNS = ROOT / "runs" / "collectors"
RESULTS = ROOT / "results"
ENVS = {"mcc": ("MountainCarContinuous-v0", "mcc-plus"), "swimmer": ("Swimmer-v5", "swimmer-plus")}


def write_table(args) -> int:
    """Rewrite the table from every cached job (whatever subset this invocation runs)."""
    results = {
        str(p.parent.relative_to(RUNS)): {
            k: v for k, v in json.loads(p.read_text()).items() if k != "_job"
        }
        for p in sorted(RUNS.rglob("collectors/*/seed*/result.json"))
    }
    command = (
        "python benchmarks/collectors.py (defaults: --envs mcc,swimmer --collectors ppo,trpo,sac "
        "--hp zoo --seeds 0-4; the collector jobs of gaac benchmark --env ENV --preset "
        "mcc-plus|swimmer-plus --collectors ppo,trpo,sac --hp zoo --seeds 0-4 --out "
        "benchmarks/runs/collectors)"
    )
    (RESULTS / "collectors.md").write_text(
        "# SB3 collectors: their own policy vs GAAC stage 3 on their data (filled so far)\n\n"
        + collector_table(results, command)
        + "\n"
    )
    return len(results)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--envs", default="mcc,swimmer")
    ap.add_argument("--collectors", default="ppo,trpo,sac")
    ap.add_argument("--hp", default="zoo")
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--tables-only", action="store_true", help="rewrite the table, run nothing")
    args = ap.parse_args()
    if args.tables_only:
        print(f"{write_table(args)} jobs in the table")
        return
    # cheapest first: PPO before SAC, MountainCar before Swimmer
    for collector in args.collectors.split(","):
        for name in args.envs.split(","):
            env_id, preset = ENVS[name]
            jobs = collector_jobs(
                env_id,
                preset,
                [collector],
                args.hp.split(","),
                parse_seeds(args.seeds),
                args.eval_episodes,
            )
            run_grid(
                jobs,
                RUNS,
                args.workers,
                progress=False,
                on_result=lambda job, _r: print(job.key, "jobs:", write_table(args), flush=True),
            )


if __name__ == "__main__":
    main()
