"""Many seeded episodes of one env, stepped side by side on this process's share of the cores.

A simulator steps on one core, so a batch of episodes is cut into contiguous slices: this
process steps the first, and each other slice lives in a forked worker process that makes,
resets and steps its own envs. The policy still acts here, on the whole batch in one forward
pass, and the same actions reach the same seeded envs as in one process, so every return,
length and state is the same to the bit whatever the number of workers.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gaac import cores
from gaac.envs import EnvSpec
from gaac.errors import EnvironmentFault

MIN_WORK_S = 2e-3
"""A worker's slice must take at least this long a step: a round trip to it costs ~0.5 ms."""
PROBE_STEPS = 16


def workers_for(spec: EnvSpec, episodes: int) -> int:
    """How many slices a batch of ``episodes`` is cut into: this process's share of the cores
    (:func:`gaac.cores.share`), at most one per :data:`MIN_WORK_S` of a step's simulation
    (:func:`step_seconds`); 1 where processes cannot be forked (or this one is a daemon, which
    may have no children)."""
    if sys.platform == "win32" or "fork" not in multiprocessing.get_all_start_methods():
        return 1  # pragma: no cover - no fork: the batch runs here
    if multiprocessing.current_process().daemon:
        return 1
    share = cores.share()
    if share == 1 or episodes < 2:
        return 1
    return max(1, min(share, int(episodes * step_seconds(spec) / MIN_WORK_S)))


_STEP_S: dict[tuple[str, int, str], float] = {}


def step_seconds(spec: EnvSpec) -> float:
    """One env step's seconds here: :data:`PROBE_STEPS` steps of a throwaway env at the
    action box's centre, once a process per spec (0 where the env fails: one process then)."""
    key = (spec.env_id, spec.max_episode_steps, spec.env_kwargs)
    if key not in _STEP_S:
        _STEP_S[key] = 0.0
        env = None
        try:
            env = spec.make()
            env.reset(seed=0)
            centre = ((spec.act_low + spec.act_high) / 2).astype(np.float32)
            clock = time.perf_counter()
            for _ in range(PROBE_STEPS):
                if any(env.step(centre)[2:4]):
                    env.reset()
            _STEP_S[key] = (time.perf_counter() - clock) / PROBE_STEPS
        except Exception:  # the real episodes will say what is wrong
            pass
        finally:
            if env is not None:
                with contextlib.suppress(Exception):
                    env.close()
    return _STEP_S[key]


@dataclass(frozen=True)
class Steps:
    """One step of some episodes, in the order of the rows asked: next states [n, S], rewards,
    whether each terminated or was truncated, and its (x, y) where recorded and given."""

    obs: np.ndarray
    reward: list[float]
    term: list[bool]
    trunc: list[bool]
    xy: list[tuple[float, float] | None]


class _Slice:
    """Envs stepped in this process."""

    def __init__(self, spec: EnvSpec, seeds: Sequence[int], record: bool) -> None:
        self.envs, self.record, self.asked = [spec.make() for _ in seeds], record, None
        self.obs = np.stack(
            [e.reset(seed=int(s))[0] for e, s in zip(self.envs, seeds, strict=True)]
        )

    def start(self, rows: list[int], actions: np.ndarray) -> None:
        self.asked = (rows, actions)

    def finish(self) -> Steps:
        rows, actions = self.asked
        return _step(self.envs, rows, actions, self.record)

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _step(envs: list, rows: list[int], actions: np.ndarray, record: bool) -> Steps:
    obs, reward, term, trunc, xy = [], [], [], [], []
    for i, a in zip(rows, actions, strict=True):
        o, r, te, tr, info = envs[i].step(a)
        obs.append(o)
        reward.append(float(r))
        term.append(bool(te))
        trunc.append(bool(tr))
        if record:
            has = "x_position" in info and "y_position" in info
            xy.append((info["x_position"], info["y_position"]) if has else None)
    return Steps(np.stack(obs), reward, term, trunc, xy)


