"""The GA over whole policies, judged in the learned model (stage 2's model route).

Candidates are weight vectors of the stage-3 network (all of them, or only the output layer's
mean part), starting from the policy trained on W_1.  A candidate's fitness is its
pessimistic model return: each of the E members of the dynamics ensemble rolls the candidate
out from the same K start states under the same action noise (common random numbers, so the
fitness is deterministic, as the GA assumes), and ``mean - kappa * std`` over the members'
mean returns is the score.  The paper's operators (:func:`gaac.stage2.ga.evolve`: softmax selection,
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
from gaac.config import BALANCE_WEIGHT, ModelConfig, SearchConfig
from gaac.dataset import Transitions
from gaac.nets import GaussianPolicy
from gaac.stage2.ga import evolve
from gaac.stage2.model.balance import balance_points, closed_loop_rho, probe_starts
from gaac.stage2.model.dynamics import DynamicsModel
from gaac.stage2.model.rollouts import (
    Draws,
    Tally,
    amplitude_index,
    batched_mu,
    flat_weights,
    gene_index,
    gene_weights,
    pessimistic,
    returns_of,
    with_amplitude,
    with_weights,
)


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


def _first_box(d_o: Transitions) -> tuple[np.ndarray, np.ndarray]:
    first = d_o.obs[d_o.step == 0]
    return first.min(0), first.max(0)


def start_states(d_o: Transitions, k: int, gen: np.random.Generator) -> np.ndarray:
    """[k, S] drawn like D_o's first states: uniform per dimension over their observed range."""
    lo, hi = _first_box(d_o)
    return (lo + (hi - lo) * gen.random((k, lo.shape[0]))).astype(np.float32)


BALANCE_INITS = 8
"""Stratified start points of the balance-point search (``model.search.balance_probes``)."""


def stratified_starts(d_o: Transitions, k: int, gen: np.random.Generator) -> np.ndarray:
    """[k, S] a Latin hypercube over D_o's first-state box: each dimension's range cut in k
    equal strata, one state in each (no region of the start distribution wider than 1/k of a
    dimension goes unvisited, as iid draws leave some)."""
    lo, hi = _first_box(d_o)
    S = lo.shape[0]
    strata = np.stack([gen.permutation(k) for _ in range(S)], 1)  # [k, S]
    u = (strata + gen.random((k, S))) / k
    return (lo + (hi - lo) * u).astype(np.float32)


