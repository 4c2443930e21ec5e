"""The grid job of ``benchmarks/improve.py`` (issue 3): a variant of GAAC on shared stage-1 data.

Here, in the package, so that grid workers import it by name without the benchmark script on
their path.  It was ``benchmarks.improve:variant_job``; cached results that name it stay valid
(:data:`gaac.experiments.grid.MOVED`).  The variants themselves (override sets) and the table
stay in the script.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gaac.config import apply_overrides
from gaac.experiments.jobs import run_or_resume
from gaac.presets import make_preset

EVAL: dict[str, Any] = {"episodes": 80, "modes": ["stochastic", "shrunk", "deterministic"]}
"""Every variant's evaluation: fresh episodes per mode and seed, and the acting modes."""
PRESET_KEY = "__preset__"
"""An override set holding this key names a whole preset instead of the job's."""


def variant_job(
    job_dir: Path,
    preset: str,
    env_id: str,
    seed: int,
    overrides: dict[str, Any],
    stage1_from: str | None,
) -> dict[str, Any]:
    """Grid job: ``preset`` with ``overrides`` (on the stage 1 of ``stage1_from`` where given)."""
    overrides = dict(overrides)
    preset = overrides.pop(PRESET_KEY, preset)  # a variant may be a whole preset
    cfg = apply_overrides(
        make_preset(preset, env_id), {**overrides, "seed": seed, "evaluation": EVAL}
    )
    res = run_or_resume(cfg, Path(job_dir) / "run", stage1_from and Path(stage1_from))
    s = res.summary()
    s["returns"] = {m: e.returns.tolist() for m, e in res.evaluation.items()}
    return s
