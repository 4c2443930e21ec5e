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
  data** (semi-gradient fitted TD(0), :mod:`gaac.stage1.td0`): PPO has a V but SAC/TD3 only
  have Q, and one definition for all four keeps their datasets comparable.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from gaac import streams
from gaac.config import SQUASHED, CollectConfig
from gaac.dataset import Transitions
from gaac.envs import EnvSpec, StateScaler, scaler_of
from gaac.errors import ArtifactError, ConfigError
from gaac.stage1 import sb3_resume
from gaac.stage1.ars import ars_round, episode_returns, episode_states
from gaac.stage1.collect import CollectorRun, Stage1Result
from gaac.stage1.sb3 import EpisodeLog, SB3Actor, build
from gaac.stage1.sink import Sink, progress_callback
from gaac.stage1.td0 import with_td_errors

TD3_NOISE = 0.1
"""Default TD3 exploration noise std, as a fraction of the half range (SB3's examples)."""


def collect_sb3(
    spec: EnvSpec,
    cfg: CollectConfig,
    scaler: StateScaler | None,
    seed: int,
    on_progress: Callable[[int], None] | None = None,
    td_errors: bool = True,
    checkpoints: Path | None = None,
    checkpoint_every: int = sb3_resume.CHECKPOINT_EVERY,
) -> CollectorRun:
    """M rounds of an SB3 learner (``cfg.collector``), N episodes each, one fresh model a round
    (``scaler`` None: the one of the rounds' own states, returned with them); D_o's TD errors
    by :mod:`gaac.stage1.td0` where ``td_errors``, else NaN (:func:`with_td_errors` adds them).

    ``on_progress(done)`` reports the env steps taken (with ``cfg.steps``; else the episodes
    ended) as a round goes.  With ``checkpoints`` (a folder), an off-policy round saves an
    exact checkpoint there every ``checkpoint_every`` env steps and at its end, and a later
    call with the same arguments continues from it bit for bit (:mod:`gaac.stage1.sb3_resume`):
    a finished round from its last checkpoint (none of its steps taken again), the interrupted
    one from its latest; the caller removes the folder once stage 1 is saved.  ``CollectorRun.earlier_seconds``: the
    resumed rounds' training time in earlier sittings."""
    rounds, actors, labels, steps, earlier = _rounds(
        spec, cfg, seed, on_progress, checkpoints, checkpoint_every
    )
    returns = [episode_returns(episodes) for episodes in rounds]
    # the collector's policy: the round with stage 1's highest-return episode (M = 1: its only)
    best = int(np.argmax([max(r) for r in returns]))
    if cfg.collector == "ars" and labels[best] is not None:  # theta 'final': that round's
        rounds = [_relabelled(eps, labels[best]) for eps in rounds]
    fitted = None
    if scaler is None:  # the learners never read it: fitted on the states they visited
        fitted = scaler = scaler_of(
            np.stack([row[0] for eps in rounds for ep in eps for row in ep])
        )
    stage1 = _stage1(spec, cfg, scaler, seed, rounds, returns, steps, td_errors, actors[best])
    return CollectorRun(stage1, actors[best], fitted, earlier)


def _rounds(
    spec: EnvSpec,
    cfg: CollectConfig,
    seed: int,
    on_progress: Callable[[int], None] | None,
    checkpoints: Path | None,
    checkpoint_every: int,
) -> tuple[list[list[list[tuple]]], list, list, int, float]:
    """Every round of :func:`collect_sb3`: each round's episodes, frozen policy and (ARS) theta
    labeller, the env steps of all rounds and the seconds resumed rounds trained earlier."""
    steps, done, earlier = 0, 0, 0.0
    rounds, actors, labels = [], [], []
    for m in range(cfg.rounds):
        if cfg.collector == "ars":
            episodes, round_steps, actor, label = ars_round(spec, cfg, seed, m)
            labels.append(label)
        else:
            report = None if on_progress is None else (lambda k, done=done: on_progress(done + k))
            ck = (
                None
                if checkpoints is None
                else (checkpoints / f"round{m}.safetensors", checkpoint_every)
            )
            episodes, round_steps, actor, prior = _sb3_round(spec, cfg, seed, m, report, ck)
            earlier += prior
        steps += round_steps  # unfinished episodes of other sub-envs count too
        rounds.append(episodes)
        actors.append(actor)
        done += cfg.episodes_per_round if cfg.steps is None else cfg.steps
        if on_progress is not None:
            on_progress(done)
    return rounds, actors, labels, steps, earlier


def _stage1(
    spec: EnvSpec,
    cfg: CollectConfig,
    scaler: StateScaler,
    seed: int,
    rounds: list[list[list[tuple]]],
    returns: list[list[float]],
    steps: int,
    td_errors: bool,
    actor,
) -> Stage1Result:
    """The rounds' episodes as D_o and its per-episode record; a squashed learner's ``actor``
    in the deployed policy's form on ``scaler``."""
    M = len(rounds)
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
    squashed = actor.squashed_policy(spec, scaler) if cfg.collector in SQUASHED else None
    actor_state = None  # a squashed learner's actor, as the deployed policy's form (on scaler)
    if squashed is not None:
        actor_state = {k: v.numpy() for k, v in squashed.state_dict().items()}
    return Stage1Result.from_arrays(data, record, steps, actor_state=actor_state)


def _padded(rows: list[list], width: int, fill, dtype) -> np.ndarray:
    """[M, width] of ragged per-round lists, ``fill`` past each round's episodes."""
    out = np.full((len(rows), width), fill, dtype)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out


