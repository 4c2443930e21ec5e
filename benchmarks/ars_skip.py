"""Issue 17 item 4: a stage 3 that can be the ARS collector's linear policy exactly
(``--distill.linear-skip``), paired on the same stage-1 data and W_2, resumably.

    OMP_NUM_THREADS=1 python benchmarks/ars_skip.py [--seeds 100-109] [--episodes 50]
                                                    [--preset swimmer-ars] [--table-only]

Per seed: preset swimmer-ars runs once (GA on; its run folder under benchmarks/runs/ars-skip/,
evaluated a = mu on ``--episodes`` fresh episodes).  On that run's D_1 (W_1, no GA) and its
W_2 (after the GA), stage 3 is trained with and without the linear skip (the preset's network
and epochs otherwise) and evaluated on the same episodes; (a) is the collector's own policy,
the deployed centre, on those episodes too.  Reports every variant minus (a), per seed.

Seeds 100-104 were run before swimmer-ars pooled its checks (presets.SWIMMER_ARS_V6); pooling
changes none of those seeds' collectors (ars-checkpoint-pooled.md).

Rows append to benchmarks/results/ars-skip.jsonl (a rerun skips finished seeds); the table goes
to benchmarks/results/ars-skip.md.  Tune on seeds >= 100 only.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from gaac.config import apply_overrides
from gaac.distill import distill
from gaac.evaluate import evaluate_policy
from gaac.experiments.grid import parse_seeds
from gaac.pipeline import run
from gaac.presets import make_preset

ROOT = Path(__file__).parent
LOG = ROOT / "results" / "ars-skip.jsonl"
TABLE = ROOT / "results" / "ars-skip.md"
VARIANTS = ("W1 network", "W1 skip", "W2 network", "W2 skip")


def run_seed(seed: int, episodes: int, preset: str) -> dict:
    over = {"seed": seed, "evaluation": {"episodes": episodes, "modes": ["deterministic"]}}
    cfg = apply_overrides(make_preset(preset), over)
    res = run(cfg, out_dir=ROOT / "runs" / "ars-skip" / preset / f"seed{seed}", progress=False)
    d1 = res.stage1.data.select(res.beo.mask)
    row = {
        "seed": seed,
        "preset": preset,
        "episodes": episodes,
        "own": res.collector_evaluation["deterministic"]["mean"],
        "W2 network": res.evaluation["deterministic"].summary()["mean"],
    }
    for name, data in (("W1", d1), ("W2", res.stage2.w2)):
        for skip in (False, True):
            key = f"{name} {'skip' if skip else 'network'}"
            if key in row:
                continue  # the run's own stage 3
            d = dataclasses.replace(cfg.distill, linear_skip=skip)
            policy = distill(data, res.spec, res.scaler, d, cfg.seed).policy
            row[key] = evaluate_policy(policy, res.spec, cfg)["deterministic"].summary()["mean"]
    return row


def table(rows: list[dict], command: str) -> str:
    own = np.array([r["own"] for r in rows])
    lines = [
        "# ARS on Swimmer-v5: stage 3 with a linear skip against the collector (tuning seeds)",
        "",
        f"Produced by: `{command}`",
        "",
        "Preset swimmer-ars (GA on); per seed one stage 1, one W_2; stage 3 (64x64, 300 epochs) "
        "on W_1 (D_1, no GA) or W_2, with `distill.linear_skip` or without; a = mu on the same "
        f"{rows[0]['episodes']} fresh episodes as (a), the collector's own deployed centre. "
        f"Seeds {', '.join(str(r['seed']) for r in rows)} (100-104 run before the preset pooled "
        "its checks, presets.SWIMMER_ARS_V6; pooling acts on none of them: "
        "ars-checkpoint-pooled.md).",
        "",
        f"(a) own policy: mean {own.mean():.2f}.",
        "",
        "| stage 3 | mean | − (a) paired | ≥ (a) | worst − (a) | per seed − (a) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for v in VARIANTS:
        x = np.array([r[v] for r in rows])
        d = x - own
        lines.append(
            f"| {v} | {x.mean():.2f} | {d.mean():+.2f} | {int((d >= 0).sum())} of {len(d)} | "
            f"{d.min():+.2f} | {', '.join(f'{v:+.2f}' for v in d)} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", default="100-109")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--preset", default="swimmer-ars")
    ap.add_argument("--table-only", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    seeds = parse_seeds(args.seeds)
    if any(s < 100 for s in seeds):
        raise SystemExit("tuning seeds only (>= 100): seeds 0-9 are for reporting")
    done = {}
    if LOG.exists():
        for line in LOG.read_text().splitlines():
            r = json.loads(line)
            done[(r["preset"], r["seed"], r["episodes"])] = r
    for seed in seeds if not args.table_only else []:
        if (args.preset, seed, args.episodes) in done:
            continue
        row = run_seed(seed, args.episodes, args.preset)
        with LOG.open("a") as f:
            f.write(json.dumps(row) + "\n")
        done[(args.preset, seed, args.episodes)] = row
        print(json.dumps(row), flush=True)
    rows = sorted(
        (r for (p, s, e), r in done.items() if p == args.preset and e == args.episodes),
        key=lambda r: r["seed"],
    )
    if rows:
        cmd = f"OMP_NUM_THREADS=1 python benchmarks/ars_skip.py --seeds {args.seeds}"
        cmd += f" --episodes {args.episodes}" if args.episodes != 50 else ""
        cmd += f" --preset {args.preset}" if args.preset != "swimmer-ars" else ""
        TABLE.write_text(table(rows, cmd))
        print(TABLE.read_text())


if __name__ == "__main__":
    main()
