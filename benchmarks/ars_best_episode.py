"""Issue 17: is ARS's best perturbed episode a better policy than where ARS ends?  Tuning seeds.

    OMP_NUM_THREADS=1 python benchmarks/ars_best_episode.py [--seeds 100-114] [--ars '{}']

Per seed, the ARS collector of preset swimmer-ars as it was before 2026-12-17 (its collect section
with presets.SWIMMER_ARS_V2: one learner, 60 episodes of 1000 steps; ``--ars`` overrides of
collect.ars) collects D_o with theta 'acting'; then, on 20 fresh evaluation episodes (a =
policy, deterministic): ARS's final centre policy, and the exact linear policies that acted in
the three highest-return episodes (M' recovered from the episode's pre-clip mu = M' s by least
squares: no distillation).  One row per (settings, seed) is appended to
benchmarks/results/ars-best-episode.jsonl (a rerun skips it); the table goes to
benchmarks/results/ars-best-episode.md.  Tuning seeds only (>= 100).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from gaac.config import apply_overrides
from gaac.envs import check_env_id, fit_scaler
from gaac.evaluate import evaluate
from gaac.experiments.grid import parse_seeds
from gaac.presets import SWIMMER_ARS_V2, make_preset
from gaac.sb3_collect import collect_sb3

RESULTS = Path(__file__).parent / "results"
LOG = RESULTS / "ars-best-episode.jsonl"
TABLE = RESULTS / "ars-best-episode.md"


class LinearActor:
    """a = clip(M s): the exact policy of one ARS episode (sb3-contrib LinearPolicy, no bias)."""

    def __init__(self, m: np.ndarray) -> None:
        self.m = torch.as_tensor(m, dtype=torch.float32)

    def act(self, states: torch.Tensor, deterministic: bool, generator=None) -> torch.Tensor:
        return torch.clamp(states.float() @ self.m.T, -1.0, 1.0)


def one(seed: int, ars: dict, episodes: int) -> dict:
    over = {"seed": seed, "collect": {"ars": {**ars, "theta": "acting"}}}
    cfg = apply_overrides(apply_overrides(make_preset("swimmer-ars"), SWIMMER_ARS_V2), over)
    spec = check_env_id(cfg.env_id, cfg.collect.max_episode_steps)
    scaler, _ = fit_scaler(spec, cfg.collect.scaler_steps, seed, cfg.collect.scaler)
    run = collect_sb3(spec, cfg.collect, scaler, seed)
    d = run.stage1.data
    ids = np.unique(d.episode)
    returns = np.array([d.reward[d.episode == e].sum() for e in ids])
    order = np.argsort(-returns)
    real = []
    for k in order[:3]:
        rows = d.episode == ids[k]
        m, *_ = np.linalg.lstsq(d.obs[rows], d.theta[rows, : spec.act_dim], rcond=None)
        real.append(float(evaluate(LinearActor(m.T), spec, episodes, seed, True).returns.mean()))
    centre = float(evaluate(run.final_actor, spec, episodes, seed, True).returns.mean())
    return {
        "ars": ars,
        "seed": seed,
        "centre": centre,
        "ep_returns_top3": returns[order[:3]].round(1).tolist(),
        "best_at": int(order[0]),
        "top3_real": [round(v, 1) for v in real],
    }


def write_table(rows: list[dict], command: str) -> None:
    lines = [
        "# ARS's best perturbed episode vs its final centre policy (issue 17; tuning seeds)\n",
        f"Produced by: `{command}`\n",
        "Swimmer-v5, 60 episodes of ARS (preset swimmer-ars's collector, settings below); 20"
        " fresh evaluation episodes, deterministic.  'best episode' = the exact linear policy"
        " that acted in the highest-return training episode (no stage 3).\n",
        "| ARS settings | seeds | centre: mean (min) | best episode: mean (min) | best > centre "
        "| seeds below 200 (centre / best) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(json.dumps(r["ars"]), []).append(r)
    for key, rs in groups.items():
        c = np.array([r["centre"] for r in rs])
        b = np.array([r["top3_real"][0] for r in rs])
        lines.append(
            f"| {key} | {len(rs)} | {c.mean():.1f} ({c.min():.1f}) | {b.mean():.1f} "
            f"({b.min():.1f}) | {(b > c).sum()}/{len(rs)} | {(c < 200).sum()} / {(b < 200).sum()} |"
        )
    lines += ["", "| ARS settings | seed | centre | best episode (its training return) |",
              "| --- | --- | --- | --- |"]  # fmt: skip
    for r in sorted(rows, key=lambda r: (json.dumps(r["ars"]), r["seed"])):
        lines.append(
            f"| {json.dumps(r['ars'])} | {r['seed']} | {r['centre']:.1f} | "
            f"{r['top3_real'][0]:.1f} ({r['ep_returns_top3'][0]:.1f}) |"
        )
    TABLE.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", default="100-114")
    ap.add_argument("--ars", default="{}", help="JSON overrides of collect.ars")
    ap.add_argument("--eval-episodes", type=int, default=20)
    args = ap.parse_args()
    seeds = parse_seeds(args.seeds)
    if any(s < 100 for s in seeds):
        raise SystemExit("tuning seeds only (>= 100): seeds 0-4 are the evaluation seeds")
    torch.set_num_threads(1)
    ars = json.loads(args.ars)
    rows = [json.loads(x) for x in LOG.read_text().splitlines()] if LOG.exists() else []
    done = {(json.dumps(r["ars"]), r["seed"]) for r in rows}
    command = (
        "OMP_NUM_THREADS=1 python benchmarks/ars_best_episode.py --seeds 100-114 --ars '{}'"
        ' (and --ars \'{"learning_rate": 0.02, "delta_std": 0.01}\', the zoo\'s values)'
    )
    for seed in seeds:
        if (json.dumps(ars), seed) not in done:
            row = one(seed, ars, args.eval_episodes)
            print(json.dumps(row), flush=True)
            with LOG.open("a") as f:
                f.write(json.dumps(row) + "\n")
            rows.append(row)
    write_table(rows, command)


if __name__ == "__main__":
    main()
