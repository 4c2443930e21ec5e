"""The H-step form of stage 2's model fitness: its value's targets and fit, the horizon chosen
from the model's errors, and the discounted tail every rollout path adds the same way."""

import numpy as np
import pytest
import torch

from gaac import apply_overrides, make_preset, run
from gaac.dataset import Transitions
from gaac.stage2.model.dynamics import DynamicsModel
from gaac.stage2.model.rollouts import (
    Draws,
    _grouped_returns,
    flat_weights,
    gene_index,
    returns_of,
)
from gaac.stage2.model.value import (
    GAMMA,
    HORIZONS,
    LAMBDA,
    StateValue,
    Tail,
    choose_horizon,
    fit_value,
    lambda_returns,
)


def transitions(obs, reward, terminated, truncated, episode) -> Transitions:
    """D_o of one state dimension and one action from per-row lists."""
    n = len(reward)
    obs = np.asarray(obs, np.float32).reshape(n, 1)
    ep = np.asarray(episode, np.int64)
    step = np.concatenate([np.arange((ep == e).sum()) for e in np.unique(ep)])
    return Transitions(
        obs=obs, theta=np.zeros((n, 2), np.float32), delta=np.zeros(n, np.float32),
        action=np.zeros((n, 1), np.float32), reward=np.asarray(reward, np.float32),
        next_obs=obs + 1.0, terminated=np.asarray(terminated, bool),
        truncated=np.asarray(truncated, bool), round=np.zeros(n, np.int64), episode=ep,
        step=step,
    )  # fmt: skip


def test_lambda_returns_bootstrap_where_an_episode_is_cut_never_where_it_ends():
    """An episode the task ended adds nothing past its last step; one cut by the time limit
    (or by the end of D_o) adds gamma V(s') there; inside an episode the trace mixes the next
    value and the next return."""
    d = transitions([0, 1, 2, 3, 4], [1, 2, 3, 4, 5], [0, 0, 1, 0, 0], [0, 0, 0, 0, 1],
                    [0, 0, 0, 1, 1])  # fmt: skip
    v_next = np.array([10.0, 20.0, 30.0, 40.0, 50.0], np.float32)
    g = lambda_returns(d, v_next)
    g2 = 3.0  # terminated: no bootstrap
    g1 = 2 + GAMMA * ((1 - LAMBDA) * 20.0 + LAMBDA * g2)  # row t's V(s'): v_next[t]
    g0 = 1 + GAMMA * ((1 - LAMBDA) * 10.0 + LAMBDA * g1)
    g4 = 5 + GAMMA * 50.0  # cut: bootstraps on V(s') alone
    g3 = 4 + GAMMA * ((1 - LAMBDA) * 40.0 + LAMBDA * g4)
    np.testing.assert_allclose(g, [g0, g1, g2, g3, g4], rtol=1e-6)


def test_the_value_fits_its_targets():
    """Episodes of one step that the task ends: the value is the reward itself, a smooth
    function of the state, and the fit finds it (it leaves little of the targets' variance)."""
    s = np.linspace(-2, 2, 800)
    d = transitions(s, np.sin(2 * s), np.ones(800), np.zeros(800), np.arange(800))
    value, loss = fit_value(d, seed=0)
    with torch.no_grad():
        got = value(torch.as_tensor(s, dtype=torch.float32)[:, None]).numpy()
    assert loss < 0.02
    assert float(np.sqrt(np.mean((got - np.sin(2 * s)) ** 2))) < 0.1


def test_the_horizon_is_the_longest_whose_error_is_within_the_threshold():
    errors = {1: 0.05, 10: 0.3, 50: 0.9, 100: float("nan"), 200: 0.2}
    assert choose_horizon(errors, 0.5, 1000) == 200  # a later horizon within it counts
    assert choose_horizon(errors, 0.5, 100) == 10  # never past the task's time limit
    assert choose_horizon(errors, 0.01, 1000) == 1  # none within: the shortest
    assert choose_horizon({5: 2.0}, 0.5, 3) == 3


class _Constant(DynamicsModel):
    """Every step pays 1; past x = 0.5 the episode ends (p exactly 1)."""

    def step(self, s, a):
        nxt = s + torch.tensor([0.01, 0.0]) + 0.0 * a
        p = (nxt[..., 0] > 0.5).float()
        return nxt, torch.ones_like(p), p


def constant_value(c: float) -> StateValue:
    v = StateValue(2)
    with torch.no_grad():
        for w in (*v.net.weights, *v.net.biases):
            w.zero_()
        v.v_mean.fill_(c)
    return v


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    cfg = apply_overrides(make_preset("smoke"), {"model": {"route": "policy"}})
    cfg = apply_overrides(cfg, {"model": {"ensemble": {"max_epochs": 2}}})
    return run(cfg, out_dir=tmp_path_factory.mktemp("h") / "run", progress=False).policy


def test_a_tail_adds_the_discounted_value_of_a_rollout_that_lives_to_the_horizon(policy):
    """sum_{t<H} gamma^t + gamma^H V where the rollout is alive at H, the discounted sum alone
    where it ended; the batched head-only path and each candidate's own network agree."""
    model = _Constant(2, 1, (4,), members=2)
    gen = torch.Generator().manual_seed(0)
    base = flat_weights(policy)
    flats = base.expand(3, -1).clone()
    idx = gene_index(policy, "head")
    flats[:, idx] += torch.randn(3, len(idx), generator=gen)
    H, c = 20, 7.0
    starts = torch.tensor([[0.0, 0.0], [0.45, 0.0]])  # the second ends at its 6th step
    noise = torch.randn(H, 2, 1, generator=gen)
    tail = Tail(constant_value(c))
    fast = returns_of(model, policy, flats, [Draws(starts, noise, 0.1)], tail=tail)[0]
    grouped = _grouped_returns(model, policy, flats, starts, noise, 0.1, tail=tail)
    disc = GAMMA ** np.arange(H)
    lives = disc.sum() + GAMMA**H * c
    ends = disc[:6].sum()
    want = torch.tensor([lives, ends], dtype=torch.float32).expand(3, 2, 2)
    torch.testing.assert_close(fast, want, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(grouped, want, rtol=1e-5, atol=1e-4)
    plain = returns_of(model, policy, flats, [Draws(starts, noise, 0.1)])[0]
    assert plain[..., 0].eq(H).all()  # no tail: the undiscounted sum, as before


def test_a_run_with_the_h_step_fitness_says_which_horizon_it_chose(tmp_path):
    """The run's model metrics name the horizon (one of HORIZONS, within the time limit), the
    held-out error of each, and the value's fit; the search ran on it."""
    cfg = apply_overrides(
        make_preset("smoke"),
        {"model": {"route": "policy", "ensemble": {"max_epochs": 4},
                   "search": {"horizon_error": 0.5, "starts": 4, "validation_starts": 4}}},
    )  # fmt: skip
    res = run(cfg, out_dir=tmp_path / "run", progress=False)
    h = res.summary()["model"]["h_step"]
    assert h["horizon"] in HORIZONS and h["horizon"] <= res.spec.max_episode_steps
    assert set(h["errors"]) == {str(x) for x in HORIZONS}
    assert h["gamma"] == GAMMA and np.isfinite(h["value_unexplained"])
    assert res.summary()["search_runs"] >= 1
