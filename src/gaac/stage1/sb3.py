"""The stable-baselines3 adapter: what the stage-1 collectors and the baselines both use.

Never re-implemented: :func:`build` makes the library's own classes (stable-baselines3's SAC,
TD3, PPO and sb3-contrib's TRPO, CrossQ, TQC and, as a baseline, ARS) with the library defaults
(the paper's setting), the RL Baselines3 Zoo's tuned values (:mod:`gaac.stage1.zoo`), the zoo's
values with VecNormalize's reward statistics at its own default gamma 0.99 (``zoo-norm99``: the
zoo passes the algorithm's gamma 0.9999, which on Swimmer at 60k steps is the weaker setting),
or the defaults with 256x256 critics (``default-256``, off-policy learners only);
:class:`SB3Actor` puts a trained model behind :class:`gaac.evaluate.Actor`, so it is
evaluated on the same seeded episodes as GAAC; :class:`EpisodeLog` records (and can stop
after) the training episodes.

Users: :mod:`gaac.stage1.sb3_collect` and :mod:`gaac.stage1.ars` (SB3 learners and ARS as
GAAC's stage 1) and :mod:`gaac.experiments.baselines` (the paper's Table II baselines, with
their checkpoints).  This module is part of the core: it never imports :mod:`gaac.experiments`.
"""

from __future__ import annotations

import typing
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from gaac.config import ACTOR_WIDTH, OFF_POLICY, HpSet, SB3Algo
from gaac.envs import EnvSpec, StateScaler
from gaac.errors import ConfigError
from gaac.nets import GaussianPolicy
from gaac.stage1.zoo import zoo_hyperparams

ALGOS: tuple[str, ...] = typing.get_args(SB3Algo)
"""The SB3 learners, in the config's order (sac, td3, ppo, trpo, crossq, tqc)."""
BASELINE_ALGOS: tuple[str, ...] = (*ALGOS, "ars")
"""The baselines: the SB3 learners and sb3-contrib's ARS (a stage-1 collector of its own,
gaac.stage1.ars, configured by collect.ars)."""
HP_SETS: tuple[str, ...] = typing.get_args(HpSet)
ON_POLICY: tuple[str, ...] = ("ppo", "trpo")
"""The learners that collect in rollouts of ``n_steps * n_envs`` (the others step by step)."""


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
    if name == "crossq":
        from sb3_contrib import CrossQ

        return CrossQ
    if name == "tqc":
        from sb3_contrib import TQC

        return TQC
    if name == "ars":
        return _baseline_ars()
    raise ConfigError(f"unknown baseline {name!r}; accepted: {', '.join(BASELINE_ALGOS)}")


class StopTraining(Exception):
    """Raised by the ARS baseline when its callback asks to stop (ARS itself ignores that)."""


def _baseline_ars():
    """sb3-contrib's ARS, with one change in how it calls callbacks: SB3 callbacks see the
    evaluation step's locals (so :class:`EpisodeLog` records ARS's episodes, one per perturbed
    candidate) and a callback returning False stops training (:class:`StopTraining`)."""
    from sb3_contrib import ARS

    class BaselineARS(ARS):
        def _trigger_callback(self, _locals, _globals, callback, n_envs) -> None:
            self.num_timesteps += n_envs
            callback.update_locals(_locals)
            if callback.on_step() is False:
                raise StopTraining

    return BaselineARS


