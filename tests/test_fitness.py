"""Stage 2a: the PFM's folds are grouped by episode, and it learns a known function."""

import numpy as np
import torch

from gaac.config import FitnessConfig
from gaac.dataset import Transitions
from gaac.stage2.fitness import episode_folds, fit_fitness


def synthetic(n_episodes=8, steps=60, seed=0):
    rng = np.random.default_rng(seed)
    n = n_episodes * steps
    obs = rng.normal(size=(n, 2)).astype(np.float32)
    theta = rng.normal(size=(n, 2)).astype(np.float32) * [1.0, 50.0]  # wide second input
    delta = (obs[:, 0] * theta[:, 0] - 0.02 * theta[:, 1]).astype(np.float32)
    ep = np.repeat(np.arange(n_episodes), steps)
    return Transitions(
        obs=obs,
        theta=theta.astype(np.float32),
        delta=delta,
        action=theta[:, :1].copy(),
        reward=np.zeros(n, np.float32),
        next_obs=obs.copy(),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        round=ep % 4,
        episode=ep // 4,
        step=np.tile(np.arange(steps), n_episodes),
    )


def test_folds_never_split_an_episode():
    d = synthetic()
    fold = episode_folds(d, 4, seed=0)
    keys = d.episode_keys()
    for k in np.unique(keys):
        assert len(np.unique(fold[keys == k])) == 1
    assert sorted(np.unique(fold)) == [0, 1, 2, 3]


def test_pfm_learns_a_smooth_function_and_reports_cv():
    d = synthetic()
    res = fit_fitness(d, FitnessConfig(hidden=(32, 32), folds=4, max_epochs=40, batch_size=64), 0)
    assert res.folds == 4 and res.fold_r2.shape == (4,)
    assert res.cv_r2 > 0.8, res.cv_r2
    assert 1 <= res.epochs <= 40
    with torch.no_grad():
        pred = res.model(torch.as_tensor(d.obs), torch.as_tensor(d.theta)).numpy()
    assert 1 - ((pred - d.delta) ** 2).sum() / ((d.delta - d.delta.mean()) ** 2).sum() > 0.8


def test_refit_member_is_the_all_data_model_at_the_chosen_epoch():
    d = synthetic()
    res = fit_fitness(d, FitnessConfig(hidden=(16,), folds=2, max_epochs=10, batch_size=64), 1)
    with torch.no_grad():
        pred = res.model(torch.as_tensor(d.obs), torch.as_tensor(d.theta)).numpy()
    np.testing.assert_allclose(
        ((pred - d.delta) ** 2).mean(), res.train_curve[res.epochs - 1, -1], rtol=1e-4
    )


def test_diverging_pfm_stops_with_a_clear_message():
    import dataclasses

    import pytest

    from gaac.errors import NumericalError

    d = synthetic()
    d = dataclasses.replace(d, delta=np.full_like(d.delta, 3e38))
    with pytest.raises(NumericalError, match="parameter-fitness model diverged"):
        fit_fitness(d, FitnessConfig(hidden=(4,), folds=2, max_epochs=2), 0)


def test_the_pfm_is_saved_and_loaded_with_the_run(tmp_path):
    from gaac import make_preset, run
    from gaac.io.runfolder import RunFolder
    from gaac.stage2.optimise import PFMStage2

    result = run(make_preset("smoke"), out_dir=tmp_path / "r", progress=False)
    folder = RunFolder.open(tmp_path / "r", readonly=True)
    stage2 = folder.load_stage2(folder.config, result.spec)
    assert isinstance(stage2, PFMStage2) and result.fitness is result.stage2.fitness
    fitness = stage2.fitness
    for name in ("epochs", "folds", "cv_mse", "cv_r2"):
        assert getattr(fitness, name) == getattr(result.fitness, name), name
    np.testing.assert_array_equal(fitness.fold_mse, result.fitness.fold_mse)
    np.testing.assert_array_equal(stage2.ga.improved, result.stage2.ga.improved)
    np.testing.assert_array_equal(stage2.w2.theta, result.stage2.w2.theta)
    s, th = torch.as_tensor(result.stage1.data.obs), torch.as_tensor(result.stage1.data.theta)
    with torch.no_grad():
        np.testing.assert_array_equal(
            fitness.model(s, th).numpy(), result.fitness.model(s, th).numpy()
        )
