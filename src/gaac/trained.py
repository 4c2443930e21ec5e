"""A trained policy for your own loop: ``gaac.load(run_dir)``, called the way SB3's models are.

::

    policy = gaac.load("runs/mcc")
    action, _ = policy.predict(obs, deterministic=True)

``predict`` takes raw environment observations (one, or a batch along the first axis; a Dict
observation as the env gives it, flattened as in training) and returns actions clipped to the
action box, with SB3's shapes: ``[A]`` for one observation, ``[B, A]`` for a batch.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaac.config import RunConfig
from gaac.envs import EnvSpec, raw_observation_space
from gaac.errors import ConfigError
from gaac.evaluate import evaluate
from gaac.limits import MAX_COUNT
from gaac.nets import GaussianPolicy
from gaac.observations import flat_observation


class TrainedPolicy:
    """GAAC's optimal policy (stage 3) with its scaler, its env and its config."""

    def __init__(
        self,
        config: RunConfig,
        spec: EnvSpec,
        policy: GaussianPolicy,
        run_dir: Path | None = None,
        seed: int = 0,
    ) -> None:
        self.config, self.spec, self.run_dir = config, spec, run_dir
        self.policy = policy.cpu().eval()
        self._generator = torch.Generator().manual_seed(int(seed))
        self._space = None
        self.result: Any = None
        """The whole run (:class:`gaac.pipeline.RunResult`) where gaac.fit made this policy."""

    def __repr__(self) -> str:
        where = f" from {str(self.run_dir)!r}" if self.run_dir else ""
        return f"TrainedPolicy({self.spec.env_id}, preset {self.config.preset}{where})"

    @property
    def observation_space(self):
        """The env's observation space as the env gives it (before it is made flat)."""
        if self._space is None:
            self._space = raw_observation_space(self.spec)
        return self._space

    def _states(self, observation: Any) -> tuple[np.ndarray, bool]:
        if self.spec.observation == "box":
            flat = np.asarray(observation, np.float32)
        else:
            flat = flat_observation(self.observation_space, self.spec.observation, observation)
        if flat.ndim not in (1, 2) or flat.shape[-1] != self.spec.obs_dim:
            raise ConfigError(
                f"predict: an observation of {self.spec.env_id} has {self.spec.obs_dim} "
                f"features (or is a batch [B, {self.spec.obs_dim}]); got shape {flat.shape}"
            )
        return flat, flat.ndim == 1

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """``(action, None)`` for ``observation``: ``a = mu`` when ``deterministic``, else a draw
        of ``N(mu, sigma)`` from this object's own seeded generator; clipped to the box.
        ``state`` and ``episode_start`` are SB3's recurrent-policy arguments (unused here)."""
        flat, single = self._states(observation)
        with torch.no_grad():
            states = torch.as_tensor(flat[None] if single else flat)
            action = self.policy.act(states, deterministic, self._generator).numpy()
        return (action[0] if single else action), None

    def evaluate(
        self, episodes: int = 10, deterministic: bool = True, seed: int | None = None
    ) -> dict[str, Any]:
        """Mean, std, min, max and failures of ``episodes`` fresh seeded episodes (the run's
        own evaluation episodes by default: seeded from the run's seed)."""
        if isinstance(episodes, bool) or not isinstance(episodes, int):
            raise ConfigError(f"evaluate: episodes={episodes!r} is invalid: expected an integer")
        if not 1 <= episodes <= MAX_COUNT:
            raise ConfigError(f"evaluate: episodes={episodes} must be in [1, {MAX_COUNT}]")
        seed = self.config.seed if seed is None else seed
        return evaluate(self.policy, self.spec, episodes, seed, deterministic).summary()


def load(run_dir: str | Path, seed: int = 0) -> TrainedPolicy:
    """The trained policy of a finished run folder (checked against its manifest; a folder
    from a newer or older gaac format is refused by name).  ``seed`` seeds the draws of
    ``predict(..., deterministic=False)``."""
    from gaac.io.runfolder import load_policy

    cfg, spec, policy = load_policy(Path(run_dir))
    return TrainedPolicy(cfg, spec, policy, Path(run_dir), seed)
