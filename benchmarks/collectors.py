"""Issue 8 benchmark: SB3 PPO, TRPO and SAC as stage-1 collectors at GAAC's budget, resumably.

    python benchmarks/collectors.py [--envs mcc,swimmer] [--collectors ppo,trpo,sac] [--hp zoo]
                                    [--seeds 0-4] [--workers 1]

For each (env, collector, hp, seed): (a) the collector's own policy after E episodes, (b) stage 3
on its best episodes without the GA, (c) with the GA -- the jobs of `gaac benchmark --collectors`
(cached under benchmarks/runs/collectors/).  Every finished job rewrites
benchmarks/results/collectors.md, so the table fills up over several sittings.
"""

from __future__ import annotations

import json
from pathlib import Path

from gaac.experiments.bench import ENVS, base_parser, env_names, parse_args
from gaac.experiments.collector_study import collector_jobs, collector_table
from gaac.experiments.grid import GridOptions, parse_seeds

ROOT = Path(__file__).parent
RUNS = ROOT / "runs" / "collectors"
RESULTS = ROOT / "results"


def write_table() -> int:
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
    if not results:  # no cache here (a fresh clone): keep the committed table
        return 0
    expected = {
        f"{ENVS[e].env_id}/collectors/{c}-zoo/seed{s}"
        for e in ("mcc", "swimmer")
        for c in ("ppo", "trpo", "sac")
        for s in range(5)
    }
    done = len(expected & set(results))
    state = "complete" if done == len(expected) else "filled so far"
    (RESULTS / "collectors.md").write_text(
        f"# SB3 collectors: their own policy vs GAAC stage 3 on their data ({state}: {done} of "
        f"the default grid's {len(expected)} jobs)\n\n" + collector_table(results, command) + "\n"
    )
    return len(results)


def main() -> None:
    ap = base_parser(__doc__, envs="mcc,swimmer", seeds="0-4", workers=1)
    ap.add_argument("--collectors", default="ppo,trpo,sac")
    ap.add_argument("--hp", default="zoo")
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--tables-only", action="store_true", help="rewrite the table, run nothing")
    args = parse_args(ap)
    if args.tables_only:
        print(f"{write_table()} jobs in the table")
        return
    grid = GridOptions(out=RUNS, workers=args.workers, progress=False)
    # cheapest first: PPO before SAC, MountainCar before Swimmer
    for collector in args.collectors.split(","):
        for name in env_names(args.envs):
            jobs = collector_jobs(
                ENVS[name].env_id,
                ENVS[name].plus,  # the improved preset: its stage 3 on the collector's data
                [collector],
                args.hp.split(","),
                parse_seeds(args.seeds),
                args.eval_episodes,
            )
            grid.run(
                jobs,
                on_result=lambda job, _r: print(job.key, "jobs:", write_table(), flush=True),
            )


if __name__ == "__main__":
    main()
