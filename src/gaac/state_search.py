"""Stage 2 route 'state': the paper's per-state GA, judged in the learned model, with
policy-level acceptance (beyond the paper; the route the model issue asks to measure beside
the GA over whole policies, :mod:`gaac.policy_search`).

Per search iteration, starting from the policy trained on W_1:

1. the states: D_1's and those the current policy visits in the model (its rollouts from the
   search's training start states, every member), ``model.state_samples`` of them drawn;
2. per state, the paper's GA (:func:`gaac.ga.evolve`) improves the action mean mu inside
   ``mu(s) +- radius`` (the action box's bounds too); fitness = the pessimistic model value of
   taking that action, then following the current policy (a = mu) to the horizon;
3. stage 3 warm-started from the current policy is trained on every pooled state, labelled
   with the current policy's theta and the GA's mu where it improved;
4. the new policy is kept only if its model return on the held-out start states beats the
   current one's (:func:`gaac.policy_search.accept`); a rejection halves the radius.

Per-state steps, each improved on its own, can add up to a policy that leaves the states
they were taken at; step 4 is what keeps that from reaching the deployed policy.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import torch

from gaac import streams
from gaac.config import ModelConfig
from gaac.dataset import Transitions
from gaac.distill import distill
from gaac.dynamics import DynamicsModel
from gaac.ga import evolve
from gaac.nets import GaussianPolicy
from gaac.policy_search import (
    SearchResult,
    accept,
    finish_search,
    fit_search_model,
    labelled,
    scorer,
    stopped,
)
from gaac.progress import Reporter
from gaac.rollouts import (
    _shared_body,
    batched_mu,
    broken_floor,
    flat_weights,
    guarded,
    shared_rollout,
)


@torch.no_grad()
def q_values(
    model: DynamicsModel,
    policy: GaussianPolicy,
    states: torch.Tensor,
    actions: torch.Tensor,
    horizon: int,
    kappa: float,
) -> torch.Tensor:
    """[n] pessimistic model value of ``actions`` [n, A] (clipped to the box) at raw
    ``states`` [n, S], then ``policy`` (a = mu) for the rest of ``horizon`` steps: per member
    the return, then mean - kappa * std over the members."""
    E, (n, A) = model.members, actions.shape
    body, W, b = _shared_body(policy, flat_weights(policy)[None].to(states.device))
    a = torch.maximum(torch.minimum(actions, policy.act_high), policy.act_low)
    s = states.expand(E, -1, -1)
    none = torch.zeros(E, n, dtype=torch.bool, device=states.device)
    broken, nxt, r, p = guarded(model.step(s, a.expand(E, -1, -1)), s, none, broken_floor(model))
    noise = torch.zeros(max(horizon - 1, 0), 1, A, device=states.device)
    kc = torch.zeros(n, dtype=torch.long, device=states.device)
    Wn, bn = W.expand(n, -1, -1), b.expand(n, -1)
    ret = shared_rollout(model, policy, body, nxt, 1.0 - p, r, Wn, bn, kc, noise, 0.0, broken)
    return ret.mean(0) - kappa * ret.std(0, correction=0)


@torch.no_grad()
def visited_states(
    model: DynamicsModel, policy: GaussianPolicy, starts: torch.Tensor, horizon: int
) -> np.ndarray:
    """[m, S] the states ``policy`` (a = mu) visits in the model from ``starts`` [K, S], every
    member's rollout, while its survival is above one half."""
    E, (K, S) = model.members, starts.shape
    flat = flat_weights(policy)[None].to(starts.device)
    s = starts.expand(E, K, S).reshape(1, E * K, S)
    alive = torch.ones(E * K, device=starts.device)
    seen = []
    for _ in range(horizon):
        keep = alive > 0.5
        if not bool(keep.any()):
            break
        seen.append(s[0][keep].cpu().numpy())
        a = batched_mu(policy, flat, s)[0]
        a = torch.maximum(torch.minimum(a, policy.act_high), policy.act_low)
        nxt, _, p = model.step(s[0].reshape(E, K, S), a.reshape(E, K, -1))
        finite = torch.isfinite(nxt).all(-1).reshape(-1)
        s = torch.where(finite[:, None], nxt.reshape(E * K, S), s[0])[None]
        alive = alive * (1.0 - torch.nan_to_num(p.reshape(-1), nan=1.0)) * finite
    return np.concatenate(seen) if seen else np.zeros((0, S), np.float32)


