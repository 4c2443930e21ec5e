"""Stage 1 (paper Sec. III-A, SPEC "Stage 1"): the one-step actor-critic over M rounds -> D_o.

All M rounds run as **one batched learner**: member m of each :class:`BatchedMLP` is round m's
actor or critic, the M environments step together, and every step updates every active
round at once.  Each round's randomness (weights, action noise, episode seeds) comes from
its own generators keyed by (run seed, round), so round m gives the same result whether it
runs alone or beside others (``test_collect.py`` checks this).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaac import streams
from gaac.config import CollectConfig
from gaac.dataset import Transitions
from gaac.envs import EnvSpec, StateScaler, make_env
from gaac.errors import ArtifactError
from gaac.io import artifacts
from gaac.nets import BatchedMLP, gaussian_head, member_generators


@dataclass(frozen=True)
class Stage1Result:
    """D_o and the per-episode record of stage 1."""

    data: Transitions
    """D_o: every step of every kept round."""
    returns: np.ndarray
    """[M, N] total reward of each episode (NaN for episodes of failed rounds)."""
    lengths: np.ndarray
    """[M, N] steps of each episode."""
    successes: np.ndarray
    """[M, N] episode ended by termination (MountainCar: goal reached)."""
    actor_loss: np.ndarray
    """[M, N] mean actor loss -log pi(a|s) * delta over each episode."""
    critic_loss: np.ndarray
    """[M, N] mean critic loss delta^2 over each episode."""
    env_steps: int
    """Environment steps taken (failed rounds included)."""
    round_ids: tuple[int, ...]
    """Round index of each member."""
    failed_rounds: dict[int, str] = field(default_factory=dict)
    """Round -> reason, for rounds stopped by a numeric fault (their data are dropped)."""
    actor_state: dict[str, np.ndarray] = field(default_factory=dict)
    """Final actor weights of every round, stacked on the first axis ('ac'); a sac, crossq or
    tqc collector's last actor as a squashed :class:`gaac.nets.GaussianPolicy`'s state."""
    critic_state: dict[str, np.ndarray] = field(default_factory=dict)
    """Final critic weights of every round, stacked on the first axis."""

    def episode_arrays(self) -> dict[str, np.ndarray]:
        """The per-episode record as named arrays (what the run folder saves)."""
        return {
            "returns": self.returns,
            "lengths": self.lengths,
            "successes": self.successes.astype(np.uint8),
            "actor_loss": self.actor_loss,
            "critic_loss": self.critic_loss,
            "round_ids": np.asarray(self.round_ids, np.int64),
        }

    @staticmethod
    def from_arrays(
        data: Transitions,
        arrays: dict[str, np.ndarray],
        env_steps: int,
        failed_rounds: dict[int, str] | None = None,
        actor_state: dict[str, np.ndarray] | None = None,
        critic_state: dict[str, np.ndarray] | None = None,
    ) -> Stage1Result:
        """The inverse of :meth:`episode_arrays`."""
        return Stage1Result(
            data=data,
            returns=arrays["returns"],
            lengths=arrays["lengths"],
            successes=arrays["successes"].astype(bool),
            actor_loss=arrays["actor_loss"],
            critic_loss=arrays["critic_loss"],
            env_steps=env_steps,
            round_ids=tuple(int(r) for r in arrays["round_ids"]),
            failed_rounds=dict(failed_rounds or {}),
            actor_state=dict(actor_state or {}),
            critic_state=dict(critic_state or {}),
        )

    @staticmethod
    def from_data(data: Transitions, env_steps: int = 0) -> Stage1Result:
        """A record rebuilt from a dataset alone (no losses, no weights): rounds are the
        ``round`` column; arrays are ``[rounds, max episodes]``, NaN / 0 where a round has
        fewer episodes."""
        rounds = np.unique(data.round)
        shape = (len(rounds), int(data.episode.max(initial=0)) + 1)
        returns, lengths = np.full(shape, np.nan), np.zeros(shape, np.int64)
        successes = np.zeros(shape, np.uint8)
        for s in data.episodes():
            i = int(np.searchsorted(rounds, s.round))
            returns[i, s.episode], lengths[i, s.episode] = s.ret, s.length
            successes[i, s.episode] = s.terminated
        nan = np.full(shape, np.nan)
        arrays = {"returns": returns, "lengths": lengths, "successes": successes}
        arrays |= {"actor_loss": nan, "critic_loss": nan.copy(), "round_ids": rounds}
        return Stage1Result.from_arrays(data, arrays, env_steps)


@dataclass(frozen=True)
class Stage1:
    """Stage 1's output, wherever it came from."""

    scaler: StateScaler
    scaler_steps: int
    """Env steps of the scaler rollout (counted in the budget)."""
    result: Stage1Result
    collector_evaluation: dict[str, Any] | None = None
    """Evaluation summary of an SB3 collector's own last policy (None for 'ac')."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds of the scaler rollout and of stage 1."""
    origin: str | None = None
    """None when collected in this run; else where it was taken from (a run folder, minari:ID)."""

    def save(self, path: Path) -> tuple[tuple[str, ...], dict[str, Any]]:
        """Write stage 1's files into the run folder ``path``: their names, and the fields
        the run's manifest records (env steps, where stage 1 came from, failed rounds)."""
        r = self.result
        artifacts.save_arrays(path / FILES[0], {"mean": self.scaler.mean, "std": self.scaler.std})
        r.data.save(path / FILES[1])
        artifacts.save_arrays(path / FILES[2], r.actor_state)
        artifacts.save_arrays(path / FILES[3], r.critic_state)
        artifacts.save_arrays(path / FILES[4], r.episode_arrays())
        files = FILES
        if self.collector_evaluation is not None:
            artifacts.write_json(path / COLLECTOR_EVAL, self.collector_evaluation)
            files += (COLLECTOR_EVAL,)
        fields = {
            **({"stage1_from": self.origin} if self.origin is not None else {}),
            "env_steps": self.scaler_steps + r.env_steps,
            "scaler_steps": self.scaler_steps,
            "stage1_steps": r.env_steps,
            "failed_rounds": {str(k): v for k, v in r.failed_rounds.items()},
        }
        return files, fields

    @staticmethod
    def load(
        spec: EnvSpec, manifest: dict[str, Any], file: Callable[[str], Path], timings
    ) -> Stage1:
        """Stage 1 from a run folder: ``file(name)`` gives each file's checked path."""
        sc = artifacts.load_arrays(file(FILES[0]))
        scaler = StateScaler(
            _array(sc, "mean", (spec.obs_dim,)), _array(sc, "std", (spec.obs_dim,))
        )
        where = str(file(FILES[0]))
        artifacts.check_finite({"mean": scaler.mean, "std": scaler.std}, where)
        if not (scaler.std > 0).all():
            raise ArtifactError(f"{where!r}: 'std' must be positive")
        data, _ = Transitions.load(file(FILES[1]))
        data.check_finite(str(file(FILES[1])))
        if data.obs.shape[1] != spec.obs_dim or data.action.shape[1] != spec.act_dim:
            raise ArtifactError(
                f"{str(file(FILES[1]).parent)!r}: the saved dataset does not fit environment "
                f"{spec.env_id!r}"
            )
        failed = {int(k): str(v) for k, v in manifest.get("failed_rounds", {}).items()}
        result = Stage1Result.from_arrays(
            data,
            artifacts.load_arrays(file(FILES[4])),
            int(manifest["stage1_steps"]),
            failed,
            artifacts.load_arrays(file(FILES[2])),
            artifacts.load_arrays(file(FILES[3])),
        )
        own = None
        if COLLECTOR_EVAL in manifest["artifacts"]:
            own = artifacts.read_json(file(COLLECTOR_EVAL))
        steps = int(manifest["scaler_steps"])
        return Stage1(scaler, steps, result, own, timings, manifest.get("stage1_from"))


