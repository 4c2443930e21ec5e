"""Tuned hyper-parameters of the RL Baselines3 Zoo, for the paper's two environments.

Source: DLR-RM/rl-baselines3-zoo, hyperparams/{sac,td3,ppo,trpo,ars}.yml (sac/ppo/trpo at commit
208b6fdf3a9aa24de44b2e068c6e5f6a07d97fcc, td3 at c6c209e7d487635f0b835fb916ec4468142b28ff,
ars at 0103d98346593a15bebf2a234a6127efcb2a8ef0: Swimmer-v3, "params closest to the original paper"),
entries MountainCarContinuous-v0 and Swimmer-v4 with the yml's ``mujoco-defaults`` anchors
merged in.  The zoo tunes Swimmer-v4; we use those values on Swimmer-v5.  ``policy_kwargs``
strings of the yml are written here as dicts; 'lin_X' learning rates would be linear schedules.
Keys the zoo sets that are not constructor arguments (n_timesteps, normalize, n_envs, policy,
noise_type, noise_std) are interpreted by :func:`gaac.stage1.sb3.build`.
"""

from __future__ import annotations

from typing import Any

from gaac.errors import ConfigError

ZOO: dict[tuple[str, str], dict[str, Any]] = {
    ("MountainCarContinuous", "sac"): {
        "n_timesteps": 50000,
        "policy": "MlpPolicy",
        "learning_rate": 3e-4,
        "buffer_size": 50000,
        "batch_size": 512,
        "ent_coef": 0.1,
        "train_freq": 32,
        "gradient_steps": 32,
        "gamma": 0.9999,
        "tau": 0.01,
        "learning_starts": 0,
        "use_sde": True,
        "policy_kwargs": {"log_std_init": -3.67, "net_arch": [64, 64]},
    },
    ("MountainCarContinuous", "td3"): {
        "n_timesteps": 300000,
        "policy": "MlpPolicy",
        "noise_type": "ornstein-uhlenbeck",
        "noise_std": 0.5,
        "gradient_steps": 1,
        "train_freq": 1,
        "learning_rate": 1e-3,
        "batch_size": 256,
        "policy_kwargs": {"net_arch": [400, 300]},
    },
    ("MountainCarContinuous", "ppo"): {
        "normalize": True,
        "n_envs": 1,
        "n_timesteps": 20000,
        "policy": "MlpPolicy",
        "batch_size": 256,
        "n_steps": 8,
        "gamma": 0.9999,
        "learning_rate": 7.77e-05,
        "ent_coef": 0.00429,
        "clip_range": 0.1,
        "n_epochs": 10,
        "gae_lambda": 0.9,
        "max_grad_norm": 5,
        "vf_coef": 0.19,
        "use_sde": True,
        "policy_kwargs": {"log_std_init": -3.29, "ortho_init": False},
    },
    ("MountainCarContinuous", "trpo"): {
        "normalize": True,
        "n_envs": 2,
        "n_timesteps": 50000,
        "policy": "MlpPolicy",
        "use_sde": True,
        "sde_sample_freq": 4,
    },
    ("Swimmer", "sac"): {  # the zoo's generic MuJoCo defaults plus gamma (not marked tuned)
        "n_timesteps": 1e6,
        "policy": "MlpPolicy",
        "learning_starts": 10000,
        "gamma": 0.999,
    },
    ("Swimmer", "td3"): {
        "n_timesteps": 1e6,
        "policy": "MlpPolicy",
        "learning_starts": 10000,
        "noise_type": "normal",
        "noise_std": 0.1,
        "train_freq": 1,
        "gradient_steps": 1,
        "learning_rate": 1e-3,
        "batch_size": 256,
        "policy_kwargs": {"net_arch": [400, 300]},
        "gamma": 0.9999,
    },
    ("Swimmer", "ppo"): {
        "normalize": True,
        "n_timesteps": 1e6,
        "policy": "MlpPolicy",
        "gamma": 0.9999,
        "n_envs": 4,
        "n_steps": 1024,
        "batch_size": 256,
        "learning_rate": 6e-4,
        "gae_lambda": 0.98,
    },
    ("Swimmer", "trpo"): {
        "normalize": True,
        "n_envs": 2,
        "n_timesteps": 1e6,
        "policy": "MlpPolicy",
        "batch_size": 128,
        "n_steps": 1024,
        "gamma": 0.9999,
        "gae_lambda": 0.95,
        "sub_sampling_factor": 1,
        "cg_max_steps": 25,
        "cg_damping": 0.1,
        "n_critic_updates": 20,
        "learning_rate": 1e-3,
    },
    ("MountainCarContinuous", "ars"): {
        "normalize": True,
        "n_envs": 4,
        "n_timesteps": 1e6,
        "policy": "LinearPolicy",
        "n_delta": 16,
    },
    ("Swimmer", "ars"): {
        "n_envs": 1,
        "policy": "LinearPolicy",
        "n_timesteps": 2e6,
        "learning_rate": 0.02,
        "delta_std": 0.01,
        "n_delta": 1,
        "n_top": 1,
        "alive_bonus_offset": 0,
    },
}


def zoo_hyperparams(env_id: str, algo: str) -> dict[str, Any]:
    """The zoo's tuned values for ``algo`` on ``env_id`` (any version of the env family)."""
    family = env_id.split("/")[-1].split("-v")[0]
    if (family, algo) not in ZOO:
        have = sorted({f for f, _ in ZOO})
        raise ConfigError(
            f"no zoo hyper-parameters for {algo!r} on {env_id!r}; the table covers "
            f"{', '.join(have)} (use --hp default for other environments)"
        )
    return {k: (dict(v) if isinstance(v, dict) else v) for k, v in ZOO[(family, algo)].items()}
