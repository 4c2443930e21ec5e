"""The budget rule of the ``auto`` preset: how many environment steps a task without a preset gets.

    steps = min(50 000, max(10 000, 10 T, 1 000 (5 + S + 2 A)))

with ``S`` the observation size, ``A`` the action size and ``T`` the episode time limit: a
thousand steps per input and per (doubled) output of the policy on top of a base of 5 000,
never fewer than ten full episodes or 10 000 steps, never more than 50 000 (GAAC is the
few-episodes method: MountainCar's paper budget is 30 episodes, Swimmer's 60).  The scaler
rollout's steps are part of it, and so are the real episodes that check stage 2's policy
(:func:`check_reserve`): stage 1 gets ``steps - scaler_steps - reserve``, so a run never
takes more than the rule's steps (fewer where the check is cut short or not needed).
Override with ``--collect.steps`` (stage 1's part) or ``--budget`` in the benchmark.
"""

from __future__ import annotations

from typing import Any

BASE, PER_SIZE, FLOOR, CAP, MIN_EPISODES = 5, 1000, 10_000, 50_000, 10

RULE = "min(50000, max(10000, 10 T, 1000 (5 + S + 2 A)))"
"""The rule in one line (printed in the summary and the README)."""


def budget_steps(obs_dim: int, act_dim: int, max_episode_steps: int) -> int:
    """The env steps of a run of the ``auto`` preset (scaler rollout included)."""
    sized = PER_SIZE * (BASE + int(obs_dim) + 2 * int(act_dim))
    return int(min(CAP, max(FLOOR, MIN_EPISODES * int(max_episode_steps), sized)))


def check_reserve(max_episode_steps: int, episodes: int, cap: int) -> int:
    """Env steps kept back from stage 1 for stage 2's real check: ``episodes`` episodes of at
    most ``min(T, cap)`` steps for each of the two policies it compares."""
    return 2 * int(episodes) * min(int(max_episode_steps), int(cap))


def explain(spec: Any) -> str:
    """The rule with this task's sizes filled in."""
    S, A, T = spec.obs_dim, spec.act_dim, spec.max_episode_steps
    steps = budget_steps(S, A, T)
    return f"{RULE} with S={S}, A={A}, T={T}: {steps} env steps"
