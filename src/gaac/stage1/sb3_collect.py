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

import copy
import dataclasses
import math
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from gaac import streams
from gaac.config import SQUASHED, ARSConfig, CollectConfig
from gaac.dataset import Transitions
from gaac.envs import EnvSpec, StateScaler, scaler_of
from gaac.errors import ConfigError
from gaac.nets import SIGMA_MIN, BatchedMLP, member_generators
from gaac.stage1.collect import CollectorRun, Stage1Result
from gaac.stage1.sb3 import ON_POLICY, EpisodeLog, SB3Actor, build

TD3_NOISE = 0.1
"""Default TD3 exploration noise std, as a fraction of the half range (SB3's examples)."""


# --------------------------------------------------------------------- SB3 collectors


class _Recorder(gym.Wrapper):
    """Records every step of its env with the acting policy's [mu, sigma] at that state."""

    def __init__(self, env: gym.Env, sink: _Sink) -> None:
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
            episodes, round_steps, actor, label = _ars_round(spec, cfg, seed, m)
            labels.append(label)
        else:
            episodes, round_steps, actor = _sb3_round(spec, cfg, seed, m)
        steps += round_steps  # unfinished episodes of other sub-envs count too
        rounds.append(episodes)
        actors.append(actor)
        returns.append(_returns(episodes))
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
        wrap=lambda env, sink=sink: _Recorder(env, sink),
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
        episodes = _relabelled(episodes, lambda ep: sink.thetas(_states(ep)))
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


def _states(rows: list[tuple]) -> np.ndarray:
    return np.stack([r[0] for r in rows])


# --------------------------------------------------------------------- ARS collector


class _BudgetSpent(Exception):
    """Raised inside ARS's candidate evaluation once the round's N episodes have ended."""


class _ARSSink:
    """The episodes of one ARS round, and which perturbed candidate is acting.

    ARS (sb3-contrib, single process, one env) evaluates the candidates of an iteration one
    after the other, one episode each, in the order of ``candidate_weights``
    (``w + nu d_1 .. w + nu d_n, w - nu d_1 .. w - nu d_n``); so the acting candidate is
    the number of episodes ended since the iteration began.  Each recorded step
    is checked against it: the env's action must equal ``clip(mu)``.

    theta = [mu, sigma] at the state x (ARS's linear policy, no bias, raw observations):

    * ``mu = f(x; w_k) = M_k x``, the acting candidate's action before clipping: the deterministic policy that
      chose ``a = clip(mu)``, so stage 3 imitates the controller whose return selection saw;
    * ``sigma_j = nu * ||grad_w f_j(x; w_k)||``, the std of action j over ARS's perturbations
      ``w +- nu d``, ``d ~ N(0, I)`` (for the linear policy ``nu * ||x||``): how far a sibling
      perturbation would have acted at that state.  It is ARS's exploration at ``s``,
      as PPO's sigma is PPO's, and it gives the GA a per-state scale.
    """

    def __init__(self, spec: EnvSpec, cfg: ARSConfig, budget: int) -> None:
        self.cfg, self.budget, self.spec_steps = cfg, budget, int(spec.max_episode_steps)
        self.low, self.high = spec.act_low.astype(np.float32), spec.act_high.astype(np.float32)
        self.model = self.vecnorm = self.policy = self.candidates = None
        self.episodes: list[list[tuple]] = []
        self.weights: list[torch.Tensor] = []  # per episode: the candidate that acted
        self.inputs: list[np.ndarray] = []
        self.steps, self.first, self.loaded = 0, 0, -1
        self.race_checks: list[list[tuple]] = []  # collect.ars.race_by 'check': its episode
        self.race_weights: list[torch.Tensor] = []

    def attach(self, model, vecnorm) -> None:
        self.model, self.vecnorm = model, vecnorm
        self.policy = copy.deepcopy(model.policy)  # the acting candidate's weights

    def begin(self, candidates: torch.Tensor) -> None:
        self.candidates, self.first, self.loaded = (
            candidates.detach().clone(),
            len(self.episodes),
            -1,
        )

    def _acting(self) -> None:
        k = len(self.episodes) - self.first  # one episode a candidate
        if k != self.loaded:
            self.policy.load_from_vector(self.candidates[k].cpu())
            self.loaded = k

    def policy_input(self, obs: np.ndarray) -> np.ndarray:
        """``[B, obs]`` states -> the policy's inputs (normalised with the current statistics)."""
        x = obs if self.vecnorm is None else self.vecnorm.normalize_obs(obs)
        return np.asarray(x, np.float32)

    def theta(self, obs: np.ndarray) -> np.ndarray:
        if len(self.episodes) >= self.budget:  # no step of an episode past the budget
            raise _BudgetSpent
        self._acting()
        x = self.policy_input(obs[None])
        self.inputs.append(x[0])
        mu = _ars_action(self.policy, torch.as_tensor(x), self.low, self.high)[0]
        return np.concatenate([mu, np.full_like(mu, np.nan)]).astype(np.float32)

    def sigma(self, policy, x: torch.Tensor) -> np.ndarray:
        """[B, A] ARS's perturbation spread ``nu ||grad_w f_j(x; w)||`` of ``policy`` at inputs ``x``."""
        sigma = self.cfg.delta_std * _ars_action_grad_norm(policy, x, self.low, self.high)
        return np.maximum(sigma, SIGMA_MIN).astype(np.float32)

    def finish(self, rows: list[tuple]) -> None:
        x = torch.as_tensor(np.stack(self.inputs[-len(rows) :]))
        self.inputs = []
        sigma = self.sigma(self.policy, x)
        A, out = len(self.low), []
        for row, sg in zip(rows, sigma, strict=True):
            obs, theta, act = row[0], row[1], row[2]
            if not np.allclose(np.clip(theta[:A], self.low, self.high), act, atol=1e-4):
                raise RuntimeError("ARS collector: the recorded candidate did not act")
            out.append((obs, np.concatenate([theta[:A], sg]), act, *row[3:]))
        self.episodes.append(out)
        self.weights.append(self.candidates[self.loaded].clone())


