"""The improved variant's options: each does what its docstring says, and reuse of stage 1."""

import dataclasses

import numpy as np
import pytest
import torch

from gaac import apply_overrides, make_preset, run
from gaac.artifacts import sha256
from gaac.beo import select_episodes
from gaac.config import GAConfig, SelectConfig
from gaac.dataset import Transitions
from gaac.errors import ConfigError
from gaac.ga import evolve, selection_probs, tempered


def episodes_dataset():
    """Three rounds x two episodes; round 1 has two successes, round 2 none."""
    rows = []
    spec = {
        (0, 0): (5, False),
        (0, 1): (3, True),
        (1, 0): (4, True),
        (1, 1): (6, True),
        (2, 0): (7, False),
        (2, 1): (2, False),
    }
    for (r, e), (n, success) in spec.items():
        for t in range(n):
            rows.append(
                (r, e, t, -1.0 + (100.0 if success and t == n - 1 else 0.0), success and t == n - 1)
            )
    n = len(rows)
    arr = np.array(rows, dtype=object)
    z = np.zeros((n, 2), np.float32)
    return Transitions(
        obs=z,
        theta=np.zeros((n, 2), np.float32),
        delta=np.zeros(n, np.float32),
        action=np.zeros((n, 1), np.float32),
        reward=arr[:, 3].astype(np.float32),
        next_obs=z,
        terminated=arr[:, 4].astype(bool),
        truncated=np.zeros(n, bool),
        round=arr[:, 0].astype(np.int64),
        episode=arr[:, 1].astype(np.int64),
        step=arr[:, 2].astype(np.int64),
    )


def test_successful_selection_keeps_only_successes_and_falls_back_to_beo():
    d = episodes_dataset()
    sel = select_episodes(d, SelectConfig(mode="successful"))
    assert list(zip(sel.rounds, sel.episodes, strict=True)) == [(0, 1), (1, 0), (1, 1)]
    assert sel.successes.all()
    failed = episodes_dataset()
    failed = dataclasses.replace(failed, terminated=np.zeros(len(failed), bool))
    fallback = select_episodes(failed, SelectConfig(mode="successful"))
    assert len(fallback.rounds) == 3  # no success anywhere: one best episode per round (BEO)
    top = select_episodes(d, SelectConfig(mode="top-k", top_k=2))
    assert (
        sorted(top.returns.tolist(), reverse=True) == top.returns[np.argsort(-top.returns)].tolist()
    )
    assert len(top.rounds) == 2 and min(top.returns) >= max(
        r for r in [s.ret for s in d.episodes()] if r not in top.returns.tolist()
    )


def test_successful_top_k_never_keeps_a_failure_beside_a_success():
    """Protects mcc-model's D_1 on seeds where fewer than k stage-1 episodes reach the goal:
    top-k then fills D_1 with failed episodes (999 steps each, most of D_1), whose distilled
    policy never reaches the goal."""
    d = episodes_dataset()  # returns: successes 97, 96, 94; failures -5, -7, -2
    mixed = select_episodes(d, SelectConfig(mode="top-k-successful", top_k=5))
    assert list(zip(mixed.rounds, mixed.episodes, strict=True)) == [(0, 1), (1, 0), (1, 1)]
    assert mixed.successes.all()
    assert len(select_episodes(d, SelectConfig(mode="top-k", top_k=5)).rounds) == 5
    # where the top k all succeeded, D_1 is top-k's, row for row
    for k in (1, 2, 3):
        a = select_episodes(d, SelectConfig(mode="top-k-successful", top_k=k))
        b = select_episodes(d, SelectConfig(mode="top-k", top_k=k))
        assert np.array_equal(a.mask, b.mask) and np.array_equal(a.returns, b.returns)
    # no success anywhere: top-k's highest returns, failures and all
    failed = dataclasses.replace(d, terminated=np.zeros(len(d), bool))
    none = select_episodes(failed, SelectConfig(mode="top-k-successful", top_k=2))
    top = select_episodes(failed, SelectConfig(mode="top-k", top_k=2))
    assert np.array_equal(none.mask, top.mask) and len(none.rounds) == 2


def test_returns_to_go_sum_the_rest_of_each_episode():
    d = episodes_dataset()
    g = d.returns_to_go(1.0)
    first = (d.round == 0) & (d.episode == 1)
    np.testing.assert_allclose(g[first], [97.0, 98.0, 99.0])  # rewards -1, -1, 99
    g9 = d.returns_to_go(0.5)
    np.testing.assert_allclose(g9[first], [-1 - 0.5 + 0.25 * 99, -1 + 0.5 * 99, 99.0])


def test_local_box_keeps_every_candidate_near_its_own_theta():
    theta = torch.rand(6, 3, generator=torch.Generator().manual_seed(0)) * 4 - 2
    lo, hi = (
        torch.maximum(theta - 0.1, torch.full((3,), -2.0)),
        torch.minimum(theta + 0.1, torch.full((3,), 2.0)),
    )
    fitness = lambda s, t: -(t**2).sum(-1)  # noqa: E731
    res = evolve(
        torch.zeros(6, 1),
        theta,
        fitness,
        lo,
        hi,
        GAConfig(population=10, parents=4, generations=5, temperature=1.0),
        torch.Generator().manual_seed(1),
    )
    assert ((res.theta >= lo - 1e-6) & (res.theta <= hi + 1e-6)).all()
    assert (res.theta - theta).abs().max() <= 0.1 + 1e-6


