"""Issue 4 benchmark: fill the GAAC-vs-baselines table, cheapest jobs first, resumably.

    python benchmarks/compare.py [--envs mcc,swimmer] [--seeds 0-4] [--workers 1]

Job results are cached under benchmarks/runs/compare/ (not committed); every finished batch
rewrites benchmarks/results/compare-ENV.md, results JSON and learning-curve figures, so the
table fills up over several sittings.  Each table names the equivalent `gaac benchmark` command.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from gaac.cli import parse_seeds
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
    (["td3", "sac"], ["budget"]),
    (["td3", "sac"], ["paper"]),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--envs", default="mcc,swimmer")
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--hp", default="default,zoo")
    args = ap.parse_args()
    seeds = parse_seeds(args.seeds)
    for batch_algos, protocols in BATCHES:
        for name in args.envs.split(","):
            env_id, preset = ENVS[name]
            out = RUNS / name
            run_benchmark(
                env_id,
                preset,
                ["gaac", *batch_algos],
                seeds,
                protocols,
                args.hp.split(","),
                out,
                workers=args.workers,
                progress=False,
            )
            results = {
                str(p.parent.relative_to(out)): json.loads(p.read_text())
                for p in sorted(out.rglob("result.json"))
            }
            command = (
                f"gaac benchmark --env {env_id} --preset {preset} --algos "
                f"gaac,sac,td3,ppo,trpo --seeds {args.seeds} --protocol budget,paper "
                f"--hp {args.hp} --out {out}"
            )
            (RESULTS / f"compare-{name}.md").write_text(
                f"# GAAC vs baselines on {env_id} (filled so far)\n\n"
                + comparison_table(results, command)
                + "\n"
            )
            (RESULTS / f"compare-{name}.json").write_text(
                json.dumps(
                    {
                        k: {kk: vv for kk, vv in v.items() if kk != "curve"}
                        for k, v in results.items()
                    },
                    indent=1,
                )
            )
            for fig in learning_curves_figure(results, out / "learning-curves"):
                shutil.copy(fig, RESULTS / fig.name)
            print(f"{name}: {len(results)} jobs done ({batch_algos}, {protocols})", flush=True)


if __name__ == "__main__":
    main()
