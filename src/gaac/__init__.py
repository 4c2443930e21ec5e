"""gaac: Genetic-Algorithm-aided Actor-Critic with optimised training datasets.

The reference implementation of "Optimal Actor-Critic Policy with Optimized Training
Datasets" (Banerjee, Chen, Noman, Zamani).  Python API::

    import gaac
    policy = gaac.fit("MountainCarContinuous-v0", "runs/mcc")   # or gaac.load("runs/mcc")
    action, _ = policy.predict(obs, deterministic=True)

    result = gaac.run(gaac.make_preset("mcc-paper"), out_dir="runs/paper")  # a config
"""

from gaac._version import __version__  # noqa: F401 (gaac.__version__)
from gaac.errors import (  # noqa: F401 (light: the rest is imported on first use)
    ArtifactError,
    ConfigError,
    EnvironmentFault,
    GaacError,
    NoSpaceError,
    NumericalError,
)

_LAZY = {
    **dict.fromkeys(
        ("CollectConfig", "DistillConfig", "EvalConfig", "FitnessConfig", "GAConfig"),
        "gaac.config",
    ),
    "RunConfig": "gaac.config",
    "apply_overrides": "gaac.config",
    **dict.fromkeys(("make_preset", "paper_preset_for_env", "preset_for_env"), "gaac.presets"),
}
"""Names of the facade imported on first use, so that ``import gaac`` (and the ``gaac``
command's start, where Ctrl-C must stay a clean exit) loads no torch or gymnasium."""


def __getattr__(name):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'gaac' has no attribute {name!r}")


def fit(env="MountainCarContinuous-v0", out_dir=None, **kwargs):
    """Train GAAC on an env id, factory or instance; see :func:`gaac.pipeline.fit`."""
    from gaac.pipeline import fit as _fit

    return _fit(env, out_dir, **kwargs)


def load(run_dir, seed=0):
    """The trained policy of a run folder, with ``predict``; see :func:`gaac.trained.load`."""
    from gaac.trained import load as _load

    return _load(run_dir, seed)


def run(config=None, out_dir=None, **kwargs):
    """Run the whole GAAC pipeline (or resume one); see :func:`gaac.pipeline.run`."""
    from gaac.pipeline import run as _run

    return _run(config, out_dir=out_dir, **kwargs)


__all__ = [
    "ArtifactError",
    "CollectConfig",
    "ConfigError",
    "DistillConfig",
    "EnvironmentFault",
    "EvalConfig",
    "FitnessConfig",
    "GAConfig",
    "GaacError",
    "NoSpaceError",
    "NumericalError",
    "RunConfig",
    "apply_overrides",
    "fit",
    "load",
    "make_preset",
    "paper_preset_for_env",
    "preset_for_env",
    "run",
]
