"""Learning curves of a run: CSV files in the run folder, and TensorBoard when asked."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gaac.artifacts import write_text
from gaac.errors import ConfigError


class RunLog:
    """Writes ``logs/NAME.csv`` tables; mirrors numeric columns to TensorBoard if enabled."""

    def __init__(self, run_dir: Path | None, tensorboard: bool = False) -> None:
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.writer = None
        if tensorboard:
            if self.run_dir is None:
                raise ConfigError("--tensorboard needs a run folder (--out)")
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError as exc:
                raise ConfigError(
                    "--tensorboard needs the 'tensorboard' package: pip install 'gaac[tensorboard]'"
                ) from exc
            self.writer = SummaryWriter(log_dir=str(self.run_dir / "tensorboard"))

    def table(self, name: str, rows: Sequence[dict[str, Any]], step_key: str | None = None) -> None:
        if self.run_dir is None or not rows:
            return
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
        write_text(self.run_dir / "logs" / f"{name}.csv", buf.getvalue())
        if self.writer is not None:
            for i, row in enumerate(rows):
                step = int(row[step_key]) if step_key else i
                for key, value in row.items():
                    if key != step_key and isinstance(value, int | float):
                        self.writer.add_scalar(f"{name}/{key}", value, step)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
