"""Issue 17 items 4-5 and the target: preset swimmer-ars, (a) ARS's own policy, (b) stage 3 without
the GA, (c) with the GA -- paired on the same stage-1 data and evaluation episodes, resumably.

    OMP_NUM_THREADS=1 python benchmarks/ars_collectors.py [--seeds 0-4] [--preset swimmer-ars]
                                                          [--env Swimmer-v5]

``--env MountainCarContinuous-v0 --preset mcc-plus`` runs the same collector (collect.ars's
defaults: linear, alpha 0.1, nu 0.3, one direction) over mcc-plus's 30 episodes (item 6).

The jobs of :func:`gaac.experiments.collector_study.collector_job` (cached under
benchmarks/runs/ars/<label>/); every finished seed rewrites benchmarks/results/ars-<label>.md.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
import yaml

from gaac.experiments.collector_study import collector_job, collector_table
from gaac.experiments.grid import parse_seeds

ROOT = Path(__file__).parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--preset", default="swimmer-ars")
    ap.add_argument("--env", default="Swimmer-v5", help="Gymnasium id")
    ap.add_argument("--label", default=None, help="results name (default: the preset)")
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument(
        "--set",
        default=None,
        help='JSON overrides of the preset, e.g. \'{"select": {"top_k": 40}}\' (name a --label)',
    )
    args = ap.parse_args()
    overrides = json.loads(args.set) if args.set else None
    if overrides and not args.label:
        raise SystemExit("--set needs a --label (its results must not overwrite the preset's)")
    torch.set_num_threads(1)
    label = args.label or args.preset
    runs = ROOT / "runs" / "ars" / label
    results = {}
    for seed in parse_seeds(args.seeds):
        job = runs / f"seed{seed}"
        cached = job / "result.json"
        if cached.exists():
            res = json.loads(cached.read_text())
        else:
            res = collector_job(
                job, args.env, args.preset, "ars", "default", seed, args.eval_episodes, overrides
            )
            cached.write_text(json.dumps(res, indent=1))
        results[f"seed{seed}"] = res
        own = {m: round(v["mean"], 1) for m, v in (res["own"] or {}).items()}
        print(
            seed,
            "own",
            own,
            "no_ga",
            yaml.safe_dump(
                {m: round(v["mean"], 1) for m, v in res["no_ga"].items()}, default_flow_style=True
            ).strip(),
            "ga",
            {m: round(v["mean"], 1) for m, v in res["ga"].items()},
            flush=True,
        )
        command = (
            f"OMP_NUM_THREADS=1 python benchmarks/ars_collectors.py --seeds {args.seeds} "
            f"--preset {args.preset}"
            + ("" if args.env == "Swimmer-v5" else f" --env {args.env}")
            + (f" --label {args.label}" if args.label else "")
            + (f" --set '{args.set}'" if args.set else "")
        )
        (ROOT / "results" / f"ars-{label}.md").write_text(
            f"# {args.preset}: ARS's own policy vs stage 3 on its data (issue 17)\n\n"
            + collector_table(results, command)
            + "\n"
        )


if __name__ == "__main__":
    main()
