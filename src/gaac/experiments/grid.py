"""The experiment grid runner: independent jobs, each with its own folder, resumable.

A :class:`Job` names a function (``"module:function"``) and JSON-ready keyword arguments.
Each job runs in ``ROOT/KEY/`` and its result (a JSON-ready dict) is written atomically to
``ROOT/KEY/result.json`` the moment it finishes, by the worker itself; a grid that is
interrupted and started again skips every job whose result exists.  Jobs run in worker
processes (default: one per core, one torch thread each) or on a Ray cluster
(``backend="ray"``, the optional extra ``gaac[ray]``).

Also here, for every grid command and benchmark study: :class:`GridOptions` (where and how a
grid runs) and :func:`parse_seeds` (the one grammar of a seed list).
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import re
import traceback
import typing
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Literal

from gaac import cores
from gaac.errors import ArtifactError, ConfigError, GaacError
from gaac.io.artifacts import read_json, write_json, write_text
from gaac.progress import Reporter

RESULT = "result.json"
Backend = Literal["local", "ray"]
BACKENDS: tuple[str, ...] = typing.get_args(Backend)

SEED_GRAMMAR = (
    "comma-separated items, each a seed N or a range A-B (A <= B), every seed >= 0 and each "
    "at most once, e.g. '0-4', '0,2,5', '0-4,10'"
)
_SEED_ITEM = re.compile(r"([0-9]+)(?:-([0-9]+))?")


def parse_seeds(text: str, flag: str = "--seeds") -> list[int]:
    """The seeds of ``text`` in the order written: '0-4' -> [0, 1, 2, 3, 4]; '0,2' -> [0, 2];
    '0-2,10' -> [0, 1, 2, 10].  Bad text (or a negative seed) is refused with a
    :class:`ConfigError` that names ``flag``, the text and the grammar."""
    seeds: list[int] = []
    for item in text.split(","):
        m = _SEED_ITEM.fullmatch(item.strip())
        if m is None:
            why = "a negative seed" if item.strip().startswith("-") else f"item {item.strip()!r}"
            raise ConfigError(f"{flag} {text!r} is invalid ({why}): give {SEED_GRAMMAR}")
        a, b = int(m[1]), int(m[2] if m[2] is not None else m[1])
        if b < a:
            raise ConfigError(
                f"{flag} {text!r} is invalid (range {item.strip()!r}): give {SEED_GRAMMAR}"
            )
        seeds += range(a, b + 1)
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"{flag} {text!r} is invalid (a seed repeats): give {SEED_GRAMMAR}")
    return seeds


@dataclass(frozen=True)
class Job:
    key: str
    """Unique, path-like name of the job, e.g. 'MountainCarContinuous-v0/gaac/seed0'."""
    fn: str
    """'module:function'; called as fn(job_dir=Path, **kwargs) -> dict."""
    kwargs: dict[str, Any] = field(default_factory=dict)
    after: str | None = None
    """Key of a job this one should start after (it can reuse that job's files, e.g. the state
    where a shorter run stopped).  A scheduling preference of the local pool, not part of the
    job's identity: the job must be correct without it (Ray starts every job at once)."""

    def __post_init__(self) -> None:
        parts = Path(self.key).parts
        if not parts or Path(self.key).is_absolute() or ".." in parts:
            raise ConfigError(f"job key {self.key!r} must be a relative path without '..'")


class GridError(GaacError):
    """Some jobs of a grid failed; the others' results are kept."""


def result_path(root: Path, job: Job) -> Path:
    return Path(root) / job.key / RESULT


def _identity(job: Job) -> dict[str, Any]:
    return json.loads(json.dumps({"fn": job.fn, "kwargs": job.kwargs}, default=str))


def _placed(value: Any, root: Path) -> Any:
    """``value`` with every path inside a grid root named like ``root`` (absolute, or relative
    to wherever the grid was started) written relative to it: a job that names another job's
    folder (a ``stage1_from``) names the same job from any clone, worktree, machine or
    working directory the results were copied to or run from."""
    if isinstance(value, dict):
        return {k: _placed(v, root) for k, v in value.items()}
    if isinstance(value, list):
        return [_placed(v, root) for v in value]
    mark = f"/{root.name}/"
    if isinstance(value, str) and mark in f"/{value}":
        return "<root>/" + f"/{value}".rsplit(mark, 1)[1]
    return value


