"""The GA over whole policies, judged in the learned model (stage 2's model route).

Candidates are weight vectors of the stage-3 network (all of them, or only the output layer's
mean part), starting from the policy trained on W_1.  A candidate's fitness is its
pessimistic model return: each of the E members of the dynamics ensemble rolls the candidate
out from the same K start states under the same action noise (common random numbers, so the
fitness is deterministic, as the GA assumes), and ``mean - kappa * std`` over the members'
mean returns is the score (:mod:`gaac.stage2.model.scoring`; with ``horizon_error``, its
H-step form from D_o's states, :mod:`gaac.stage2.model.value`).  The paper's operators (:func:`gaac.stage2.ga.evolve`: softmax selection,
derangement pairing, crossover, mutation inside the box B = w0 +- radius, best-ever, accept
only if better) run on the weight vectors, vectorised over the population.

The best candidate of a GA run is kept only if it also beats the current policy on held-out
start states under other noise (:func:`accept`); a rejected run leaves the policy as it was,
so the search can never return a policy the model judges worse than where it started.  With
``model.guards.success`` the starting policy also stays where D_1 reached the goal often
enough and the model rates the search's policy as failing (:func:`success_guard`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from gaac import streams
from gaac.config import ModelConfig, SearchConfig
from gaac.dataset import Transitions
from gaac.nets import GaussianPolicy
from gaac.stage2.ga import evolve
from gaac.stage2.model.dynamics import DynamicsModel
from gaac.stage2.model.rollouts import (
    amplitude_index,
    flat_weights,
    gene_index,
    gene_weights,
    with_amplitude,
    with_weights,
)
from gaac.stage2.model.scoring import Scorer, scorer
from gaac.stage2.model.value import Tail


def accept(current: float, candidate: float) -> bool:
    """Keep a candidate only if the model says it is better than the current policy on
    held-out start states (never a worse, never an equal one)."""
    return bool(np.isfinite(candidate) and candidate > current)


def reaches_goal(r: float, goal_return: float) -> bool:
    """Whether a model return says the policy reaches the goal (at least the task's
    ``goal_return``; a non-finite one never does): :func:`success_guard`'s rule."""
    return bool(np.isfinite(r) and r >= goal_return)


def goal_episodes(d1: Transitions) -> int:
    """How many of D_1's episodes reached the goal (ended by termination: the success test of
    the envs that have one)."""
    return len(np.unique(d1.episode_keys()[d1.terminated.astype(bool)]))


def search_start(policy: GaussianPolicy, cfg: SearchConfig) -> GaussianPolicy:
    """``policy`` (trained on W_1) as the search scores it: with its mean's amplitude, at the
    action half-range, where ``cfg.amplitude_gene`` searches one (it acts the same in the env)."""
    if cfg.amplitude_gene > 0 and policy.amplitude is None:
        return with_amplitude(policy)
    return policy


def success_guard(
    sc: Scorer, final: torch.Tensor, successes: int, need: int, goal_return: float | None
) -> dict | None:
    """``model.guards.success``'s verdict on the search's policy ``final`` [D]: None where the
    task has no goal return or D_1's ``successes`` fall short of ``need`` (the guard does not
    apply), else the policy's return alone on the held-out starts and ``deployed``, whether it
    reaches the goal return (a non-finite one never does)."""
    if need <= 0 or goal_return is None or successes < need:
        return None
    r = float(sc.validate_returns(final[None])[0])
    return {"successes": successes, "final": r, "deployed": reaches_goal(r, goal_return)}


@dataclass(frozen=True)
class SearchResult:
    policy: GaussianPolicy
    """The kept policy (the starting one where no candidate was accepted)."""
    w2: Transitions
    """D_1 relabelled with the kept policy's theta."""
    start_validation: float
    """Pessimistic model return of the starting policy on the validation start states."""
    final_validation: float
    kept: list[bool]
    """Per GA run: whether its best candidate was kept."""
    history: list[dict[str, float]]
    """Per GA run and generation: population fitness (training start states)."""
    iterations: list[dict[str, float]]
    """Per GA run: training and validation returns of the current and the best candidate."""
    success: dict | None = None
    """``model.guards.success``: D_1's successful episodes, the search's policy's return alone
    and whether it was deployed (None where the guard is off, does not apply or the search
    kept nothing)."""
    work: dict[str, int] = field(default_factory=dict)
    """What the search did: GA generations, candidates scored, and the rollouts' member steps."""


def obs_box(spec) -> tuple[np.ndarray, np.ndarray]:
    """The box the model's predicted states are clipped to: the env's observation box (inf
    where unbounded)."""
    S = spec.obs_dim
    lo = np.full(S, -np.inf) if spec.obs_low is None else np.asarray(spec.obs_low, np.float64)
    hi = np.full(S, np.inf) if spec.obs_high is None else np.asarray(spec.obs_high, np.float64)
    return lo.astype(np.float32), hi.astype(np.float32)


