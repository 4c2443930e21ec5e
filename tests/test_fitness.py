"""Stage 2a: the PFM's folds are grouped by episode, and it learns a known function."""

import dataclasses

import numpy as np
import torch

from gaac.config import FitnessConfig
from gaac.dataset import Transitions
from gaac.fitness import episode_folds, fit_fitness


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


def test_pessimistic_fitness_is_the_ensemble_mean_minus_kappa_std():
    d = synthetic()
    cfg = FitnessConfig(hidden=(16,), folds=3, max_epochs=8, batch_size=64)
    plain = fit_fitness(d, cfg, 2).model
    res = fit_fitness(d, dataclasses.replace(cfg, pessimism=1.5), 2)
    m = res.model
    assert m.members == 4  # the 3 fold models and the refit
    s, th = torch.as_tensor(d.obs), torch.as_tensor(d.theta)
    with torch.no_grad():
        x = (torch.cat([s, th], -1) - m.x_mean) / m.x_std
        each = m.net(x[None].expand(4, -1, -1))[..., 0] * m.y_std + m.y_mean
        np.testing.assert_allclose(
            m(s, th).numpy(), (each.mean(0) - 1.5 * each.std(0, correction=0)).numpy(), rtol=1e-5
        )
        # the refit member is the plain model: same seed, same training
        np.testing.assert_allclose(each[-1].numpy(), plain(s, th).numpy(), rtol=1e-5, atol=1e-6)
        assert (m(s, th) <= each.mean(0) + 1e-6).all()


def test_pessimistic_pfm_is_saved_and_loaded_with_the_run(tmp_path):
    from gaac import make_preset, run
    from gaac.config import apply_overrides
    from gaac.runfolder import RunFolder

    cfg = apply_overrides(make_preset("smoke"), {"fitness": {"pessimism": 1.0}})
    result = run(cfg, out_dir=tmp_path / "r", progress=False)
    folder = RunFolder.open(tmp_path / "r", readonly=True)
    fitness, _ = folder.load_stage2(folder.config, result.spec)
    assert fitness.model.members == result.fitness.model.members == 3  # 2 folds + refit
    s, th = torch.as_tensor(result.stage1.data.obs), torch.as_tensor(result.stage1.data.theta)
    with torch.no_grad():
        np.testing.assert_array_equal(
            fitness.model(s, th).numpy(), result.fitness.model(s, th).numpy()
        )
