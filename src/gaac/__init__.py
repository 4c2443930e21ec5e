"""gaac: Genetic-Algorithm-aided Actor-Critic with optimised training datasets.

The reference implementation of "Optimal Actor-Critic Policy with Optimized Training
Datasets" (Banerjee, Chen, Noman, Zamani).  Python API::

    from gaac import make_preset, run
    result = run(make_preset("mcc-paper"), out_dir="runs/mcc")
    print(result.summary()["evaluation"])
"""

from gaac._version import __version__  # noqa: F401 (gaac.__version__)
from gaac.config import (  # noqa: E402
    CollectConfig,
    DistillConfig,
    EvalConfig,
    FitnessConfig,
    GAConfig,
    RunConfig,
    apply_overrides,
)
from gaac.errors import ArtifactError, ConfigError, GaacError, NumericalError  # noqa: E402
from gaac.presets import make_preset, paper_preset_for_env, preset_for_env  # noqa: E402


def run(config=None, out_dir=None, **kwargs):
    """Run the whole GAAC pipeline (or resume one); see :func:`gaac.pipeline.run`."""
    from gaac.pipeline import run as _run

    return _run(config, out_dir=out_dir, **kwargs)


__all__ = [
    "ArtifactError",
    "CollectConfig",
    "ConfigError",
    "DistillConfig",
    "EvalConfig",
    "FitnessConfig",
    "GAConfig",
    "GaacError",
    "NumericalError",
    "RunConfig",
    "apply_overrides",
    "make_preset",
    "paper_preset_for_env",
    "preset_for_env",
    "run",
]
