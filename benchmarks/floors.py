"""The speed study's floors: what a run's hot parts would cost at this machine's raw rates.

* The model search's rollouts: their member steps (one ensemble member stepping one
  (candidate, start) column once; the run's ``model.search_work``) times each layer's
  multiply-adds -- the policy's hidden layers and mean head, the member's layers -- at the rate
  ``torch`` reaches on that layer's shape here (a batch of ``WIDTH`` columns per member).
* Evaluation: its env steps at the unwrapped env's own step rate (no wrappers, no vector env,
  no policy): the raw simulation.
"""

from __future__ import annotations

import json
import time
from typing import Any

import gymnasium as gym
import torch

from gaac.envs import make_env

WIDTH = 512
"""Columns per member in the timed matmuls: the model search's 16 offspring x 32 starts."""


def _rate(members: int, fan_in: int, fan_out: int, repeats: int = 200) -> float:
    """Multiply-adds per second of ``members`` [WIDTH, fan_in] x [fan_in, fan_out] products."""
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(members, WIDTH, fan_in, generator=gen)
    w = torch.randn(members, fan_in, fan_out, generator=gen)
    b = torch.zeros(members, 1, fan_out)
    best = float("inf")
    with torch.inference_mode():
        for _ in range(3):
            start = time.perf_counter()
            for _ in range(repeats):
                torch.baddbmm(b, x, w)
            best = min(best, (time.perf_counter() - start) / repeats)
    return members * WIDTH * fan_in * fan_out / best


def layer_shapes(config: dict[str, Any], obs_dim: int, act_dim: int) -> list[tuple[int, int]]:
    """(fan in, fan out) of every layer one member step runs: the policy's hidden layers and
    its mean head, then the dynamics member's layers."""
    policy = [obs_dim, *config["distill"]["hidden"]]
    model = [obs_dim + act_dim, *config["model"]["ensemble"]["hidden"], obs_dim + 2]
    shapes = list(zip(policy[:-1], policy[1:], strict=True)) + [(policy[-1], act_dim)]
    return shapes + list(zip(model[:-1], model[1:], strict=True))


def rollout_floor(summary: dict[str, Any], config: dict[str, Any], env: gym.Env) -> float | None:
    """Seconds the search's rollouts would take at the matmul rate alone (None off the model
    route)."""
    work = (summary.get("model") or {}).get("search_work")
    if not work:
        return None
    E = config["model"]["ensemble"]["members"]
    obs, act = (gym.spaces.flatdim(s) for s in (env.observation_space, env.action_space))
    shapes = layer_shapes(config, obs, act)
    return float(sum(work["rollout_steps"] * i * o / _rate(E, i, o) for i, o in shapes))


def evaluation_steps(summary: dict[str, Any]) -> int:
    """Env steps of the run's evaluation: every mode's episodes and the random policy's."""
    parts = [*summary["evaluation"].values(), summary.get("random_policy") or {}]
    return int(sum(p.get("episodes", 0) * p.get("mean_length", 0) for p in parts))


def simulation_floor(env: gym.Env, steps: int, sample: int = 4000) -> float:
    """Seconds ``steps`` raw env steps take: the unwrapped env stepped with random actions
    (reset at termination or every 1000 steps), timed on ``sample`` steps."""
    raw = env.unwrapped
    raw.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(sample)]
    spent = 0.0
    for i, a in enumerate(actions):
        start = time.perf_counter()
        _, _, terminated, _, _ = raw.step(a)
        spent += time.perf_counter() - start
        if terminated or i % 1000 == 999:
            raw.reset()
    return float(steps * spent / sample)


def floors(summary: dict[str, Any], config: dict[str, Any]) -> dict[str, float | None]:
    """A run's floors (:func:`rollout_floor`, :func:`simulation_floor` of its evaluation) and
    the matmul rate of the model's hidden layer here."""
    env = make_env(summary["env_id"], env_kwargs=json.loads(config.get("env_kwargs") or "{}"))
    try:
        steps = evaluation_steps(summary)
        hidden = config["model"]["ensemble"]["hidden"][0]
        return {
            "rollout_floor_s": rollout_floor(summary, config, env),
            "evaluation_floor_s": simulation_floor(env, steps),
            "evaluation_steps": steps,
            "matmul_gmacs": _rate(config["model"]["ensemble"]["members"], hidden, hidden) / 1e9,
        }
    finally:
        env.close()
