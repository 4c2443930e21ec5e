"""This process's share of the machine's cores: torch threads = cores // live gaac processes.

Two runs side by side with torch's default (one thread per core each) spin against each other
on the same cores. A ``gaac run`` therefore registers in a folder of lock files, one per process
and held while it lives (a killed process leaves a stale file that the next count removes); at
each progress tick, at most once a second, it counts the live files and sets its thread count
to ``cores // live`` (at least 1, never above the count it started with). Grid workers and
jobs register with their fixed count, so a run beside a benchmark shrinks too.

Thread counts do not change the bits of gaac's own stages (``tests/test_cores.py`` runs the
smoke presets at 1 and 2 threads), but they do change an SB3/sb3-contrib learner's: those train
at the count the run started with (:func:`pinned`), as a run alone would.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

FOLDER_ENV = "GAAC_CORES_DIR"
"""Where the processes register (default: ``gaac-cores-UID`` in the temporary folder)."""
EVERY_S = 1.0
"""The least time between two counts of the live processes."""


def registry() -> Path:
    return Path(
        os.environ.get(FOLDER_ENV) or Path(tempfile.gettempdir()) / f"gaac-cores-{os.getuid()}"
    )


def machine_cores() -> int:
    """The cores this process may run on (its affinity mask, else the CPU count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def _hold(folder: Path) -> None:
    """Register this process in ``folder`` (once, however many shares enter): its lock file is
    locked under a temporary name and renamed into place, so no count takes it for a dead one's."""
    key = (os.getpid(), folder)
    if key in _HELD:
        _HELD[key][1] += 1
        return
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    tmp = folder / f".{os.getpid()}.tmp"
    fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.replace(tmp, folder / str(os.getpid()))
    except OSError:
        os.close(fd)
        raise
    _HELD[key] = [fd, 1]


def _release(folder: Path) -> None:
    """The last share of this process in ``folder`` removes its file and releases the lock."""
    held = _HELD.get((os.getpid(), folder))
    if held is None:
        return
    held[1] -= 1
    if held[1] == 0:
        del _HELD[(os.getpid(), folder)]
        with contextlib.suppress(OSError):
            (folder / str(os.getpid())).unlink()
        os.close(held[0])


_HELD: dict[tuple[int, Path], list[int]] = {}
"""(pid, folder) -> [the lock file's descriptor, the shares using it]."""


class Share:
    """``with Share(): ...`` registers this process; :meth:`tick` adapts torch's thread count
    to the live processes where ``adapt``, else (a fixed count) only counts for the others."""

    def __init__(
        self, adapt: bool = True, folder: Path | None = None, cores: int | None = None
    ) -> None:
        self.adapt, self.folder = adapt, Path(folder) if folder is not None else registry()
        self.cores = cores or machine_cores()
        self.base, self.last, self.paused = 1, -float("inf"), 0

    def __enter__(self) -> Share:
        import torch

        self.base = torch.get_num_threads()
        try:
            _hold(self.folder)
        except OSError:  # no registry (read-only temp folder, a foreign lock): run unshared
            return self
        _ACTIVE.append(self)
        self.tick(force=True)
        return self

    def __exit__(self, *exc: object) -> None:
        import torch

        if self in _ACTIVE:
            _ACTIVE.remove(self)
            _release(self.folder)
        if self.adapt:
            torch.set_num_threads(self.base)

    def live(self) -> int:
        """The registered processes that still hold their lock (this one included); the files
        of the dead are removed."""
        n = 0
        for entry in os.scandir(self.folder):
            if not entry.name.isdigit():
                continue
            if int(entry.name) == os.getpid():
                n += 1
                continue
            try:
                fd = os.open(entry.path, os.O_RDONLY | os.O_NOFOLLOW)
            except OSError:
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                n += 1  # its owner holds it
            else:
                with contextlib.suppress(OSError):
                    os.unlink(entry.path)  # its owner died
            finally:
                os.close(fd)
        return max(n, 1)

    def threads(self) -> int:
        """The thread count this process's share allows now."""
        return max(1, min(self.base, self.cores // self.live()))

    def tick(self, force: bool = False) -> None:
        import torch

        now = time.monotonic()
        if not self.adapt or self.paused or (not force and now - self.last < EVERY_S):
            return
        self.last = now
        with contextlib.suppress(OSError):
            n = self.threads()
            if n != torch.get_num_threads():
                torch.set_num_threads(n)

    @contextlib.contextmanager
    def pinned(self) -> Iterator[None]:
        import torch

        if self.adapt:
            torch.set_num_threads(self.base)
        self.paused += 1
        try:
            yield
        finally:
            self.paused -= 1
            self.tick(force=True)


_ACTIVE: list[Share] = []


def tick() -> None:
    """Adapt the innermost registered share (a progress tick calls this)."""
    if _ACTIVE:
        _ACTIVE[-1].tick()


def share() -> int:
    """The cores this process may keep busy now: the machine's cores over the live registered
    processes (all of them where this process is not registered)."""
    if not _ACTIVE:
        return machine_cores()
    with contextlib.suppress(OSError):
        return max(1, _ACTIVE[-1].cores // _ACTIVE[-1].live())
    return 1


@contextlib.contextmanager
def pinned() -> Iterator[None]:
    """Inside: the thread count the run started with, whatever runs beside it (an SB3
    learner's results depend on it)."""
    if not _ACTIVE:
        yield
        return
    with _ACTIVE[-1].pinned():
        yield
