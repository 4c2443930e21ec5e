"""Issue 17: why two ARS learners still stall on some seeds, and whether picking a learner
early and continuing it does better (tuning seeds only), resumably.

    OMP_NUM_THREADS=1 python benchmarks/ars_halving.py [--seeds 100-119] [--learners 4]
                                                       [--setting t250-nd2-top1]

Per seed, ``--learners`` independent ARS learners (stage 1's rounds 0, 1, ...: the same
seeds as the collector's rounds) each train for the whole budget (240 episodes of 250 steps
= 60,000 env steps); each learner's centre policy is evaluated (10 fresh episodes of the
env's 1000 steps) after 40, 80, 120, 160, 200 and 240 training episodes, and every training
episode's return is kept.  Because a learner's first K episodes are the same whether it stops
there or goes on, every scheme "L learners of K episodes, the best (by a signal from those K
episodes) continues to the budget's end" is read off these runs without rerunning:
``schemes()`` scores them, with the budget kept (L K + the winner's remaining episodes =
240).  Rows append to benchmarks/results/ars-halving.jsonl (a rerun skips finished seeds);
the table goes to benchmarks/results/ars-halving.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from gaac import streams
from gaac.config import apply_overrides
from gaac.envs import check_env_id
from gaac.evaluate import evaluate_policy
from gaac.experiments.grid import parse_seeds
from gaac.presets import make_preset
from gaac.sb3 import SB3Actor
from gaac.sb3_collect import _ars_learn, _ARSSink, ars_model

sys.path.insert(0, str(Path(__file__).parent))  # the sweep's settings, by name
from ars_sweep import setting  # noqa: E402

RESULTS = Path(__file__).parent / "results"
LOG = RESULTS / "ars-halving.jsonl"
TABLE = RESULTS / "ars-halving.md"
BUDGET = 240
CHECKS = (40, 80, 120, 160, 200, 240)


def learner(name: str, seed: int, m: int) -> dict:
    """Learner ``m`` of ``seed``: its training returns and its centre's return at CHECKS."""
    cfg = apply_overrides(
        make_preset("swimmer-paper"),
        {
            "seed": seed,
            "collect": {"collector": "ars", "episodes_per_round": BUDGET, "ars": setting(name)},
            "evaluation": {"episodes": 10, "modes": ["deterministic"], "primary": "deterministic"},
        },
    )
    spec = check_env_id(cfg.env_id, cfg.collect.max_episode_steps)
    T = cfg.collect.episode_steps(spec.max_episode_steps, spec.env_id)
    short = dataclasses.replace(spec, max_episode_steps=T)
    sink = _ARSSink(short, cfg.collect.ars, CHECKS[0])
    model, vecnorm = ars_model(short, cfg.collect.ars, streams.SB3_MODEL.seed(seed, round=m), sink)
    own = []
    for k in CHECKS:
        sink.budget = k
        _ars_learn(model, sink, m)  # the collector's own resumable training
        if vecnorm is not None:
            vecnorm.training = False
        own.append(
            evaluate_policy(SB3Actor(model, vecnorm), spec, cfg)["deterministic"].summary()["mean"]
        )
        if vecnorm is not None:
            vecnorm.training = True
    returns = [float(sum(r[3] for r in ep)) for ep in sink.episodes]
    return {"own": dict(zip(map(str, CHECKS), own, strict=True)), "returns": returns}


SIGNALS = {
    "best": lambda r: max(r),
    "last8": lambda r: float(np.mean(r[-8:])),
}


def schemes(row: dict) -> dict[str, float]:
    """Every (learners L, episodes K, signal) scheme of the budget, scored on one seed."""
    out = {}
    ls = row["learners"]
    for L in range(1, len(ls) + 1):
        for K in CHECKS:
            rest = BUDGET - L * K
            final = K + rest  # the winner's episodes in all
            if rest < 0 or str(final) not in ls[0]["own"]:
                continue
            for sig, f in SIGNALS.items():
                if L == 1 and (sig != "best" or K != BUDGET):
                    continue
                win = int(np.argmax([f(x["returns"][:K]) for x in ls[:L]]))
                key = f"{L}x{K}" + (f"+{rest}" if rest else "") + (f" {sig}" if L > 1 else "")
                out[key] = ls[win]["own"][str(final)]
    return out


def write_table(rows: list[dict], command: str) -> None:
    scored = [schemes(r) for r in rows]
    keys = sorted(
        {k for s in scored for k in s}, key=lambda k: -np.mean([s[k] for s in scored if k in s])
    )
    oracle = [max(x["own"][str(BUDGET)] for x in r["learners"]) for r in rows]
    lines = [
        "# ARS on Swimmer-v5: pick a learner early and continue it (tuning seeds only)\n",
        f"Produced by: `{command}`\n",
        f"Setting {rows[0]['setting']} ({json.dumps(setting(rows[0]['setting']))}), budget {BUDGET}"
        " training episodes of 250 steps (60,000 env steps). Scheme 'LxK+R signal': L learners"
        " of K episodes each, the one whose K episodes score highest by the signal ('best': its"
        " best episode; 'last8': the mean of its last 8) continues for R more; its centre"
        " policy's return on 10 fresh episodes of 1000 steps. Seeds "
        f"{', '.join(str(r['seed']) for r in rows)}; oracle = the best learner at {BUDGET}"
        f" episodes (not a scheme: it sees the evaluation): mean {np.mean(oracle):.1f}.\n",
        "| scheme | seeds | mean | min | below 200 | per seed |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for k in keys:
        v = np.array([s[k] for s in scored if k in s])
        lines.append(
            f"| {k} | {len(v)} | {v.mean():.1f} | {v.min():.1f} | {(v < 200).sum()} | "
            f"{', '.join(f'{x:.0f}' for x in v)} |"
        )
    TABLE.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", default="100-119")
    ap.add_argument("--learners", type=int, default=4)
    ap.add_argument("--setting", default="t250-nd2-top1")
    ap.add_argument("--table-only", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    seeds = parse_seeds(args.seeds)
    if any(s < 100 for s in seeds):
        raise SystemExit("tuning seeds only (>= 100): seeds 0-4 are the evaluation seeds")
    rows = [json.loads(x) for x in LOG.read_text().splitlines()] if LOG.exists() else []
    done = {(r["setting"], r["seed"]) for r in rows if len(r["learners"]) >= args.learners}
    command = f"OMP_NUM_THREADS=1 python benchmarks/ars_halving.py --seeds {args.seeds} --learners {args.learners} --setting {args.setting}"
    for seed in [] if args.table_only else seeds:
        if (args.setting, seed) in done:
            continue
        clock = time.perf_counter()
        row = {
            "setting": args.setting,
            "seed": seed,
            "learners": [learner(args.setting, seed, m) for m in range(args.learners)],
        }
        row["seconds"] = time.perf_counter() - clock
        print(json.dumps({"seed": seed, **schemes(row)}), flush=True)
        with LOG.open("a") as f:
            f.write(json.dumps(row) + "\n")
        rows.append(row)
        write_table([r for r in rows if r["setting"] == args.setting], command)
    write_table([r for r in rows if r["setting"] == args.setting], command)


if __name__ == "__main__":
    main()