def pooled(d1: Transitions, extra: np.ndarray) -> Transitions:
    """D_1's rows followed by ``extra`` states as rows of their own (only the state and theta
    of a row matter to stage 3; the rest is zero: they are not transitions of the env)."""
    m, A = len(extra), d1.act_dim
    f = lambda *shape: np.zeros(shape, np.float32)  # noqa: E731
    z = lambda dtype: np.zeros(m, dtype)  # noqa: E731
    more = Transitions(
        obs=extra.astype(np.float32), theta=f(m, d1.theta.shape[1]), delta=f(m),
        action=f(m, A), reward=f(m), next_obs=extra.astype(np.float32),
        terminated=z(bool), truncated=z(bool), round=z(np.int64), episode=z(np.int64),
        step=z(np.int64),
    )  # fmt: skip
    return Transitions(
        **{
            k.name: np.concatenate([getattr(d1, k.name), getattr(more, k.name)])
            for k in dataclasses.fields(Transitions)
        }
    )


def state_search(
    start: GaussianPolicy,
    model: DynamicsModel,
    d_o: Transitions,
    d1: Transitions,
    scaler,
    spec,
    cfg,
    device: str = "cpu",
    on_iteration: Callable[[int], None] | None = None,
) -> SearchResult:
    """The per-state GA in the model with policy-level acceptance, ``cfg.model.iterations``
    times from ``start`` (the policy trained on W_1); D_1 relabelled with the kept policy."""
    mcfg: ModelConfig = cfg.model
    seed, T, A = cfg.seed, spec.max_episode_steps, spec.act_dim
    dev = start.act_low.device
    sc = scorer(start, model, d_o, T, mcfg, seed)
    ga_cfg = dataclasses.replace(mcfg.ga, generations=mcfg.state_generations)
    ga_gen = streams.STATE_GA.torch(seed)
    pick = streams.STATE_SAMPLES.numpy(seed)
    current = start
    cur_val = float(sc.validate(flat_weights(current)[None].to(dev))[0])
    start_val, radius = cur_val, mcfg.state_radius
    kept, history, iterations = [], [], []
    for it in range(mcfg.iterations):
        visits = visited_states(model, current, sc.train_starts, T)
        pool = pooled(d1, visits)
        rows = pick.choice(len(pool), size=min(mcfg.state_samples, len(pool)), replace=False)
        x = torch.as_tensor(scaler(pool.obs), device=dev)
        with torch.no_grad():
            theta = current.params_scaled(x).clone()
        s = torch.as_tensor(pool.obs[rows], device=dev)
        mu0 = theta[rows, :A]
        lo = torch.maximum(mu0 - radius, current.act_low)
        hi = torch.minimum(mu0 + radius, current.act_high)

        def fitness(states: torch.Tensor, genes: torch.Tensor, pol=current) -> torch.Tensor:
            return q_values(model, pol, states, genes, T, mcfg.kappa)

        res = evolve(s, mu0, fitness, lo, hi, ga_cfg, ga_gen)
        for row in res.history:
            history.append({"iteration": it + 1, **row})
        better = res.improved
        theta[rows[better.cpu().numpy()], :A] = res.theta[better]
        targets = pool.with_theta(theta.cpu().numpy())
        cand = distill(targets, spec, scaler, cfg.distill, seed, device, init=current).policy
        cand_val = float(sc.validate(flat_weights(cand)[None].to(dev))[0])
        keep = bool(better.any()) and accept(cur_val, cand_val, mcfg.margin)
        iterations.append(
            {
                "iteration": it + 1,
                "states": len(rows),
                "visited_states": len(visits),
                "improved_states": int(better.sum()),
                "radius": radius,
                "validation_current": cur_val,
                "validation_best": cand_val,
                "kept": keep,
            }
        )
        kept.append(keep)
        if keep:
            current, cur_val = cand, cand_val
        else:
            radius = radius / 2
        if on_iteration is not None:
            on_iteration(it + 1)
        if stopped(kept, mcfg.stop_after):
            break
    w2 = labelled(current, d1, scaler(d1.obs))
    return SearchResult(current, w2, start_val, cur_val, kept, history, iterations)


def optimise_states_in_model(
    d_o: Transitions,
    d1: Transitions,
    spec,
    scaler,
    cfg,
    device: str = "cpu",
    reporter=None,
):
    """Stage 2, route 'state': W_1 -> policy -> model -> per-state GA, distilled, accepted
    only where the model's return of the distilled policy improves -> W_2 (D_1 relabelled)."""
    reporter = reporter or Reporter(False)
    mcfg, seed = cfg.model, cfg.seed
    start = distill(d1, spec, scaler, cfg.distill, seed, device).policy
    dyn = fit_search_model(d_o, spec, mcfg, seed, device, reporter)
    with reporter.stage("stage 2: per-state GA in the model", mcfg.iterations) as bar:
        res = state_search(start, dyn.model, d_o, d1, scaler, spec, cfg, device, bar)
    return finish_search(start, res, dyn, d1, scaler(d1.obs), spec, cfg, device)
