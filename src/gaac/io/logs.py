"""Learning curves of a run: CSV files in the run folder, and TensorBoard when asked."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gaac.errors import ConfigError
from gaac.io.artifacts import write_text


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

    # one table per stage (paper Sec. III): what each stage's learning curve is

    def stage1(self, stage1) -> None:
        """Every stage-1 episode: round, return, length, success, mean losses."""
        M, N = stage1.returns.shape
        rows = [
            {
                "episode_index": m * N + e,
                "round": stage1.round_ids[m],
                "episode": e,
                "return": float(stage1.returns[m, e]),
                "length": int(stage1.lengths[m, e]),
                "success": bool(stage1.successes[m, e]),
                "actor_loss": float(stage1.actor_loss[m, e]),
                "critic_loss": float(stage1.critic_loss[m, e]),
            }
            for m in range(M)
            for e in range(N)
        ]
        self.table("stage1_episodes", rows, "episode_index")

    def stage2(self, stage2) -> None:
        """The paper's route: the PFM's cross-validation curve and folds, and the GA's
        generations; the model route: the search's generations (every GA run's)."""
        fitness = getattr(stage2, "fitness", None)
        if fitness is None:
            self.table("search_generations", stage2.metrics["ga_history"], "generation")
            return
        curve = []
        for epoch in range(len(fitness.train_curve)):
            row: dict[str, Any] = {
                "epoch": epoch + 1,
                "train_mse_refit": float(fitness.train_curve[epoch, -1]),
            }
            for k in range(fitness.folds):
                row[f"val_mse_fold{k}"] = float(fitness.val_curve[epoch, k])
            if fitness.folds:
                row["val_mse_mean"] = float(fitness.val_curve[epoch].mean())
            curve.append(row)
        self.table("pfm_cv", curve, "epoch")
        folds = [
            {"fold": str(k), "mse": float(fitness.fold_mse[k]), "r2": float(fitness.fold_r2[k])}
            for k in range(fitness.folds)
        ]
        folds.append({"fold": "pooled", "mse": fitness.cv_mse, "r2": fitness.cv_r2})
        self.table("pfm_folds", folds)
        self.table("ga_generations", stage2.ga.history, "generation")

    def stage3(self, stage3) -> None:
        """The stage-3 training loss per epoch."""
        rows = [{"epoch": i + 1, "mse": float(v)} for i, v in enumerate(stage3.loss)]
        self.table("stage3_loss", rows, "epoch")

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