def _same_identity(made_by: Any, job: Job, root: Path) -> bool:
    """Whether a stored identity is ``job``'s, paths inside the grid's root compared by their
    place in it."""
    if not isinstance(made_by, dict) or not isinstance(made_by.get("fn"), str):
        return False
    return _placed(made_by, root) == _placed(_identity(job), root)


def load_result(root: Path, job: Job) -> dict[str, Any] | None:
    """The cached result of ``job``, or None if missing, damaged or made by other arguments."""
    path = result_path(root, job)
    if not path.is_file():
        return None
    try:
        data = read_json(path)
    except ArtifactError:
        return None  # a damaged (or oversized) result is recomputed, never trusted
    if not isinstance(data, dict):
        return None
    made_by = data.pop("_job", None)
    if made_by is not None and not _same_identity(made_by, job, Path(root)):
        return None  # same key, other arguments (e.g. another budget): stale
    return data


def execute(job: Job, root: str) -> dict[str, Any]:
    """Run one job in this process and write its result (the worker-side entry point)."""
    job_dir = Path(root) / job.key
    job_dir.mkdir(parents=True, exist_ok=True)
    module, name = job.fn.split(":")
    fn = getattr(importlib.import_module(module), name)
    result = fn(job_dir=job_dir, **job.kwargs)
    write_json(job_dir / RESULT, {**result, "_job": _identity(job)})
    (job_dir / "error.txt").unlink(missing_ok=True)
    return result


def _safe_execute(job: Job, root: str) -> tuple[str, dict[str, Any] | None, str | None]:
    try:
        return job.key, execute(job, root), None
    except Exception as exc:  # reported per job; the grid goes on
        text = "".join(traceback.format_exception(exc))
        job_dir = Path(root) / job.key
        with contextlib.suppress(OSError, GaacError):  # the error is reported all the same
            job_dir.mkdir(parents=True, exist_ok=True)
            write_text(job_dir / "error.txt", text)
        return job.key, None, f"{type(exc).__name__}: {exc}"


def echo_job(job_dir: Path, **kwargs: Any) -> dict[str, Any]:
    """A job that returns its arguments: checks a backend end to end without real work."""
    return {"kwargs": kwargs, "pid": os.getpid(), "job_dir": str(job_dir)}


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)  # one core per worker: the pool provides the parallelism
    _WORKER_SHARE.append(cores.Share(adapt=False).__enter__())  # counted while it lives


_WORKER_SHARE: list[cores.Share] = []


