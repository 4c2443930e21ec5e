"""GA operators (paper Sec. IV, SPEC "Stage 2"): exact values, invariants, batched == per row."""

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gaac.config import GAConfig
from gaac.stage2.ga import (
    Draws,
    breed,
    clean_fitness,
    crossover,
    derangement,
    derangement_reference,
    evolve,
    grid_levels,
    initial_population,
    mutate,
    selection_probs,
)

SEEDS = st.integers(0, 2**31 - 1)


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def test_crossover_with_p_i_one_copies_parent_i():
    a, b = torch.zeros(1, 3, 4), torch.ones(1, 3, 4)
    u = torch.rand(1, 3, 4, generator=gen())
    one, zero = torch.ones(1, 3), torch.zeros(1, 3)
    assert torch.equal(crossover(a, b, one, zero, u), a)
    assert torch.equal(crossover(a, b, zero, one, u), b)


def test_crossover_uses_one_draw_per_gene():
    a, b = torch.zeros(1, 1, 2), torch.ones(1, 1, 2)
    half = torch.full((1, 1), 0.5)
    u = torch.tensor([[[0.2, 0.8]]])  # below the share -> parent i, above -> parent j
    assert torch.equal(crossover(a, b, half, half, u), torch.tensor([[[0.0, 1.0]]]))


def test_mutation_rate_zero_changes_nothing():
    child = torch.rand(2, 5, 3, generator=gen(1))
    p = torch.zeros(2, 5)
    out = mutate(child, p, p, 0.0, torch.zeros(2, 5, 3), torch.full((2, 5, 3), 9.0))
    assert torch.equal(out, child)


def test_mutation_rate_one_with_zero_probabilities_replaces_every_gene():
    child = torch.rand(2, 5, 3, generator=gen(1))
    p = torch.zeros(2, 5)
    new = torch.full((2, 5, 3), 9.0)
    out = mutate(child, p, p, 1.0, torch.rand(2, 5, 3, generator=gen(2)), new)
    assert torch.equal(out, new)


def test_grid_spacing_is_nearest_to_target_and_at_least_two_levels():
    ell, eps = grid_levels(torch.tensor([0.0, 0.0, 0.0]), torch.tensor([1.0, 0.01, 0.123]), 0.05)
    assert ell.tolist() == [20.0, 2.0, 3.0]  # 0.123/3 = 0.041 is nearer 0.05 than 0.0615
    assert torch.allclose(eps, torch.tensor([0.05, 0.005, 0.041]))


@settings(max_examples=50, deadline=None)
@given(SEEDS, st.integers(2, 40))
def test_derangement_has_no_fixed_point_and_is_a_permutation(seed, n):
    perm = derangement(16, n, gen(seed))
    assert not (perm == torch.arange(n)).any()
    assert torch.equal(perm.sort(-1).values, torch.arange(n).expand(16, n))


@settings(max_examples=60, deadline=None)
@given(SEEDS, st.integers(1, 300), st.integers(2, 30))
def test_pooled_derangement_replays_round_by_round_rejection(seed, rows, n):
    """Same permutations and the generator left in the same state: every GA table made
    before the pooled version stays reproducible."""
    g1, g2 = gen(seed), gen(seed)
    assert torch.equal(derangement(rows, n, g1), derangement_reference(rows, n, g2))
    assert torch.equal(torch.rand(5, generator=g1), torch.rand(5, generator=g2))


def test_pooled_derangement_when_the_pool_runs_out():
    """n = 2, one row: each draw succeeds with probability 1/2, so among 4000 seeds some need
    more than the first pool's 11 draws."""
    for seed in range(4000):
        g1, g2 = gen(seed), gen(seed)
        assert torch.equal(derangement(1, 2, g1), derangement_reference(1, 2, g2))
        assert torch.equal(torch.rand(3, generator=g1), torch.rand(3, generator=g2))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4), min_size=2, max_size=30))
def test_softmax_is_finite_and_normalised_for_large_fitness(values):
    p = selection_probs(torch.tensor([values], dtype=torch.float32))
    assert torch.isfinite(p).all()
    assert torch.allclose(p.sum(-1), torch.ones(1), atol=1e-5)


def test_nan_fitness_counts_as_worst():
    f = torch.tensor([[float("nan"), 1.0, float("inf")]])
    assert clean_fitness(f)[0, 0] == float("-inf") and clean_fitness(f)[0, 2] == float("-inf")
    p = selection_probs(f)
    assert p[0, 1] == 1.0 and p[0, 0] == 0.0
    assert torch.allclose(
        selection_probs(torch.full((1, 4), float("nan"))), torch.full((1, 4), 0.25)
    )


