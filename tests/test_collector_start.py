"""model.route 'collector': stage 2 starts from the collector's own actor, copied, not fitted
(issue 45's stage 3 that keeps what the collector learned)."""

import dataclasses

import numpy as np
import pytest
import torch

from gaac.config import apply_overrides
from gaac.envs import StateScaler, check_env_id
from gaac.errors import ArtifactError, ConfigError
from gaac.evaluate import returns_on_seeds
from gaac.io.runfolder import load_policy
from gaac.pipeline import run
from gaac.presets import make_preset
from gaac.stage1.sb3 import SB3Actor
from gaac.stage1.sink import Sink
from gaac.stage2.model.route import collector_start
from gaac.stage3.distill import distill
from test_model_stage2 import TINY_MODEL, keeps_nothing


def _learner(name: str, env_id: str, arch=(32, 16), steps=150):
    from sb3_contrib import TQC, CrossQ
    from stable_baselines3 import SAC

    cls = {"sac": SAC, "tqc": TQC, "crossq": CrossQ}[name]
    kw = {"net_arch": list(arch)}
    model = cls("MlpPolicy", env_id, seed=0, learning_starts=50, policy_kwargs=kw, device="cpu")
    if steps:
        model.learn(steps)  # 100 updates: CrossQ's batch renormalisation has left its start
    return model


@pytest.mark.parametrize("name", ["sac", "tqc", "crossq"])
def test_the_copied_actor_acts_as_the_learner_and_labels_as_stage_1_does(name):
    """The squashed copy's mu is the learner's deterministic action, on a scaler that is not the
    identity, and its [mu, sigma] are the theta stage 1 records (theta 'final'), to float
    rounding: the start of stage 2 is the collector, not a fit of it."""
    spec = check_env_id("Hopper-v5")
    model = _learner(name, spec.env_id)
    rng = np.random.default_rng(0)
    scaler = StateScaler(
        rng.normal(size=spec.obs_dim).astype(np.float32),
        rng.uniform(0.5, 2.0, spec.obs_dim).astype(np.float32),
    )
    policy = SB3Actor(model).squashed_policy(spec, scaler)
    assert policy is not None and policy.squashed and policy.hidden == (32, 16)
    obs = (rng.normal(size=(128, spec.obs_dim)) * 2).astype(np.float32)
    action, _ = model.predict(obs, deterministic=True)
    mu, sigma = policy(torch.as_tensor(obs))
    np.testing.assert_allclose(mu.detach().numpy(), action, atol=2e-6)
    sink = Sink(name, spec, 0.1)
    sink.model = model
    theta = sink.thetas(obs)
    np.testing.assert_allclose(mu.detach().numpy(), theta[:, : spec.act_dim], atol=2e-6)
    np.testing.assert_allclose(sigma.detach().numpy(), theta[:, spec.act_dim :], rtol=1e-4)


def test_an_actor_behind_vecnormalize_has_no_exact_copy():
    """VecNormalize clips the observations it normalises: no linear fold equals it."""
    spec = check_env_id("Pendulum-v1")
    model = _learner("sac", spec.env_id)
    assert SB3Actor(model, vecnorm=object()).squashed_policy(spec, StateScaler.identity(3)) is None


def _collector_cfg(seed=0, **model):
    """The smoke preset with a SAC collector over 300 steps and route 'collector'."""
    base = make_preset("smoke")
    over = {
        "seed": seed,
        "collect": {"collector": "sac", "rounds": 1, "episodes_per_round": 1, "steps": 300},
        "distill": {"hidden": (256, 256)},
        "model": {**TINY_MODEL, "route": "collector", **model},
        "evaluation": {"modes": ("deterministic",), "primary": "deterministic"},
    }
    return apply_overrides(base, over)


