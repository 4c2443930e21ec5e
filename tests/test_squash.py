"""distill.squash: a stage-3 mean inside the action box (mid + half tanh), the same in every
path that computes it (the policy, the batched GA rollouts), kept across a saved run folder,
refused for an unbounded box; off, the paper's linear mean is unchanged."""

import copy

import numpy as np
import pytest
import torch

from gaac import apply_overrides, make_preset, run
from gaac.distill import new_policy
from gaac.envs import StateScaler, check_env_id
from gaac.errors import ConfigError
from gaac.rollouts import _grouped_returns, batched_mu, flat_weights, gene_index, model_returns
from gaac.runfolder import load_policy
from test_model_stage2 import TINY_MODEL, _Goal


@pytest.fixture(scope="module")
def squashed_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("squash") / "run"
    cfg = apply_overrides(
        make_preset("smoke"), {"seed": 1, "model": TINY_MODEL, "distill": {"squash": True}}
    )
    return run(cfg, out_dir=out, progress=False), out


def test_the_squashed_mean_stays_inside_the_box_where_a_linear_one_leaves_it():
    spec = check_env_id("MountainCarContinuous-v0")
    gen = torch.Generator().manual_seed(0)
    lin = new_policy(spec, (8,), StateScaler.identity(spec.obs_dim), gen)
    sq = copy.deepcopy(lin)
    sq.squash = True
    far = torch.tensor([[1e4, -1e4], [-1e4, 1e4], [0.0, 0.0]])
    z = lin(far)[0]
    assert z.abs().max() > 1.0  # the linear mean leaves [-1, 1] ...
    mu = sq(far)[0]
    assert (mu.abs() <= 1.0).all()  # ... the squashed one cannot
    torch.testing.assert_close(mu, torch.tanh(z))  # the box is [-1, 1]: mid 0, half 1
    torch.testing.assert_close(sq(far)[1], lin(far)[1])  # sigma untouched


def batched_paths_agree(policy):
    """The batched mu and both model-rollout paths compute ``policy``'s own mean: returns
    ``(model, heads, starts, noise, returns)`` for a test to vary the policy against."""
    base = flat_weights(policy)
    flats = torch.stack([base, base + 0.5 * torch.randn_like(base)])
    states = 30 * torch.randn(2, 7, 2)
    together = batched_mu(policy, flats, states)
    for p in range(2):
        alone = copy.deepcopy(policy)
        torch.nn.utils.vector_to_parameters(flats[p], alone.net.parameters())
        torch.testing.assert_close(together[p], alone(states[p])[0])
    # the compacted head-only rollouts score candidates as the plain batched path does
    model = _Goal(2, 1, (4,), members=3)
    idx = gene_index(policy, "head")
    gen = torch.Generator().manual_seed(0)
    heads = base.expand(6, -1).clone()
    heads[:, idx] += 0.3 * torch.randn(6, len(idx), generator=gen)
    starts = 0.01 * torch.randn(5, 2, generator=gen)
    noise = torch.randn(30, 5, 1, generator=gen)
    fast = model_returns(model, policy, heads, starts, noise, 0.3)
    torch.testing.assert_close(
        fast, _grouped_returns(model, policy, heads, starts, noise, 0.3), rtol=1e-4, atol=1e-3
    )
    return model, heads, starts, noise, fast


def test_batched_rollouts_squash_as_the_policy_does(squashed_run):
    res, _ = squashed_run
    policy = res.policy
    assert policy.squash
    model, heads, starts, noise, fast = batched_paths_agree(policy)
    linear = copy.deepcopy(policy)
    linear.squash = False  # the same weights acting through a linear mean score otherwise
    assert (model_returns(model, linear, heads, starts, noise, 0.3) - fast).abs().max() > 0.05


def test_a_saved_squashed_policy_loads_as_it_was_trained(squashed_run):
    res, out = squashed_run
    cfg, _, loaded = load_policy(out)
    assert cfg.distill.squash and loaded.squash
    s = torch.randn(16, 2) * 5
    torch.testing.assert_close(loaded(s)[0], res.policy(s)[0])


class _OpenBoxEnv:
    """A Box-action env whose action box has no bounds (no squash can map onto it)."""

    def __new__(cls, **kwargs):
        import gymnasium as gym

        class Env(gym.Env):
            observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
            action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)

            def reset(self, *, seed=None, options=None):
                return np.zeros(2, np.float32), {}

            def step(self, action):
                return np.zeros(2, np.float32), 0.0, False, False, {}

        return Env()


def test_squash_needs_a_bounded_action_box_and_every_accepted_task_has_one():
    """The squash maps onto the box's bounds; a task whose action box has none is refused
    before any policy exists (the one place every EnvSpec comes from), squash or not."""
    import gymnasium as gym

    gym.register("GaacTest/OpenBox-v0", entry_point=_OpenBoxEnv, max_episode_steps=10)
    with pytest.raises(ConfigError, match="'GaacTest/OpenBox-v0' has an unbounded action box"):
        check_env_id("GaacTest/OpenBox-v0")
    cfg = apply_overrides(make_preset("smoke"), {"env_id": "GaacTest/OpenBox-v0"})
    with pytest.raises(ConfigError, match="unbounded action box"):
        run(apply_overrides(cfg, {"distill": {"squash": True}}), progress=False)


def test_an_exported_squashed_policy_squashes_in_onnx_too(squashed_run, tmp_path):
    pytest.importorskip("onnxruntime")
    from gaac.deploy import export_onnx, onnx_policy

    res, out = squashed_run
    path = export_onnx(out, tmp_path / "policy.onnx")
    states = (np.random.default_rng(0).normal(size=(32, 2)) * 5).astype(np.float32)
    mu, _ = onnx_policy(path)(states)
    want = res.policy.cpu()(torch.as_tensor(states))[0].detach().numpy()
    np.testing.assert_allclose(mu, want, atol=1e-5)
    assert np.abs(mu).max() <= 1.0
