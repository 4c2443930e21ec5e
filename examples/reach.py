"""A task of your own, with Dict observations: a point mass in the plane steers to a goal.

Importing this module registers two ids, the way a package registers its envs:

- ``Reach-v0``: goal-conditioned, like gymnasium-robotics (``observation`` = position and
  velocity, ``desired_goal``, ``achieved_goal`` = position); reward: minus the distance;
- ``ReachSensors-v0``: the same task with a plain Dict of named sensors.

Train it with ``gaac run --env examples.reach:Reach-v0`` from the repository's folder.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class Reach(gym.Env):
    """A point mass (position, velocity) pushed by a bounded force toward a random goal."""

    metadata = {"render_modes": []}

    def __init__(self, sensors: bool = False, force: float = 1.0):
        self.sensors, self.force = sensors, float(force)
        box = lambda n, b: gym.spaces.Box(-b, b, (n,), np.float32)  # noqa: E731
        if sensors:
            spaces = {"position": box(2, 2.0), "velocity": box(2, 5.0), "target": box(2, 1.0)}
        else:
            spaces = {"observation": box(4, 5.0), "desired_goal": box(2, 1.0),
                      "achieved_goal": box(2, 2.0)}  # fmt: skip
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        f = np.float32
        if self.sensors:
            return {"position": self.pos.astype(f), "velocity": self.vel.astype(f),
                    "target": self.goal.astype(f)}  # fmt: skip
        return {"observation": np.concatenate([self.pos, self.vel]).astype(f),
                "desired_goal": self.goal.astype(f), "achieved_goal": self.pos.astype(f)}  # fmt: skip

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = np.zeros(2)
        self.vel = np.zeros(2)
        self.goal = self.np_random.uniform(-1.0, 1.0, 2)
        return self._obs(), {}

    def step(self, action):
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        self.vel = np.clip(0.9 * self.vel + 0.1 * self.force * a, -5.0, 5.0)
        self.pos = np.clip(self.pos + 0.1 * self.vel, -2.0, 2.0)
        distance = float(np.linalg.norm(self.pos - self.goal))
        return self._obs(), -distance, False, False, {"distance": distance}


gym.register("Reach-v0", entry_point=Reach, max_episode_steps=50)
gym.register("ReachSensors-v0", entry_point=Reach, max_episode_steps=50, kwargs={"sensors": True})
