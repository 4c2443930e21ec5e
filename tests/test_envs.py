"""Environment ids are validated before any work; the scaler standardises states."""

import numpy as np
import pytest

from gaac.envs import check_env_id, fit_scaler
from gaac.errors import ConfigError
from gaac.streams import EVAL_SEED_BASE, derive_seed, eval_seed


def test_unknown_env_is_refused_with_a_suggestion():
    with pytest.raises(ConfigError, match="did you mean 'MountainCarContinuous-v0'"):
        check_env_id("MountainCarContinous-v0")


def test_discrete_action_env_is_refused():
    with pytest.raises(ConfigError, match="Discrete action space"):
        check_env_id("CartPole-v1")


def test_box_env_spec():
    spec = check_env_id("Pendulum-v1")
    assert (spec.obs_dim, spec.act_dim, spec.max_episode_steps) == (3, 1, 200)
    assert not spec.has_success and spec.goal_return is None
    mcc = check_env_id("MountainCarContinuous-v0")
    assert mcc.has_success and mcc.goal_return == 0.0
    assert check_env_id("Swimmer-v5").goal_return is None


def test_scaler_standardises_the_random_rollout(mcc_spec):
    scaler, steps = fit_scaler(mcc_spec, 500, 0)
    assert steps == 500
    assert np.all(scaler.std > 0)
    again, _ = fit_scaler(mcc_spec, 500, 0)  # seeded: the same rollout, the same scaler
    np.testing.assert_array_equal(again.mean, scaler.mean)
    np.testing.assert_array_equal(again.std, scaler.std)


def test_eval_seeds_never_meet_training_seeds():
    assert all(derive_seed(s, 1, r) < EVAL_SEED_BASE for s in range(5) for r in range(5))
    assert eval_seed(0, 0) >= EVAL_SEED_BASE


class _ImageEnv:
    """A Box-action env whose observations are images: refused by gaac."""

    def __new__(cls, **kwargs):
        import gymnasium as gym

        class Env(gym.Env):
            observation_space = gym.spaces.Box(0, 255, (8, 8, 3), np.uint8)
            action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

            def reset(self, *, seed=None, options=None):
                return np.zeros((8, 8, 3), np.uint8), {}

            def step(self, action):
                return np.zeros((8, 8, 3), np.uint8), 0.0, False, False, {}

        return Env()


def test_image_observation_env_is_refused():
    import gymnasium as gym

    gym.register("GaacTest/Image-v0", entry_point=_ImageEnv, max_episode_steps=10)
    with pytest.raises(ConfigError, match="has image observations"):
        check_env_id("GaacTest/Image-v0")
