"""Progress bars (rich) for the long stages; a silent stand-in when they are switched off."""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from gaac import cores


class Reporter:
    """``with reporter.stage("name", total) as update: update(done)`` shows one bar a stage;
    ``update(done, note)`` also shows ``note`` beside it (e.g. the best score so far)."""

    def __init__(self, enabled: bool = True, console: Console | None = None) -> None:
        self.enabled = enabled
        self.console = console or Console(stderr=True)

    @contextmanager
    def stage(self, name: str, total: int, key: str | None = None) -> Iterator[Callable[..., None]]:
        """``key`` names the run stage the bar belongs to (for :data:`KILL_ENV`)."""
        if key is not None and os.environ.get(KILL_ENV) == key:
            yield _kill
            return
        if not self.enabled:
            yield lambda done, note=None: cores.tick()
            return
        with Progress(
            TextColumn("[bold]{task.description:<22}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("{task.fields[note]}"),
            console=self.console,
            transient=False,
        ) as bar:
            task = bar.add_task(name, total=total, note="")

            def update(done: int, note: str | None = None) -> None:
                bar.update(task, completed=done, **({} if note is None else {"note": note}))
                cores.tick()  # a progress tick is where the thread count may follow the load

            yield update
            bar.update(task, completed=total)


KILL_ENV = "GAAC_KILL_DURING"
"""Fault injection for the kill-and-resume tests: the process SIGKILLs itself at the first
progress tick of the named stage (stage1, stage2, stage3, evaluation)."""


def _kill(done: int, note: str | None = None) -> None:
    os.kill(os.getpid(), signal.SIGKILL)