FILES = (
    "scaler.safetensors",
    "stage1_dataset.safetensors",
    "stage1_actor.safetensors",
    "stage1_critic.safetensors",
    "stage1_episodes.safetensors",
)
COLLECTOR_EVAL = "collector_evaluation.json"
"""Evaluation of an SB3 collector's own last policy (stage 1 by ppo/sac/td3)."""


def _array(arrays: dict[str, np.ndarray], name: str, shape: tuple[int, ...]) -> np.ndarray:
    if name not in arrays or tuple(arrays[name].shape) != shape:
        raise ArtifactError(f"array {name!r} is missing or not of shape {shape}")
    return arrays[name].astype(np.float32)


@dataclass(frozen=True)
class CollectorRun:
    """What a collector hands back: stage 1 and the collector's own last policy."""

    stage1: Stage1Result
    final_actor: Any | None
    """An :class:`gaac.evaluate.Actor` of the last round's trained model (None for 'ac')."""
    scaler: StateScaler | None = None
    """The scaler fitted on stage 1's own states, where the run gave none (``scaler_steps`` 0)."""
    earlier_seconds: float = 0.0
    """Seconds a learner's resumed round trained in the sittings before this one."""


def collect(
    spec: EnvSpec,
    cfg: CollectConfig,
    scaler: StateScaler,
    seed: int,
    device: str = "cpu",
    round_ids: Sequence[int] | None = None,
    on_episode: Callable[[int], None] | None = None,
) -> Stage1Result:
    """Run the rounds ``round_ids`` (default ``range(cfg.rounds)``) as one batched learner.

    Per step and round (SPEC "Stage 1"): ``a ~ N(mu, sigma)`` from the actor, clipped for the
    environment; ``delta = r + gamma V(s') (1 - terminated) - V(s)`` with the critic before
    the update; critic loss ``delta^2``; actor loss ``-log pi(a|s) delta`` (delta detached);
    one Adam step each.  ``on_episode(k)`` is called with the number of finished episodes.
    """
    ids = tuple(range(cfg.rounds)) if round_ids is None else tuple(round_ids)
    M, N, T = len(ids), cfg.episodes_per_round, spec.max_episode_steps
    S, A = spec.obs_dim, spec.act_dim
    cap = N * T
    dev = torch.device(device)

    actor = BatchedMLP(
        M,
        [S, *cfg.actor_hidden, 2 * A],
        member_generators([streams.AC_ACTOR.seed(seed, round=r) for r in ids]),
    ).to(dev)
    critic = BatchedMLP(
        M,
        [S, *cfg.critic_hidden, 1],
        member_generators([streams.AC_CRITIC.seed(seed, round=r) for r in ids]),
    ).to(dev)
    # fused Adam: one pass over the stacked weights (6x faster than per-tensor loops on CPU)
    opt_actor = torch.optim.Adam(actor.parameters(), lr=cfg.actor_lr, fused=True)
    opt_critic = torch.optim.Adam(critic.parameters(), lr=cfg.critic_lr, fused=True)
    # The whole round's action noise up front, from the round's own generator.
    noise = torch.stack(
        [torch.randn(cap, A, generator=streams.AC_NOISE.torch(seed, round=r)) for r in ids]
    ).to(dev)
    mean = torch.as_tensor(scaler.mean, device=dev)
    std = torch.as_tensor(scaler.std, device=dev)
    low, high = spec.act_low, spec.act_high

    envs = [make_env(spec.env_id, T, spec.kwargs()) for _ in ids]
    obs = np.stack(
        [
            env.reset(seed=streams.EPISODE_RESET.seed(seed, round=r, episode=0))[0]
            for env, r in zip(envs, ids, strict=True)
        ]
    )
    obs = obs.astype(np.float32)

    buf = {
        "obs": np.zeros((M, cap, S), np.float32),
        "theta": np.zeros((M, cap, 2 * A), np.float32),
        "delta": np.zeros((M, cap), np.float32),
        "action": np.zeros((M, cap, A), np.float32),
        "reward": np.zeros((M, cap), np.float32),
        "next_obs": np.zeros((M, cap, S), np.float32),
        "terminated": np.zeros((M, cap), bool),
        "truncated": np.zeros((M, cap), bool),
        "episode": np.zeros((M, cap), np.int64),
        "step": np.zeros((M, cap), np.int64),
    }
    returns = np.zeros((M, N))
    lengths = np.zeros((M, N), np.int64)
    successes = np.zeros((M, N), bool)
    actor_loss_sum = np.zeros((M, N))
    critic_loss_sum = np.zeros((M, N))
    t = np.zeros(M, np.int64)  # steps taken by each round
    ep = np.zeros(M, np.int64)
    ep_step = np.zeros(M, np.int64)
    active = np.ones(M, bool)
    failed: dict[int, str] = {}
    final_actor: list[dict[str, torch.Tensor] | None] = [None] * M
    final_critic: list[dict[str, torch.Tensor] | None] = [None] * M
    members = np.arange(M)
    finished = 0
    env_steps = 0

    while active.any():
        live = np.nonzero(active)[0]
        s = (torch.as_tensor(obs, device=dev) - mean) / std
        mu, sigma = gaussian_head(actor(s[:, None, :])[:, 0, :], A)
        eps = noise[members, np.minimum(t, cap - 1)]
        a = (mu + sigma * eps).detach()
        a_np = a.cpu().numpy()
        a_env = np.clip(a_np, low, high)

        next_obs = obs.copy()
        reward = np.zeros(M, np.float32)
        term = np.zeros(M, bool)
        trunc = np.zeros(M, bool)
        for m in live:  # the environments themselves are separate Python objects
            o, r, te, tr, _ = envs[m].step(a_env[m])
            next_obs[m], reward[m], term[m], trunc[m] = o, r, te, tr
        env_steps += len(live)

        s2 = (torch.as_tensor(next_obs, device=dev) - mean) / std
        values = critic(torch.stack([s, s2], dim=1))[..., 0]  # [M, 2]
        v, v_next = values[:, 0], values[:, 1].detach()
        r_t = torch.as_tensor(reward, device=dev)
        not_term = torch.as_tensor(~term, device=dev, dtype=torch.float32)
        delta = r_t + cfg.gamma * not_term * v_next - v
        logp = gaussian_log_prob(a, mu, sigma)
        w = torch.as_tensor(active, device=dev, dtype=torch.float32)
        critic_losses = delta.pow(2)
        actor_losses = -logp * delta.detach()

        delta_np = delta.detach().cpu().numpy()
        ok = np.isfinite(next_obs).all(1) & np.isfinite(reward) & np.isfinite(delta_np)
        ok &= np.isfinite(a_np).all(1)
        for m in live[~ok[live]]:  # a numeric fault stops that round only
            failed[ids[m]] = (
                f"round {ids[m]}: non-finite value at episode {ep[m]}, step {ep_step[m]} "
                "(state, reward, action or TD error); the round was stopped and its data dropped"
            )
            active[m] = False
            w[m] = 0.0
        live = np.nonzero(active)[0]

        opt_actor.zero_grad()
        opt_critic.zero_grad()
        ((w * critic_losses).sum() + (w * actor_losses).sum()).backward()
        opt_actor.step()
        opt_critic.step()

        rows = t[live]
        buf["obs"][live, rows] = obs[live]
        buf["theta"][live, rows] = torch.cat([mu, sigma], -1).detach().cpu().numpy()[live]
        buf["delta"][live, rows] = delta_np[live]
        buf["action"][live, rows] = a_np[live]
        buf["reward"][live, rows] = reward[live]
        buf["next_obs"][live, rows] = next_obs[live]
        buf["terminated"][live, rows] = term[live]
        buf["truncated"][live, rows] = trunc[live]
        buf["episode"][live, rows] = ep[live]
        buf["step"][live, rows] = ep_step[live]
        returns[live, ep[live]] += reward[live]
        critic_loss_sum[live, ep[live]] += critic_losses.detach().cpu().numpy()[live]
        actor_loss_sum[live, ep[live]] += actor_losses.detach().cpu().numpy()[live]
        t[live] += 1
        ep_step[live] += 1

        for m in live[(term | trunc)[live]]:  # episode boundaries: rare, per round
            lengths[m, ep[m]] = ep_step[m]
            successes[m, ep[m]] = term[m]
            ep[m] += 1
            ep_step[m] = 0
            finished += 1
            if on_episode is not None:
                on_episode(finished)
            if ep[m] == N:
                active[m] = False
                final_actor[m] = actor.member_state(m)
                final_critic[m] = critic.member_state(m)
            else:
                next_obs[m] = envs[m].reset(
                    seed=streams.EPISODE_RESET.seed(seed, round=ids[m], episode=int(ep[m]))
                )[0]
        next_obs[~active] = 0.0  # finished or failed rounds idle on a finite dummy state
        obs = next_obs

    for env in envs:
        env.close()

    keep = [m for m in range(M) if ids[m] not in failed]
    parts = {
        k: np.concatenate([v[m, : t[m]] for m in keep]) if keep else v[0, :0]
        for k, v in buf.items()
    }
    parts["round"] = (
        np.concatenate([np.full(t[m], ids[m], np.int64) for m in keep])
        if keep
        else np.zeros(0, np.int64)
    )
    data = Transitions(**parts)
    for m in failed_members(ids, failed):
        returns[m] = np.nan

    steps_per_episode = np.maximum(lengths, 1)
    record = {
        "returns": returns,
        "lengths": lengths,
        "successes": successes,
        "actor_loss": actor_loss_sum / steps_per_episode,
        "critic_loss": critic_loss_sum / steps_per_episode,
        "round_ids": np.asarray(ids, np.int64),
    }
    return Stage1Result.from_arrays(
        data,
        record,
        env_steps,
        failed,
        _stack([s for s in final_actor if s is not None]),
        _stack([s for s in final_critic if s is not None]),
    )


def gaussian_log_prob(a: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """log N(a; mu, sigma) summed over action dimensions (no argument checks: a failed
    round's NaN must not stop the other rounds)."""
    z = (a - mu) / sigma
    return (-0.5 * z.pow(2) - torch.log(sigma) - 0.5 * math.log(2 * math.pi)).sum(-1)


def failed_members(ids: Sequence[int], failed: dict[int, str]) -> list[int]:
    return [m for m, r in enumerate(ids) if r in failed]


def _stack(states: list[dict[str, torch.Tensor]]) -> dict[str, np.ndarray]:
    if not states:
        return {}
    return {k: torch.cat([s[k] for s in states]).cpu().numpy() for k in states[0]}
