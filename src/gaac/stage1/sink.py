"""A round's step record: an SB3 learner's episodes as they end, each step's theta asked of the
live model, saved into a round's checkpoint and restored from it (:mod:`gaac.stage1.sb3_collect`)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch

from gaac.config import SQUASHED
from gaac.envs import EnvSpec
from gaac.nets import SIGMA_MIN
from gaac.stage1.sb3 import ON_POLICY, Recorder

TICK_STEPS = 250
"""Env steps between a round's progress reports."""
ROW_FIELDS = ("obs", "theta", "action", "reward", "next_obs", "terminated", "truncated")
"""A recorded step's fields, in :class:`gaac.stage1.sb3.Recorder`'s order."""


class Sink:
    """The episodes of one round, in the order they end; ``theta`` asks the live model."""

    def __init__(self, algo: str, spec: EnvSpec, noise: float) -> None:
        self.algo, self.noise = algo, noise
        self.low, self.high = spec.act_low.astype(np.float32), spec.act_high.astype(np.float32)
        self.model = self.vecnorm = None
        self.episodes: list[list[tuple]] = []
        self.steps = 0
        self.recorders: list[Recorder] = []

    def recorder(self, env):
        """``env`` wrapped to record into this sink (one per sub-env)."""
        self.recorders.append(Recorder(env, self))
        return self.recorders[-1]

    def arrays(self) -> dict[str, np.ndarray]:
        """Every step recorded so far, ended episodes and each sub-env's open one, as arrays."""
        out = rows_arrays(self.episodes, "ended")
        for i, rec in enumerate(self.recorders):
            out.update(rows_arrays([rec.rows], f"open{i}"))
        return out

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        """The recorded steps of :meth:`arrays` back (after the envs' reset on resume)."""
        self.episodes = arrays_rows(arrays, "ended")
        for i, rec in enumerate(self.recorders):
            rec.rows = [row for ep in arrays_rows(arrays, f"open{i}") for row in ep]

    def finish(self, rows: list[tuple]) -> None:
        self.episodes.append(rows)

    @torch.no_grad()
    def theta(self, obs: np.ndarray) -> np.ndarray:
        """[2A] the acting policy's [mu, sigma] at ``obs`` (off-policy warm-up: the uniform's)."""
        m = self.model
        if self.algo not in ON_POLICY and m.num_timesteps < m.learning_starts:
            sigma = (self.high - self.low) / math.sqrt(12.0)  # SB3 samples U(low, high)
            mid = (self.high + self.low) / 2
            return np.concatenate([mid, sigma]).astype(np.float32)
        return self.thetas(obs[None])[0]

    @torch.no_grad()
    def thetas(self, obs: np.ndarray) -> np.ndarray:
        """[B, 2A] [mu, sigma] of the model as it is now at the states ``obs`` [B, S]."""
        m = self.model
        half, mid = (self.high - self.low) / 2, (self.high + self.low) / 2
        x = obs if self.vecnorm is None else self.vecnorm.normalize_obs(obs)
        t, _ = m.policy.obs_to_tensor(x)
        if self.algo in ON_POLICY:
            dist = m.policy.get_distribution(t).distribution
            mu, sigma = dist.mean.numpy(), dist.stddev.numpy()
        elif self.algo in SQUASHED:
            mean, log_std, kw = m.actor.get_action_dist_params(t)
            dist = m.actor.action_dist.proba_distribution(mean, log_std, **kw).distribution
            u, s = dist.mean.numpy(), dist.stddev.numpy()
            mu, sigma = mid + half * np.tanh(u), s * (1 - np.tanh(u) ** 2) * half
        else:  # td3: deterministic actor in [-1, 1] plus Gaussian noise of std `noise`
            mu, sigma = mid + half * m.actor(t).numpy(), self.noise * half
        sigma = np.maximum(np.broadcast_to(sigma, mu.shape), SIGMA_MIN)
        return np.concatenate([mu, sigma], axis=-1).astype(np.float32)


def progress_callback(sink: Sink, report: Callable[[int], None], by_steps: bool):
    """SB3 callback: ``report`` the round's env steps every :data:`TICK_STEPS` (``by_steps``),
    else its ended episodes as each ends."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _CB(BaseCallback):
        last = -1

        def _on_training_start(self) -> None:
            self.last = -1

        def _on_step(self) -> bool:
            now = sink.steps if by_steps else len(sink.episodes)
            if (now - self.last >= TICK_STEPS) if by_steps else (now != self.last):
                self.last = now
                report(now)
            return True

    return _CB()


def rows_arrays(episodes: list[list[tuple]], prefix: str) -> dict[str, np.ndarray]:
    """Recorded episodes as arrays ``prefix.FIELD`` (steps stacked; none where no step was
    recorded) and ``prefix.lengths``."""
    rows = [r for ep in episodes for r in ep]
    out = {f"{prefix}.lengths": np.array([len(ep) for ep in episodes], np.int64)}
    if not rows:
        return out
    for i, name in enumerate(ROW_FIELDS):
        col = [r[i] for r in rows]
        if name in ("obs", "theta", "action", "next_obs"):
            out[f"{prefix}.{name}"] = np.stack(col)
        else:
            out[f"{prefix}.{name}"] = np.asarray(col, np.float64 if name == "reward" else bool)
    return out


def arrays_rows(arrays: dict[str, np.ndarray], prefix: str) -> list[list[tuple]]:
    """:func:`rows_arrays`'s episodes back, each step a Recorder row of the same values."""
    if f"{prefix}.obs" not in arrays:
        return []
    o, th, a, r, o2, te, tr = (arrays[f"{prefix}.{name}"] for name in ROW_FIELDS)
    rows = [
        (
            o[i].copy(),
            th[i].copy(),
            a[i].copy(),
            float(r[i]),
            o2[i].copy(),
            bool(te[i]),
            bool(tr[i]),
        )
        for i in range(len(o))
    ]
    ends = np.cumsum(arrays[f"{prefix}.lengths"])
    return [rows[e - n : e] for n, e in zip(arrays[f"{prefix}.lengths"], ends, strict=True) if n]
