import dataclasses

import pytest

from gaac.envs import check_env_id, fit_scaler
from gaac.presets import make_preset


@pytest.fixture(scope="session")
def smoke():
    """The tiny smoke preset on MountainCarContinuous-v0."""
    return make_preset("smoke")


@pytest.fixture(scope="session")
def mcc_spec():
    return check_env_id("MountainCarContinuous-v0", 60)


@pytest.fixture(scope="session")
def mcc_scaler(mcc_spec):
    return fit_scaler(mcc_spec, 200, 0)[0]


def tiny_collect(cfg, **kw):
    return dataclasses.replace(cfg.collect, **kw)


# CI replays the same hypothesis examples on every run (a failure there is reproducible);
# locally each run explores new ones.
from hypothesis import settings as _hyp_settings  # noqa: E402

_hyp_settings.register_profile("ci", derandomize=True, print_blob=True)
if __import__("os").environ.get("CI"):
    _hyp_settings.load_profile("ci")