def _sb3_round(
    spec: EnvSpec,
    cfg: CollectConfig,
    seed: int,
    m: int,
    on_progress: Callable[[int], None] | None = None,
    checkpoint: tuple[Path, int] | None = None,
) -> tuple[list[list[tuple]], int, SB3Actor, float]:
    """Round ``m`` of an SB3 learner: its first N episodes (with ``cfg.steps``: every episode
    that ended within the round's steps), its env steps, its frozen policy and the seconds it
    trained in earlier sittings (resumed; else 0); ``cfg.theta == 'final'`` relabels every step's theta with the
    round's final policy.  ``checkpoint``: (file, env steps between saves), see
    :func:`collect_sb3`."""
    from stable_baselines3.common.callbacks import CallbackList

    algo, N, T = cfg.collector, cfg.episodes_per_round, spec.max_episode_steps
    sink = Sink(algo, spec, TD3_NOISE)
    model_seed = streams.SB3_MODEL.seed(seed, round=m)
    budget = N * T if cfg.steps is None else cfg.steps
    model, vecnorm = build(
        spec, algo, cfg.collector_hp, model_seed, budget, wrap=sink.recorder, td3_noise=TD3_NOISE
    )
    sink.model, sink.vecnorm = model, vecnorm
    if algo == "td3" and model.action_noise is not None:
        sink.noise = float(np.mean(model.action_noise._sigma))  # noqa: SLF001 (SB3 field)
    log = EpisodeLog(stop_after=N) if cfg.steps is None else None
    total = N * T * 2 + 10 if cfg.steps is None else cfg.steps  # N episodes: more than they need
    callbacks = [] if log is None else [log.callback]
    if on_progress is not None:
        callbacks.append(progress_callback(sink, on_progress, by_steps=cfg.steps is not None))
    ck, left, prior = None, total, 0.0
    if checkpoint is not None and sb3_resume.supports(model):
        ck, left, prior = _checkpointer(
            model, sink, log, spec, cfg, m, model_seed, checkpoint, total
        )
        callbacks.append(ck.callback)
    model.learn(
        total_timesteps=left,
        callback=CallbackList(callbacks),
        progress_bar=False,
        reset_num_timesteps=ck is None or ck.resumed is None,
    )
    episodes = _round_episodes(sink, cfg, m, T)
    if vecnorm is not None:
        vecnorm.training = False
    if cfg.theta == "final":  # [mu, sigma] of the round's final policy at every state
        episodes = _relabelled(episodes, lambda ep: sink.thetas(episode_states(ep)))
    return episodes, sink.steps, SB3Actor(model, vecnorm), prior


def _checkpointer(
    model,
    sink: Sink,
    log: EpisodeLog | None,
    spec: EnvSpec,
    cfg: CollectConfig,
    m: int,
    model_seed: int,
    checkpoint: tuple[Path, int],
    total: int,
) -> tuple[sb3_resume.Checkpointer, int, float]:
    """Round ``m``'s checkpointer, the env steps left to train and the seconds trained in
    earlier sittings; a resumed checkpoint's recorded steps and episode log restored into
    ``sink`` and ``log`` (refused where they do not add up to its step count)."""
    identity = {
        "env_id": spec.env_id,
        "env_kwargs": spec.env_kwargs,
        "max_episode_steps": spec.max_episode_steps,
        "collect": json.loads(json.dumps(dataclasses.asdict(cfg))),  # as JSON reads it back
        "round": m,
        "model_seed": model_seed,
        "versions": sb3_resume.versions(),
    }

    def extra() -> dict:
        done = {"returns": log.returns, "lengths": log.lengths} if log is not None else {}
        return {"sink_steps": sink.steps, **done}

    path, every = checkpoint
    path.parent.mkdir(exist_ok=True)
    ck = sb3_resume.Checkpointer(
        model, path, identity, every, total, extra, (path, identity), sink.arrays
    )
    left = ck.prepare(model)  # resets the envs: the recorded steps come back after it
    if ck.resumed is not None:
        saved = ck.resumed.meta["extra"]
        sink.restore(ck.saved_arrays())
        sink.steps = int(saved["sink_steps"])
        held = sum(map(len, sink.episodes)) + sum(len(r.rows) for r in sink.recorders)
        if held != sink.steps:  # every step taken is recorded: anything else is not ours
            raise ArtifactError(
                f"checkpoint {str(path)!r} holds {held} recorded steps of its "
                f"{sink.steps}; remove it to take round {m} again from its start"
            )
        if log is not None:
            log.returns, log.lengths = list(saved["returns"]), list(saved["lengths"])
    return ck, left, ck.earlier


def _round_episodes(sink: Sink, cfg: CollectConfig, m: int, T: int) -> list[list[tuple]]:
    """The round's episodes: its first N (refused where fewer ended), else with ``cfg.steps``
    every episode that ended within them (refused where none did)."""
    algo, N = cfg.collector, cfg.episodes_per_round
    if cfg.steps is None:
        if len(sink.episodes) < N:
            raise ConfigError(
                f"collector {algo!r} ended round {m} after {len(sink.episodes)} of {N} episodes"
            )
        return sink.episodes[:N]
    if not sink.episodes:
        raise ConfigError(
            f"collector {algo!r}: no episode ended within collect.steps={cfg.steps} "
            f"(episodes last up to {T} steps); raise collect.steps"
        )
    return sink.episodes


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
