"""Baselines from stable-baselines3 (SAC, TD3, PPO) and sb3-contrib (TRPO), paper Table II.

Never re-implemented: we build the library's own classes with either the library defaults
(the paper's setting) or the RL Baselines3 Zoo's tuned values (:mod:`gaac.experiments.zoo`),
train them, and evaluate the frozen policy with the same seeded episodes as GAAC
(:func:`gaac.evaluate.evaluate`).

Budget accounting: SAC and TD3 with their defaults (train_freq 1) take exactly the budget's
env steps.  Settings that collect in chunks -- PPO/TRPO rollouts of ``n_steps * n_envs``, the
zoo's SAC ``train_freq: 32`` -- finish the chunk that crosses the budget, so they may use up
to one chunk more (never fewer; the choice that favours the baseline); the table reports the
steps each really used.  A budget smaller than one rollout shrinks ``n_steps`` to fit it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from gaac.envs import EnvSpec, make_env
from gaac.errors import ConfigError
from gaac.experiments.zoo import zoo_hyperparams

ALGOS = ("sac", "td3", "ppo", "trpo")
HP_SETS = ("default", "zoo")
ON_POLICY = ("ppo", "trpo")
CHECKPOINT_EVERY = 5000
"""Env steps between SAC/TD3 checkpoints (about 1.5 minutes of SAC's defaults here)."""


def algo_class(name: str):
    if name == "sac":
        from stable_baselines3 import SAC

        return SAC
    if name == "td3":
        from stable_baselines3 import TD3

        return TD3
    if name == "ppo":
        from stable_baselines3 import PPO

        return PPO
    if name == "trpo":
        from sb3_contrib import TRPO

        return TRPO
    raise ConfigError(f"unknown baseline {name!r}; accepted: {', '.join(ALGOS)}")


def _schedule(value: Any) -> Any:
    """The zoo's 'lin_X' strings are linear schedules from X to 0."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress: progress * start
    return value


def build(
    spec: EnvSpec,
    algo: str,
    hp: str,
    seed: int,
    budget: int,
    wrap: Callable[[gym.Env], gym.Env] | None = None,
    td3_noise: float | None = None,
):
    """The SB3 model (and its VecNormalize, if the hyper-parameters ask for one).

    ``wrap`` wraps each environment (the stage-1 collectors record steps with it);
    ``td3_noise`` gives TD3 Gaussian exploration noise of that std (in SB3's [-1, 1] action
    units) where the hyper-parameters set none.
    """
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
    from stable_baselines3.common.vec_env import VecNormalize

    if hp not in HP_SETS:
        raise ConfigError(f"unknown hyper-parameter set {hp!r}; accepted: {', '.join(HP_SETS)}")
    params: dict[str, Any] = dict(zoo_hyperparams(spec.env_id, algo)) if hp == "zoo" else {}
    n_envs = int(params.pop("n_envs", 1))
    normalize = params.pop("normalize", False)
    params.pop("n_timesteps", None)
    policy = params.pop("policy", "MlpPolicy")
    noise_type = params.pop("noise_type", None)
    noise_std = params.pop("noise_std", None)
    if noise_type is not None:
        mean, sigma = np.zeros(spec.act_dim), float(noise_std) * np.ones(spec.act_dim)
        noise_cls = {
            "normal": NormalActionNoise,
            "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise,
        }
        params["action_noise"] = noise_cls[noise_type](mean, sigma)
    if algo == "td3" and td3_noise is not None and "action_noise" not in params:
        params["action_noise"] = NormalActionNoise(
            np.zeros(spec.act_dim), td3_noise * np.ones(spec.act_dim)
        )
    for key in ("learning_rate", "clip_range"):
        if key in params:
            params[key] = _schedule(params[key])
    if algo in ON_POLICY:
        n_steps = int(params.get("n_steps", 2048))
        if n_steps * n_envs > budget:  # a budget below one rollout: shrink the rollout
            n_steps = max(budget // n_envs, 2)
            params["n_steps"] = n_steps
            params["batch_size"] = min(int(params.get("batch_size", 64)), n_steps * n_envs)

    def env_fn() -> gym.Env:
        env = make_env(spec.env_id, spec.max_episode_steps)
        return wrap(env) if wrap is not None else env

    venv = make_vec_env(env_fn, n_envs=n_envs, seed=seed)
    if normalize:
        kw = normalize if isinstance(normalize, dict) else {}
        venv = VecNormalize(venv, gamma=params.get("gamma", 0.99), **kw)
    model = algo_class(algo)(policy, venv, seed=seed, verbose=0, device="cpu", **params)
    return model, (venv if normalize else None)


class SB3Actor:
    """Adapter: an SB3 model as a :class:`gaac.evaluate.Actor` (frozen, batched states)."""

    def __init__(self, model, vecnorm=None) -> None:
        self.model, self.vecnorm = model, vecnorm

    def act(self, states: torch.Tensor, deterministic: bool, generator=None) -> torch.Tensor:
        obs = states.cpu().numpy()
        if self.vecnorm is not None:
            obs = self.vecnorm.normalize_obs(obs)
        action, _ = self.model.predict(obs, deterministic=deterministic)
        return torch.as_tensor(np.asarray(action, np.float32))


class EpisodeLog:
    """SB3 callback: records every finished training episode; can stop after N episodes."""

    def __init__(self, stop_after: int | None = None) -> None:
        from stable_baselines3.common.callbacks import BaseCallback

        log = self

        class _CB(BaseCallback):
            def _on_step(self) -> bool:
                for info in self.locals.get("infos", []):
                    ep = info.get("episode")
                    if ep is not None:
                        log.returns.append(float(ep["r"]))
                        log.lengths.append(int(ep["l"]))
                return stop_after is None or len(log.returns) < stop_after

        self.returns: list[float] = []
        self.lengths: list[int] = []
        self.callback = _CB()


def train(
    spec: EnvSpec,
    algo: str,
    hp: str,
    seed: int,
    steps: int,
    stop_after_episodes: int | None = None,
    checkpoint: Path | None = None,
    checkpoint_every: int | None = None,
    handoff: Path | None = None,
    warm_start: Path | None = None,
):
    """Train for ``steps`` env steps (or until ``stop_after_episodes`` episodes ended).

    With ``checkpoint`` (a file path), SAC and TD3 save an exact checkpoint there every
    ``checkpoint_every`` env steps (default :data:`CHECKPOINT_EVERY`) and a later call with the
    same arguments continues from it, bit for bit (:mod:`gaac.experiments.sb3_resume`); the
    file is removed when training ends.  ``seconds`` then counts the training time of every
    sitting.

    ``handoff`` (SAC/TD3, with ``checkpoint``): also save the state of the last rollout there,
    so that a longer run of the same algorithm, settings and seed can start from it
    (``warm_start``) instead of retaking these steps: the paper protocol's learning curve
    continues the budget protocol's run (same rollouts, same gradient steps -- the paper run
    would take exactly them), which saves it GAAC's budget of env steps.  A ``warm_start``
    that does not fit (other arguments, or it already holds ``stop_after_episodes`` episodes,
    so this run would have stopped inside it) is ignored and the run starts from step 0.
    """
    from stable_baselines3.common.callbacks import CallbackList

    from gaac.experiments import sb3_resume

    model, vecnorm = build(spec, algo, hp, seed, steps)
    log = EpisodeLog(stop_after_episodes)
    callbacks, ck, prior, left = [log.callback], None, 0.0, steps
    clock = time.perf_counter()
    if checkpoint is not None and sb3_resume.supports(model):
        prefix = {
            "env_id": spec.env_id,
            "max_episode_steps": spec.max_episode_steps,
            "algo": algo,
            "hp": hp,
            "seed": seed,
            "versions": _versions(),
        }
        identity = {**prefix, "steps": steps, "stop_after_episodes": stop_after_episodes}
        # the shared prefix holds only where the length of the run changes nothing before
        # its end: constant learning rates (a schedule reads the progress through the run)
        constant_lr = not callable(model.learning_rate)
        if warm_start is not None and constant_lr:
            sb3_resume.adopt(
                warm_start,
                prefix,
                checkpoint,
                identity,
                lambda st: (
                    int(st.meta["algo"]["num_timesteps"]["value"]) < steps
                    and len(st.meta["extra"]["returns"]) < (stop_after_episodes or 1 << 62)
                ),
            )

        def extra() -> dict[str, Any]:
            secs = prior + time.perf_counter() - clock
            return {"returns": log.returns, "lengths": log.lengths, "seconds": secs}

        every = checkpoint_every or CHECKPOINT_EVERY
        to = (handoff, prefix) if handoff is not None and constant_lr else None
        ck = sb3_resume.Checkpointer(model, checkpoint, identity, every, steps, extra, to)
        if ck.resumed is not None:
            saved = ck.resumed.meta["extra"]
            log.returns, log.lengths = list(saved["returns"]), list(saved["lengths"])
            prior = float(saved["seconds"])
        left = ck.prepare(model)
        callbacks.append(ck.callback)
    model.learn(
        total_timesteps=left,
        callback=CallbackList(callbacks),
        progress_bar=False,
        reset_num_timesteps=ck is None or ck.resumed is None,
    )
    seconds = prior + time.perf_counter() - clock
    if ck is not None:
        ck.finish()
    if vecnorm is not None:
        vecnorm.training = False
    return model, vecnorm, log, seconds


def _versions() -> dict[str, str]:
    import stable_baselines3

    return {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__}
