"""Environments: make and validate them, the state scaler, the success test, seeds.

SPEC "Stage 1": states are standardised by a scaler fitted once per run on a seeded
random-action rollout; its steps count in the sample budget.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from gaac import streams
from gaac.errors import ConfigError


@dataclass(frozen=True)
class EnvSpec:
    """What the pipeline needs to know about an environment."""

    env_id: str
    obs_dim: int
    act_dim: int
    act_low: np.ndarray
    act_high: np.ndarray
    max_episode_steps: int
    has_success: bool
    """True where 'terminated' means the task was solved (MountainCar: goal reached)."""
    obs_low: np.ndarray | None = None
    """The observation box (inf where unbounded)."""
    obs_high: np.ndarray | None = None
    goal_return: float | None = None
    """The return at or above which an episode reached the goal (None: the task has none)."""


@dataclass(frozen=True)
class TaskFacts:
    """What gaac knows of a task beyond its spaces (:data:`TASKS`)."""

    success_on_termination: bool = False
    """'terminated' means the task was solved."""
    goal_return: float | None = None
    """Every episode that reaches the goal earns at least this, every other one less."""


TASKS = {
    # the goal pays 100, the energy spent at most 99.9 of it; an episode without it earns <= 0
    "MountainCarContinuous": TaskFacts(success_on_termination=True, goal_return=0.0),
}
"""Environment family (id without version) -> its facts; any other task: TaskFacts()."""


def _family(env_id: str) -> str:
    return env_id.split("/")[-1].split("-v")[0]


def make_env(env_id: str, max_episode_steps: int | None = None, **kwargs) -> gym.Env:
    """``gym.make`` with our time-limit override and without the passive checker's cost."""
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    return gym.make(env_id, disable_env_checker=True, **kwargs)


def check_env_id(env_id: str, max_episode_steps: int | None = None) -> EnvSpec:
    """Validate ``env_id`` before any work: it must exist, with Box actions and flat Box states."""
    if env_id not in gym.registry:
        close = difflib.get_close_matches(env_id, list(gym.registry), n=3)
        hint = f"; did you mean {', '.join(map(repr, close))}?" if close else ""
        raise ConfigError(
            f"unknown environment id {env_id!r}{hint} (any registered Gymnasium id with a "
            "continuous Box action space is accepted)"
        )
    try:
        env = make_env(env_id, max_episode_steps)
    except Exception as exc:  # a registered env whose dependency is missing, for instance
        raise ConfigError(f"environment {env_id!r} cannot be created: {exc}") from exc
    try:
        act, obs = env.action_space, env.observation_space
        if not isinstance(act, gym.spaces.Box):
            raise ConfigError(
                f"environment {env_id!r} has a {type(act).__name__} action space; GAAC's "
                "Gaussian policy needs a continuous Box action space"
            )
        if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
            raise ConfigError(
                f"environment {env_id!r} has observation space {obs}; accepted: a flat "
                "(1-D) Box of state features (image observations are not supported)"
            )
        if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
            raise ConfigError(f"environment {env_id!r} has an unbounded action box {act}")
        limit = max_episode_steps or (env.spec.max_episode_steps if env.spec else None)
        if limit is None:
            raise ConfigError(
                f"environment {env_id!r} has no time limit; set collect.max_episode_steps"
            )
        facts = TASKS.get(_family(env_id), TaskFacts())
        return EnvSpec(
            env_id=env_id,
            obs_dim=int(obs.shape[0]),
            act_dim=int(np.prod(act.shape)),
            act_low=act.low.astype(np.float32).reshape(-1),
            act_high=act.high.astype(np.float32).reshape(-1),
            max_episode_steps=int(limit),
            has_success=facts.success_on_termination,
            obs_low=obs.low.astype(np.float32).reshape(-1),
            obs_high=obs.high.astype(np.float32).reshape(-1),
            goal_return=facts.goal_return,
        )
    finally:
        env.close()


@dataclass(frozen=True)
class StateScaler:
    """Standardises states: (s - mean) / std."""

    mean: np.ndarray
    std: np.ndarray

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return ((states - self.mean) / self.std).astype(np.float32)

    @staticmethod
    def identity(obs_dim: int) -> StateScaler:
        return StateScaler(np.zeros(obs_dim, np.float32), np.ones(obs_dim, np.float32))


def fit_scaler(spec: EnvSpec, steps: int, seed: int) -> tuple[StateScaler, int]:
    """Fit the scaler on a seeded random-action rollout; return it and the env steps used."""
    env = make_env(spec.env_id, spec.max_episode_steps)
    rng = streams.SCALER_ACTIONS.numpy(seed)
    states = []
    obs, _ = env.reset(seed=streams.SCALER_RESET.seed(seed))
    env.action_space.seed(streams.SCALER_SPACE.seed(seed))
    for _ in range(steps):
        states.append(obs)
        action = rng.uniform(spec.act_low, spec.act_high).astype(np.float32)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset(seed=int(rng.integers(2**31)))
    env.close()
    data = np.asarray(states, dtype=np.float64)
    std = data.std(axis=0)
    std = np.where(std < 1e-6, 1.0, std)  # a constant feature stays unscaled, never divided by 0
    return StateScaler(data.mean(axis=0).astype(np.float32), std.astype(np.float32)), steps
