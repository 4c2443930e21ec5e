"""Run statistics: exact values on small cases."""

import numpy as np

from gaac.experiments.stats import bootstrap_ci, iqm, prob_improvement


def test_iqm_of_four_is_mean_of_middle_two_and_ignores_outliers():
    assert iqm(np.array([1.0, 2.0, 3.0, 1000.0])) == 2.5
    assert iqm(np.arange(8.0)) == 3.5  # middle four: 2, 3, 4, 5
    assert np.isclose(iqm(np.array([0.0, 10.0, 20.0, 30.0, 40.0])), 20.0)


def test_bootstrap_interval_contains_the_statistic_and_shrinks_with_more_runs():
    rng = np.random.default_rng(0)
    small, big = rng.normal(size=5), rng.normal(size=200)
    lo, hi = bootstrap_ci(small)
    assert lo <= iqm(small) <= hi
    assert (bootstrap_ci(big)[1] - bootstrap_ci(big)[0]) < hi - lo


def test_probability_of_improvement():
    assert prob_improvement(np.array([2.0, 3.0]), np.array([0.0, 1.0])) == 1.0
    assert prob_improvement(np.array([0.0]), np.array([1.0])) == 0.0
    assert prob_improvement(np.array([1.0]), np.array([1.0])) == 0.5