def _ars_action(policy, x: torch.Tensor, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return _ars_mu(policy, x, policy(x), low, high).numpy()


def _ars_mu(policy, x, out: torch.Tensor, low: np.ndarray, high: np.ndarray) -> torch.Tensor:
    """The policy's action before SB3's clip: a squashed (tanh) output is mapped to the box."""
    if not policy.squash_output:
        return out
    lo, hi = torch.as_tensor(low), torch.as_tensor(high)
    return lo + 0.5 * (out + 1.0) * (hi - lo)


def _ars_action_grad_norm(policy, x: torch.Tensor, low, high) -> np.ndarray:
    """``||grad_w f_j(x; w)||`` for every row of ``x`` and action j: ``[B, A]``."""
    from torch.func import functional_call, jacrev, vmap

    params = {k: v.detach() for k, v in policy.named_parameters()}

    def f(p, xi):
        out = functional_call(policy.action_net, p, (xi[None],))
        return _ars_mu(policy, xi, out, low, high)[0]

    net = {k.removeprefix("action_net."): v for k, v in params.items()}
    jac = vmap(jacrev(f), in_dims=(None, 0))(net, x)
    sq = sum(j.reshape(len(x), len(low), -1).pow(2).sum(-1) for j in jac.values())
    return torch.sqrt(sq).numpy()


def ars_model(spec: EnvSpec, cfg: ARSConfig, seed: int, sink: _ARSSink | None = None):
    """sb3-contrib's ARS on one env (recording through ``sink`` when given), and its VecNormalize."""
    from sb3_contrib import ARS
    from stable_baselines3.common.env_util import make_vec_env

    class _RecordingARS(ARS):
        def evaluate_candidates(self, candidate_weights, callback, async_eval):
            if sink is not None:
                sink.begin(candidate_weights)
            return super().evaluate_candidates(candidate_weights, callback, async_eval)

        def _do_one_update(self, callback, async_eval) -> None:
            if sink is not None and len(sink.episodes) >= sink.budget:
                raise _BudgetSpent
            super()._do_one_update(callback, async_eval)

    def env_fn() -> gym.Env:
        env = spec.make()
        return _Recorder(env, sink) if sink is not None else env

    venv = make_vec_env(env_fn, n_envs=1, seed=seed)
    vecnorm = None  # ARS-V1: raw observations (ARS-V2's normalisation lost on Swimmer)
    model = _RecordingARS(
        "LinearPolicy",
        venv,
        n_delta=cfg.n_delta,
        n_top=cfg.n_top,
        learning_rate=cfg.learning_rate,
        delta_std=cfg.delta_std,
        zero_policy=True,
        policy_kwargs={"with_bias": False},
        seed=seed,
        verbose=0,
        device="cpu",
    )
    if sink is not None:
        sink.attach(model, vecnorm)
    return model, vecnorm


def _ars_round(
    spec: EnvSpec, cfg: CollectConfig, seed: int, m: int
) -> tuple[list[list[tuple]], int, SB3Actor, Callable[[list[tuple]], np.ndarray] | None]:
    """Round ``m`` of ARS: exactly N episodes (an unfinished last iteration makes no update),
    of at most ``collect.ars.rollout_steps`` steps; its episodes, env steps, final policy and
    the labeller ``collect.theta`` names (episode rows -> theta; None for 'acting').

    With ``collect.ars.learners`` L > 1 the round starts L independent learners, each for
    ``trial_episodes`` K episodes; the one whose trial holds the highest-return episode goes
    on alone for the round's other N - L K episodes (its learning uninterrupted: the same
    iterations as a learner that ran N - (L - 1) K episodes from the start).  The round's
    episodes are every learner's, in the order they ran (the trials learner by learner, then
    the winner's continuation); its policy, and the centre labels, are the winner's.

    With ``collect.ars.checks`` C > 0 the winner trains C ceil(limit / rollout_steps)
    episodes less, and its last C centres then act for one full-length episode each
    (:func:`ars_checks`): the round's policy is the best of them, and the checks end the
    round's episodes (fewer episodes than N, the same env steps at most)."""
    learners, win, K = ars_race(spec, cfg, seed, m)
    sink, model, vecnorm, _ = learners[win]
    ars = cfg.ars
    for _, _, vn, _ in learners:
        if vn is not None:
            vn.training = False
    checks, check_steps = ars_checks(spec, cfg, seed, m, sink, model)
    # in the order they ran: every learner's trial (and race check), the winner's
    # continuation, its checks
    episodes = [ep for sk, *_ in learners for ep in sk.episodes[:K] + sk.race_checks]
    episodes += sink.episodes[K:]
    steps = sum(sk.steps + sum(map(len, sk.race_checks)) for sk, *_ in learners) + check_steps
    if ars.pool_checks:  # a learner's race check may beat every check of the winner's
        j = pooled_pick(learners, checks)
        if j is not None:
            sink, model, vecnorm, _ = learners[j]
            model.policy.load_from_vector(sink.race_weights[0].detach().cpu().numpy())
    labels = {"acting": None, "final": _mu_of(model.policy, sink)}
    return episodes, steps, SB3Actor(model, vecnorm), labels[cfg.theta]


def ars_race(spec: EnvSpec, cfg: CollectConfig, seed: int, m: int):
    """Round ``m``'s learners trained as :func:`_ars_round` trains them: ``(learners, win,
    K)``, each learner ``(sink, model, vecnorm, torch RNG state)``, the winner's index (its
    training finished) and the trial's episodes K (with one learner: the round's training
    episodes, N less the checks' share)."""
    T = cfg.episode_steps(spec.max_episode_steps, spec.env_id)  # collect.ars.rollout_steps
    L, ars = cfg.ars.learners, cfg.ars
    train = cfg.ars_training_episodes(spec.max_episode_steps, spec.env_id)  # checks: fewer
    full, spec = spec, dataclasses.replace(spec, max_episode_steps=T)
    K = train if L == 1 else ars.trial_episodes  # L K <= N: CollectConfig checks it
    by_check = ars.race_by == "check"  # CollectConfig refuses it with one learner
    env = full.make() if by_check else None
    learners = []
    for j in range(L):  # learner 0 is the one-learner round's own (same seed)
        s = streams.SB3_MODEL.seed(seed, round=m)
        if j > 0:
            s = streams.ARS_LEARNER.seed(seed, round=m, learner=j)
        sink = _ARSSink(spec, ars, K)
        model, vecnorm = ars_model(spec, ars, s, sink)
        _ars_learn(model, sink, m)
        # ARS draws its directions from the global torch generator, which the next learner's
        # seeding resets: each learner's state is kept for a continuation
        learners.append((sink, model, vecnorm, torch.get_rng_state()))
        if by_check:  # its centre now, over the env's own limit
            centre = copy.deepcopy(model.policy)
            reset = streams.ARS_RACE_CHECK.seed(seed, round=m, learner=j)
            sink.race_checks.append(check_episode(env, centre, sink, reset))
            sink.race_weights.append(torch.as_tensor(centre.parameters_to_vector()))
    if by_check:
        env.close()
        win = int(np.argmax([_returns(x[0].race_checks)[0] for x in learners]))
    else:
        win = int(np.argmax([max(_returns(x[0].episodes)) for x in learners]))
    sink, model, vecnorm, rng = learners[win]
    if train > L * K:  # the winner goes on for the rest of the round, as if it had never paused
        torch.set_rng_state(rng)
        sink.budget = train - (L - 1) * K
        _ars_learn(model, sink, m)
    return learners, win, K


def pooled_pick(learners: list[tuple], checks: list[list[tuple]]) -> int | None:
    """``collect.ars.pool_checks``: the learner whose race check (its trial-end centre over the
    env's own limit) scored above every one of the winner's ``checks``, the best such; None
    where the winner's best check is the best of all (ties go to the winner's)."""
    best, pick = max(_returns(checks)), None
    for j, (sk, *_) in enumerate(learners):
        r = _returns(sk.race_checks)[0]
        if r > best:
            best, pick = r, j
    return pick


def ars_checks(
    spec: EnvSpec, cfg: CollectConfig, seed: int, m: int, sink: _ARSSink, model
) -> tuple[list[list[tuple]], int]:
    """Round ``m``'s check episodes (``collect.ars.checks``), appended to the winner's
    ``sink``: its final centre, then the centres of its last iterations (newest first), each
    acting deterministically for one episode of ``spec``'s own time limit (theta recorded as
    in training: the acting policy's mu and its perturbation sigma).  Loads the centre whose
    check scored highest into ``model.policy``; returns the checks' rows and env steps."""
    ars = cfg.ars
    if not ars.checks:
        return [], 0
    per = 2 * ars.n_delta
    n_it = len(sink.episodes) // per  # whole iterations: an unfinished one made no update
    W = torch.stack(sink.weights[: n_it * per]).reshape(n_it, per, -1).mean(1)
    final = torch.as_tensor(model.policy.parameters_to_vector())
    centres = [final] + [W[n_it - 1 - k] for k in range(ars.checks - 1)]
    env = spec.make()
    policy, episodes = copy.deepcopy(model.policy), []
    for k, w in enumerate(centres):
        policy.load_from_vector(w.detach().cpu().numpy())
        seed_k = streams.ARS_CHECK.seed(seed, round=m, check=k)
        episodes.append(check_episode(env, policy, sink, seed_k))
    env.close()
    best = int(np.argmax(_returns(episodes)))
    model.policy.load_from_vector(centres[best].detach().cpu().numpy())
    sink.episodes += episodes
    sink.weights += [w.detach().clone() for w in centres]
    return episodes, sum(len(ep) for ep in episodes)


def check_episode(env: gym.Env, policy, sink: _ARSSink, seed: int) -> list[tuple]:
    """One deterministic episode of ARS ``policy`` in ``env`` from a reset with ``seed``: its
    rows, theta = [mu, nu ||grad_w f||] as a training episode records it."""
    obs, _ = env.reset(seed=seed)
    obs, rows, done = np.asarray(obs, np.float32), [], False
    while not done:
        x = torch.as_tensor(sink.policy_input(obs[None]))
        mu = _ars_action(policy, x, sink.low, sink.high)[0].astype(np.float32)
        act = np.clip(mu, sink.low, sink.high)
        obs2, reward, term, trunc, _ = env.step(act)
        seen = np.asarray(obs2, np.float32)
        rows.append((obs, mu, act, float(reward), seen, bool(term), bool(trunc)))
        obs, done = seen, term or trunc
    sigma = sink.sigma(policy, torch.as_tensor(sink.policy_input(_states(rows))))
    A = len(sink.low)
    return [
        (r[0], np.concatenate([r[1][:A], sg]), *r[2:]) for r, sg in zip(rows, sigma, strict=True)
    ]


def _returns(episodes: list[list[tuple]]) -> list[float]:
    return [sum(float(r[3]) for r in ep) for ep in episodes]


def _ars_learn(model, sink: _ARSSink, m: int) -> None:
    """Train ``model`` until ``sink`` holds its budget of episodes (resumable: call again with a
    larger budget and the same learner goes on where it stopped)."""
    T = sink.spec_steps
    need = sink.budget - len(sink.episodes)
    try:
        model.learn(
            total_timesteps=need * T * 4 + 10,  # more than it needs
            reset_num_timesteps=False,
            progress_bar=False,
        )
    except _BudgetSpent:
        pass
    if len(sink.episodes) < sink.budget:
        raise ConfigError(
            f"collector 'ars' ended round {m} after {len(sink.episodes)} of {sink.budget}"
        )


def _mu_of(policy, sink: _ARSSink) -> Callable[[list[tuple]], np.ndarray]:
    """An episode's rows -> theta with mu = ``policy``'s pre-clip action (the acting sigma kept)."""
    A = len(sink.low)

    def theta_of(rows: list[tuple]) -> np.ndarray:
        x = torch.as_tensor(sink.policy_input(_states(rows)))
        mu = _ars_action(policy, x, sink.low, sink.high)
        return np.concatenate([mu, np.stack([r[1][A:] for r in rows])], 1).astype(np.float32)

    return theta_of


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