@contextlib.contextmanager
def threads(n: int):
    """``with threads(n):`` torch's intra-op thread count inside the block, restored after.

    The grid runs in-process jobs on one thread, like pool workers: float reductions split
    over other thread counts round differently, and an RL run amplifies that into other
    episodes, so a job alone in its grid would otherwise not give the numbers it gives among
    others.
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        with cores.Share(adapt=False):  # a run beside this job counts it
            yield
    finally:
        torch.set_num_threads(before)


@dataclass(frozen=True)
class GridOptions:
    """Where and how a grid runs.  Of these only ``out`` can reach a job's identity (a job that
    adopts another job's stage 1 names that job's folder); how jobs run never changes a result."""

    out: Path
    """Folder of the job results (a rerun skips finished jobs)."""
    workers: int | None = None
    """Parallel worker processes (default: one per core; on Ray, its CPUs when started here)."""
    backend: Backend = "local"
    """Where jobs run: local worker processes or a Ray cluster."""
    address: str | None = None
    """Ray cluster address (with backend 'ray'); default: start a local Ray instance."""
    progress: bool = True
    """Progress bars."""

    def __post_init__(self) -> None:
        _check_backend(self.backend)
        _check_workers(self.workers)

    def run(
        self,
        jobs: Sequence[Job],
        on_result: Callable[[Job, dict[str, Any]], None] | None = None,
    ) -> dict[str, dict[str, Any]]:
        """:func:`run_grid` of ``jobs`` with these options."""
        return run_grid(
            jobs,
            self.out,
            workers=self.workers,
            backend=self.backend,
            address=self.address,
            progress=self.progress,
            on_result=on_result,
        )


MAX_WORKERS = 1024
"""Most worker processes of a grid."""


def _check_workers(workers: int | None) -> None:
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= MAX_WORKERS
    ):
        raise ConfigError(
            f"--workers {workers!r} is invalid: it must be in [1, {MAX_WORKERS}] (or left out: "
            "one per core)"
        )


def _check_backend(backend: str) -> None:
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}; accepted: {', '.join(BACKENDS)}")


def run_grid(
    jobs: Sequence[Job],
    root: Path,
    *,
    workers: int | None = None,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
    on_result: Callable[[Job, dict[str, Any]], None] | None = None,
) -> dict[str, dict[str, Any]]:
    """Run every job whose result is missing; return key -> result for all jobs.

    Raises :class:`GridError` naming the failed jobs after all the others have finished.
    """
    _check_backend(backend)
    _check_workers(workers)
    keys = [j.key for j in jobs]
    if len(set(keys)) != len(keys):
        raise ConfigError("job keys must be unique")
    root = Path(root)
    results: dict[str, dict[str, Any]] = {}
    pending = []
    for job in jobs:
        done = load_result(root, job)
        if done is None:
            pending.append(job)
        else:
            results[job.key] = done
    errors: dict[str, str] = {}
    by_key = {j.key: j for j in jobs}

    with Reporter(progress).stage("jobs", len(jobs)) as update:
        update(len(results))

        def collect_one(key: str, result: dict[str, Any] | None, error: str | None) -> None:
            if error is not None:
                errors[key] = error
            else:
                results[key] = result
                if not result_path(root, by_key[key]).is_file():  # a remote worker's result
                    write_json(
                        result_path(root, by_key[key]), {**result, "_job": _identity(by_key[key])}
                    )
                if on_result is not None:
                    on_result(by_key[key], result)
            update(len(results) + len(errors))

        if not pending:
            pass
        elif backend == "ray":
            _run_ray(pending, root, address, workers, collect_one)
        elif (workers or os.cpu_count() or 1) == 1 or len(pending) == 1:
            with threads(1):  # as in a pool worker: a job's numbers never depend on the pool
                for job in pending:
                    collect_one(*_safe_execute(job, str(root)))
        else:
            n = min(workers or os.cpu_count() or 1, len(pending))
            _run_pool(pending, root, n, collect_one)
    if errors:
        lines = "; ".join(f"{k}: {v}" for k, v in errors.items())
        raise GridError(f"{len(errors)} of {len(jobs)} jobs failed (see their error.txt): {lines}")
    return results


def _run_pool(pending: list[Job], root: Path, n: int, collect_one) -> None:
    """The pending jobs on ``n`` local worker processes, each job once the job it waits on
    (``after``) has finished; ``collect_one`` receives each result as it ends."""
    ctx = get_context("spawn")  # fresh interpreters: no forked torch state
    with ProcessPoolExecutor(n, mp_context=ctx, initializer=_init_worker) as pool:
        queue, futures = list(pending), {}
        while queue or futures:
            while queue and len(futures) < n:  # the first job whose `after` is done
                waiting = {j.key for j in queue} | set(futures.values())
                job = next((j for j in queue if j.after not in waiting), None)
                if job is None and futures:  # a free worker waits: never worse here
                    break
                job = job or queue[0]  # only jobs waiting on each other: in order
                queue.remove(job)
                futures[pool.submit(_safe_execute, job, str(root))] = job.key
            finished, _ = wait(futures, return_when=FIRST_COMPLETED)
            for fut in finished:
                del futures[fut]
                collect_one(*fut.result())


def _run_ray(pending, root: Path, address, workers, collect_one) -> None:
    try:
        import ray
    except ImportError as exc:
        raise ConfigError("--backend ray needs the 'ray' package: pip install 'gaac[ray]'") from exc
    started = False
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"address": address} if address else {"num_cpus": workers}
        ray.init(**kwargs, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(_ray_task)
        refs = {remote.remote(job, str(root.resolve())): job.key for job in pending}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                refs.pop(ref)
                collect_one(*ray.get(ref))
    finally:
        if started:
            ray.shutdown()


def _ray_task(job: Job, root: str):
    _init_worker()
    return _safe_execute(job, root)
