"""Issue 17: hyper-parameters of the ARS collector for Swimmer-v5 at GAAC's budget, resumably.

    OMP_NUM_THREADS=1 python benchmarks/ars_sweep.py [--only NAME,...] [--seeds 100-104]
                                                     [--episodes 60] [--eval-episodes 10]

Each setting is ``collect.ars`` overrides; each (setting, seed) runs the ARS collector exactly
as stage 1 runs it (``gaac.sb3_collect`` round 0 of seed s: same learner, same env steps; no
TD(0) fit, which does not change what ARS does), then evaluates its final centre policy
(a = clip(M s)) on fresh seeded episodes.  Tuning seeds only (100-104), never the evaluation
seeds 0-4.  Every finished (setting, seed) is appended to benchmarks/results/ars-sweep.jsonl
(a rerun skips it) and the table benchmarks/results/ars-sweep.md is rewritten.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from gaac.config import apply_overrides
from gaac.envs import check_env_id
from gaac.evaluate import evaluate_policy
from gaac.experiments.grid import parse_seeds
from gaac.presets import make_preset
from gaac.sb3_collect import _ars_round

RESULTS = Path(__file__).parent / "results"
LOG = RESULTS / "ars-sweep.jsonl"
TABLE = RESULTS / "ars-sweep.md"
ENV = "Swimmer-v5"

BASE = {"policy": "linear", "learning_rate": 0.1, "delta_std": 0.3, "n_delta": 1}
"""The issue's best (alpha 0.1, nu 0.3, one direction, linear, no normalisation)."""

SETTINGS: dict[str, dict] = {
    "base": {},
    "lr0.05": {"learning_rate": 0.05},
    "lr0.2": {"learning_rate": 0.2},
    "nu0.2": {"delta_std": 0.2},
    "nu0.5": {"delta_std": 0.5},
    "nd2": {"n_delta": 2},
    "nd2-top1": {"n_delta": 2, "n_top": 1},
    "nd4-top2": {"n_delta": 4, "n_top": 2},
    "norm": {"normalize": True},
    "norm-nu0.1": {"normalize": True, "delta_std": 0.1},
    "bias": {"with_bias": True},
    "mlp16": {"policy": "mlp", "hidden": [16]},
    "mlp16-norm": {"policy": "mlp", "hidden": [16], "normalize": True},
    "zoo-lr0.02-nu0.01": {"learning_rate": 0.02, "delta_std": 0.01},
    # second pass (more seeds): the settings whose seeds spread least, and their combinations
    "nu0.4": {"delta_std": 0.4},
    "norm-nu0.5": {"normalize": True, "delta_std": 0.5},
    "norm-lr0.2": {"normalize": True, "learning_rate": 0.2},
    "norm-nu0.5-lr0.2": {"normalize": True, "delta_std": 0.5, "learning_rate": 0.2},
    # small perturbations (the zoo's nu 0.01: accurate finite differences), larger steps
    "lr0.05-nu0.01": {"learning_rate": 0.05, "delta_std": 0.01},
    "lr0.05-nu0.03": {"learning_rate": 0.05, "delta_std": 0.03},
    "lr0.1-nu0.03": {"learning_rate": 0.1, "delta_std": 0.03},
    "lr0.02-nu0.03": {"learning_rate": 0.02, "delta_std": 0.03},
    # shorter training episodes, the same env steps (--episodes 60000 / T): more iterations
    "t500": {"rollout_steps": 500},
    "t250": {"rollout_steps": 250},
    "t125": {"rollout_steps": 125},
    "t250-lr0.05": {"rollout_steps": 250, "learning_rate": 0.05},
    "t250-nd2-top1": {"rollout_steps": 250, "n_delta": 2, "n_top": 1},  # the better of two
}
"""Around the issue's best, one change at a time (plus the zoo's values as a reference)."""


SECOND = ["base", "norm", "nu0.5", "nu0.4"]  # then zoo-lr0.02-nu0.01 on seeds 100-104 only
SECOND_SEEDS = "100-114"
"""The second pass: 15 tuning seeds for the settings that spread least on the first (the small
perturbation settings below were added after the zoo's ARS scored 288-317 on 3 of 5 seeds as
a Swimmer baseline; the zoo's own values ran on 5 seeds, the rest not yet)."""


def setting(name: str) -> dict:
    return {**BASE, **SETTINGS[name]}


def one(name: str, seed: int, episodes: int, eval_episodes: int, rounds: int = 1) -> dict:
    """``rounds`` independent learners of ``episodes // rounds`` episodes each (stage 1's rounds:
    a fresh learner per round); 'own' is the centre policy of the round whose best training
    episode is highest, the train columns are over every round's episodes."""
    per = episodes // rounds
    cfg = apply_overrides(
        make_preset("swimmer-paper"),
        {
            "seed": seed,
            "collect": {
                "collector": "ars",
                "rounds": rounds,
                "episodes_per_round": per,
                "ars": setting(name),
            },
            "evaluation": {
                "episodes": eval_episodes,
                "modes": ["deterministic"],
                "primary": "deterministic",
            },
        },
    )
    spec = check_env_id(cfg.env_id, cfg.collect.max_episode_steps)
    clock = time.perf_counter()
    learned = [_ars_round(spec, cfg.collect, seed, m) for m in range(rounds)]
    secs = time.perf_counter() - clock
    per_round = [[sum(r[3] for r in ep) for ep in eps] for eps, *_ in learned]
    best_round = int(np.argmax([max(r) for r in per_round]))
    own = evaluate_policy(learned[best_round][2], spec, cfg)["deterministic"].summary()
    rets = np.sort(np.concatenate(per_round))[::-1]
    steps = sum(st for _, st, *_ in learned)
    return {
        "setting": name if rounds == 1 else f"{name}-x{rounds}",
        "ars": setting(name),
        "seed": seed,
        "episodes": per * rounds,
        "rounds": rounds,
        "env_steps": steps,
        "own": own["mean"],
        "train_best": float(rets[0]),
        "train_top10": float(rets[:10].mean()),
        "collector_seconds": secs,
    }


