"""Resumable SB3 off-policy training (SAC, TD3, CrossQ, TQC): exact checkpoints in safetensors + JSON.

A SAC or TD3 run of the paper protocol is ~100k env steps, half an hour of one core here, and
`auto`'s CrossQ stage 1 on Ant-v5 48k steps: a run that stops mid-way should not lose them.
:class:`Checkpointer` saves everything the next env step and gradient step depend on, every
``every`` env steps, and a later run with the same checkpoint path
(:func:`gaac.experiments.baselines.train`, or a stage-1 round of
:func:`gaac.stage1.sb3_collect.collect_sb3`) continues from it **bit for bit**: the same weights, episodes and evaluation as one uninterrupted run
(``tests/test_sb3_resume.py`` checks this for SAC, TD3, CrossQ and TQC, Gaussian, Ornstein-Uhlenbeck and
gSDE exploration, MountainCar and MuJoCo Swimmer, mid-episode).

What is saved, at the end of a rollout (``on_rollout_end``: transitions stored, the gradient
steps that follow not yet taken -- the resumed run takes them first):
- the policy's state dict (actor, critics, targets), every optimiser, SAC's entropy
  coefficient, the filled part of the replay buffer;
- the algorithm's counters and last observation, the episode-info buffers, the exploration
  noise (Ornstein-Uhlenbeck's previous value, gSDE's exploration matrices);
- the random streams: torch, numpy's global one (the replay buffer samples with it), Python's,
  the action spaces' and every env's generator;
- each env's state: the plain attributes of every wrapper and of the base env (Monitor's
  running sums, TimeLimit's step count, classic control's ``state``), MuJoCo's integration
  state (``mj_getState``), the vec env's pending reset seeds and VecNormalize's statistics.

Nothing is unpickled (:mod:`gaac.stage1.sb3_state`: safetensors and JSON in one file,
written atomically).  A checkpoint written for other arguments (algorithm, seed, budget,
library versions) is moved aside, not used; an unreadable one too.  Envs beyond these kinds
may hold state that this misses; their resumed runs are then a valid run but not
bit-identical to an uninterrupted one.  PPO and TRPO (seconds to minutes here) run without.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gaac.errors import ArtifactError
from gaac.stage1.sb3_state import State, capture, load, restore, save, vec_layers

CHECKPOINT_EVERY = 5000
"""Env steps between off-policy checkpoints (about 1.5 minutes of SAC's defaults here)."""
CALLER = "caller."
"""Prefix of the caller's own arrays in a checkpoint."""


def versions() -> dict[str, str]:
    """The library versions a checkpoint's bits depend on (part of its identity)."""
    import stable_baselines3
    import torch

    return {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__}


def supports(model: Any) -> bool:
    """Off-policy models on DummyVecEnv (SAC, TD3, CrossQ, TQC): the ones whose runs take long here."""
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.vec_env import DummyVecEnv

    return isinstance(model, OffPolicyAlgorithm) and isinstance(
        vec_layers(model.env)[-1], DummyVecEnv
    )


class Checkpointer:
    """SB3 callback: saves a checkpoint every ``every`` env steps; resumes from one on start.

    ``identity`` (JSON) names the run; a checkpoint with another identity is moved aside.
    ``extra`` holds the caller's own state (the episode log); ``arrays``, the caller's own
    arrays (a collector's recorded steps), read back on resume by :meth:`saved_arrays`.  Each
    checkpoint also holds the seconds trained so far in every sitting (``earlier``: those of the
    sittings before this one).
    """

    def __init__(
        self,
        model: Any,
        path: Path,
        identity: dict[str, Any],
        every: int,
        total: int,
        extra: Callable[[], dict[str, Any]],
        handoff: tuple[Path, dict[str, Any]] | None = None,
        arrays: Callable[[], dict[str, np.ndarray]] | None = None,
    ) -> None:
        from stable_baselines3.common.callbacks import BaseCallback

        self.path, self.identity, self.every, self.total = Path(path), identity, every, total
        self.extra, self.handoff, self.arrays = extra, handoff, arrays
        self.resumed = self._load()
        saved = self.resumed.meta["extra"] if self.resumed is not None else {}
        self.earlier, self.clock = float(saved.get("seconds", 0.0)), time.perf_counter()
        done = int(self.resumed.meta["algo"]["num_timesteps"]["value"]) if self.resumed else 0
        self.next_save = (done // every + 1) * every
        ck = self

        class _CB(BaseCallback):
            def _on_training_start(self) -> None:
                if ck.resumed is not None:
                    ck._resume(self.model)

            def _on_step(self) -> bool:
                return True

            def _on_rollout_end(self) -> None:
                n = self.model.num_timesteps
                if ck.next_save <= n < ck.total:
                    ck._save(self.model, self.locals["num_collected_steps"])
                    ck.next_save = (n // ck.every + 1) * ck.every
                elif n >= ck.total and ck.handoff is not None:  # the last rollout
                    path, ident = ck.handoff
                    ck._save(self.model, self.locals["num_collected_steps"], path, ident)

        self.callback = _CB()

    def _save(
        self,
        model: Any,
        rollout_steps: int,
        path: Path | None = None,
        identity: dict[str, Any] | None = None,
    ) -> None:
        extra = {
            **self.extra(),
            "seconds": self.earlier + time.perf_counter() - self.clock,
            "rollout_steps": rollout_steps * model.env.num_envs,
            "identity": self.identity if identity is None else identity,
        }
        st = capture(model, extra)
        if self.arrays is not None:
            st.arrays.update(
                {f"{CALLER}{k}": np.ascontiguousarray(v) for k, v in self.arrays().items()}
            )
        save(self.path if path is None else Path(path), st)

    def saved_arrays(self) -> dict[str, np.ndarray]:
        """The caller's arrays of the checkpoint this run resumed from (empty: none)."""
        if self.resumed is None:
            return {}
        n = len(CALLER)
        return {k[n:]: v for k, v in self.resumed.arrays.items() if k.startswith(CALLER)}

    def _load(self) -> State | None:
        if not self.path.is_file():
            return None
        try:
            st = load(self.path)
            ident = st.meta["extra"]["identity"]
            int(st.meta["algo"]["num_timesteps"]["value"])
        except (ArtifactError, KeyError, TypeError) as exc:
            return self._aside("unreadable", str(exc))
        if ident != self.identity:
            return self._aside("stale", f"written for {ident}, not {self.identity}")
        return st

    def _aside(self, why: str, detail: str) -> None:
        target = self.path.with_name(f"{self.path.stem}.{why}{self.path.suffix}")
        self.path.replace(target)
        warnings.warn(
            f"checkpoint {self.path} is {why} ({detail}); moved to {target}, "
            "starting the run from the beginning",
            stacklevel=3,
        )
        return None

    def prepare(self, model: Any) -> int:
        """Before ``learn``: counters that ``learn`` reads on entry; returns steps left."""
        if self.resumed is None:
            return self.total
        algo = self.resumed.meta["algo"]
        model.env.reset()  # every env attribute exists after a reset; all are restored later
        model.num_timesteps = int(algo["num_timesteps"]["value"])
        model._last_obs = self.resumed.arrays[algo["_last_obs"]["array"]].copy()
        return self.total - model.num_timesteps

    def _resume(self, model: Any) -> None:
        restore(model, self.resumed)
        # the gradient steps that followed the saved rollout in the interrupted run
        steps = int(self.resumed.meta["extra"]["rollout_steps"])
        if model.num_timesteps > 0 and model.num_timesteps > model.learning_starts:
            grad = model.gradient_steps if model.gradient_steps >= 0 else steps
            if grad > 0:
                model.train(batch_size=model.batch_size, gradient_steps=grad)

    def finish(self) -> None:
        self.path.unlink(missing_ok=True)


def adopt(
    handoff: Path,
    prefix: dict[str, Any],
    checkpoint: Path,
    identity: dict[str, Any],
    usable: Callable[[State], bool],
) -> bool:
    """Continue a longer run from where a shorter one of the same prefix stopped.

    ``handoff`` is the state a run saved at its last rollout (:class:`Checkpointer`'s
    ``handoff``), named by ``prefix``: the arguments its steps so far depend on (not its
    length: SB3's off-policy loop collects the same rollouts and takes the same gradient steps
    whatever ``total_timesteps`` is, with constant learning rates).  When it is readable,
    names ``prefix`` and ``usable(state)`` holds, it becomes ``checkpoint`` for the run named
    ``identity`` -- which then resumes from it exactly as from its own checkpoint -- and
    True is returned.  An existing ``checkpoint`` (the longer run's own progress) wins.
    """
    if checkpoint.exists() or not handoff.is_file():
        return False
    try:
        st = load(handoff)
        if st.meta["extra"]["identity"] != prefix or not usable(st):
            return False
    except (ArtifactError, KeyError, TypeError):
        return False
    st.meta["extra"]["identity"] = identity
    save(checkpoint, st)
    return True