def test_temperature_makes_selection_independent_of_fitness_units():
    f = torch.tensor([[0.0, 0.001, 0.002, 0.003]])
    assert torch.allclose(
        selection_probs(tempered(f, 1.0)), selection_probs(tempered(f * 1e4, 1.0))
    )
    assert selection_probs(tempered(f, 0.1))[0, -1] > selection_probs(tempered(f, 1.0))[0, -1]


def test_bad_option_values_are_refused():
    with pytest.raises(ConfigError, match="SelectConfig.mode='best'"):
        SelectConfig(mode="best")
    with pytest.raises(ConfigError, match="temperature=0"):
        GAConfig(temperature=0)
    with pytest.raises(ConfigError, match="target_gamma=0"):
        apply_overrides(make_preset("smoke"), {"fitness": {"target_gamma": 0}})


def test_variant_reuses_stage1_and_no_ga_keeps_w1(tmp_path):
    base = tmp_path / "base"
    first = run(make_preset("smoke"), out_dir=base, progress=False)
    cfg = apply_overrides(
        make_preset("smoke"),
        {
            "select": {"mode": "successful"},
            "ga": {"enabled": False},
            "fitness": {"target": "return", "data": "all", "standardise_target": True},
            "evaluation": {"modes": ["stochastic", "shrunk", "deterministic"]},
        },
    )
    other = tmp_path / "v"
    res = run(cfg, out_dir=other, progress=False, stage1_from=base)
    assert sha256(other / "stage1_dataset.safetensors") == sha256(
        base / "stage1_dataset.safetensors"
    )
    assert res.stage1.env_steps == first.stage1.env_steps
    d1 = res.stage1.data.select(res.beo.mask)
    np.testing.assert_array_equal(res.stage2.w2.theta, d1.theta)  # GA off: W_2 = W_1
    assert set(res.evaluation) == {"stochastic", "shrunk", "deterministic"}
    assert res.evaluation["shrunk"].mode == "shrunk"
    changed = dataclasses.replace(make_preset("smoke"), seed=9)
    with pytest.raises(ConfigError, match="cannot be reused: seed is 0 there, 9 here"):
        run(changed, out_dir=tmp_path / "w", progress=False, stage1_from=base)
    assert not (tmp_path / "w").exists()  # refused before anything was written
    other = apply_overrides(make_preset("smoke"), {"collect": {"actor_lr": 0.5, "rounds": 3}})
    with pytest.raises(
        ConfigError, match=r"collect.rounds is 2 there, 3 here; collect.actor_lr"
    ) as e:
        run(other, out_dir=tmp_path / "w", progress=False, stage1_from=base)
    assert "critic_hidden" not in str(e.value)  # only the fields that differ are named


def test_energy_objective_makes_mu_cheaper_within_the_model_margin():
    from gaac.fitness import FitnessModel
    from gaac.optimise import optimise_dataset

    d = episodes_dataset()
    rng = np.random.default_rng(0)
    theta = np.stack([rng.uniform(-1, 1, len(d)), rng.uniform(0.2, 0.8, len(d))], 1)
    d = d.with_theta(theta.astype(np.float32))
    model = FitnessModel(2, 2, (4,))
    with torch.no_grad():  # a model that likes |mu| >= 0.3: the GA must not go below it
        model.forward = lambda s, t: -torch.relu(0.3 - t[:, 0].abs())
    cfg = GAConfig(
        objective="energy",
        genes="mu",
        box="local",
        local_radius=0.5,
        margin=0.0,
        eta=1.0,
        temperature=1.0,
    )
    res = optimise_dataset(d, model, cfg, 0, act_bounds=(np.array([-1.0]), np.array([1.0])))
    new, old = res.w2.theta, d.theta
    np.testing.assert_array_equal(new[:, 1], old[:, 1])  # sigma pinned
    assert (np.abs(new[:, 0]) <= np.abs(old[:, 0]) + 1e-6).all()  # never more energy
    violation = np.maximum(0.3 - np.abs(new[:, 0]), 0) - np.maximum(0.3 - np.abs(old[:, 0]), 0)
    assert (violation <= 1.0 / cfg.penalty + 1e-6).all()
    assert res.improved.any()


def test_support_box_spans_the_neighbours_theta_and_the_samples_own():
    from gaac.optimise import support_box

    # support: states on a line; theta = [mu, sigma] with mu = 0.1 * position
    n = 50
    obs = np.stack([np.linspace(0, 4.9, n), np.zeros(n)], 1).astype(np.float32)
    theta = np.stack([0.1 * obs[:, 0], np.full(n, 0.5)], 1).astype(np.float32)
    base = episodes_dataset()
    support = dataclasses.replace(
        base.select(np.zeros(len(base), bool)),
        **{f: np.zeros((n, *getattr(base, f).shape[1:]), getattr(base, f).dtype)
           for f in ("delta", "action", "reward", "terminated", "truncated", "round", "episode", "step")},
        obs=obs, next_obs=obs, theta=theta,
    )  # fmt: skip
    states = np.array([[2.0, 0.0], [0.0, 0.0]], np.float32)
    own = np.array([[0.9, 0.5], [0.0, 0.1]], np.float32)
    lo, hi = support_box(states, own, support, k=5)
    # the 5 nearest states to 2.0 are 1.8 ... 2.2: mu in [0.18, 0.22]; own mu 0.9 widens hi
    np.testing.assert_allclose(lo[0], [0.18, 0.5], atol=1e-6)
    np.testing.assert_allclose(hi[0], [0.9, 0.5], atol=1e-6)
    # near 0.0: states 0.0 ... 0.4; own sigma 0.1 widens lo
    np.testing.assert_allclose(lo[1], [0.0, 0.1], atol=1e-6)
    np.testing.assert_allclose(hi[1], [0.04, 0.5], atol=1e-6)
