"""Cross-check of the baseline harness: zoo TRPO on Swimmer-v5 in a plain SB3 script.

    python benchmarks/sb3_plain_check.py [--seeds 0-2] [--steps 60000]

No gaac code trains or evaluates here: ``make_vec_env`` + ``VecNormalize`` + sb3-contrib TRPO
with the zoo's Swimmer-v4 values (hyperparams/trpo.yml, mujoco defaults + gamma 0.9999),
``evaluate_policy`` over 40 deterministic episodes.  The table puts each seed next to the
cached budget-protocol job of ``gaac benchmark`` (benchmarks/runs/compare/), so a gap between
the two would be the harness's.  Writes benchmarks/results/sb3-plain-check.md.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from gaac.experiments.bench import base_parser, parse_args
from gaac.experiments.grid import parse_seeds

ROOT = Path(__file__).parent
OUT = ROOT / "results" / "sb3-plain-check.md"
CACHE = ROOT / "runs" / "compare" / "swimmer" / "Swimmer-v5" / "budget" / "trpo-zoo"
ZOO = dict(
    batch_size=128,
    n_steps=1024,
    gamma=0.9999,
    gae_lambda=0.95,
    sub_sampling_factor=1,
    cg_max_steps=25,
    cg_damping=0.1,
    n_critic_updates=20,
    learning_rate=1e-3,
)


def plain_trpo(seed: int, steps: int, episodes: int = 40) -> dict:
    from sb3_contrib import TRPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecNormalize

    env = VecNormalize(make_vec_env("Swimmer-v5", n_envs=2, seed=seed), gamma=ZOO["gamma"])
    model = TRPO("MlpPolicy", env, seed=seed, verbose=0, device="cpu", **ZOO)
    t = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - t
    env.training, env.norm_reward = False, False
    mean, std = evaluate_policy(model, env, episodes, deterministic=True)
    return {"seed": seed, "steps": int(model.num_timesteps), "mean": mean, "std": std, "s": seconds}


def cached(seed: int) -> float | None:
    path = CACHE / f"seed{seed}" / "result.json"
    if not path.exists():
        return None
    return json.loads(path.read_text())["evaluation"]["deterministic"]["mean"]


def main() -> None:
    ap = base_parser(__doc__, seeds="0-2")
    ap.add_argument("--steps", type=int, default=60000)
    args = parse_args(ap)
    seeds = parse_seeds(args.seeds)
    torch.set_num_threads(1)
    lines = [
        "# Baseline harness cross-check: zoo TRPO on Swimmer-v5 in plain SB3",
        "",
        f"Produced by: `python benchmarks/sb3_plain_check.py --seeds {args.seeds} "
        f"--steps {args.steps}` (no gaac code; 40 deterministic episodes by `evaluate_policy`).",
        "",
        "| seed | env steps | plain SB3 deterministic mean ± std | gaac benchmark (budget, "
        "100 episodes, a = μ) | train s |",
        "| --- | --- | --- | --- | --- |",
    ]
    for s in seeds:
        r = plain_trpo(s, args.steps)
        ours = cached(s)
        ours_txt = "not run" if ours is None else f"{ours:.1f}"
        lines.append(
            f"| {s} | {r['steps']} | {r['mean']:.1f} ± {r['std']:.1f} | {ours_txt} | {r['s']:.0f} |"
        )
        print(lines[-1], flush=True)
        OUT.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
