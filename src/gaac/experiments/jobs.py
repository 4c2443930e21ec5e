"""What the grid jobs of every study share: the GAAC config of a job, its (resumable) pipeline
run, the summary of online episodes, and the names of the paper's ablation variants.

Its own module so that the studies (:mod:`~gaac.experiments.ablate`,
:mod:`~gaac.experiments.compare`, :mod:`~gaac.experiments.collector_study`) and the figures (:mod:`~gaac.experiments.figures`) import it
without importing each other: it imports nothing of :mod:`gaac.experiments`.
"""

from __future__ import annotations

import typing
from pathlib import Path
from typing import Any, Literal

import numpy as np

from gaac.config import RunConfig, apply_overrides
from gaac.errors import ArtifactError, ConfigError
from gaac.io.artifacts import read_manifest
from gaac.io.runfolder import load_config
from gaac.io.sources import config_differences
from gaac.pipeline import RunResult, run
from gaac.presets import make_preset

Variant = Literal["AC", "AC+GA", "AC+BEO", "GAAC"]
"""The paper's ablation variants (Sec. V), in the order its tables and figures list them."""
VARIANTS: tuple[str, ...] = typing.get_args(Variant)


def gaac_config(
    preset: str, env_id: str, seed: int, overrides: dict[str, Any] | None = None
) -> RunConfig:
    """The preset for ``env_id`` with a job's overrides and its seed."""
    cfg = make_preset(preset, env_id)
    return apply_overrides(cfg, {**(overrides or {}), "seed": seed})


def run_or_resume(cfg: RunConfig, run_dir: Path, stage1_from: Path | None = None) -> RunResult:
    """The pipeline in ``run_dir``: resumed if a run was started there, else a new run
    (on the stage-1 artifacts of ``stage1_from`` where given)."""
    run_dir = Path(run_dir)
    if (run_dir / "manifest.json").exists():
        _, theirs = load_config(run_dir)
        if theirs != cfg:  # a job's config changed: its old folder is not its result
            raise ConfigError(
                f"run folder {str(run_dir)!r} holds another config than this job's: "
                f"{config_differences(theirs, cfg, 'config')}; move the folder away to run the job "
                "afresh (nothing in it is touched)"
            )
        return run(None, out_dir=run_dir, progress=False, resume=True)
    return run(cfg, out_dir=run_dir, progress=False, stage1_from=stage1_from)


def summary_with_returns(res: RunResult) -> dict[str, Any]:
    """The run's summary and every evaluation episode's return per mode (and the random
    policy's, where the run has one): what a job keeps to pair runs episode by episode."""
    s = res.summary()
    s["returns"] = {m: e.returns.tolist() for m, e in res.evaluation.items()}
    if res.random is not None:
        s["returns"]["random"] = res.random.returns.tolist()
    return s


def has_stage1(run_dir: Path) -> bool:
    """Whether the run in ``run_dir`` finished its stage 1 (so another run may adopt it)."""
    try:
        return "stage1" in read_manifest(run_dir).get("stages_done", [])
    except ArtifactError:
        return False


def online_summary(returns: np.ndarray, failures: int | None) -> dict[str, Any]:
    """The evaluation summary (as :meth:`EvalResult.summary`) of online episode returns."""
    returns = np.asarray(returns, float)
    if len(returns) == 0:
        nan = float("nan")
        return {"episodes": 0, "mean": nan, "std": nan, "min": nan, "max": nan, "failures": None}
    return {
        "episodes": int(len(returns)),
        "mean": float(returns.mean()),
        "std": float(returns.std()),
        "min": float(returns.min()),
        "max": float(returns.max()),
        "failures": failures,
    }
