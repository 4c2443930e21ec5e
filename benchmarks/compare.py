"""Issue 4 benchmark: fill the GAAC-vs-baselines table, cheapest jobs first, resumably.

    python benchmarks/compare.py [--envs mcc,swimmer] [--seeds 0-4] [--workers 1]

Job results are cached under benchmarks/runs/compare/KEY/result.json (committed: they are
hours of SAC/TD3, and any clone can rewrite the tables from them); every finished batch
rewrites benchmarks/results/compare-ENV.md, results JSON and learning-curve figures, so the
table fills up over several sittings.  SAC/TD3 jobs checkpoint every 5000 env steps
(KEY/checkpoint.safetensors, not committed), so a stopped sitting resumes its running jobs
exactly where they were.  Each table names the equivalent `gaac benchmark` command.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from gaac.cli_grid import parse_seeds
from gaac.experiments.compare import comparison_table, learning_curves_figure, run_benchmark

ROOT = Path(__file__).parent
RUNS = ROOT / "runs" / "compare"
RESULTS = ROOT / "results"
ENVS = {
    "mcc": ("MountainCarContinuous-v0", "mcc-paper"),
    "swimmer": ("Swimmer-v5", "swimmer-paper"),
}
# cheapest first: GAAC and the on-policy baselines take seconds, SAC/TD3 minutes per run
BATCHES = [
    (["gaac", "trpo", "ppo"], ["budget"]),
    (["gaac", "trpo", "ppo"], ["paper"]),
    # seed by seed, each paper job right after its budget job: it continues that run from
    # where it stopped (compare.HANDOFF, a local file), saving GAAC's budget of env steps
    (["td3", "sac"], ["budget", "paper"]),
]


def write_tables(name: str, seeds: str, hp: str) -> int:
    """Rewrite benchmarks/results/compare-NAME.* from every cached job result."""
    env_id, preset = ENVS[name]
    out = RUNS / name
    results = {
        str(p.parent.relative_to(out)): json.loads(p.read_text())
        for p in sorted(out.rglob("result.json"))
    }
    command = (
        f"python benchmarks/compare.py --envs {name} --seeds {seeds} --hp {hp} (the cached jobs "
        f"of gaac benchmark --env {env_id} --preset {preset} (and --preset "
        f"{preset.replace('paper', 'plus')}) --algos gaac,sac,td3,ppo,trpo --protocol "
        f"budget,paper --hp {hp} --out {out})"
    )
    (RESULTS / f"compare-{name}.md").write_text(
        f"# GAAC vs baselines on {env_id} (filled so far)\n\n"
        + comparison_table(results, command)
        + "\n"
    )
    slim = {
        k: {kk: vv for kk, vv in v.items() if kk not in ("curve", "_job")}
        for k, v in results.items()
    }
    (RESULTS / f"compare-{name}.json").write_text(json.dumps(slim, indent=1))
    for fig in learning_curves_figure(results, out / "learning-curves"):
        shutil.copy(fig, RESULTS / fig.name)
    return len(results)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--envs", default="mcc,swimmer")
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--hp", default="default,zoo")
    ap.add_argument("--algos", default="gaac,trpo,ppo,td3,sac", help="baselines to run")
    ap.add_argument("--protocols", default="budget,paper")
    ap.add_argument(
        "--tables-only",
        action="store_true",
        help="rewrite the tables from the cached jobs, run nothing",
    )
    args = ap.parse_args()
    seeds = parse_seeds(args.seeds)
    names = args.envs.split(",")
    bad = [n for n in names if n not in ENVS]
    if bad:
        ap.error(f"--envs {args.envs!r}: unknown {bad}; accepted: {', '.join(ENVS)}")
    if args.tables_only:
        for name in names:
            print(f"{name}: {write_tables(name, args.seeds, args.hp)} jobs in the table")
        return
    wanted, wanted_protocols = set(args.algos.split(",")), set(args.protocols.split(","))
    for batch_algos, protocols in BATCHES:
        batch_algos = [a for a in batch_algos if a in wanted]
        protocols = [p for p in protocols if p in wanted_protocols]
        if not batch_algos or not protocols:
            continue
        for name in names:
            env_id, preset = ENVS[name]
            for p in (preset, preset.replace("paper", "plus")):
                run_benchmark(
                    env_id,
                    p,
                    ["gaac", *batch_algos],
                    seeds,
                    protocols,
                    args.hp.split(","),
                    RUNS / name,
                    workers=args.workers,
                    progress=False,
                )
            n = write_tables(name, args.seeds, args.hp)
            print(f"{name}: {n} jobs done ({batch_algos}, {protocols})", flush=True)


if __name__ == "__main__":
    main()
