"""Progress bars (rich) for the long stages; a silent stand-in when they are switched off."""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


class Reporter:
    """``with reporter.stage("name", total) as update: update(done)`` shows one bar a stage."""

    def __init__(self, enabled: bool = True, console: Console | None = None) -> None:
        self.enabled = enabled
        self.console = console or Console(stderr=True)

    @contextmanager
    def stage(
        self, name: str, total: int, key: str | None = None
    ) -> Iterator[Callable[[int], None]]:
        """``key`` names the run stage the bar belongs to (for :data:`KILL_ENV`)."""
        if key is not None and os.environ.get(KILL_ENV) == key:
            yield _kill
            return
        if not self.enabled:
            yield lambda done: None
            return
        with Progress(
            TextColumn("[bold]{task.description:<22}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=self.console,
            transient=False,
        ) as bar:
            task = bar.add_task(name, total=total)
            yield lambda done: bar.update(task, completed=done)
            bar.update(task, completed=total)


KILL_ENV = "GAAC_KILL_DURING"
"""Fault injection for the kill-and-resume tests: the process SIGKILLs itself at the first
progress tick of the named stage (stage1, stage2, stage3, evaluation)."""


def _kill(done: int) -> None:
    os.kill(os.getpid(), signal.SIGKILL)