def search(
    policy: GaussianPolicy,
    model: DynamicsModel,
    d_o: Transitions,
    d1: Transitions,
    scaled_d1: np.ndarray,
    horizon: int,
    cfg: ModelConfig,
    seed: int,
    on_generation: Callable[[int, str], None] | None = None,
    successes: int = 0,
    goal_return: float | None = None,
    tail: Tail | None = None,
) -> SearchResult:
    """Improve ``policy`` (trained on W_1) by the GA in the model (``cfg.search``); relabel
    D_1 with the result.  ``successes``: D_1's episodes that reached the goal, and
    ``goal_return`` the task's (``cfg.guards.success``); ``tail``: the H-step form's value."""
    guards, cfg = cfg.guards, cfg.search
    dev = policy.act_low.device
    policy = search_start(policy, cfg)
    sc = scorer(policy, model, d_o, horizon, cfg, seed, tail)
    idx = gene_index(policy, cfg.genes).to(dev)
    head, n = gene_index(policy, "head").to(dev), idx.numel()  # the scale gene's weights
    amp = None  # the amplitude gene's positions and ceiling
    if cfg.amplitude_gene > 0:
        amp = (amplitude_index(policy).to(dev), (policy.act_high - policy.act_low) / 2)

    def candidates(cur: torch.Tensor, genes: torch.Tensor) -> torch.Tensor:
        return gene_weights(cur, genes, idx, head if cfg.scale_gene > 0 else None, amp)

    ga_gen = streams.SEARCH_GA.torch(seed)
    current = flat_weights(policy).to(dev)
    cur_val = float(sc.validate(current[None])[0])
    start_val, kept, history, iterations = cur_val, [], [], []
    first = (current, cur_val)  # the starting policy, where a guard may send the search back
    done, best = 0, [-float("inf")]  # the best training score any candidate has had
    for it in range(cfg.iterations):

        def fitness(_states: torch.Tensor, genes: torch.Tensor, cur=current) -> torch.Tensor:
            scores = sc.train(candidates(cur, genes))
            finite = scores[torch.isfinite(scores)]
            if finite.numel():
                best[0] = max(best[0], float(finite.max()))
            return scores

        genes0, lo, hi = _start_genes(current, idx, cfg)

        def tick(u: int, _rows: int, offset=done) -> None:
            if on_generation is not None:
                on_generation(offset + u, f"best model return {best[0]:.2f}")

        res = evolve(torch.zeros(1, 0, device=dev), genes0, fitness, lo, hi, cfg.ga, ga_gen, tick)
        done += cfg.ga.generations
        for row in res.history:
            history.append({"iteration": it + 1, **row})
        cand = candidates(current, res.theta)[0]
        cand_val = float(sc.validate(cand[None])[0]) if bool(res.improved[0]) else cur_val
        keep = bool(res.improved[0]) and accept(cur_val, cand_val)
        record = {"iteration": it + 1, "train_current": float(res.original_fitness[0])}
        record.update(train_best=float(res.final_fitness[0]), validation_current=cur_val)
        record.update(validation_best=cand_val, kept=keep)
        iterations.append({**record, **_genes_record(res, current, cand, n, amp, sc, cfg)})
        kept.append(keep)
        if keep:
            current, cur_val = cand, cand_val
    success = None
    if any(kept):
        success = success_guard(sc, current, successes, guards.success, goal_return)
        if success is not None and not success["deployed"]:  # the model says it fails
            current, cur_val = first
    final = with_weights(policy, current.cpu())
    w2 = labelled(final, d1, scaled_d1)
    return SearchResult(
        final, w2, start_val, cur_val, kept, history, iterations, success, _work(sc, history)
    )


def _work(sc: Scorer, history: list[dict]) -> dict:
    """What the search did: GA generations, candidates scored, the rollouts' member steps and
    the share of rollouts that diverged."""
    t = sc.tally
    return {
        "generations": len(history),
        "candidates": t.candidates,
        "rollout_steps": t.steps,
        "diverged": t.diverged / max(t.rollouts, 1),
    }


def _start_genes(current: torch.Tensor, idx: torch.Tensor, cfg: SearchConfig):
    """A GA run's start [1, G] (the current policy's genes, then the scale and amplitude
    factors at 1, where searched) and its box: the genes +- ``cfg.radius``, each factor
    1 +- its gene's width."""
    genes0 = current[idx][None]
    lo, hi = genes0[0] - cfg.radius, genes0[0] + cfg.radius
    one = torch.ones(1, 1, device=genes0.device, dtype=genes0.dtype)
    for s in (cfg.scale_gene, cfg.amplitude_gene):  # factors on the head, the amplitude
        if s > 0:
            genes0 = torch.cat([genes0, one], 1)
            lo, hi = torch.cat([lo, one[0] - s]), torch.cat([hi, one[0] + s])
    return genes0, lo, hi


def _genes_record(res, current, cand, n: int, amp, sc: Scorer, cfg: SearchConfig) -> dict:
    """What a GA run's best candidate ``cand`` searched beside its weights: the factor it puts
    on the mean head, its amplitude per action, the closed loop's radius (both policies)."""
    out: dict = {}
    if cfg.scale_gene > 0:
        out["scale"] = float(res.theta[0, n])
    if amp is not None:
        out["amplitude"] = [float(a) for a in cand[amp[0]]]
    if cfg.balance_rho > 0:  # where the closed loop's balance point stands
        rho, _ = sc.rho(torch.stack([current, cand]))
        out.update(rho_current=float(rho[0]), rho_best=float(rho[1]))
    return out


def labelled(policy: GaussianPolicy, d1: Transitions, scaled_d1: np.ndarray) -> Transitions:
    """D_1 relabelled with ``policy``'s theta at its (scaled) states: W_2."""
    with torch.no_grad():
        x = torch.as_tensor(scaled_d1, device=policy.act_low.device)
        return d1.with_theta(policy.params_scaled(x).cpu().numpy())