def test_a_search_that_keeps_nothing_deploys_the_collector_itself(tmp_path, monkeypatch):
    """Where the search keeps nothing, the deployed policy is the collector's actor to the bit
    (stage 3 from it on its own labels stops after its first, zero-loss epoch), so it scores
    what the collector's own last policy scored on the same evaluation episodes; the run folder
    reads the squashed policy back, and its ONNX export computes what it computes."""
    keeps_nothing(monkeypatch)
    cfg = _collector_cfg()
    res = run(cfg, tmp_path / "run", progress=False)
    summary = res.summary()
    assert summary["search_runs_kept"] == 0
    own = summary["collector_evaluation"]["deterministic"]["mean"]
    assert summary["evaluation"]["deterministic"]["mean"] == pytest.approx(own, abs=1e-3)
    spec = check_env_id(cfg.env_id, cfg.collect.max_episode_steps)
    start = collector_start(res.stage1.actor_state, spec, cfg)
    _, _, deployed = load_policy(tmp_path / "run")
    assert deployed.squashed
    for a, b in zip(start.state_dict().values(), deployed.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert np.all(res.stage3.loss == 0.0)
    pytest.importorskip("onnxruntime")
    from gaac.io.deploy import export_onnx, onnx_policy

    states = np.random.default_rng(0).normal(size=(16, spec.obs_dim)).astype(np.float32)
    mu, sigma = onnx_policy(export_onnx(tmp_path / "run", tmp_path / "p.onnx"))(states)
    want_mu, want_sigma = deployed(torch.as_tensor(states))
    np.testing.assert_allclose(mu, want_mu.detach().numpy(), atol=1e-5)
    np.testing.assert_allclose(sigma, want_sigma.detach().numpy(), rtol=1e-4, atol=1e-6)


def test_stage_3_deploys_the_kept_policy_as_it_is(smoke):
    """Labels a rounding away from the kept policy's own (rows batched otherwise) would have
    Adam move every weight by its step size; stage 3 deploys the kept policy unchanged, its MSE
    on W_2 every epoch's loss, the bar at its end."""
    spec = check_env_id("MountainCarContinuous-v0", 60)
    cfg = _collector_cfg()
    policy = collector_start(_saved_actor(spec), spec, cfg)
    data = _states(spec)
    theta = policy.params_scaled(torch.as_tensor(data.obs)).detach().numpy()
    w2 = data.with_theta(theta + np.float32(1e-6))
    seen = []
    d = dataclasses.replace(cfg.distill, epochs=7)
    out = distill(w2, spec, StateScaler.identity(2), d, 0, on_epoch=seen.append, init=policy)
    assert seen == [7] and len(out.loss) == 7 and len(set(out.loss.tolist())) == 1
    assert 0 < out.loss[0] < 1e-11
    assert out.policy is not policy  # a copy: the search's result stays its own
    for a, b in zip(policy.state_dict().values(), out.policy.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def _saved_actor(spec):
    """A squashed actor's saved state (as stage 1 saves it) for ``spec``, on the identity."""
    model = _learner("sac", spec.env_id, (256, 256), steps=0)
    policy = SB3Actor(model).squashed_policy(spec, StateScaler.identity(spec.obs_dim))
    return {k: v.numpy() for k, v in policy.state_dict().items()}


def _states(spec):
    from gaac.dataset import Transitions

    n, rng = 300, np.random.default_rng(1)
    obs = rng.uniform(-1, 1, (n, spec.obs_dim)).astype(np.float32)
    return Transitions(
        obs=obs,
        theta=np.zeros((n, 2 * spec.act_dim), np.float32),
        delta=np.zeros(n, np.float32),
        action=np.zeros((n, spec.act_dim), np.float32),
        reward=np.zeros(n, np.float32),
        next_obs=obs,
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        round=np.zeros(n, np.int64),
        episode=np.zeros(n, np.int64),
        step=np.arange(n, dtype=np.int64),
    )


def test_route_collector_is_refused_without_a_squashed_actor_of_the_policys_size(tmp_path):
    """Refused in one line, before any step: a collector without a squashed actor, a deployed
    size that is not the actor's; at stage 2, a stage 1 that holds no actor (a Minari
    dataset's), an actor of another size, an actor holding NaN."""
    with pytest.raises(ConfigError, match=r"collect.collector must be one of sac, crossq, tqc"):
        apply_overrides(make_preset("smoke"), {"model": {**TINY_MODEL, "route": "collector"}})
    with pytest.raises(ConfigError, match=r"distill.hidden=\(8,\) must be the sac actor's"):
        dataclasses.replace(_collector_cfg(), distill=make_preset("smoke").distill)
    spec = check_env_id("MountainCarContinuous-v0", 60)
    with pytest.raises(ConfigError, match=r"needs stage 1's collector actor"):
        collector_start({}, spec, _collector_cfg())
    small = dict(_saved_actor(spec))
    small["net.weights.1"] = small["net.weights.1"][..., :128]
    with pytest.raises(ConfigError, match=r"must be the collector actor's layers \(256, 128\)"):
        collector_start(small, spec, _collector_cfg())
    broken = dict(_saved_actor(spec))
    broken["net.weights.0"] = broken["net.weights.0"] * np.nan
    with pytest.raises(ArtifactError, match=r"'net.weights.0' holds NaN"):
        collector_start(broken, spec, _collector_cfg())


def test_the_copied_actor_returns_what_the_learner_returns_on_real_episodes():
    """On real episodes the copy and SB3's own deterministic acting give the same returns."""
    spec = check_env_id("Pendulum-v1")
    model = _learner("sac", spec.env_id)
    policy = SB3Actor(model).squashed_policy(spec, StateScaler.identity(spec.obs_dim))
    seeds = [11, 12, 13]
    ours, _ = returns_on_seeds(policy, spec, seeds, True, torch.Generator().manual_seed(0), "cpu")
    theirs, _ = returns_on_seeds(SB3Actor(model), spec, seeds, True, None, "cpu")
    np.testing.assert_allclose(ours, theirs, rtol=1e-4)


def test_a_squashed_policys_compacted_rollouts_score_as_each_candidate_alone():
    """The search's fast rollout path applies the squashed policy's ReLU and tanh mean: head-only
    candidates give the returns of the per-candidate path."""
    from gaac.stage2.model.rollouts import _grouped_returns, flat_weights, model_returns
    from gaac.stage2.model.search import gene_index
    from gaac.stage3.distill import new_policy
    from test_model_stage2 import _Goal

    spec = check_env_id("MountainCarContinuous-v0", 60)
    gen = torch.Generator().manual_seed(0)
    policy = new_policy(spec, (8, 8), StateScaler.identity(2), gen, squashed=True).eval()
    base, idx = flat_weights(policy), gene_index(policy, "head")
    flats = base.expand(6, -1).clone()
    flats[:, idx] += 2.0 * torch.randn(6, len(idx), generator=gen)
    starts = torch.rand(5, 2, generator=gen) - 0.5
    noise = torch.randn(120, 5, 1, generator=gen)
    model = _Goal(2, 1, (4,), members=3)
    fast = model_returns(model, policy, flats, starts, noise, 0.3)
    grouped = _grouped_returns(model, policy, flats, starts, noise, 0.3)
    torch.testing.assert_close(fast, grouped, rtol=1e-5, atol=1e-4)