def rollout_draws(
    k: int,
    d_o: Transitions,
    horizon: int,
    act_dim: int,
    rng: np.random.Generator,
    gen: torch.Generator,
    device,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(starts [k, S], noise [horizon, k, A])``: ``k`` start states drawn like D_o's first
    states from ``rng``, their standard-normal action noise from ``gen``."""
    starts = torch.as_tensor(start_states(d_o, k, rng), device=device)
    noise = torch.randn(horizon, k, act_dim, generator=gen).to(device)
    return starts, noise


@dataclass(frozen=True)
class Scorer:
    """A search's start states and noise: ``train(flat)`` scores candidates [P, D] for the
    GA, ``validate(flat)`` on the held-out starts (both pessimistic model returns, [P]),
    both fixed for the whole search."""

    model: DynamicsModel
    policy: GaussianPolicy
    cfg: SearchConfig
    train_starts: torch.Tensor
    train_noise: torch.Tensor
    val_starts: torch.Tensor
    val_noise: torch.Tensor
    box: tuple[torch.Tensor, torch.Tensor]
    """D_o's first-state box, where ``cfg.balance_probes`` looks for balance points."""
    balance_inits: torch.Tensor
    """[M, S] where the balance-point search starts (stratified over the box)."""
    tally: Tally = field(default_factory=Tally)
    """The work of every rollout scored so far."""

    def _score(self, flat: torch.Tensor, starts: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        c = self.cfg
        draws = [Draws(starts, noise, c.action_noise)]
        if not (c.balance_probes or c.balance_rho > 0):
            returns = returns_of(self.model, self.policy, flat, draws, self.tally)[0]
            return pessimistic(returns, c.kappa)
        points, found = self.balance(flat)
        if c.balance_probes:  # the probes roll out in the same batch
            draws.append(self.probe_draws(flat, noise.shape[0], points, found))
        returns = torch.cat(returns_of(self.model, self.policy, flat, draws, self.tally), -1)
        score = pessimistic(returns, c.kappa)
        if c.balance_rho > 0:
            score = score - BALANCE_WEIGHT * self.rho_shortfall(flat, points, found)
        return score

    def _mu(self, flat: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        pol = self.policy
        return lambda states: batched_mu(pol, flat, states)

    def balance(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each member's balance point of each candidate in D_o's first-state box
        (gaac.stage2.model.balance.balance_points): ``(points [E, P, S], found [E, P])``."""
        lo, hi = self.box
        pol = self.policy
        act_box = (pol.act_low, pol.act_high)
        return balance_points(
            self.model, self._mu(flat), flat.shape[0], lo, hi, self.balance_inits, act_box
        )

    def probe_draws(self, flat: torch.Tensor, horizon: int, points=None, found=None) -> Draws:
        """The noise-free rollouts of each candidate in each member from just beside that
        candidate's balance point in that member (gaac.stage2.model.balance), over the
        ``horizon``; ordinary start states where it has none in the box.  The balance points
        are ``points``/``found`` where given, else found here."""
        if points is None:
            points, found = self.balance(flat)
        lo, hi = self.box
        starts = probe_starts(
            points, found, self.balance_inits[:2], lo, hi, self.cfg.balance_offset
        )
        zeros = torch.zeros(horizon, 2, self.policy.act_dim, device=flat.device)
        return Draws(starts, zeros, 0.0)

    def probe_returns(self, flat: torch.Tensor, horizon: int, points=None, found=None):
        """[P, E, 2] each member's return of each candidate on :meth:`probe_draws`."""
        draws = self.probe_draws(flat, horizon, points, found)
        return returns_of(self.model, self.policy, flat, [draws], self.tally)[0]

    def rho(self, flat: torch.Tensor, points=None, found=None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(rho [P], any_found [P])``: the spectral radius of each candidate's closed loop at
        its balance point in the model (gaac.stage2.model.balance.closed_loop_rho; 1 where no member has
        one in the box), at ``points``/``found`` where given, else found here."""
        if points is None:
            points, found = self.balance(flat)
        pol = self.policy
        act_box = (pol.act_low, pol.act_high)
        return closed_loop_rho(self.model, self._mu(flat), points, found, act_box)

    def rho_shortfall(self, flat: torch.Tensor, points, found) -> torch.Tensor:
        """[P] how far each candidate's radius falls short of ``balance_rho`` (0 where it does
        not, and where no member has a balance point in the box)."""
        rho, any_found = self.rho(flat, points, found)
        short = (self.cfg.balance_rho - rho).clamp_min(0)
        return torch.where(any_found, short, torch.zeros_like(short))

    def train(self, flat: torch.Tensor) -> torch.Tensor:
        return self._score(flat, self.train_starts, self.train_noise)

    def validate(self, flat: torch.Tensor) -> torch.Tensor:
        return self._score(flat, self.val_starts, self.val_noise)

    def validate_returns(self, flat: torch.Tensor) -> torch.Tensor:
        """[P] the pessimistic model return on the held-out starts alone: no balance probes,
        no radius penalty (``model.guards.success``)."""
        c = self.cfg
        draws = [Draws(self.val_starts, self.val_noise, c.action_noise)]
        return pessimistic(returns_of(self.model, self.policy, flat, draws, self.tally)[0], c.kappa)


def scorer(
    policy: GaussianPolicy,
    model: DynamicsModel,
    d_o: Transitions,
    horizon: int,
    cfg: SearchConfig,
    seed: int,
) -> Scorer:
    """The start states (drawn like D_o's first states) and action noise of one search, from
    the run's own streams: the same seed gives the same scorer."""
    dev, A = policy.act_low.device, policy.act_dim
    rng, gen = streams.SEARCH_STARTS.numpy(seed), streams.SEARCH_NOISE.torch(seed)
    draw = (d_o, horizon, A, rng, gen, dev)
    train_s, train_n = rollout_draws(cfg.starts, *draw)
    val_s, val_n = rollout_draws(cfg.validation_starts, *draw)
    lo, hi = (torch.as_tensor(b, device=dev) for b in _first_box(d_o))
    inits = stratified_starts(d_o, BALANCE_INITS, streams.SEARCH_BALANCE.numpy(seed))
    inits_t = torch.as_tensor(inits, device=dev)
    return Scorer(model, policy, cfg, train_s, train_n, val_s, val_n, (lo, hi), inits_t)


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
) -> SearchResult:
    """Improve ``policy`` (trained on W_1) by the GA in the model (``cfg.search``); relabel
    D_1 with the result.  ``successes``: D_1's episodes that reached the goal, and
    ``goal_return`` the task's (``cfg.guards.success``)."""
    guards, cfg = cfg.guards, cfg.search
    dev = policy.act_low.device
    policy = search_start(policy, cfg)
    sc = scorer(policy, model, d_o, horizon, cfg, seed)
    idx = gene_index(policy, cfg.genes).to(dev)
    head, n = gene_index(policy, "head").to(dev), idx.numel()  # the scale gene's weights
    amp = None
    if cfg.amplitude_gene > 0:  # the amplitude gene's positions and ceiling
        half = (policy.act_high - policy.act_low) / 2
        amp = (amplitude_index(policy).to(dev), half)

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

        genes0 = current[idx][None]
        lo, hi = genes0[0] - cfg.radius, genes0[0] + cfg.radius
        one = torch.ones(1, 1, device=dev, dtype=genes0.dtype)
        for s in (cfg.scale_gene, cfg.amplitude_gene):  # factors on the head, the amplitude
            if s > 0:
                genes0 = torch.cat([genes0, one], 1)
                lo, hi = torch.cat([lo, one[0] - s]), torch.cat([hi, one[0] + s])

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
        iterations.append(
            {
                "iteration": it + 1,
                "train_current": float(res.original_fitness[0]),
                "train_best": float(res.final_fitness[0]),
                "validation_current": cur_val,
                "validation_best": cand_val,
                "kept": keep,
            }
        )
        if cfg.scale_gene > 0:  # the factor the run's best candidate puts on the mean head
            iterations[-1]["scale"] = float(res.theta[0, n])
        if amp is not None:  # the amplitude the run's best candidate has (per action)
            iterations[-1]["amplitude"] = [float(a) for a in cand[amp[0]]]
        if cfg.balance_rho > 0:  # where the closed loop's balance point stands (both policies)
            rho, _ = sc.rho(torch.stack([current, cand]))
            iterations[-1].update(rho_current=float(rho[0]), rho_best=float(rho[1]))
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
    work = {"generations": len(history), "candidates": sc.tally.candidates}
    work["rollout_steps"] = sc.tally.steps
    return SearchResult(final, w2, start_val, cur_val, kept, history, iterations, success, work)


def labelled(policy: GaussianPolicy, d1: Transitions, scaled_d1: np.ndarray) -> Transitions:
    """D_1 relabelled with ``policy``'s theta at its (scaled) states: W_2."""
    with torch.no_grad():
        x = torch.as_tensor(scaled_d1, device=policy.act_low.device)
        return d1.with_theta(policy.params_scaled(x).cpu().numpy())