def _schedule(value: Any) -> Any:
    """The zoo's 'lin_X' strings are linear schedules from X to 0."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress: progress * start
    return value


def check_hp(env_id: str, algo: str, hp: str) -> None:
    """Refuse a hyper-parameter set that ``algo`` cannot take on ``env_id`` (before any work):
    an unknown one, the zoo's where its table has no entry, 'default-256' for a learner
    without critics of its own."""
    if hp not in HP_SETS:
        raise ConfigError(f"unknown hyper-parameter set {hp!r}; accepted: {', '.join(HP_SETS)}")
    if hp in ("zoo", "zoo-norm99"):
        zoo_hyperparams(env_id, algo)  # raises, naming the table's environments
    if hp == "default-256" and algo not in OFF_POLICY:
        raise ConfigError(
            f"hyper-parameter set 'default-256' is for the off-policy learners "
            f"({', '.join(OFF_POLICY)}), not {algo!r}: use 'default'"
        )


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
    from stable_baselines3.common.vec_env import VecNormalize

    check_hp(spec.env_id, algo, hp)
    zoo = hp in ("zoo", "zoo-norm99")
    params: dict[str, Any] = dict(zoo_hyperparams(spec.env_id, algo)) if zoo else {}
    if hp == "default-256":
        params["policy_kwargs"] = {"net_arch": {"pi": list(ACTOR_WIDTH[algo]), "qf": [256, 256]}}
    n_envs = int(params.pop("n_envs", 1))
    if algo == "ars":
        # the zoo's n_envs only spreads ARS's candidates over worker processes (AsyncEval);
        # evaluated one after another on one env, every candidate still gets its own episode
        n_envs = 1
    normalize = params.pop("normalize", False)
    params.pop("n_timesteps", None)
    policy = params.pop("policy", "LinearPolicy" if algo == "ars" else "MlpPolicy")
    _set_noise(params, spec.act_dim, algo, td3_noise)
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
        env = spec.make()
        return wrap(env) if wrap is not None else env

    venv = make_vec_env(env_fn, n_envs=n_envs, seed=seed)
    if normalize:
        kw = normalize if isinstance(normalize, dict) else {}
        # the zoo gives VecNormalize the algorithm's gamma; zoo-norm99 keeps VecNormalize's own
        gamma = 0.99 if hp == "zoo-norm99" else params.get("gamma", 0.99)
        venv = VecNormalize(venv, gamma=gamma, **kw)
    model = algo_class(algo)(policy, venv, seed=seed, verbose=0, device="cpu", **params)
    return model, (venv if normalize else None)


def _set_noise(params: dict[str, Any], act_dim: int, algo: str, td3_noise: float | None) -> None:
    """The zoo's exploration noise (``noise_type``, ``noise_std``) as SB3's ``action_noise``
    in ``params``; TD3 without one gets Gaussian noise of std ``td3_noise``, where given."""
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    noise_type = params.pop("noise_type", None)
    noise_std = params.pop("noise_std", None)
    if noise_type is not None:
        mean, sigma = np.zeros(act_dim), float(noise_std) * np.ones(act_dim)
        noise_cls = {
            "normal": NormalActionNoise,
            "ornstein-uhlenbeck": OrnsteinUhlenbeckActionNoise,
        }
        params["action_noise"] = noise_cls[noise_type](mean, sigma)
    if algo == "td3" and td3_noise is not None and "action_noise" not in params:
        params["action_noise"] = NormalActionNoise(np.zeros(act_dim), td3_noise * np.ones(act_dim))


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

    def squashed_policy(self, spec: EnvSpec, scaler: StateScaler) -> GaussianPolicy | None:
        """The model's actor as a squashed :class:`GaussianPolicy` on ``scaler``'s inputs,
        equal to its deterministic action to float rounding (batch renormalisation's running
        statistics and the scaler folded into the linear layers); None where it has no such
        form (not a squashed learner, observations normalised by VecNormalize's clip)."""
        actor = getattr(self.model, "actor", None)
        if self.vecnorm is not None or not hasattr(actor, "latent_pi"):
            return None
        # the affine map (x -> a x + c) that feeds the next linear layer: first the scaler's inverse
        a = torch.as_tensor(scaler.std, dtype=torch.float64)
        c = torch.as_tensor(scaler.mean, dtype=torch.float64)
        layers: list[tuple[torch.Tensor, torch.Tensor]] = []
        expect_linear = True
        for module in actor.latent_pi:
            kind = type(module).__name__
            if kind.startswith("BatchRenorm"):
                k = 1 / (module.ra_var.double() + module.eps).sqrt()
                g, h = (module.scale, module.bias) if module.affine else (1.0, 0.0)
                k = k * torch.as_tensor(g).detach().double()
                a = k * a
                c = k * (c - module.ra_mean.double()) + torch.as_tensor(h).detach().double()
            elif isinstance(module, torch.nn.Linear) and expect_linear:
                layers.append(_folded(module.weight, module.bias, a, c))
                b = layers[-1][1]
                a, c, expect_linear = torch.ones_like(b), torch.zeros_like(b), False
            elif isinstance(module, torch.nn.ReLU) and not expect_linear:
                expect_linear = True
            else:
                return None
        if not expect_linear or not layers or getattr(actor, "use_sde", False):
            return None
        heads = [_folded(h.weight, h.bias, a, c) for h in (actor.mu, actor.log_std)]
        layers.append((torch.cat([h[0] for h in heads], 1), torch.cat([h[1] for h in heads])))
        sizes = tuple(w.shape[1] for w, _ in layers[:-1])
        policy = GaussianPolicy(
            spec.obs_dim, spec.act_dim, sizes, torch.as_tensor(scaler.mean),
            torch.as_tensor(scaler.std), torch.as_tensor(spec.act_low),
            torch.as_tensor(spec.act_high), squashed=True,
        )  # fmt: skip
        with torch.no_grad():
            for i, (w, b) in enumerate(layers):
                policy.net.weights[i].copy_(w[None].float())
                policy.net.biases[i].copy_(b[None, None].float())
        return policy.eval()


def _folded(weight: torch.Tensor, bias: torch.Tensor, a: torch.Tensor, c: torch.Tensor):
    """A linear layer ``y = W x + b`` on inputs ``a x' + c``, as ``(W' [in, out], b' [out])`` of
    ``y = x' W' + b'`` (float64)."""
    w = weight.detach().double()
    return (w * a[None]).T, w @ c + bias.detach().double()


class Recorder(gym.Wrapper):
    """Records every step of its env with the acting policy's [mu, sigma] at that state
    (``sink.theta``), handing each ended episode's rows to ``sink.finish``."""

    def __init__(self, env: gym.Env, sink) -> None:
        super().__init__(env)
        self.sink, self.obs, self.rows = sink, None, []

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.obs, self.rows = np.asarray(obs, np.float32), []
        return obs, info

    def step(self, action):
        theta = self.sink.theta(self.obs)
        obs2, reward, terminated, truncated, info = self.env.step(action)
        seen = np.asarray(obs2, np.float32)  # a float32 copy for D_o; SB3 gets obs2 untouched
        act = np.asarray(action, np.float32).reshape(-1)
        self.rows.append((self.obs, theta, act, float(reward), seen, terminated, truncated))
        self.obs = seen
        self.sink.steps += 1
        if terminated or truncated:
            self.sink.finish(self.rows)
            self.rows = []
        return obs2, reward, terminated, truncated, info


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
