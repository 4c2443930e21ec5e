"""Run statistics: exact values on small cases, and rliable's numbers on fixed inputs."""

import numpy as np
import pytest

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


# --------------------------------------------------------------------------- against rliable
#
# rliable (google-research/rliable) is not a dependency (docs/experiments.md, "Statistics over
# seeds": 12 more distributions, ~305 MiB, 1.4 s to import, and broken with pandas 3), so its
# numbers on fixed inputs are hard-coded below.  They were computed once with rliable 1.2.0,
# arch 7.2.0, scipy 1.17.1, numpy 2.4.6 and pandas 2.3.3 in a throwaway venv
# (python3 -m venv /tmp/rlvenv; /tmp/rlvenv/bin/pip install rliable 'pandas<3') by:
#
#     import numpy as np
#     from rliable import library, metrics
#     col = lambda v: np.asarray(v, float)[:, None]          # runs x 1 task
#     for name, v in (("X8", X8), ("X5", X5), ("X10", X10), ("Y5", Y5)):
#         print(name, metrics.aggregate_iqm(col(v)))
#         for stat in (metrics.aggregate_iqm, np.mean):
#             for rs in range(5):
#                 _, ci = library.get_interval_estimates(
#                     {name: col(v)}, lambda x: np.array([stat(x)]), reps=50000,
#                     random_state=np.random.RandomState(rs))  # percentile, 95 %
#                 print(stat.__name__, rs, ci[name][:, 0])
#     print(metrics.probability_of_improvement(col(X5), col(Y5)))  # and the other pairs
#
# (the five random states gave the same interval for X5, X10 and Y5; X8's are listed).

X8 = [12.5, -3.0, 47.25, 8.0, 91.0, 33.5, -40.0, 60.75]
X5 = [-0.8, 81.7, 89.3, -99.9, 90.8]  # TD3 zoo's per-seed means on MountainCar (a = mu)
X10 = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0, 5.0, 3.0]
Y5 = [92.9, 93.1, 81.7, 92.6, 93.0]

RLIABLE_IQM = {
    "X8": 25.3125,
    "X5": 56.733333333333334,
    "X10": 3.6666666666666665,
    "Y5": 92.83333333333333,
}
RLIABLE_CI_IQM = {  # rliable.library.get_interval_estimates(aggregate_iqm), 50,000 reps
    "X8": [(-4.5, 57.375), (-4.5, 58.125), (-4.0, 57.375), (-4.0, 57.375), (-4.5, 57.375)],
    "X5": [(-66.86666666666667, 90.3)],
    "X10": [(2.1666666666666665, 5.333333333333333)],
    "Y5": [(85.33333333333333, 93.06666666666666)],
}
RLIABLE_CI_MEAN = {  # the same with np.mean
    "X8": [
        (0.09375, 52.4375),
        (-0.4375, 52.3125),
        (-0.15703125, 52.6875),
        (0.125, 52.6875),
        (-0.03125, 52.4375),
    ],
    "X5": [(-41.94, 88.38)],
    "X10": [(2.5, 5.4)],
    "Y5": [(86.16, 93.02)],
}
RLIABLE_POI = {("X5", "Y5"): 0.1, ("Y5", "X5"): 0.9, ("X5", "X5"): 0.5, ("X10", "X8"): 0.2625}
DATA = {"X8": X8, "X5": X5, "X10": X10, "Y5": Y5}


def trim_mean_25(x) -> float:
    """scipy.stats.trim_mean(x, 0.25, axis=None): rliable's IQM (drop int(n/4) at each end)."""
    x = np.sort(np.asarray(x, float).ravel())
    k = int(0.25 * len(x))
    return float(x[k : len(x) - k].mean())


def test_probability_of_improvement_equals_rliables():
    for (a, b), expected in RLIABLE_POI.items():
        assert prob_improvement(np.array(DATA[a]), np.array(DATA[b])) == pytest.approx(
            expected, abs=1e-12
        )


def test_iqm_is_rliables_when_runs_divide_by_four_and_the_fractional_one_otherwise():
    for name, v in DATA.items():
        assert trim_mean_25(v) == pytest.approx(RLIABLE_IQM[name], abs=1e-12)  # we read it right
    assert iqm(np.array(X8)) == pytest.approx(RLIABLE_IQM["X8"], abs=1e-12)  # n = 8: the same
    # n = 5, 10: ours weights the scores at the cut points in part (docs/experiments.md)
    assert iqm(np.array(X5)) == pytest.approx(59.23, abs=1e-9)  # (3/4 -0.8 + 81.7 + 3/4 89.3) / 2.5
    assert RLIABLE_IQM["X5"] == pytest.approx(56.7333, abs=1e-4)  # (-0.8 + 81.7 + 89.3) / 3
    assert iqm(np.array(X10)) == pytest.approx(3.7, abs=1e-9)
    assert iqm(np.array(Y5)) == pytest.approx(92.84, abs=1e-9)


def test_bootstrap_interval_equals_rliables_given_the_same_statistic():
    reps = 20_000
    for name in ("X5", "X10", "Y5"):  # discrete bootstrap distributions: the same quantiles
        ((lo, hi),) = RLIABLE_CI_IQM[name]
        assert bootstrap_ci(np.array(DATA[name]), stat=trim_mean_25, reps=reps) == pytest.approx(
            (lo, hi), abs=1e-9
        )
        ((lo, hi),) = RLIABLE_CI_MEAN[name]
        assert bootstrap_ci(np.array(DATA[name]), stat=np.mean, reps=reps) == pytest.approx(
            (lo, hi), abs=1e-9
        )
    for table, stat in ((RLIABLE_CI_IQM, iqm), (RLIABLE_CI_MEAN, np.mean)):  # X8: Monte Carlo
        ours = bootstrap_ci(np.array(X8), stat=stat, reps=reps)
        for k in (
            0,
            1,
        ):  # inside the spread of rliable's own random states, +- 0.75 (data span 131)
            bounds = [ci[k] for ci in table["X8"]]
            assert min(bounds) - 0.75 <= ours[k] <= max(bounds) + 0.75


def test_the_numbers_docs_experiments_quotes():
    x = np.array(X5)
    assert bootstrap_ci(x, reps=20_000) == pytest.approx((-70.17, 90.35), abs=1e-9)
    # the tables' 2,000 resamples: the lower bound of a 5-seed interval moves with the seed
    assert bootstrap_ci(x, seed=0)[0] == pytest.approx(-45.42, abs=1e-9)
    assert bootstrap_ci(x, seed=1)[0] == pytest.approx(-70.17, abs=1e-9)
    assert bootstrap_ci(x, seed=2)[0] == pytest.approx(-70.17, abs=1e-9)
