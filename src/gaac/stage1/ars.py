"""sb3-contrib's ARS as GAAC's stage 1: rounds of a race of learners, their perturbed
candidates' episodes recorded with the acting candidate's [mu, sigma] (:class:`_ARSSink`).

Used by :func:`gaac.stage1.sb3_collect.collect_sb3` for ``collect.collector 'ars'``.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from gaac import streams
from gaac.config import ARSConfig, CollectConfig
from gaac.envs import EnvSpec
from gaac.errors import ConfigError
from gaac.nets import SIGMA_MIN
from gaac.stage1.sb3 import Recorder, SB3Actor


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
        return Recorder(env, sink) if sink is not None else env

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


def ars_round(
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
        win = int(np.argmax([episode_returns(x[0].race_checks)[0] for x in learners]))
    else:
        win = int(np.argmax([max(episode_returns(x[0].episodes)) for x in learners]))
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
    best, pick = max(episode_returns(checks)), None
    for j, (sk, *_) in enumerate(learners):
        r = episode_returns(sk.race_checks)[0]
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
    best = int(np.argmax(episode_returns(episodes)))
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
    sigma = sink.sigma(policy, torch.as_tensor(sink.policy_input(episode_states(rows))))
    A = len(sink.low)
    return [
        (r[0], np.concatenate([r[1][:A], sg]), *r[2:]) for r, sg in zip(rows, sigma, strict=True)
    ]


def episode_returns(episodes: list[list[tuple]]) -> list[float]:
    return [sum(float(r[3]) for r in ep) for ep in episodes]


def episode_states(rows: list[tuple]) -> np.ndarray:
    """[L, S] the states of an episode's rows."""
    return np.stack([r[0] for r in rows])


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
        x = torch.as_tensor(sink.policy_input(episode_states(rows)))
        mu = _ars_action(policy, x, sink.low, sink.high)
        return np.concatenate([mu, np.stack([r[1][A:] for r in rows])], 1).astype(np.float32)

    return theta_of
