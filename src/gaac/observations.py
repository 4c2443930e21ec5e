"""Structured observations made flat: the one vector of state features GAAC's networks read.

An environment's observation space decides the wrapper, the same way every time it is made:

- ``box``: a 1-D Box, used as it is;
- ``goal``: a goal-conditioned Dict (gymnasium-robotics' ``observation``, ``desired_goal``,
  ``achieved_goal``): ``observation`` then ``desired_goal``, concatenated (``achieved_goal`` is
  a function of the observation, so it is left out);
- ``flatten``: any other Dict, Tuple, Discrete or multi-dimensional Box, through Gymnasium's
  ``FlattenObservation`` (Dict keys in sorted order, Discrete one-hot).

Image observations (a uint8 Box of 2 or 3 axes, anywhere in the space) are refused by name:
GAAC's policies are small MLPs of state features.
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np

from gaac.errors import ConfigError

ObsKind = Literal["box", "goal", "flatten"]
GOAL_KEYS = ("observation", "desired_goal")
"""The parts of a goal-conditioned observation the policy reads, in this order."""


def _image_at(space: gym.Space, where: str = "") -> str | None:
    """The path of the first image sub-space of ``space`` (None: there is none)."""
    if isinstance(space, gym.spaces.Box):
        return (
            where or "the observation"
            if space.dtype == np.uint8 and len(space.shape) >= 2
            else None
        )
    if isinstance(space, gym.spaces.Dict):
        parts = ((f"{where}[{k!r}]", s) for k, s in space.spaces.items())
    elif isinstance(space, gym.spaces.Tuple):
        parts = ((f"{where}[{i}]", s) for i, s in enumerate(space.spaces))
    else:
        return None
    return next((hit for w, s in parts if (hit := _image_at(s, w)) is not None), None)


def observation_kind(space: gym.Space, env_id: str) -> ObsKind:
    """Which flattening ``space`` needs; a space no wrapper makes a fixed vector is refused."""
    image = _image_at(space)
    if image is not None:
        raise ConfigError(
            f"environment {env_id!r} has image observations ({image}: {space}); GAAC learns "
            "from state features: accepted a Box, Dict, Tuple or Discrete observation space"
        )
    if isinstance(space, gym.spaces.Box) and len(space.shape) == 1:
        return "box"
    if isinstance(space, gym.spaces.Dict) and all(k in space.spaces for k in GOAL_KEYS):
        if all(isinstance(space[k], gym.spaces.Box) for k in GOAL_KEYS):
            return "goal"
    try:
        gym.spaces.flatdim(space)
    except (ValueError, NotImplementedError, TypeError) as exc:
        raise ConfigError(
            f"environment {env_id!r} has observation space {space}, which has no fixed-size "
            "flat form; accepted a Box, Dict, Tuple or Discrete observation space"
        ) from exc
    return "flatten"


class GoalObservation(gym.ObservationWrapper):
    """A goal-conditioned Dict observation as one vector: ``observation``, then ``desired_goal``."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        parts = [env.observation_space[k] for k in GOAL_KEYS]
        self.observation_space = gym.spaces.Box(
            np.concatenate([p.low.reshape(-1) for p in parts]).astype(np.float32),
            np.concatenate([p.high.reshape(-1) for p in parts]).astype(np.float32),
            dtype=np.float32,
        )

    def observation(self, observation: dict[str, Any]) -> np.ndarray:
        return flat_goal(observation)


def flat_goal(observation: dict[str, Any]) -> np.ndarray:
    parts = [np.asarray(observation[k], np.float32) for k in GOAL_KEYS]
    batch = parts[0].ndim > 1
    parts = [p.reshape(p.shape[0], -1) if batch else p.reshape(-1) for p in parts]
    return np.concatenate(parts, axis=-1)


def flat_env(env: gym.Env, kind: ObsKind) -> gym.Env:
    """``env`` with the wrapper of ``kind`` (the same env for 'box')."""
    if kind == "goal":
        return GoalObservation(env)
    if kind == "flatten":
        return gym.wrappers.FlattenObservation(env)
    return env


def flat_observation(space: gym.Space, kind: ObsKind, obs: Any) -> np.ndarray:
    """A raw observation of ``space`` (one, or a batch of them) as what the policy reads.

    A 'box' observation stays as it is (``[S]`` or ``[B, S]``); a Dict observation may hold one
    observation per key or a batch per key (a vector env's), and gives ``[S]`` or ``[B, S]``.
    """
    if kind == "box" or (kind == "goal" and not isinstance(obs, dict)):
        return np.asarray(obs, np.float32)  # already flat (the caller checks its size)
    if kind == "goal":
        missing = [k for k in GOAL_KEYS if k not in obs]
        if missing:
            raise ConfigError(
                f"a goal-conditioned observation needs the keys {', '.join(GOAL_KEYS)}; "
                f"missing {', '.join(missing)}"
            )
        return flat_goal(obs)
    if isinstance(obs, np.ndarray) and obs.ndim >= 1 and obs.shape[-1] == gym.spaces.flatdim(space):
        return obs.astype(np.float32)  # already flat
    if isinstance(space, gym.spaces.Dict) and isinstance(obs, dict):
        first = np.asarray(obs[next(iter(space.spaces))])
        single = space[next(iter(space.spaces))].shape
        if first.shape != single and first.shape[1:] == single:  # a batch per key
            rows = [{k: v[i] for k, v in obs.items()} for i in range(first.shape[0])]
            return np.stack([gym.spaces.flatten(space, r) for r in rows]).astype(np.float32)
    return np.asarray(gym.spaces.flatten(space, obs), np.float32)
