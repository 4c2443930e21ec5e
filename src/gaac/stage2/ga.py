"""Stage 2b (paper Sec. IV, SPEC "Stage 2"): the GA that improves theta under the PFM.

Operators are small pure functions on ``[P, J, D]`` tensors (P samples, J candidates,
D = 2A genes); every random draw comes from an explicit ``torch.Generator``.  Fitness is
maximised (a larger predicted TD error is better, paper Eq. (optiset)); NaN fitness counts as
the worst.  :func:`evolve` runs all samples of D' at once, one fitness call per generation,
with finished samples masked out.  Needs nothing but torch and its config.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from gaac.config import GAConfig

Fitness = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""(states [n, S], theta [n, D]) -> fitness [n]."""


def _rand(shape: tuple[int, ...], gen: torch.Generator, like: torch.Tensor) -> torch.Tensor:
    return torch.rand(shape, generator=gen).to(device=like.device, dtype=like.dtype)


def _randn(shape: tuple[int, ...], gen: torch.Generator, like: torch.Tensor) -> torch.Tensor:
    return torch.randn(shape, generator=gen).to(device=like.device, dtype=like.dtype)


def grid_levels(
    lo: torch.Tensor, hi: torch.Tensor, step: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per element ell >= 2 with eps = (hi - lo) / ell as close to ``step`` as possible."""
    span = hi - lo
    # the nearer of floor/ceil of span/step, compared in eps as SPEC asks
    lo_ell = torch.clamp(torch.floor(span / step), min=2.0)
    hi_ell = torch.clamp(torch.ceil(span / step), min=2.0)
    better_lo = (span / lo_ell - step).abs() <= (span / hi_ell - step).abs()
    ell = torch.where(better_lo, lo_ell, hi_ell)
    return ell, span / ell


def _per_sample(x: torch.Tensor) -> torch.Tensor:
    """A box bound of shape [D] (one box) or [P, D] (one per sample) -> broadcastable to [P, J, D]."""
    return x if x.dim() == 1 else x[:, None, :]


def initial_population(
    theta: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor, cfg: GAConfig, gen: torch.Generator
) -> torch.Tensor:
    """[P, D] -> [P, J, D]: J/2 grid points theta_min + k eps, J/2 from N(theta, std^2) clipped to B.

    ``lo``/``hi`` are [D] (the global box) or [P, D] (a box per sample).
    """
    P, D = theta.shape
    half = cfg.population // 2
    ell, eps = grid_levels(lo, hi, cfg.grid_step)
    ell, eps, lo_b, hi_b = (_per_sample(x) for x in (ell, eps, lo, hi))
    k = torch.floor(_rand((P, half, D), gen, theta) * (ell + 1))
    k = torch.minimum(k, ell.expand_as(k))
    grid = clip_box(lo_b + k * eps, lo_b, hi_b)  # lo + ell*eps may overshoot hi by round-off
    gauss = theta[:, None, :] + cfg.gauss_std * _randn((P, cfg.population - half, D), gen, theta)
    return torch.cat([grid, clip_box(gauss, lo_b, hi_b)], dim=1)


def clip_box(x: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    return torch.maximum(torch.minimum(x, hi), lo)


def clean_fitness(fitness: torch.Tensor) -> torch.Tensor:
    """NaN (and +inf, a model fault) fitness becomes -inf: the worst possible score."""
    bad = torch.isnan(fitness) | torch.isposinf(fitness)
    return torch.where(bad, torch.full_like(fitness, float("-inf")), fitness)


def selection_probs(fitness: torch.Tensor) -> torch.Tensor:
    """p = softmax(delta) over the last axis (paper Eq. 12), stable for any magnitude.

    Rows whose fitness is all -inf get uniform probabilities.
    """
    f = clean_fitness(fitness)
    top = f.max(dim=-1, keepdim=True).values
    top = torch.where(torch.isfinite(top), top, torch.zeros_like(top))
    e = torch.exp(f - top)  # every exponent <= 0: no overflow
    total = e.sum(-1, keepdim=True)
    uniform = torch.full_like(e, 1.0 / e.shape[-1])
    return torch.where(total > 0, e / total.clamp_min(torch.finfo(e.dtype).tiny), uniform)


def tempered(fitness: torch.Tensor, temperature: float) -> torch.Tensor:
    """Per-sample z-scored fitness / T: a softmax whose sharpness does not depend on units."""
    f = clean_fitness(fitness)
    finite = torch.isfinite(f)
    zero = torch.zeros_like(f)
    count = finite.sum(-1, keepdim=True).clamp_min(1)
    mean = torch.where(finite, f, zero).sum(-1, keepdim=True) / count
    var = torch.where(finite, (f - mean) ** 2, zero).sum(-1, keepdim=True) / count
    z = (f - mean) / var.sqrt().clamp_min(1e-12)
    return torch.where(finite, z / temperature, f)


def select_parents(p: torch.Tensor, n_parents: int) -> torch.Tensor:
    """[P, J] -> [P, L] indices of the L candidates of highest selection probability."""
    return torch.topk(p, n_parents, dim=-1).indices


def derangement(rows: int, n: int, gen: torch.Generator) -> torch.Tensor:
    """[rows, n] uniformly random permutations of 0..n-1 with no fixed point (n >= 2).

    Rejection sampling: each row draws ``argsort(rand(n))`` until it has no fixed point; in
    every round the rows still bad redraw, in row order.  The draws are taken from one pool
    (torch's CPU stream is the same whether drawn in one call or several), the rounds are
    replayed on the pool's indices, and the generator is left exactly where round-by-round
    redrawing would leave it: :func:`derangement_reference` gives the same result and state.
    """
    if n < 2:
        raise ValueError(f"a derangement needs n >= 2, got {n}")
    state = gen.get_state()
    ar = torch.arange(n)

    def draw(k: int) -> tuple[torch.Tensor, np.ndarray]:
        perms = torch.argsort(torch.rand((k, n), generator=gen), dim=-1)
        return perms, ~(perms == ar).any(-1).numpy()

    pool, ok = draw(3 * rows + 8)
    src = np.arange(rows)  # the pool row each output row takes
    bad = np.flatnonzero(~ok[:rows])
    used = rows
    while bad.size:
        while used + bad.size > len(ok):  # rare: the pool ran out, draw more after it
            more, more_ok = draw(rows + 8)
            pool, ok = torch.cat([pool, more]), np.concatenate([ok, more_ok])
        fresh = np.arange(used, used + bad.size)
        src[bad] = fresh
        used += bad.size
        bad = bad[~ok[fresh]]
    gen.set_state(state)
    torch.rand((used, n), generator=gen)  # consume exactly the draws the rounds used
    return pool[torch.as_tensor(src)]


def derangement_reference(rows: int, n: int, gen: torch.Generator) -> torch.Tensor:
    """Round-by-round rejection sampling (the definition :func:`derangement` replays)."""
    out = torch.argsort(torch.rand((rows, n), generator=gen), dim=-1)
    ar = torch.arange(n)
    bad = (out == ar).any(-1)
    while bad.any():
        out[bad] = torch.argsort(torch.rand((int(bad.sum()), n), generator=gen), dim=-1)
        bad = (out == ar).any(-1)
    return out


def crossover(
    parent_i: torch.Tensor,
    parent_j: torch.Tensor,
    p_i: torch.Tensor,
    p_j: torch.Tensor,
    u: torch.Tensor,
) -> torch.Tensor:
    """Child takes parent i's gene where ``u < p_i / (p_i + p_j)``, else parent j's (one draw per gene).

    ``parent_*``: [..., L, D]; ``p_*``: [..., L]; ``u``: uniform [..., L, D].
    Equal (or both zero) probabilities split 50/50.
    """
    total = p_i + p_j
    share = torch.where(
        total > 0, p_i / total.clamp_min(torch.finfo(total.dtype).tiny), torch.full_like(total, 0.5)
    )
    return torch.where(u < share[..., None], parent_i, parent_j)


def mutate(
    child: torch.Tensor,
    p_i: torch.Tensor,
    p_j: torch.Tensor,
    rate: float,
    u_mask: torch.Tensor,
    new_genes: torch.Tensor,
) -> torch.Tensor:
    """Replace a gene by ``new_genes`` with probability ``clamp(rate (1 - p_i - p_j), 0, 1)``."""
    prob = torch.clamp(rate * (1.0 - p_i - p_j), 0.0, 1.0)
    return torch.where(u_mask < prob[..., None], new_genes, child)


@dataclass(frozen=True)
class Draws:
    """The random numbers of one generation, drawn up front so that :func:`breed` is pure."""

    pairing: torch.Tensor
    """[P, L] a derangement of 0..L-1 per sample (partner of the q-th parent)."""
    u_cross: torch.Tensor
    """[P, L, D] uniform draws of crossover."""
    u_mut: torch.Tensor
    """[P, L, D] uniform draws deciding mutation."""
    genes: torch.Tensor
    """[P, L, D] uniform [0, 1) draws for mutated genes (scaled into B for 'box' mutation)."""


def breed(
    pop: torch.Tensor,
    fit: torch.Tensor,
    draws: Draws,
    lo: torch.Tensor,
    hi: torch.Tensor,
    cfg: GAConfig,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One generation's selection, pairing, crossover and mutation (paper Sec. IV-C..E).

    ``pop`` [P, J, D], ``fit`` [P, J] -> (parent indices [P, L], children [P, L, D]).
    Pure: row r of the result depends only on row r of the inputs.
    """
    D = pop.shape[-1]
    p = selection_probs(fit if cfg.temperature is None else tempered(fit, cfg.temperature))
    parents = select_parents(p, cfg.parents)
    partners = torch.gather(parents, 1, draws.pairing)
    par_i = torch.gather(pop, 1, parents[..., None].expand(-1, -1, D))
    par_j = torch.gather(pop, 1, partners[..., None].expand(-1, -1, D))
    p_i, p_j = torch.gather(p, 1, parents), torch.gather(p, 1, partners)
    child = crossover(par_i, par_j, p_i, p_j, draws.u_cross)
    genes = lo + (hi - lo) * draws.genes  # a mutated gene is uniform inside B
    return parents, mutate(child, p_i, p_j, cfg.mutation_rate, draws.u_mut, genes)


@dataclass(frozen=True)
class GAResult:
    theta: torch.Tensor
    """[P, D] the optimised parameters theta-bar (original theta where no better one was found)."""
    improved: torch.Tensor
    """[P] True where the best individual beat the original under the PFM."""
    original_fitness: torch.Tensor
    """[P] rho(s, theta)."""
    final_fitness: torch.Tensor
    """[P] rho(s, theta-bar)."""
    generations: torch.Tensor
    """[P] generations each sample ran before it stopped."""
    history: list[dict[str, float]]
    """Per generation: active samples, mean and max population fitness over active samples."""


def evolve(
    states: torch.Tensor,
    theta: torch.Tensor,
    fitness: Fitness,
    lo: torch.Tensor,
    hi: torch.Tensor,
    cfg: GAConfig,
    gen: torch.Generator,
    on_generation: Callable[[int, int], None] | None = None,
) -> GAResult:
    """Optimise every row of ``theta`` ([P, D], states [P, S]) inside the box ``B = [lo, hi]``
    (``lo``/``hi`` of shape [D], or [P, D] for a box per sample).

    Per generation and active sample: softmax selection, the L fittest as parents paired by a
    derangement, crossover and mutation; the L children replace the parents; the best
    individual ever evaluated is tracked.  A sample stops when the population's fitness sum
    changes by at most ``stop_tol``, or at the generation limit.  Only the L new children are
    evaluated each generation (the PFM is deterministic, so the others' fitness is known):
    one batched call on ``[active * L, S + D]``.
    """
    P, D = theta.shape
    L = cfg.parents

    def score(s: torch.Tensor, cand: torch.Tensor) -> torch.Tensor:
        rows, n = cand.shape[0], cand.shape[1]
        flat = fitness(s.repeat_interleave(n, dim=0), cand.reshape(rows * n, D))
        return clean_fitness(flat.reshape(rows, n))

    with torch.no_grad():
        original = clean_fitness(fitness(states, theta))
        pop = initial_population(theta, lo, hi, cfg, gen)
        fit = score(states, pop)
        best_fit, best_idx = fit.max(dim=1)
        best = pop[torch.arange(P, device=pop.device), best_idx].clone()
        generations = torch.zeros(P, dtype=torch.long, device=theta.device)
        active = torch.ones(P, dtype=torch.bool, device=theta.device)
        history: list[dict[str, float]] = []
        for u in range(cfg.generations):
            idx = torch.nonzero(active).squeeze(1)
            if idx.numel() == 0:
                break
            a_pop, a_fit, a_states = pop[idx], fit[idx], states[idx]
            rows = idx.numel()
            draws = Draws(
                pairing=derangement(rows, L, gen).to(theta.device),
                u_cross=_rand((rows, L, D), gen, theta),
                u_mut=_rand((rows, L, D), gen, theta),
                genes=_rand((rows, L, D), gen, theta),
            )
            a_lo, a_hi = (lo, hi) if lo.dim() == 1 else (lo[idx][:, None, :], hi[idx][:, None, :])
            parents, child = breed(a_pop, a_fit, draws, a_lo, a_hi, cfg)
            child_fit = score(a_states, child)

            new_pop = a_pop.scatter(1, parents[..., None].expand(-1, -1, D), child)
            new_fit = a_fit.scatter(1, parents, child_fit)
            top_fit, top_i = child_fit.max(dim=1)
            better = top_fit > best_fit[idx]
            best_fit[idx] = torch.where(better, top_fit, best_fit[idx])
            best[idx] = torch.where(
                better[:, None], child[torch.arange(rows, device=child.device), top_i], best[idx]
            )
            change = (_finite_sum(new_fit) - _finite_sum(a_fit)).abs()
            pop[idx], fit[idx] = new_pop, new_fit
            generations[idx] += 1
            active[idx] = change > cfg.stop_tol
            finite = torch.isfinite(new_fit)
            history.append(
                {
                    "generation": u + 1,
                    "active": rows,
                    "mean_fitness": float(new_fit[finite].mean()) if finite.any() else float("nan"),
                    "max_fitness": float(new_fit.max()),
                    "stopped": int((~active[idx]).sum()),
                }
            )
            if on_generation is not None:
                on_generation(u + 1, rows)

        improved = best_fit > original
        theta_bar = torch.where(improved[:, None], best, theta)
        final = torch.where(improved, best_fit, original)
    return GAResult(theta_bar, improved, original, final, generations, history)


def _finite_sum(fit: torch.Tensor) -> torch.Tensor:
    return torch.where(torch.isfinite(fit), fit, torch.zeros_like(fit)).sum(-1)
