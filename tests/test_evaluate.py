"""Evaluation (gaac.evaluate): episodes side by side, only the running ones stepped, give what
a Gymnasium vector env over the same seeds gives; recorded states and positions match."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from gaac import streams
from gaac.envs import check_env_id as env_spec
from gaac.evaluate import RandomActor, evaluate


class _Linear:
    """A fixed feedback policy with Gaussian noise (its draws from the caller's generator)."""

    def __init__(self, S: int, A: int) -> None:
        self.w = torch.linspace(-1.0, 1.0, S * A).reshape(S, A)

    def act(self, states, deterministic, generator=None):
        mu = torch.tanh(states @ self.w)
        if deterministic:
            return mu
        return mu + 0.3 * torch.randn(mu.shape, generator=generator)


class _Pump(_Linear):
    """MountainCar's energy pump (push along the velocity): episodes end at different steps."""

    def act(self, states, deterministic, generator=None):
        v = states[:, 1:2]
        a = torch.where(v >= 0, 1.0, -1.0)
        return a if deterministic else a + 0.3 * torch.randn(a.shape, generator=generator)


def _policy(spec):
    cls = _Pump if spec.env_id.startswith("Mountain") else _Linear
    return cls(spec.obs_dim, spec.act_dim)


def _vector_env_returns(policy, spec, seeds, deterministic, gen):
    """The reference: a SyncVectorEnv stepping every episode until all have ended."""
    venv = gym.vector.SyncVectorEnv([spec.make for _ in seeds])
    obs, _ = venv.reset(seed=seeds)
    ret, length = np.zeros(len(seeds)), np.zeros(len(seeds), np.int64)
    running = np.ones(len(seeds), bool)
    while running.any():
        a = policy.act(torch.as_tensor(obs, dtype=torch.float32), deterministic, gen)
        obs, r, term, trunc, _ = venv.step(a.numpy())
        ret += np.where(running, r, 0.0)
        length += running
        running &= ~(term | trunc)
    return ret, length


@pytest.mark.parametrize("deterministic", [True, False])
@pytest.mark.parametrize("env_id", ["MountainCarContinuous-v0", "Pendulum-v1"])
def test_episodes_equal_a_vector_envs_to_the_bit(env_id, deterministic):
    spec = env_spec(env_id, 300 if env_id.startswith("Mountain") else None)
    policy = _policy(spec)
    got = evaluate(policy, spec, 6, seed=4, deterministic=deterministic)
    if env_id.startswith("Mountain"):  # the goal reached at different steps: some stop early
        assert len(set(got.lengths.tolist())) > 1 and got.lengths.max() < 300
    seeds = [streams.eval_seed(4, i) for i in range(6)]
    gen = streams.EVAL_ACTIONS.torch(4, deterministic=int(deterministic))
    ret, length = _vector_env_returns(policy, spec, seeds, deterministic, gen)
    assert got.returns.tolist() == ret.tolist() and got.lengths.tolist() == length.tolist()


def test_random_actor_episodes_equal_a_vector_envs():
    spec = env_spec("MountainCarContinuous-v0", 50)
    got = evaluate(RandomActor(spec, 0), spec, 4, seed=1, deterministic=False)
    seeds = [streams.eval_seed(1, i) for i in range(4)]
    ret, length = _vector_env_returns(RandomActor(spec, 0), spec, seeds, False, None)
    assert got.returns.tolist() == ret.tolist() and got.lengths.tolist() == length.tolist()


def test_recorded_states_follow_each_episode_and_positions_come_from_the_env():
    spec = env_spec("MountainCarContinuous-v0", 300)
    policy = _policy(spec)
    res = evaluate(policy, spec, 3, seed=2, deterministic=True, record=True)
    assert len(set(res.lengths.tolist())) > 1
    assert res.positions is None  # MountainCar's info has no x-y position
    for i, states in enumerate(res.trajectories):
        env = spec.make()
        obs, _ = env.reset(seed=streams.eval_seed(2, i))
        assert len(states) == res.lengths[i]
        np.testing.assert_array_equal(states[0], obs.astype(np.float32))
        a = policy.act(torch.as_tensor(obs[None], dtype=torch.float32), True)[0].numpy()
        np.testing.assert_array_equal(states[1], env.step(a)[0].astype(np.float32))


def test_a_mujoco_episodes_positions_are_recorded_per_step():
    pytest.importorskip("mujoco")
    spec = env_spec("Swimmer-v5", 12)
    policy = _Linear(spec.obs_dim, spec.act_dim)
    res = evaluate(policy, spec, 2, seed=0, deterministic=True, record=True)
    assert [p.shape for p in res.positions] == [(12, 2), (12, 2)]
    env = spec.make()
    obs, _ = env.reset(seed=streams.eval_seed(0, 0))
    a = policy.act(torch.as_tensor(obs[None], dtype=torch.float32), True)[0].numpy()
    info = env.step(a)[4]
    assert res.positions[0][0].tolist() == pytest.approx([info["x_position"], info["y_position"]])
