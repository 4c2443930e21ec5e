"""distill.linear_skip: stage 3's mean = the network's + a linear map of the scaled state, the
map set by least squares before training, so that a linear collector's policy (ARS's centre)
is kept exactly; the same mean in every path that computes it (the policy, the batched GA
rollouts), kept across a saved run folder and an ONNX export; refused with squash."""

import copy

import numpy as np
import pytest
import torch

from gaac import apply_overrides, make_preset, run
from gaac.config import DistillConfig
from gaac.distill import distill
from gaac.errors import ConfigError
from gaac.rollouts import model_returns
from gaac.runfolder import load_policy
from test_model_stage2 import TINY_MODEL
from test_squash import batched_paths_agree


@pytest.fixture(scope="module")
def skip_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("skip") / "run"
    cfg = apply_overrides(
        make_preset("smoke"), {"seed": 1, "model": TINY_MODEL, "distill": {"linear_skip": True}}
    )
    return run(cfg, out_dir=out, progress=False), out


def _linear_labels(res):
    """The run's D_o with mu relabelled by a linear policy of the raw state (sigma kept)."""
    data = res.stage1.data
    M, b = np.array([[40.0], [-90.0]]), np.array([0.3])  # steep: MountainCar's v is ~0.05
    mu = data.obs @ M + b
    return data.with_theta(np.concatenate([mu, data.theta[:, 1:]], 1).astype(np.float32)), mu


def test_a_linear_skip_keeps_a_linear_policy_that_the_network_alone_only_approximates(skip_run):
    res, _ = skip_run
    w2, mu = _linear_labels(res)
    cfg = DistillConfig(hidden=(16, 16), epochs=100)
    errors = {}
    for skip in (False, True):
        c = DistillConfig(hidden=cfg.hidden, epochs=cfg.epochs, linear_skip=skip)
        policy = distill(w2, res.spec, res.scaler, c, seed=3).policy
        got = policy(torch.as_tensor(w2.obs))[0].detach().numpy()
        errors[skip] = float(np.abs(got - mu).max())
    assert errors[True] < 1e-3  # trained for 100 epochs and still the linear map
    assert errors[False] > 10 * errors[True]  # an ELU network alone does not get there


def test_the_skip_is_a_parameter_only_when_asked_for(skip_run):
    res, _ = skip_run
    assert res.policy.skip is not None and res.policy.skip.shape == (2, 1)
    off = make_preset("smoke").distill
    plain = distill(res.stage1.data, res.spec, res.scaler, off, seed=0).policy
    assert plain.skip is None and "skip" not in plain.state_dict()  # old folders load as before


def test_batched_rollouts_add_the_skip_as_the_policy_does(skip_run):
    res, _ = skip_run
    policy = res.policy
    assert float(policy.skip.abs().max()) > 0
    model, heads, starts, noise, fast = batched_paths_agree(policy)
    other = copy.deepcopy(policy)
    with torch.no_grad():
        other.skip.mul_(-3.0)  # another skip: the rollouts use the policy's own
    assert (model_returns(model, other, heads, starts, noise, 0.3) - fast).abs().max() > 0.05


def test_a_saved_policy_with_a_skip_loads_and_exports_as_it_was_trained(skip_run, tmp_path):
    res, out = skip_run
    cfg, _, loaded = load_policy(out)
    assert cfg.distill.linear_skip and loaded.skip is not None
    s = torch.randn(16, 2) * 5
    torch.testing.assert_close(loaded(s)[0], res.policy(s)[0])
    pytest.importorskip("onnxruntime")
    from gaac.deploy import export_onnx, onnx_policy

    path = export_onnx(out, tmp_path / "policy.onnx")
    states = (np.random.default_rng(0).normal(size=(32, 2)) * 5).astype(np.float32)
    mu, _ = onnx_policy(path)(states)
    want = res.policy.cpu()(torch.as_tensor(states))[0].detach().numpy()
    np.testing.assert_allclose(mu, want, rtol=1e-5, atol=1e-5)


def test_a_skip_with_a_squashed_mean_is_refused():
    with pytest.raises(ConfigError, match="linear_skip=True with squash=True"):
        apply_overrides(make_preset("smoke"), {"distill": {"linear_skip": True, "squash": True}})
