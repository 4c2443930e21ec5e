"""Issue 17: swimmer-ars's collector under other races, its own policy only (tuning seeds), resumably.

    OMP_NUM_THREADS=1 python benchmarks/ars_race.py --label NAME [--ars JSON] [--set JSON]
                                                    [--seeds 100-199] [--workers 2]
                                                    [--baseline NAME | stored-pooled]

Per seed this runs swimmer-ars's stage-1 round exactly as a GAAC run does
(:func:`gaac.sb3_collect._ars_round`: the race, the checks, pooling, with ``--ars``'s overrides
of ``collect.ars`` and ``--set``'s of the whole preset) and evaluates the collector's policy (what stage 3 is relabelled by) on 10
fresh deterministic episodes of the env's 1000 steps -- the 'pooled' column of
ars_checkpoint.py, without its other rules' evaluations (a seed takes ~30 s, nearly all of it
ARS's own training).  Each row keeps every learner's race check and the winner's final checks,
so where a stall comes from can be read off the log.

Rows append to benchmarks/results/ars-race-NAME.jsonl (a rerun skips finished seeds); the table
(with ``--baseline``: paired against that label's rows on the same seeds) goes to
benchmarks/results/ars-race-NAME.md.  Label ``preset`` with no ``--ars`` is swimmer-ars itself.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).parent / "results"


def run_seed(seed: int, ars: dict, extra: dict | None = None) -> dict:
    import torch

    from gaac.config import apply_overrides
    from gaac.envs import check_env_id
    from gaac.evaluate import evaluate_policy
    from gaac.presets import make_preset
    from gaac.sb3_collect import _ars_round, _returns

    torch.set_num_threads(1)
    t = time.perf_counter()
    over = {
        "seed": seed,
        "evaluation": {"episodes": 10, "modes": ["deterministic"], "primary": "deterministic"},
        "collect": {"ars": ars},
    }
    cfg = apply_overrides(apply_overrides(make_preset("swimmer-ars"), extra or {}), over)
    spec = check_env_id(cfg.env_id, cfg.collect.max_episode_steps)
    episodes, steps, actor, _ = _ars_round(spec, cfg.collect, seed, 0)
    score = evaluate_policy(actor, spec, cfg)["deterministic"].summary()["mean"]
    full = [_returns([ep])[0] for ep in episodes if len(ep) == spec.max_episode_steps]
    return {
        "seed": seed,
        "score": score,
        "env_steps": steps,
        "episodes": len(episodes),
        "full_length_checks": [round(r, 2) for r in full],  # race checks, then final checks
        "seconds": round(time.perf_counter() - t, 1),
    }


def write_table(
    rows: list[dict], base: dict[int, dict], command: str, table: Path, ars, extra
) -> None:
    v = np.array([r["score"] for r in rows])
    lines = [
        "# ARS on Swimmer-v5: the collector's own policy under a race setting (tuning seeds only)\n",
        f"Produced by: `{command}`\n",
        f"swimmer-ars's stage-1 round with collect.ars overrides {json.dumps(ars)}"
        + (f" and overrides {json.dumps(extra)}" if extra else "")
        + "; its policy"
        " (the race winner's best-checked centre, or a race check that beat it) evaluated on 10"
        " fresh episodes of 1000 steps.\n",
        "| seeds | mean | min | below 200 | env steps | per seed |",
        "| --- | --- | --- | --- | --- | --- |",
        f"| {len(v)} | {v.mean():.1f} | {v.min():.1f} | {(v < 200).sum()} | "
        f"{max(r['env_steps'] for r in rows)} | "
        + ", ".join(f"{r['seed']}: {r['score']:.0f}" for r in rows)
        + " |",
    ]
    paired = [(r, base[r["seed"]]) for r in rows if r["seed"] in base]
    if paired:
        a = np.array([r["score"] for r, _ in paired])
        b = np.array([q["score"] for _, q in paired])
        lines += [
            "",
            f"Paired against the baseline on {len(paired)} seeds: mean {a.mean():.1f} against"
            f" {b.mean():.1f} ({(a - b).mean():+.1f}); below 200: {(a < 200).sum()} against"
            f" {(b < 200).sum()}; better on {(a > b + 0.5).sum()}, worse on {(a < b - 0.5).sum()}"
            " (by more than 0.5).",
            "",
            "Seeds below 200 either way: "
            + (
                ", ".join(
                    f"{r['seed']} {q['score']:.0f} -> {r['score']:.0f}"
                    for r, q in paired
                    if min(r["score"], q["score"]) < 200
                )
                or "none"
            )
            + ".",
        ]
    table.write_text("\n".join(lines) + "\n")


def load(path: Path) -> dict[int, dict]:
    if not path.exists():
        return {}
    return {(r := json.loads(line))["seed"]: r for line in path.read_text().splitlines()}


def baseline(label: str) -> dict[int, dict]:
    """A label's rows; 'stored-pooled': swimmer-ars's policy as ars_checkpoint.py measured it
    (its 'pooled' column, the same round and evaluation episodes), over every seed stored."""
    if label != "stored-pooled":
        return load(RESULTS / f"ars-race-{label}.jsonl")
    files = [RESULTS / "ars-checkpoint-pooled.jsonl"]
    files += sorted(RESULTS.glob("ars-checkpoint-pooled-seeds*.jsonl"))
    rows = {s: r for f in files for s, r in load(f).items()}
    return {s: {"seed": s, "score": r["scores"]["pooled"]} for s, r in rows.items()}


def main() -> None:
    from gaac.experiments.grid import parse_seeds

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", default="100-199")
    ap.add_argument("--label", required=True, help="results name (ars-race-LABEL)")
    ap.add_argument(
        "--ars", default="{}", help='JSON overrides of collect.ars, e.g. {"learners": 4}'
    )
    ap.add_argument(
        "--set",
        default="{}",
        help='JSON overrides of the preset, e.g. {"collect": {"episodes_per_round": 480}}',
    )
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument(
        "--baseline", default=None, help="a label to pair against ('stored-pooled': the preset)"
    )
    ap.add_argument("--table-only", action="store_true")
    args = ap.parse_args()
    ars, extra = json.loads(args.ars), json.loads(args.set)
    if args.label == "preset" and (ars or extra):
        ap.error("label 'preset' is swimmer-ars itself: name another label for --ars or --set")
    seeds = parse_seeds(args.seeds)
    if min(seeds) < 100:
        sys.exit(f"--seeds {args.seeds!r}: tuning seeds only (100 and up)")
    log = RESULTS / f"ars-race-{args.label}.jsonl"
    rows = load(log)
    todo = [] if args.table_only else [s for s in seeds if s not in rows]
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        for job in as_completed([pool.submit(run_seed, s, ars, extra) for s in todo]):
            row = job.result()
            rows[row["seed"]] = row
            with log.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(f"seed {row['seed']}: {row['score']:.1f} ({row['seconds']:.0f} s)", flush=True)
    done = [rows[s] for s in seeds if s in rows]
    if done:
        cmd = f"OMP_NUM_THREADS=1 python benchmarks/ars_race.py --seeds {args.seeds} --label {args.label}"
        cmd += f" --ars '{args.ars}'" if ars else ""
        cmd += f" --set '{args.set}'" if extra else ""
        cmd += f" --baseline {args.baseline}" if args.baseline else ""
        base = baseline(args.baseline) if args.baseline else {}
        write_table(done, base, cmd, log.with_suffix(".md"), ars, extra)
        print(log.with_suffix(".md").read_text())


if __name__ == "__main__":
    main()