def _serve(conn: Any, spec: EnvSpec, seeds: Sequence[int], record: bool) -> None:
    """A worker: make and reset its envs, then step the rows it is sent until told to stop
    (None) or its parent is gone; an error goes back to the parent, to be raised there."""
    part = None
    try:
        part = _Slice(spec, seeds, record)
        conn.send(("ok", part.obs))
        while (msg := conn.recv()) is not None:
            conn.send(("ok", _step(part.envs, *msg, record)))
    except (EOFError, KeyboardInterrupt, BrokenPipeError):
        pass  # the parent stopped (or was interrupted): nothing to report
    except BaseException as exc:
        try:
            conn.send(("error", exc))
        except Exception:  # an exception that cannot be pickled: its message only
            conn.send(("error", EnvironmentFault(f"{type(exc).__name__}: {exc}"[:400])))
    finally:
        if part is not None:
            part.close()
        conn.close()


class _Worker:
    """Envs stepped in a forked process."""

    def __init__(self, spec: EnvSpec, seeds: Sequence[int], record: bool) -> None:
        ctx = multiprocessing.get_context("fork")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child, spec, list(seeds), record))
        self.proc.start()
        child.close()
        self.spec, self.obs = spec, None

    def ready(self) -> None:
        self.obs = self._answer()

    def start(self, rows: list[int], actions: np.ndarray) -> None:
        self.conn.send((rows, actions))

    def finish(self) -> Steps:
        return self._answer()

    def _answer(self) -> Any:
        try:
            kind, value = self.conn.recv()
        except EOFError:
            self.proc.join(1.0)
            raise EnvironmentFault(
                f"the environment {self.spec.env_id!r}'s worker process ended "
                f"(exit code {self.proc.exitcode}) while it stepped"
            ) from None
        if kind == "error":
            raise value
        return value

    def close(self) -> None:
        try:
            self.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(5.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join()
        self.conn.close()


class EnvBatch:
    """``len(seeds)`` envs of ``spec``, each reset with its seed, in ``workers`` slices.

    ``with EnvBatch(spec, seeds) as batch:`` then ``batch.obs`` ([k, S], the reset states) and
    ``batch.step(rows, actions)`` for the rows (ascending batch indices) still running;
    ``workers`` defaults to :func:`workers_for` of the batch.
    """

    def __init__(
        self, spec: EnvSpec, seeds: Sequence[int], record: bool = False, workers: int | None = None
    ) -> None:
        k = self.size = len(seeds)
        n = max(1, min(workers if workers is not None else workers_for(spec, k), k))
        cuts = [round(j * k / n) for j in range(n + 1)]
        self.starts = cuts[:-1]
        self.parts: list[Any] = []
        try:  # the workers fork first, before this process's own envs exist
            for a, b in zip(cuts[1:-1], cuts[2:], strict=True):
                self.parts.append(_Worker(spec, seeds[a:b], record))
            self.parts.insert(0, _Slice(spec, seeds[: cuts[1]], record))
            for w in self.parts[1:]:
                w.ready()
        except BaseException:
            self.close()
            raise
        self.obs = np.concatenate([p.obs for p in self.parts])
        self.action_shape = self.parts[0].envs[0].action_space.shape

    def step(self, rows: list[int], actions: np.ndarray) -> Steps:
        """Step the batch rows ``rows`` (ascending) with ``actions`` (one row each)."""
        cut = np.searchsorted(rows, [*self.starts, self.size]).tolist()  # each part's rows
        asked = [j for j in range(len(self.parts)) if cut[j] < cut[j + 1]]
        for j in reversed(asked):  # the workers are sent theirs first
            lo = self.starts[j]
            self.parts[j].start(
                [i - lo for i in rows[cut[j] : cut[j + 1]]], actions[cut[j] : cut[j + 1]]
            )
        got = [self.parts[j].finish() for j in asked]  # this process's slice first
        return Steps(
            np.concatenate([s.obs for s in got]),
            [r for s in got for r in s.reward],
            [t for s in got for t in s.term],
            [t for s in got for t in s.trunc],
            [p for s in got for p in s.xy],
        )

    def close(self) -> None:
        for part in self.parts:
            part.close()
        self.parts = []

    def __enter__(self) -> EnvBatch:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
