"""The typed transition dataset: D_o, D_1 and W_2 are all :class:`Transitions`.

Each step stores ``d_t = (s_t, theta_t, delta_t)`` plus ``a_t, r_t, s_{t+1}``, the
termination flags, and where it came from (round, episode, step) -- SPEC "Stage 1".
Saved as safetensors: plain arrays, no code.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gaac.errors import ArtifactError

_FLOAT = ("obs", "theta", "delta", "action", "reward", "next_obs")
_BOOL = ("terminated", "truncated")
_INT = ("round", "episode", "step")


@dataclass(frozen=True)
class Transitions:
    """Per-step arrays of equal length n (float32 / bool / int64)."""

    obs: np.ndarray
    """[n, S] raw (unscaled) state s_t."""
    theta: np.ndarray
    """[n, 2A] policy parameters [mu(s_t), sigma(s_t)] the actor output."""
    delta: np.ndarray
    """[n] one-step TD error, critic before that step's update."""
    action: np.ndarray
    """[n, A] the sampled (unclipped) action."""
    reward: np.ndarray
    """[n] reward r_t."""
    next_obs: np.ndarray
    """[n, S] next state s_{t+1}."""
    terminated: np.ndarray
    """[n] episode ended by the task (no bootstrap)."""
    truncated: np.ndarray
    """[n] episode cut by the time limit (bootstrapped)."""
    round: np.ndarray
    """[n] round index m in [0, M)."""
    episode: np.ndarray
    """[n] episode index within its round, in [0, N)."""
    step: np.ndarray
    """[n] step index within its episode."""

    def __post_init__(self) -> None:
        n = len(self.obs)  # callers pass arrays of ndim >= 1 (load() checks files)
        for f in dataclasses.fields(self):
            if len(getattr(self, f.name)) != n:
                raise ArtifactError(
                    f"dataset field {f.name!r} has length "
                    f"{len(getattr(self, f.name))}, expected {n}"
                )

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def act_dim(self) -> int:
        return self.action.shape[1]

    def select(self, mask: np.ndarray) -> Transitions:
        """The rows where ``mask`` is true (a boolean array of length n)."""
        return Transitions(
            **{f.name: getattr(self, f.name)[mask] for f in dataclasses.fields(self)}
        )

    def with_theta(self, theta: np.ndarray) -> Transitions:
        """Same transitions with new policy parameters (W_1 -> W_2)."""
        return dataclasses.replace(self, theta=np.asarray(theta, np.float32))

    def episode_keys(self) -> np.ndarray:
        """[n] one integer per (round, episode): the grouping key of an episode."""
        return self.round * (int(self.episode.max(initial=0)) + 1) + self.episode

    def episodes(self) -> list[EpisodeSummary]:
        """One summary per (round, episode), ordered by round then episode."""
        keys = self.episode_keys()
        out = []
        for key in np.unique(keys):
            rows = keys == key
            out.append(
                EpisodeSummary(
                    round=int(self.round[rows][0]),
                    episode=int(self.episode[rows][0]),
                    ret=float(self.reward[rows].sum()),
                    length=int(rows.sum()),
                    terminated=bool(self.terminated[rows].any()),
                )
            )
        return out

    def episode_success(self) -> np.ndarray:
        """[n] whether the episode each row belongs to terminated (reached the goal)."""
        keys = self.episode_keys()
        ended = np.unique(keys[self.terminated])
        return np.isin(keys, ended)

    def returns_to_go(self, gamma: float = 1.0) -> np.ndarray:
        """[n] G_t = sum_k gamma^k r_{t+k} to the end of each step's episode (rows in time order)."""
        out = np.zeros(len(self), np.float64)
        keys = self.episode_keys()
        for key in np.unique(keys):  # one vectorised pass per episode
            rows = np.nonzero(keys == key)[0]
            rows = rows[np.argsort(self.step[rows])]
            r = self.reward[rows].astype(np.float64)
            if gamma == 1.0:
                out[rows] = np.cumsum(r[::-1])[::-1]
            else:
                k = np.arange(len(r))
                scaled = np.cumsum((r * gamma**k)[::-1])[::-1]
                out[rows] = scaled / gamma**k
        return out.astype(np.float32)

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            f.name: np.ascontiguousarray(getattr(self, f.name)) for f in dataclasses.fields(self)
        }

    def save(self, path: Path, extra: dict[str, np.ndarray] | None = None) -> None:
        from gaac.io.artifacts import save_arrays

        arrays = {k: v.astype(np.uint8) if v.dtype == bool else v for k, v in self.arrays().items()}
        save_arrays(path, {**arrays, **(extra or {})})

    @property
    def has_td_errors(self) -> bool:
        """False where stage 1 left delta NaN throughout (nothing in its run read it)."""
        return not (len(self.delta) and np.isnan(self.delta).all())

    def check_finite(self, where: str) -> None:
        """Refuse a dataset whose learnt-from float fields hold NaN or infinity (delta may be
        NaN throughout: not computed)."""
        from gaac.io.artifacts import check_finite

        fields = ("obs", "next_obs", "action", "theta", "reward")
        fields += ("delta",) if self.has_td_errors else ()
        check_finite({f: getattr(self, f) for f in fields}, f"dataset {where!r}")

    @staticmethod
    def load(path: Path) -> tuple[Transitions, dict[str, np.ndarray]]:
        """Load a dataset and any extra arrays saved beside it; checks names and dtypes."""
        from gaac.io.artifacts import load_arrays

        data = load_arrays(path)
        missing = [n for n in (*_FLOAT, *_BOOL, *_INT) if n not in data]
        if missing:
            raise ArtifactError(f"dataset {str(path)!r} lacks fields {missing}")
        fields = {}
        for name in _FLOAT:
            fields[name] = data.pop(name).astype(np.float32, copy=False)
        for name in _BOOL:
            fields[name] = data.pop(name).astype(bool)
        for name in _INT:
            fields[name] = data.pop(name).astype(np.int64, copy=False)
        for name, value in fields.items():
            want = 2 if name in ("obs", "next_obs", "theta", "action") else 1
            if value.ndim != want:
                raise ArtifactError(f"dataset {str(path)!r}: field {name!r} must be {want}-D")
        if fields["obs"].shape[1:] != fields["next_obs"].shape[1:]:
            raise ArtifactError(f"dataset {str(path)!r}: obs and next_obs differ in width")
        if fields["theta"].shape[1] != 2 * fields["action"].shape[1]:
            raise ArtifactError(f"dataset {str(path)!r}: theta must hold [mu, sigma] per action")
        return Transitions(**fields), data


@dataclass(frozen=True)
class EpisodeSummary:
    round: int
    episode: int
    ret: float
    length: int
    terminated: bool
