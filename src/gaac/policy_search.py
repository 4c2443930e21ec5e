"""Stage 2 at the level of what is deployed: the GA over whole policies, judged in the model.

Candidates are weight vectors of the stage-3 network (all of them, or only the output layer's
mean part), starting from the policy trained on W_1.  A candidate's fitness is its
pessimistic model return: each of the E members of the dynamics ensemble rolls the candidate
out from the same K start states under the same action noise (common random numbers, so the
fitness is deterministic, as the GA assumes), and ``mean - kappa * std`` over the members'
mean returns is the score.  The paper's operators (:func:`gaac.ga.evolve`: softmax selection,
derangement pairing, crossover, mutation inside the box B = w0 +- radius, best-ever, accept
only if better) run on the weight vectors, vectorised over the population.

The best candidate of a GA run is kept only if it also beats the current policy on held-out
start states under other noise (:func:`accept`); a rejected run leaves the policy as it was,
so the search can never return a policy the model judges worse than where it started.  With
``model.return_guard`` the starting policy also stays where the search's policy has the lower
return alone (:func:`return_guard`), and with ``model.success_guard`` where D_1 reached the
goal often enough and the model rates the search's policy as failing (:func:`success_guard`).
The kept policy relabels D_1's states with its theta:
that is W_2, the optimised dataset.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from gaac import streams
from gaac.balance import balance_points, closed_loop_rho, probe_starts
from gaac.config import ModelConfig
from gaac.dataset import Transitions
from gaac.distill import distill
from gaac.dynamics import DynamicsModel, fit_dynamics
from gaac.evaluate import returns_on_seeds
from gaac.ga import evolve
from gaac.nets import GaussianPolicy
from gaac.optimise import Stage2Result
from gaac.progress import Reporter
from gaac.rollouts import (
    amplitude_index,
    batched_mu,
    flat_weights,
    gene_index,
    gene_weights,
    model_returns,
    pessimistic,
    with_amplitude,
    with_weights,
)


def stopped(kept: list[bool], stop_after: int) -> bool:
    """Whether the last ``stop_after`` GA runs were all rejected (never where it is 0)."""
    return stop_after > 0 and len(kept) >= stop_after and not any(kept[-stop_after:])


def accept(current: float, candidate: float, margin: float) -> bool:
    """Keep a candidate only if the model says it is better than the current policy by more
    than ``margin`` on held-out start states (never a worse, never an equal one)."""
    return bool(np.isfinite(candidate) and candidate > current + margin)


def return_guard(sc: Scorer, start: torch.Tensor, final: torch.Tensor) -> dict:
    """``model.return_guard``'s verdict on the search's policy ``final`` [D] against the
    starting one ``start`` [D]: their returns alone on the held-out starts
    (:meth:`Scorer.validate_returns`) and ``deployed``, whether ``final`` keeps its place
    (its return at least the start's; a non-finite one never does)."""
    r = sc.validate_returns(torch.stack([start, final]))
    r_start, r_final = float(r[0]), float(r[1])
    return {"start": r_start, "final": r_final, "deployed": keeps_return(r_start, r_final)}


def keeps_return(r_start: float, r_final: float) -> bool:
    """:func:`return_guard`'s rule on the two returns alone: the search's policy keeps its
    place where its return is at least the start's (a non-finite one never does; a
    non-finite start never holds it back)."""
    return bool(np.isfinite(r_final) and (r_final >= r_start or not np.isfinite(r_start)))


SUCCESS_RETURN = 0.0
"""``model.success_guard``'s floor: on MountainCarContinuous an episode that reaches the goal
earns 100 less at most 99.9 of energy, one that does not earns at most 0."""


def reaches_goal(r: float) -> bool:
    """Whether a model return says the policy reaches the goal (at least
    :data:`SUCCESS_RETURN`; a non-finite one never does): :func:`success_guard`'s rule."""
    return bool(np.isfinite(r) and r >= SUCCESS_RETURN)


def goal_episodes(d1: Transitions) -> int:
    """How many of D_1's episodes reached the goal (ended by termination: the success test of
    the envs that have one)."""
    return len(np.unique(d1.episode_keys()[d1.terminated.astype(bool)]))


def search_start(policy: GaussianPolicy, cfg: ModelConfig) -> GaussianPolicy:
    """``policy`` (trained on W_1) as the search scores it: with its mean's amplitude, at the
    action half-range, where ``cfg.amplitude_gene`` searches one (it acts the same in the env)."""
    if cfg.amplitude_gene > 0 and policy.amplitude is None:
        return with_amplitude(policy)
    return policy


def _has_success(spec) -> bool:
    return bool(spec.has_success)


def success_guard(sc: Scorer, final: torch.Tensor, successes: int, need: int) -> dict | None:
    """``model.success_guard``'s verdict on the search's policy ``final`` [D]: None where D_1's
    ``successes`` fall short of ``need`` (the guard does not apply), else the policy's return
    alone on the held-out starts and ``deployed``, whether it is at least
    :data:`SUCCESS_RETURN` (a non-finite one never is)."""
    if need <= 0 or successes < need:
        return None
    r = float(sc.validate_returns(final[None])[0])
    return {"successes": successes, "final": r, "deployed": reaches_goal(r)}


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
    choice: dict | None = None
    """``model.final_starts``: the kept iterates' returns on the fresh start states, and the
    one deployed (None where the last kept policy is, as by default)."""
    guard: dict | None = None
    """``model.return_guard``: the starting and the search's policy's returns alone on the
    held-out starts, and whether the search's was deployed (None where the guard is off or
    the search kept nothing)."""
    success: dict | None = None
    """``model.success_guard``: D_1's successful episodes, the search's policy's return alone
    and whether it was deployed (None where the guard is off, does not apply or the search
    kept nothing)."""


def state_box(d_o: Transitions, spec, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """The box the model's states are clipped to: the env's observation box, and for 'data'
    also D_o's observed range (states and next states) widened by 10 % of it each side."""
    S = d_o.obs.shape[1]
    lo = np.full(S, -np.inf) if spec.obs_low is None else np.asarray(spec.obs_low, np.float64)
    hi = np.full(S, np.inf) if spec.obs_high is None else np.asarray(spec.obs_high, np.float64)
    if kind == "data":
        seen = np.concatenate([d_o.obs, d_o.next_obs])
        s_lo, s_hi = seen.min(0), seen.max(0)
        pad = 0.1 * (s_hi - s_lo)
        lo, hi = np.maximum(lo, s_lo - pad), np.minimum(hi, s_hi + pad)
    return lo.astype(np.float32), hi.astype(np.float32)


def _first_box(d_o: Transitions) -> tuple[np.ndarray, np.ndarray]:
    first = d_o.obs[d_o.step == 0]
    return first.min(0), first.max(0)


def start_states(d_o: Transitions, k: int, gen: np.random.Generator) -> np.ndarray:
    """[k, S] drawn like D_o's first states: uniform per dimension over their observed range."""
    lo, hi = _first_box(d_o)
    return (lo + (hi - lo) * gen.random((k, lo.shape[0]))).astype(np.float32)


BALANCE_INITS = 8
"""Stratified start points of the balance-point search (``model.balance_probes``)."""


def stratified_starts(d_o: Transitions, k: int, gen: np.random.Generator) -> np.ndarray:
    """[k, S] a Latin hypercube over D_o's first-state box: each dimension's range cut in k
    equal strata, one state in each (no region of the start distribution wider than 1/k of a
    dimension goes unvisited, as iid draws leave some)."""
    lo, hi = _first_box(d_o)
    S = lo.shape[0]
    strata = np.stack([gen.permutation(k) for _ in range(S)], 1)  # [k, S]
    u = (strata + gen.random((k, S))) / k
    return (lo + (hi - lo) * u).astype(np.float32)


def with_clean(
    starts: torch.Tensor, noise: torch.Tensor, d_o: Transitions, k: int, gen: np.random.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """``starts`` [K, S] and ``noise`` [T, K, A] with ``k`` stratified start states appended,
    their noise zero: those rollouts act as the deployed policy does (a = mu)."""
    if k == 0:
        return starts, noise
    clean = torch.as_tensor(stratified_starts(d_o, k, gen), device=starts.device)
    zeros = noise.new_zeros(noise.shape[0], k, noise.shape[2])
    return torch.cat([starts, clean]), torch.cat([noise, zeros], 1)


def rollout_draws(
    k: int,
    d_o: Transitions,
    horizon: int,
    act_dim: int,
    clean: int,
    rng: np.random.Generator,
    gen: torch.Generator,
    clean_rng: np.random.Generator,
    device,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(starts [k + clean, S], noise [horizon, k + clean, A])``: ``k`` start states drawn
    like D_o's first states from ``rng``, their standard-normal action noise from ``gen``, and
    ``clean`` noise-free stratified ones from ``clean_rng`` (:func:`with_clean`)."""
    starts = torch.as_tensor(start_states(d_o, k, rng), device=device)
    noise = torch.randn(horizon, k, act_dim, generator=gen).to(device)
    return with_clean(starts, noise, d_o, clean, clean_rng)


@dataclass(frozen=True)
class Scorer:
    """A search's start states and noise: ``train(flat)`` scores candidates [P, D] for the
    GA, ``validate(flat)`` on the held-out starts (both pessimistic model returns, [P]).  The
    held-out ones are fixed for the whole search; the training ones too, unless
    ``model.resample`` gives each later GA run its own (:func:`resampled`)."""

    model: DynamicsModel
    policy: GaussianPolicy
    cfg: ModelConfig
    train_starts: torch.Tensor
    train_noise: torch.Tensor
    val_starts: torch.Tensor
    val_noise: torch.Tensor
    box: tuple[torch.Tensor, torch.Tensor]
    """D_o's first-state box, where ``cfg.balance_probes`` looks for balance points."""
    balance_inits: torch.Tensor
    """[M, S] where the balance-point search starts (stratified over the box)."""

    def _score(self, flat: torch.Tensor, starts: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        c = self.cfg
        returns = model_returns(self.model, self.policy, flat, starts, noise, c.action_noise)
        if not (c.balance_probes or c.balance_rho > 0):
            return pessimistic(returns, c.kappa, c.tail)
        points, found = self.balance(flat)
        if c.balance_probes:
            probes = self.probe_returns(flat, noise.shape[0], points, found)
            returns = torch.cat([returns, probes], -1)
        score = pessimistic(returns, c.kappa, c.tail)
        if c.balance_rho > 0:
            score = score - c.balance_weight * self.rho_shortfall(flat, points, found)
        return score

    def _mu(self, flat: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        pol = self.policy
        return lambda states: batched_mu(pol, flat, states)

    def balance(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each member's balance point of each candidate in D_o's first-state box
        (gaac.balance.balance_points): ``(points [E, P, S], found [E, P])``."""
        lo, hi = self.box
        pol = self.policy
        act_box = (pol.act_low, pol.act_high)
        return balance_points(
            self.model, self._mu(flat), flat.shape[0], lo, hi, self.balance_inits, act_box
        )

    def probe_returns(self, flat: torch.Tensor, horizon: int, points=None, found=None):
        """[P, E, 2] each member's noise-free return of each candidate from just beside that
        candidate's balance point in that member (gaac.balance), over ``balance_horizon`` of
        the ``horizon``; ordinary start states where it has none in the box.  The balance
        points are ``points``/``found`` where given, else found here."""
        if points is None:
            points, found = self.balance(flat)
        lo, hi = self.box
        pol = self.policy
        starts = probe_starts(
            points, found, self.balance_inits[:2], lo, hi, self.cfg.balance_offset
        )
        steps = max(1, int(round(self.cfg.balance_horizon * horizon)))
        zeros = torch.zeros(steps, 2, pol.act_dim, device=flat.device)
        return model_returns(self.model, pol, flat, starts, zeros, 0.0)

    def rho(self, flat: torch.Tensor, points=None, found=None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(rho [P], any_found [P])``: the spectral radius of each candidate's closed loop at
        its balance point in the model (gaac.balance.closed_loop_rho; 1 where no member has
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
        no radius penalty (``model.return_guard``)."""
        c = self.cfg
        returns = model_returns(
            self.model, self.policy, flat, self.val_starts, self.val_noise, c.action_noise
        )
        return pessimistic(returns, c.kappa, c.tail)


def scorer(
    policy: GaussianPolicy,
    model: DynamicsModel,
    d_o: Transitions,
    horizon: int,
    cfg: ModelConfig,
    seed: int,
) -> Scorer:
    """The start states (drawn like D_o's first states) and action noise of one search, from
    the run's own streams: the same seed gives the same scorer."""
    dev, A = policy.act_low.device, policy.act_dim
    rng, gen = streams.SEARCH_STARTS.numpy(seed), streams.SEARCH_NOISE.torch(seed)
    clean_rng = streams.SEARCH_CLEAN.numpy(seed)
    draw = (d_o, horizon, A, cfg.clean_starts, rng, gen, clean_rng, dev)
    train_s, train_n = rollout_draws(cfg.starts, *draw)
    val_s, val_n = rollout_draws(cfg.validation_starts, *draw)
    lo, hi = (torch.as_tensor(b, device=dev) for b in _first_box(d_o))
    inits = stratified_starts(d_o, BALANCE_INITS, streams.SEARCH_BALANCE.numpy(seed))
    inits_t = torch.as_tensor(inits, device=dev)
    return Scorer(model, policy, cfg, train_s, train_n, val_s, val_n, (lo, hi), inits_t)


def resampled(sc: Scorer, d_o: Transitions, seed: int, iteration: int) -> Scorer:
    """``sc`` with the training start states and action noise of GA run ``iteration`` (0 the
    first: ``sc``'s own) drawn afresh from their own streams, the held-out ones kept
    (``model.resample``)."""
    if iteration == 0:
        return sc
    cfg, horizon = sc.cfg, sc.train_noise.shape[0]
    rng = streams.SEARCH_RESAMPLE_STARTS.numpy(seed, iteration=iteration)
    gen = streams.SEARCH_RESAMPLE_NOISE.torch(seed, iteration=iteration)
    starts, noise = rollout_draws(
        cfg.starts, d_o, horizon, sc.policy.act_dim, cfg.clean_starts, rng, gen, rng,
        sc.train_starts.device,
    )  # fmt: skip
    return dataclasses.replace(sc, train_starts=starts, train_noise=noise)


def search(
    policy: GaussianPolicy,
    model: DynamicsModel,
    d_o: Transitions,
    d1: Transitions,
    scaled_d1: np.ndarray,
    horizon: int,
    cfg: ModelConfig,
    seed: int,
    on_generation: Callable[[int], None] | None = None,
    successes: int = 0,
) -> SearchResult:
    """Improve ``policy`` (trained on W_1) by the GA in the model; relabel D_1 with the result.
    ``successes``: D_1's episodes that reached the goal (``model.success_guard``)."""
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
    iterates = [(current, cur_val)]  # the starting policy and each one kept after it
    done = 0
    for it in range(cfg.iterations):
        run_sc = resampled(sc, d_o, seed, it) if cfg.resample else sc

        def fitness(
            _states: torch.Tensor, genes: torch.Tensor, cur=current, by=run_sc
        ) -> torch.Tensor:
            return by.train(candidates(cur, genes))

        genes0 = current[idx][None]
        lo, hi = genes0[0] - cfg.radius, genes0[0] + cfg.radius
        one = torch.ones(1, 1, device=dev, dtype=genes0.dtype)
        for s in (cfg.scale_gene, cfg.amplitude_gene):  # factors on the head, the amplitude
            if s > 0:
                genes0 = torch.cat([genes0, one], 1)
                lo, hi = torch.cat([lo, one[0] - s]), torch.cat([hi, one[0] + s])

        def tick(u: int, _rows: int, offset=done) -> None:
            if on_generation is not None:
                on_generation(offset + u)

        res = evolve(torch.zeros(1, 0, device=dev), genes0, fitness, lo, hi, cfg.ga, ga_gen, tick)
        done += cfg.ga.generations
        for row in res.history:
            history.append({"iteration": it + 1, **row})
        cand = candidates(current, res.theta)[0]
        cand_val = float(sc.validate(cand[None])[0]) if bool(res.improved[0]) else cur_val
        keep = bool(res.improved[0]) and accept(cur_val, cand_val, cfg.margin)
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
            iterates.append((current, cur_val))
        if stopped(kept, cfg.stop_after):
            break
    choice = None
    if cfg.final_starts > 0 and len(iterates) > 1:
        scores = final_scores(
            torch.stack([w for w, _ in iterates]), policy, model, d_o, horizon, cfg, seed
        )
        pick = int(np.argmax(scores))
        current, cur_val = iterates[pick]
        choice = {"returns": [float(v) for v in scores], "chosen": pick}
    guard = success = None
    if cfg.return_guard and any(kept):
        guard = return_guard(sc, iterates[0][0], current)
        if not guard["deployed"]:  # the search's gain was not in the return: the start stays
            current, cur_val = iterates[0]
    if any(kept):
        success = success_guard(sc, current, successes, cfg.success_guard)
        if success is not None and not success["deployed"]:  # the model says it fails
            current, cur_val = iterates[0]
    final = with_weights(policy, current.cpu())
    w2 = labelled(final, d1, scaled_d1)
    return SearchResult(
        final, w2, start_val, cur_val, kept, history, iterations, choice, guard, success
    )


def final_scores(flats, policy, model, d_o, horizon, cfg: ModelConfig, seed: int) -> np.ndarray:
    """[n] pessimistic model returns of ``flats`` [n, D] from ``cfg.final_starts`` start states
    and noise of their own streams: none of them chose or accepted any candidate."""
    rng = streams.SEARCH_FINAL_STARTS.numpy(seed)
    gen = streams.SEARCH_FINAL_NOISE.torch(seed)
    starts, noise = rollout_draws(
        cfg.final_starts, d_o, horizon, policy.act_dim, cfg.clean_starts, rng, gen, rng,
        flats.device,
    )  # fmt: skip
    returns = model_returns(model, policy, flats, starts, noise, cfg.action_noise)
    return pessimistic(returns, cfg.kappa, cfg.tail).cpu().numpy()


def labelled(policy: GaussianPolicy, d1: Transitions, scaled_d1: np.ndarray) -> Transitions:
    """D_1 relabelled with ``policy``'s theta at its (scaled) states: W_2."""
    with torch.no_grad():
        x = torch.as_tensor(scaled_d1, device=policy.act_low.device)
        return d1.with_theta(policy.params_scaled(x).cpu().numpy())


def real_check(start, final, spec, cfg, device: str = "cpu") -> dict:
    """The starting and the final policy on the same ``cfg.model.real_check`` real episodes
    (training seeds of their own stream, at most ``real_check_steps`` long), acting as the run
    is evaluated (a = mu where the primary mode is 'deterministic'); the final one is kept only
    if its mean return is higher.  Every step taken is reported (the run counts them)."""
    n, seed = cfg.model.real_check, cfg.seed
    seeds = [streams.REAL_CHECK.seed(seed, episode=i) for i in range(n)]
    cap = min(spec.max_episode_steps, cfg.model.real_check_steps)
    spec = dataclasses.replace(spec, max_episode_steps=cap)
    det = cfg.evaluation.primary == "deterministic"
    out = {}
    steps = 0
    for name, policy in (("start", start), ("final", final)):
        gen = streams.REAL_CHECK_ACTIONS.torch(seed)
        ret, length = returns_on_seeds(policy, spec, seeds, det, gen, device)
        out[name] = float(np.mean(ret))
        out[f"{name}_returns"] = [float(r) for r in ret]
        steps += int(length.sum())
    return {**out, "episodes": n, "steps": steps, "kept": out["final"] > out["start"]}


def fit_search_model(d_o: Transitions, spec, mcfg: ModelConfig, seed: int, device, reporter):
    """The dynamics ensemble of a model route, fitted on D_o (its progress bar on ``reporter``)."""
    with reporter.stage("stage 2: dynamics model", mcfg.max_epochs, "stage2") as bar:
        obs_box = state_box(d_o, spec, mcfg.state_box)
        return fit_dynamics(d_o, mcfg, seed, obs_box, (spec.act_low, spec.act_high), device, bar)


def optimise_in_model(
    d_o: Transitions,
    d1: Transitions,
    spec,
    scaler,
    cfg,
    device: str = "cpu",
    reporter=None,
):
    """Stage 2, route 'policy': W_1 -> policy -> model -> GA over policies -> W_2.

    The starting policy is stage 3 trained on W_1 (what the run deploys without the GA), so
    the route's gain is paired by construction.  Returns a :class:`gaac.optimise.Stage2Result`
    whose every D_1 row is relabelled (D' = D_1) and which carries the kept policy, the model
    and its metrics.
    """
    reporter = reporter or Reporter(False)
    mcfg, seed = cfg.model, cfg.seed
    start = distill(d1, spec, scaler, cfg.distill, seed, device).policy
    dyn = fit_search_model(d_o, spec, mcfg, seed, device, reporter)
    gens = mcfg.iterations * mcfg.ga.generations
    scaled_d1 = scaler(d1.obs)
    with reporter.stage("stage 2: GA over policies", gens) as bar:
        wins = goal_episodes(d1) if _has_success(spec) else 0
        horizon = spec.max_episode_steps
        res = search(start, dyn.model, d_o, d1, scaled_d1, horizon, mcfg, seed, bar, wins)
    return finish_search(start, res, dyn, d1, scaled_d1, spec, cfg, device)


def finish_search(start, res: SearchResult, dyn, d1, scaled_d1, spec, cfg, device):
    """A model route's search -> :class:`gaac.optimise.Stage2Result`: the real check (where
    asked and the model changed the policy; a refused policy gives way to the starting one),
    the model's metrics, W_2 = D_1 relabelled by the kept policy."""
    mcfg = cfg.model
    check = None
    if mcfg.real_check > 0 and any(res.kept):  # the model changed the policy: ask the env
        check = real_check(start, res.policy, spec, cfg, device)
        if not check["kept"]:
            res = dataclasses.replace(res, policy=start, w2=labelled(start, d1, scaled_d1))
    n = len(d1)
    metrics = {
        "one_step_error": dyn.one_step_error,
        "horizon_error": dyn.horizon_error,
        "epochs": dyn.epochs.tolist(),
        "loss": dyn.loss,
        **({"refitted": True} if dyn.refitted else {}),
        "holdout_episodes": dyn.holdout_episodes,
        "bonus": float(dyn.model.bonus[0]),
        "start_validation": res.start_validation,
        "final_validation": res.final_validation,
        "iterations": res.iterations,
        **({"final_choice": res.choice} if res.choice is not None else {}),
        **({"return_guard": res.guard} if res.guard is not None else {}),
        **({"success_guard": res.success} if res.success is not None else {}),
        **({"real_check": check} if check is not None else {}),
    }
    return Stage2Result(
        w2=res.w2,
        selected=np.ones(n, bool),
        improved=(res.w2.theta != d1.theta).any(1),
        generations=np.full(n, len(res.history), np.int64),
        original_fitness=np.full(n, res.start_validation, np.float32),
        final_fitness=np.full(n, res.final_validation, np.float32),
        lo=d1.theta.min(0),
        hi=d1.theta.max(0),
        history=res.history,
        policy=res.policy,
        dynamics=dyn.model,
        model_metrics=metrics,
    )