def _box(seed, P, D):
    g = gen(seed)
    lo = -torch.rand(D, generator=g) * 3
    hi = torch.rand(D, generator=g) * 3
    theta = lo + (hi - lo) * torch.rand(P, D, generator=g)
    return theta, lo, hi


@settings(max_examples=25, deadline=None)
@given(SEEDS)
def test_population_and_children_stay_inside_the_box(seed):
    cfg = GAConfig(population=10, parents=4, mutation_rate=1.0)  # mutation: uniform in B
    theta, lo, hi = _box(seed, 6, 3)
    pop = initial_population(theta, lo, hi, cfg, gen(seed))
    assert ((pop >= lo) & (pop <= hi)).all()
    g = gen(seed + 1)
    draws = Draws(
        derangement(6, 4, g),
        torch.rand(6, 4, 3, generator=g),
        torch.rand(6, 4, 3, generator=g),
        torch.rand(6, 4, 3, generator=g),
    )
    _, child = breed(pop, torch.randn(6, 10, generator=g), draws, lo, hi, cfg)
    assert ((child >= lo) & (child <= hi)).all()


def test_breed_batched_equals_per_row():
    cfg = GAConfig(population=12, parents=6)
    theta, lo, hi = _box(3, 5, 4)
    pop = initial_population(theta, lo, hi, cfg, gen(3))
    fit = torch.randn(5, 12, generator=gen(4))
    g = gen(5)
    draws = Draws(
        derangement(5, 6, g),
        torch.rand(5, 6, 4, generator=g),
        torch.rand(5, 6, 4, generator=g),
        torch.rand(5, 6, 4, generator=g),
    )
    parents, child = breed(pop, fit, draws, lo, hi, cfg)
    for r in range(5):
        row = Draws(
            *(getattr(draws, f)[r : r + 1] for f in ("pairing", "u_cross", "u_mut", "genes"))
        )
        p_r, c_r = breed(pop[r : r + 1], fit[r : r + 1], row, lo, hi, cfg)
        assert torch.equal(p_r[0], parents[r]) and torch.equal(c_r[0], child[r])


def _quadratic(target):
    def fitness(states, theta):
        return -((theta - target) ** 2).sum(-1) + 0.0 * states.sum(-1)

    return fitness


@settings(max_examples=20, deadline=None)
@given(SEEDS)
def test_result_never_worse_than_original_and_inside_box(seed):
    theta, lo, hi = _box(seed, 8, 3)
    states = torch.zeros(8, 2)
    res = evolve(
        states,
        theta,
        _quadratic(torch.tensor([0.3, -0.2, 0.1])),
        lo,
        hi,
        GAConfig(population=10, parents=4, generations=5),
        gen(seed),
    )
    assert (res.final_fitness >= res.original_fitness).all()
    assert torch.equal(res.theta[~res.improved], theta[~res.improved])
    assert ((res.theta >= lo) & (res.theta <= hi)).all()


def test_ga_finds_the_optimum_of_a_smooth_fitness():
    lo, hi = torch.tensor([-1.0, -1.0]), torch.tensor([1.0, 1.0])
    theta = torch.rand(32, 2, generator=gen(0)) * 2 - 1
    target = torch.tensor([0.5, -0.5])
    fitness = _quadratic(target)
    res = evolve(
        torch.zeros(32, 1),
        theta,
        fitness,
        lo,
        hi,
        GAConfig(population=50, parents=25, generations=20, stop_tol=0.0),
        gen(0),
    )
    assert res.improved.float().mean() > 0.9
    assert (res.final_fitness > -0.05).float().mean() > 0.75  # the paper GA is a coarse search
    assert int(res.generations.max()) == 20


def test_stop_rule_masks_samples_whose_fitness_sum_stops_changing():
    theta, lo, hi = _box(1, 16, 2)
    flat = lambda s, t: torch.zeros(len(t))  # noqa: E731 - every candidate equally fit
    res = evolve(torch.zeros(16, 1), theta, flat, lo, hi, GAConfig(stop_tol=0.1), gen(1))
    assert torch.equal(res.generations, torch.ones(16, dtype=torch.long))
    assert not res.improved.any()  # nothing beats the original when all are equal
