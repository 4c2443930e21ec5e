"""Stage 1: the batched learner equals independent rounds; D_o and BEO are what SPEC says."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from gaac import streams
from gaac.envs import StateScaler, check_env_id, fit_scaler
from gaac.presets import make_preset
from gaac.stage1.beo import best_episode_only
from gaac.stage1.collect import collect


@pytest.fixture(scope="module")
def setup():
    cfg = make_preset("mcc-paper")
    ccfg = dataclasses.replace(
        cfg.collect, rounds=3, episodes_per_round=2, max_episode_steps=80, actor_lr=1e-3
    )
    spec = check_env_id(cfg.env_id, 80)
    scaler = fit_scaler(spec, 300, 0)[0]
    return ccfg, spec, scaler


def test_batched_rounds_equal_rounds_run_alone(setup):
    ccfg, spec, scaler = setup
    batched = collect(spec, ccfg, scaler, seed=7)
    for r in range(ccfg.rounds):
        alone = collect(spec, ccfg, scaler, seed=7, round_ids=[r])
        rows = batched.data.round == r
        assert rows.sum() == len(alone.data)
        # batched and single matmuls round differently (~1e-7), and 160 steps of learning
        # amplify that a little: equal up to round-off, not bit for bit
        close = dict(rtol=1e-2, atol=2e-3)
        np.testing.assert_allclose(batched.data.obs[rows], alone.data.obs, **close)
        np.testing.assert_allclose(batched.data.theta[rows], alone.data.theta, **close)
        np.testing.assert_allclose(batched.data.delta[rows], alone.data.delta, **close)
        np.testing.assert_allclose(batched.returns[r], alone.returns[0], **close)
        for name, w in batched.actor_state.items():
            np.testing.assert_allclose(w[r], alone.actor_state[name][0], **close)


def test_dataset_has_every_field_and_consistent_episodes(setup):
    ccfg, spec, scaler = setup
    res = collect(spec, ccfg, scaler, seed=1)
    d = res.data
    assert res.env_steps == len(d) == res.lengths.sum()
    assert d.theta.shape[1] == 2 * spec.act_dim and np.all(d.theta[:, 1] > 0)  # sigma > 0
    assert set(np.unique(d.round)) == {0, 1, 2} and set(np.unique(d.episode)) == {0, 1}
    for s in d.episodes():
        assert np.isclose(s.ret, res.returns[s.round, s.episode], atol=1e-3)
        assert s.length == res.lengths[s.round, s.episode]
    # the next state of step t is the state of step t+1 within an episode
    same = (d.round[1:] == d.round[:-1]) & (d.episode[1:] == d.episode[:-1])
    np.testing.assert_array_equal(d.next_obs[:-1][same], d.obs[1:][same])
    ends = d.terminated | d.truncated
    assert ends.sum() == ccfg.rounds * ccfg.episodes_per_round


def test_same_seed_same_data_and_different_seed_differs(setup):
    ccfg, spec, scaler = setup
    a, b, c = (collect(spec, ccfg, scaler, seed=s) for s in (3, 3, 4))
    np.testing.assert_array_equal(a.data.theta, b.data.theta)
    np.testing.assert_array_equal(a.data.delta, b.data.delta)
    assert a.data.theta.shape != c.data.theta.shape or not np.array_equal(
        a.data.theta, c.data.theta
    )


def test_beo_keeps_the_highest_return_episode_of_each_round(setup):
    ccfg, spec, scaler = setup
    res = collect(spec, ccfg, scaler, seed=2)
    beo = best_episode_only(res.data)
    assert list(beo.rounds) == [0, 1, 2]
    for r, e in zip(beo.rounds, beo.episodes, strict=True):
        assert e == int(np.argmax(res.returns[r]))
    kept = res.data.select(beo.mask)
    assert len(kept) == sum(
        res.lengths[r, e] for r, e in zip(beo.rounds, beo.episodes, strict=True)
    )


class _NaNOnEvenSeed(gym.Wrapper):
    """MountainCar whose observations turn NaN after 5 steps when reset with an even seed."""

    def reset(self, *, seed=None, options=None):
        self.poison = seed is not None and seed % 2 == 0
        self.t = 0
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        obs, r, te, tr, info = self.env.step(action)
        self.t += 1
        if self.poison and self.t >= 5:
            obs = np.full_like(obs, np.nan)
        return obs, r, te, tr, info


gym.register(
    "GaacTest/NaNCar-v0",
    entry_point=lambda **kw: _NaNOnEvenSeed(
        gym.make("MountainCarContinuous-v0", disable_env_checker=True).unwrapped
    ),
    max_episode_steps=40,
)


def test_numeric_fault_stops_only_that_round_and_keeps_the_others():
    spec = check_env_id("GaacTest/NaNCar-v0")
    cfg = dataclasses.replace(
        make_preset("smoke").collect, rounds=6, episodes_per_round=1, max_episode_steps=None
    )
    seed = 0
    poisoned = {
        r for r in range(6) if streams.EPISODE_RESET.seed(seed, round=r, episode=0) % 2 == 0
    }
    assert 0 < len(poisoned) < 6, "pick a seed with both kinds of round"
    res = collect(spec, cfg, StateScaler.identity(spec.obs_dim), seed)
    assert set(res.failed_rounds) == poisoned
    assert "non-finite value" in next(iter(res.failed_rounds.values()))
    assert set(np.unique(res.data.round)) == set(range(6)) - poisoned
    assert np.isfinite(res.data.obs).all() and np.isfinite(res.data.delta).all()