def load() -> list[dict]:
    if not LOG.exists():
        return []
    return [json.loads(line) for line in LOG.read_text().splitlines() if line.strip()]


def seed_list(rows: list[dict]) -> str:
    seeds = sorted({r["seed"] for r in rows})
    return (
        f"{seeds[0]}-{seeds[-1]}"
        if seeds == list(range(seeds[0], seeds[-1] + 1))
        else ", ".join(map(str, seeds))
    )


def changes(label: str, episodes: int) -> str:
    """A table row's changes from the base: its setting, and its rounds where more than one."""
    name, _, rounds = label.partition("-x")
    text = json.dumps(SETTINGS.get(name, {}))
    return text if not rounds else f"{text}, {rounds} learners of {episodes}/{rounds} episodes"


def write_table(rows: list[dict], command: str) -> None:
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["setting"], []).append(r)
    lines = [
        "# ARS collector on Swimmer-v5: hyper-parameter sweep (tuning seeds only)\n",
        f"Produced by: `{command}`\n",
        "One ARS learner over the whole budget (60 episodes of 1000 steps, 60,000 env steps;"
        " + 1,000 scaler steps in a GAAC run; a setting with rollout_steps T runs 60,000 / T"
        " episodes of T steps, the same env steps; evaluation always the env's 1000).  'own' = the final centre policy, deterministic,"
        " mean over 10 fresh evaluation episodes, then mean ± std (min) over the tuning seeds run"
        f" ({seed_list(rows)}; never the evaluation seeds 0-4);"
        " 'top-10' = mean return of the 10 best training episodes (what top-k selection keeps)."
        " Base: " + json.dumps(BASE) + ".\n",
        "| setting | changes from base | seeds | own: mean ± std | own: min | per seed "
        "| top-10 train | best train | collector s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    order = sorted(groups, key=lambda n: -np.mean([r["own"] for r in groups[n]]))
    for name in order:
        rs = sorted(groups[name], key=lambda r: r["seed"])
        own = np.array([r["own"] for r in rs])
        lines.append(
            f"| {name} | {changes(name, rs[0]['episodes'])} | {len(rs)} | "
            f"{own.mean():.1f} ± {own.std():.1f} | {own.min():.1f} | "
            f"{', '.join(f'{v:.0f}' for v in own)} | "
            f"{np.mean([r['train_top10'] for r in rs]):.1f} | "
            f"{np.mean([r['train_best'] for r in rs]):.1f} | "
            f"{np.mean([r['collector_seconds'] for r in rs]):.0f} |"
        )
    TABLE.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--only", default=",".join(SETTINGS))
    ap.add_argument("--seeds", default="100-104")
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument(
        "--rounds", type=int, default=1, help="independent learners sharing the episodes"
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    seeds = parse_seeds(args.seeds)
    if any(s < 100 for s in seeds):
        raise SystemExit("tuning seeds only (>= 100): seeds 0-4 are the evaluation seeds")
    rows = load()
    done = {(r["setting"], r["seed"], r["episodes"]) for r in rows}
    command = (
        "OMP_NUM_THREADS=1 python benchmarks/ars_sweep.py (first pass: seeds 100-104, 3 or 5 "
        "seeds a setting); second pass: OMP_NUM_THREADS=1 python benchmarks/ars_sweep.py "
        f"--seeds {SECOND_SEEDS} --only {','.join(SECOND)}; then --seeds 100-104 --only "
        "zoo-lr0.02-nu0.01; restarts: --seeds 100-114 --only base --rounds 2; shorter "
        "episodes: --seeds 100-114 --only t250 --episodes 240, --only t500 --episodes 120 "
        "--rounds 2; --seeds 100-129 --only t250 --episodes 240 --rounds 2; fresh seeds for "
        "the base: --seeds 115-129 --only base; --seeds 100-129 --only t250-nd2-top1 --episodes 240 "
        "--rounds 2"
    )
    for name in args.only.split(","):
        for seed in seeds:
            label = name if args.rounds == 1 else f"{name}-x{args.rounds}"
            if (label, seed, args.episodes) in done:
                continue
            row = one(name, seed, args.episodes, args.eval_episodes, args.rounds)
            print(json.dumps(row), flush=True)
            with LOG.open("a") as f:
                f.write(json.dumps(row) + "\n")
            rows.append(row)
            write_table(rows, command)
    write_table(rows, command)


if __name__ == "__main__":
    main()
