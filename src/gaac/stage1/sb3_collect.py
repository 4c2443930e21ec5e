"""SB3 learners as GAAC's stage 1: pluggable collectors (the paper's Sec. V names SAC/TD3).

A collector takes rounds of episodes in and gives a :class:`Stage1Result` out: the dataset
``s, theta = [mu, sigma], delta, a, r, s', done`` of every step, and the per-episode record.
BEO, the PFM, the GA and stage 3 then run unchanged on its data.

* ``ac`` -- our one-step actor-critic (:func:`gaac.stage1.collect.collect`, the paper's stage 1).
* ``ppo``, ``sac``, ``td3`` -- stable-baselines3's own learners, and sb3-contrib's ``trpo``,
  ``crossq`` and ``tqc`` (never re-implemented), one
  fresh model per round (networks reset every round, as in SPEC "Stage 1"), trained until
  the round's N episodes have ended.  Each step records the parameters of the policy that
  chose the action, in the environment's action units:

  - PPO and TRPO: their diagonal Gaussian, ``mu`` and ``sigma`` of ``N(mu, sigma)`` (actions clipped to
    the box by SB3, as our AC does);
  - SAC (and CrossQ, TQC: the same actor): a tanh-squashed Gaussian ``a = g(tanh(u))``, ``u ~ N(m, s)``, with ``g`` the affine map
    of [-1, 1] onto the box; we record its first-order (delta-method) Gaussian in action units,
    ``mu = g(tanh(m))`` and ``sigma = s (1 - tanh(m)^2) (high - low) / 2``;
  - TD3: ``mu = g(actor(s))`` and ``sigma`` = its Gaussian exploration noise (std 0.1 of the
    half range unless the hyper-parameters set one; SB3's default of no noise would make
    TD3 never explore);
  - the off-policy learners' warm-up steps (``learning_starts``), where SB3 samples uniformly from the box, record
    the uniform's moments ``mu = (low + high) / 2``, ``sigma = (high - low) / sqrt(12)``.

  ``delta`` is the TD error of a **state-value function fitted by TD(0) on that round's own
  data** (semi-gradient fitted TD(0), :func:`td0_deltas`): PPO has a V but SAC/TD3 only
  have Q, and one definition for all four keeps their datasets comparable.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import torch

from gaac import streams
from gaac.config import SQUASHED, CollectConfig
from gaac.dataset import Transitions
from gaac.envs import EnvSpec, StateScaler, scaler_of
from gaac.errors import ConfigError
from gaac.nets import SIGMA_MIN, BatchedMLP, member_generators
from gaac.stage1.ars import ars_round, episode_returns, episode_states
from gaac.stage1.collect import CollectorRun, Stage1Result
from gaac.stage1.sb3 import ON_POLICY, EpisodeLog, Recorder, SB3Actor, build

TD3_NOISE = 0.1
"""Default TD3 exploration noise std, as a fraction of the half range (SB3's examples)."""


# --------------------------------------------------------------------- SB3 collectors


class _Sink:
    """The episodes of one round, in the order they end; ``theta`` asks the live model."""

    def __init__(self, algo: str, spec: EnvSpec, noise: float) -> None:
        self.algo, self.noise = algo, noise
        self.low, self.high = spec.act_low.astype(np.float32), spec.act_high.astype(np.float32)
        self.model = self.vecnorm = None
        self.episodes: list[list[tuple]] = []
        self.steps = 0

    def finish(self, rows: list[tuple]) -> None:
        self.episodes.append(rows)

    @torch.no_grad()
    def theta(self, obs: np.ndarray) -> np.ndarray:
        """[2A] the acting policy's [mu, sigma] at ``obs`` (off-policy warm-up: the uniform's)."""
        m = self.model
        if self.algo not in ON_POLICY and m.num_timesteps < m.learning_starts:
            sigma = (self.high - self.low) / math.sqrt(12.0)  # SB3 samples U(low, high)
            mid = (self.high + self.low) / 2
            return np.concatenate([mid, sigma]).astype(np.float32)
        return self.thetas(obs[None])[0]

    @torch.no_grad()
    def thetas(self, obs: np.ndarray) -> np.ndarray:
        """[B, 2A] [mu, sigma] of the model as it is now at the states ``obs`` [B, S]."""
        m = self.model
        half, mid = (self.high - self.low) / 2, (self.high + self.low) / 2
        x = obs if self.vecnorm is None else self.vecnorm.normalize_obs(obs)
        t, _ = m.policy.obs_to_tensor(x)
        if self.algo in ON_POLICY:
            dist = m.policy.get_distribution(t).distribution
            mu, sigma = dist.mean.numpy(), dist.stddev.numpy()
        elif self.algo in SQUASHED:
            mean, log_std, kw = m.actor.get_action_dist_params(t)
            dist = m.actor.action_dist.proba_distribution(mean, log_std, **kw).distribution
            u, s = dist.mean.numpy(), dist.stddev.numpy()
            mu, sigma = mid + half * np.tanh(u), s * (1 - np.tanh(u) ** 2) * half
        else:  # td3: deterministic actor in [-1, 1] plus Gaussian noise of std `noise`
            mu, sigma = mid + half * m.actor(t).numpy(), self.noise * half
        sigma = np.maximum(np.broadcast_to(sigma, mu.shape), SIGMA_MIN)
        return np.concatenate([mu, sigma], axis=-1).astype(np.float32)


def collect_sb3(
    spec: EnvSpec,
    cfg: CollectConfig,
    scaler: StateScaler | None,
    seed: int,
    on_episode: Callable[[int], None] | None = None,
    td_errors: bool = True,
) -> CollectorRun:
    """M rounds of an SB3 learner (``cfg.collector``), N episodes each, one fresh model a round
    (``scaler`` None: the one of the rounds' own states, returned with them); D_o's TD errors
    by :func:`td0_deltas` where ``td_errors``, else NaN (:func:`with_td_errors` adds them)."""
    M, N = cfg.rounds, cfg.episodes_per_round
    returns = []
    steps, done_eps = 0, 0
    rounds, actors, labels = [], [], []
    for m in range(M):
        if cfg.collector == "ars":
            episodes, round_steps, actor, label = ars_round(spec, cfg, seed, m)
            labels.append(label)
        else:
            episodes, round_steps, actor = _sb3_round(spec, cfg, seed, m)
        steps += round_steps  # unfinished episodes of other sub-envs count too
        rounds.append(episodes)
        actors.append(actor)
        returns.append(episode_returns(episodes))
        done_eps += N if cfg.steps is None else len(episodes)
        if on_episode is not None:
            on_episode(done_eps)
    # the collector's policy: the round with stage 1's highest-return episode (M = 1: its only)
    best = int(np.argmax([max(r) for r in returns]))
    if cfg.collector == "ars" and labels[best] is not None:  # theta 'final': that round's
        rounds = [_relabelled(eps, labels[best]) for eps in rounds]
    fitted = None
    if scaler is None:  # the learners never read it: fitted on the states they visited
        fitted = scaler = scaler_of(
            np.stack([row[0] for eps in rounds for ep in eps for row in ep])
        )
    parts = [_transitions(episodes, m) for m, episodes in enumerate(rounds)]  # delta NaN
    data = Transitions(
        **{
            f: np.concatenate([getattr(p, f) for p in parts])
            for f in Transitions.__dataclass_fields__
        }
    )
    if td_errors:
        data = with_td_errors(data, scaler, cfg.gamma, seed)
    lengths = [[len(ep) for ep in episodes] for episodes in rounds]
    succ = [[bool(ep[-1][5]) for ep in episodes] for episodes in rounds]
    closs = [_episode_mse(data, m, len(episodes)) for m, episodes in enumerate(rounds)]
    width = max(len(r) for r in returns)  # N, or the most episodes a step-budget round ended
    record = {
        "returns": _padded(returns, width, np.nan, np.float64),
        "lengths": _padded(lengths, width, 0, np.int64),
        "successes": _padded(succ, width, False, bool),
        "actor_loss": np.full((M, width), np.nan),
        "critic_loss": _padded(closs, width, np.nan, np.float64),
        "round_ids": np.arange(M, dtype=np.int64),
    }
    squashed = actors[best].squashed_policy(spec, scaler) if cfg.collector in SQUASHED else None
    actor_state = None  # a squashed learner's actor, as the deployed policy's form (on scaler)
    if squashed is not None:
        actor_state = {k: v.numpy() for k, v in squashed.state_dict().items()}
    stage1 = Stage1Result.from_arrays(data, record, steps, actor_state=actor_state)
    return CollectorRun(stage1, actors[best], fitted)


def _padded(rows: list[list], width: int, fill, dtype) -> np.ndarray:
    """[M, width] of ragged per-round lists, ``fill`` past each round's episodes."""
    out = np.full((len(rows), width), fill, dtype)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out


def _sb3_round(
    spec: EnvSpec, cfg: CollectConfig, seed: int, m: int
) -> tuple[list[list[tuple]], int, SB3Actor]:
    """Round ``m`` of an SB3 learner: its first N episodes (with ``cfg.steps``: every episode
    that ended within the round's steps), its env steps, its frozen policy; ``cfg.theta ==
    'final'`` relabels every step's theta with the round's final policy."""
    algo, N, T = cfg.collector, cfg.episodes_per_round, spec.max_episode_steps
    sink = _Sink(algo, spec, TD3_NOISE)
    model, vecnorm = build(
        spec,
        algo,
        cfg.collector_hp,
        streams.SB3_MODEL.seed(seed, round=m),
        N * T if cfg.steps is None else cfg.steps,
        wrap=lambda env, sink=sink: Recorder(env, sink),
        td3_noise=TD3_NOISE,
    )
    sink.model, sink.vecnorm = model, vecnorm
    if algo == "td3" and model.action_noise is not None:
        sink.noise = float(np.mean(model.action_noise._sigma))  # noqa: SLF001 (SB3 field)
    if cfg.steps is None:
        log = EpisodeLog(stop_after=N)
        model.learn(total_timesteps=N * T * 2 + 10, callback=log.callback, progress_bar=False)
        if len(sink.episodes) < N:
            raise ConfigError(
                f"collector {algo!r} ended round {m} after {len(sink.episodes)} of {N} episodes"
            )
        episodes = sink.episodes[:N]
    else:
        model.learn(total_timesteps=cfg.steps, progress_bar=False)
        episodes = sink.episodes
        if not episodes:
            raise ConfigError(
                f"collector {algo!r}: no episode ended within collect.steps={cfg.steps} "
                f"(episodes last up to {T} steps); raise collect.steps"
            )
    if vecnorm is not None:
        vecnorm.training = False
    if cfg.theta == "final":  # [mu, sigma] of the round's final policy at every state
        episodes = _relabelled(episodes, lambda ep: sink.thetas(episode_states(ep)))
    return episodes, sink.steps, SB3Actor(model, vecnorm)


def _relabelled(
    episodes: list[list[tuple]], theta_of: Callable[[list[tuple]], np.ndarray]
) -> list[list[tuple]]:
    """The episodes with every step's theta replaced by ``theta_of`` (an episode's rows ->
    thetas [T, 2A]), one call per episode (once a round, off the hot path; a call over all of
    a round's states would round differently from the committed runs')."""
    out = []
    for ep in episodes:
        out.append([(r[0], t, *r[2:]) for r, t in zip(ep, theta_of(ep), strict=True)])
    return out


def _transitions(episodes: list[list[tuple]], round_id: int) -> Transitions:
    rows = [r for ep in episodes for r in ep]
    obs, theta, act, rew, nxt, term, trunc = zip(*rows, strict=True)
    ep_idx = np.concatenate([np.full(len(ep), e) for e, ep in enumerate(episodes)])
    step = np.concatenate([np.arange(len(ep)) for ep in episodes])
    return Transitions(
        obs=np.stack(obs),
        theta=np.stack(theta),
        delta=np.full(len(rows), np.nan, np.float32),  # :func:`with_td_errors` fills it
        action=np.stack(act),
        reward=np.asarray(rew, np.float32),
        next_obs=np.stack(nxt),
        terminated=np.asarray(term, bool),
        truncated=np.asarray(trunc, bool),
        round=np.full(len(rows), round_id, np.int64),
        episode=ep_idx.astype(np.int64),
        step=step.astype(np.int64),
    )


def _episode_mse(data: Transitions, m: int, episodes: int) -> list[float]:
    """Round ``m``'s mean squared TD error per episode (NaN where delta was not computed)."""
    rows = data.round == m
    delta, episode = data.delta[rows], data.episode[rows]
    return [float(np.mean(delta[episode == e] ** 2)) for e in range(episodes)]


def with_td_errors(data: Transitions, scaler: StateScaler, gamma: float, seed: int) -> Transitions:
    """``data`` with each round's TD errors, as :func:`collect_sb3` computes them (the round's
    rows, its own stream): for a stage 1 collected without them."""
    delta = np.empty(len(data), np.float32)
    for m in np.unique(data.round):
        rows = data.round == m
        value_seed = streams.TD0_VALUE.seed(seed, round=int(m))
        delta[rows] = td0_deltas(data.select(rows), scaler, gamma, value_seed)[0]
    return dataclasses.replace(data, delta=delta)


def td0_deltas(
    data: Transitions,
    scaler: StateScaler,
    gamma: float,
    seed: int,
    hidden: tuple[int, ...] = (64, 64),
    epochs: int = 30,
    batch: int = 256,
    lr: float = 1e-3,
) -> tuple[np.ndarray, float]:
    """Fit V by semi-gradient TD(0) on ``data``; return ``delta = r + gamma V(s') (1-term) - V(s)``.

    Each epoch sweeps the data in shuffled minibatches, regressing ``V(s)`` on the target
    ``r + gamma V(s') (1 - terminated)`` with the target's V detached (Sutton & Barto
    Sec. 9.3).  States are standardised with the run's scaler.  Returns the deltas of the
    final V and its last-epoch mean squared TD error.
    """
    gen = torch.Generator().manual_seed(seed)
    net = BatchedMLP(1, [data.obs.shape[1], *hidden, 1], member_generators([seed]))
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    s, s2 = torch.as_tensor(scaler(data.obs)), torch.as_tensor(scaler(data.next_obs))
    r = torch.as_tensor(data.reward)
    live = 1.0 - torch.as_tensor(data.terminated, dtype=torch.float32)
    n, last = len(data), 0.0
    for _ in range(epochs):
        order, total = torch.randperm(n, generator=gen), 0.0
        for i in range(0, n, batch):
            idx = order[i : i + batch]
            with torch.no_grad():
                target = r[idx] + gamma * net(s2[idx][None])[0, :, 0] * live[idx]
            err = net(s[idx][None])[0, :, 0] - target
            loss = (err**2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        last = total / n
    with torch.no_grad():
        v, v2 = net(s[None])[0, :, 0], net(s2[None])[0, :, 0]
        delta = r + gamma * v2 * live - v
    return delta.numpy(), last
