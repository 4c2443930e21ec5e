"""Issue 8: SB3 collectors feed stage 1's dataset contract; BEO/PFM/GA/stage 3 run unchanged."""

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from gaac.config import apply_overrides
from gaac.dataset import Transitions
from gaac.envs import StateScaler
from gaac.errors import ConfigError
from gaac.pipeline import run
from gaac.presets import make_preset
from gaac.stage1.ars import ars_race, pooled_pick
from gaac.stage1.collect import Stage1Result
from gaac.stage1.sb3_collect import TD3_NOISE, collect_sb3
from gaac.stage1.td0 import td0_deltas


def _cfg(smoke, collector, hp="default"):
    collect = dataclasses.replace(smoke.collect, collector=collector, collector_hp=hp)
    return dataclasses.replace(smoke, collect=collect)


def _check_contract(res: Stage1Result, cfg, spec):
    d = res.data
    M, N = cfg.collect.rounds, cfg.collect.episodes_per_round
    assert res.returns.shape == (M, N) and res.lengths.shape == (M, N)
    assert len(d) == int(res.lengths.sum())
    # with several envs (zoo TRPO: 2) the other envs' unfinished episodes count as steps too
    assert res.env_steps >= len(d) if cfg.collect.collector_hp == "zoo" else res.env_steps == len(d)
    assert d.theta.shape == (len(d), 2 * spec.act_dim)
    assert np.isfinite(d.theta).all() and np.isfinite(d.delta).all()
    assert (d.theta[:, spec.act_dim :] > 0).all()  # sigma
    assert set(np.unique(d.round)) == set(range(M))
    for m in range(M):
        for e in range(N):
            rows = (d.round == m) & (d.episode == e)
            assert rows.sum() == res.lengths[m, e]
            np.testing.assert_allclose(d.reward[rows].sum(), res.returns[m, e], rtol=1e-5)
            assert (d.terminated[rows] | d.truncated[rows])[-1]  # ends on the episode's end
    # consecutive steps chain: s_{t+1} of one row is s of the next
    same_ep = (d.round[1:] == d.round[:-1]) & (d.episode[1:] == d.episode[:-1])
    np.testing.assert_array_equal(d.next_obs[:-1][same_ep], d.obs[1:][same_ep])


@pytest.mark.parametrize(
    "collector,hp",
    [
        ("ppo", "default"),
        ("trpo", "zoo"),
        ("td3", "default"),
        ("sac", "zoo"),
        ("crossq", "default-256"),
        ("tqc", "default"),
    ],
)
def test_sb3_collector_gives_the_stage1_dataset(smoke, mcc_spec, mcc_scaler, collector, hp):
    cfg = _cfg(smoke, collector, hp)
    out = collect_sb3(mcc_spec, cfg.collect, mcc_scaler, seed=3)
    _check_contract(out.stage1, cfg, mcc_spec)
    mu = out.stage1.data.theta[:, : mcc_spec.act_dim]
    if collector in ("td3", "sac", "crossq", "tqc"):  # squashed / clipped: mu inside the box
        assert (mu >= mcc_spec.act_low).all() and (mu <= mcc_spec.act_high).all()
    if collector == "td3":  # SB3's 100 uniform warm-up steps per round, then the noise
        d = out.stage1.data
        for m in range(cfg.collect.rounds):
            sigma = d.theta[d.round == m, 1]  # rows are in time order within a round
            np.testing.assert_allclose(sigma[:100], 2 / math.sqrt(12), rtol=1e-6)
            np.testing.assert_allclose(sigma[100:], TD3_NOISE, rtol=1e-6)
    assert out.final_actor is not None


def test_sac_warmup_steps_record_the_uniform_they_sample(smoke, mcc_spec, mcc_scaler):
    # SB3 SAC's default learning_starts=100 exceeds these rounds (one 60-step episode each)
    cfg = dataclasses.replace(_cfg(smoke, "sac").collect, episodes_per_round=1)
    out = collect_sb3(mcc_spec, cfg, mcc_scaler, seed=0)
    theta = out.stage1.data.theta
    np.testing.assert_allclose(theta[:, 0], 0.0, atol=1e-7)
    np.testing.assert_allclose(theta[:, 1], 2 / math.sqrt(12), rtol=1e-6)


def test_collector_rounds_reset_networks_and_are_seeded(smoke, mcc_spec, mcc_scaler):
    cfg = _cfg(smoke, "ppo").collect
    a = collect_sb3(mcc_spec, cfg, mcc_scaler, seed=5).stage1.data
    b = collect_sb3(mcc_spec, cfg, mcc_scaler, seed=5).stage1.data
    np.testing.assert_array_equal(a.theta, b.theta)  # same seed, same data
    # round 1 starts from fresh networks: its first theta is not round 0's last
    first = [a.theta[(a.round == m) & (a.step == 0)][0] for m in range(2)]
    assert not np.allclose(first[0], first[1])


def test_td0_fit_recovers_a_known_value_function():
    # reward 1 every step, never terminal, gamma 0.5: V(s) = 1 / (1 - 0.5) = 2 everywhere
    rng = np.random.default_rng(0)
    n = 2000
    s = rng.normal(size=(n, 2)).astype(np.float32)
    data = Transitions(
        obs=s,
        theta=np.zeros((n, 2), np.float32),
        delta=np.zeros(n, np.float32),
        action=np.zeros((n, 1), np.float32),
        reward=np.ones(n, np.float32),
        next_obs=np.roll(s, -1, axis=0),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        round=np.zeros(n, np.int64),
        episode=np.zeros(n, np.int64),
        step=np.arange(n),
    )
    delta, mse = td0_deltas(data, StateScaler.identity(2), 0.5, seed=0, epochs=40)
    assert np.abs(delta).mean() < 0.05 and mse < 0.01


def test_pipeline_runs_unchanged_on_a_collectors_data(smoke, tmp_path):
    cfg = _cfg(smoke, "ppo")
    result = run(cfg, out_dir=tmp_path / "ppo", progress=False)
    s = result.summary()
    assert s["collector"] == "ppo"
    assert set(s["collector_evaluation"]) == set(cfg.evaluation.modes) - {"shrunk"}
    assert s["stage1_steps"] == len(result.stage1.data)
    resumed = run(out_dir=tmp_path / "ppo", resume=True, progress=False)
    assert resumed.collector_evaluation == s["collector_evaluation"]


def test_td_errors_are_computed_only_for_a_stage_that_reads_them_and_then_the_same(smoke, tmp_path):
    """A return-to-go PFM reads no delta: stage 1 leaves it NaN. A TD-error PFM on that stage 1
    computes them then, the same as when collected, to the bit."""
    td = _cfg(smoke, "ppo")
    assert td.reads_td_errors and td.fitness.target == "td"
    rtg = apply_overrides(td, {"fitness": {"target": "return"}})
    assert (
        not rtg.reads_td_errors
        and not apply_overrides(td, {"model": {"route": "policy"}}).reads_td_errors
    )
    without = run(rtg, out_dir=tmp_path / "rtg", progress=False)
    assert np.isnan(without.stage1.data.delta).all() and not without.stage1.data.has_td_errors
    collected = run(td, out_dir=tmp_path / "td", progress=False)
    assert np.isfinite(collected.stage1.data.delta).all()
    later = run(td, out_dir=tmp_path / "later", stage1_from=tmp_path / "rtg", progress=False)
    np.testing.assert_array_equal(later.stage1.data.delta, collected.stage1.data.delta)
    for name in ("pfm.safetensors", "policy.safetensors"):
        assert (tmp_path / "later" / name).read_bytes() == (tmp_path / "td" / name).read_bytes()


def test_unknown_collector_is_refused_by_name():
    with pytest.raises(ConfigError, match="'dqn'.*accepted: ac, sac, td3, ppo, trpo"):
        dataclasses.replace(make_preset("smoke").collect, collector="dqn")


def test_benchmark_collectors_table_and_cache(tmp_path):
    from gaac.cli import main

    out = tmp_path / "bench"
    argv = ["benchmark", "--preset", "smoke", "--algos", "gaac", "--protocol", "budget"]
    argv += ["--collectors", "ppo", "--hp", "default", "--seeds", "0", "--eval-episodes", "3"]
    argv += ["--out", str(out), "--quiet", "--workers", "1"]
    assert main(argv) == 0
    result = out / "MountainCarContinuous-v0/collectors/ppo-default/seed0/result.json"
    table = (out / "collectors.md").read_text()
    row = [
        line for line in table.splitlines() if "| ppo | default | smoke | 1 | deterministic" in line
    ]
    assert len(row) == 1
    import json

    r = json.loads(result.read_text())
    assert set(r["own"]) >= {"deterministic", "stochastic"} and r["selected"] == 2  # top-k, k=M
    assert (
        out / "MountainCarContinuous-v0/collectors/ppo-default/seed0/no-ga/manifest.json"
    ).exists()
    before = result.stat().st_mtime_ns
    assert main(argv) == 0  # the second run reuses the cached job
    assert result.stat().st_mtime_ns == before


def test_recording_does_not_change_what_the_learner_sees():
    # Swimmer's observations are float64: the recorder must hand SB3 (here through the zoo's
    # VecNormalize, 4 envs) the env's own arrays, or training drifts from plain SB3
    import torch

    from gaac.envs import check_env_id
    from gaac.stage1.sb3 import Recorder, build
    from gaac.stage1.sink import Sink

    spec = check_env_id("Swimmer-v5", 16)
    weights = []
    for wrapped in (False, True):
        sink = Sink("ppo", spec, 0.1)
        wrap = (lambda env, sink=sink: Recorder(env, sink)) if wrapped else None
        model, vecnorm = build(spec, "ppo", "zoo", 3, 64, wrap=wrap)
        sink.model, sink.vecnorm = model, vecnorm
        model.learn(total_timesteps=64, progress_bar=False)
        weights.append(torch.cat([p.detach().flatten() for p in model.policy.parameters()]))
    assert sink.steps == 64 and len(sink.episodes) == 4  # 4 envs x 16 steps
    assert torch.equal(weights[0], weights[1])


# ----------------------------------------------------------------- issue 17: ARS collector


def _ars_cfg(smoke, episodes, steps=30, env="Swimmer-v5", theta="acting", **ars):
    from gaac.config import apply_overrides

    over = {"collector": "ars", "rounds": 1, "episodes_per_round": episodes, "theta": theta}
    over |= {"max_episode_steps": steps, "ars": ars}
    return apply_overrides(smoke, {"env_id": env, "collect": over})


def _episode_matrix(d, e):
    rows = d.episode == e
    m, *_ = np.linalg.lstsq(d.obs[rows].astype(np.float64), d.theta[rows, :2], rcond=None)
    return m, rows


def test_ars_theta_is_the_acting_perturbed_linear_policy(smoke):
    from gaac.envs import check_env_id, fit_scaler

    nu, lr = 0.3, 0.1
    cfg = _ars_cfg(smoke, 7, learning_rate=lr, delta_std=nu)
    spec = check_env_id("Swimmer-v5", 30)
    out = collect_sb3(spec, cfg.collect, fit_scaler(spec, 50, 0)[0], seed=4)
    res, d = out.stage1, out.stage1.data
    _check_contract(res, cfg, spec)
    assert res.env_steps == len(d) == 7 * 30  # the 8th candidate never stepped
    # every episode is one deterministic linear policy: mu = M_k s exactly
    mats = []
    for e in range(7):
        m, rows = _episode_matrix(d, e)
        np.testing.assert_allclose(d.obs[rows] @ m, d.theta[rows, :2], atol=1e-5)
        mats.append(m)
    np.testing.assert_allclose(np.clip(d.theta[:, :2], -1, 1), d.action, atol=1e-6)
    # episodes 2k, 2k+1 are w_k +- nu delta_k; zero init; w_1 = w_0 + lr / std(R) (R+ - R-) delta_0
    np.testing.assert_allclose(mats[0] + mats[1], 0.0, atol=1e-5)
    delta0 = (mats[0] - mats[1]) / (2 * nu)
    r = res.returns[0]
    w1 = lr / np.std(r[:2], ddof=1) * (r[0] - r[1]) * delta0
    np.testing.assert_allclose((mats[2] + mats[3]) / 2, w1, rtol=1e-3, atol=1e-5)
    # sigma: the std of the action over the perturbations, nu ||s|| per action
    sigma = nu * np.linalg.norm(d.obs, axis=1)
    np.testing.assert_allclose(d.theta[:, 2], sigma, rtol=1e-5)
    np.testing.assert_allclose(d.theta[:, 3], sigma, rtol=1e-5)


def test_ars_centre_relabel(smoke):
    import torch

    from gaac.envs import check_env_id, fit_scaler

    spec = check_env_id("Swimmer-v5", 25)
    scaler = fit_scaler(spec, 50, 0)[0]
    cfg = _ars_cfg(smoke, 6, steps=25, n_delta=2)  # ARS's linear policy (the only one)
    out = collect_sb3(spec, cfg.collect, scaler, seed=2)  # clip(mu) == action is checked inside
    _check_contract(out.stage1, cfg, spec)
    centre = dataclasses.replace(cfg.collect, theta="final")
    out2 = collect_sb3(spec, centre, scaler, seed=2)
    d2 = out2.stage1.data
    np.testing.assert_array_equal(d2.action, out.stage1.data.action)  # same learner, same data
    own = out2.final_actor.act(torch.as_tensor(d2.obs), deterministic=True).numpy()
    np.testing.assert_allclose(np.clip(d2.theta[:, :2], -1, 1), own, atol=1e-5)  # final centre


def test_ars_collector_runs_the_pipeline_and_counts_env_steps(smoke, tmp_path):
    cfg = _ars_cfg(smoke, 5, steps=40, env="MountainCarContinuous-v0", n_delta=2)
    s = run(cfg, out_dir=tmp_path / "ars", progress=False).summary()
    assert s["collector"] == "ars" and s["collector_evaluation"]
    assert s["stage1_steps"] == s["d_o"] and s["env_steps"] == s["stage1_steps"] + s["scaler_steps"]


def test_ars_refuses_zoo_hyperparameters(smoke):
    with pytest.raises(ConfigError, match="collect.ars"):
        dataclasses.replace(smoke.collect, collector="ars", collector_hp="zoo")


def test_swimmer_ars_preset_is_a_race_of_three_ars_learners_within_the_budget():
    """One round of 240 episodes of 250 steps (the paper's 60 x 1000 env steps): three learners
    race for 40 episodes each, each learner's centre then checked over 1000 steps (the best
    check wins), the winner goes on for 88, then 5 full-length checks (each check in place of 4
    training episodes)."""
    from gaac.envs import check_env_id

    cfg = make_preset("swimmer-ars")
    assert cfg.env_id == "Swimmer-v5" and cfg.collect.collector == "ars"
    c = cfg.collect
    assert (c.rounds, c.episodes_per_round, c.ars.rollout_steps) == (1, 240, 250)
    assert c.rounds * c.episodes_per_round * c.ars.rollout_steps == 60 * 1000
    assert (c.ars.learners, c.ars.trial_episodes, c.ars.n_delta, c.ars.n_top) == (3, 40, 2, 1)
    assert cfg.collect.theta == "final" and cfg.evaluation.primary == "deterministic"
    spec = check_env_id("Swimmer-v5")
    assert c.ars.checks == 5 and c.ars.race_by == "check" and c.ars.pool_checks
    assert c.ars_training_episodes(1000, spec.env_id) == 240 - (5 + 3) * 4


def test_ars_rollout_steps_cut_its_episodes_and_count_exactly(smoke, tmp_path):
    """collect.ars.rollout_steps: ARS's episodes end (truncated) at that length, env steps
    are exactly N x rollout, and the run's evaluation keeps the env's own limit."""
    from gaac.envs import check_env_id, fit_scaler

    spec = check_env_id("Swimmer-v5", 30)
    cfg = _ars_cfg(smoke, 6, rollout_steps=10)
    res = collect_sb3(spec, cfg.collect, fit_scaler(spec, 50, 0)[0], seed=4).stage1
    d = res.data
    assert res.env_steps == len(d) == 6 * 10
    np.testing.assert_array_equal(res.lengths[0], np.full(6, 10))
    assert d.truncated[d.step == 9].all() and not d.truncated[d.step < 9].any()
    assert not d.terminated.any()
    s = run(cfg, out_dir=tmp_path / "short", progress=False).summary()
    assert s["stage1_steps"] == 60 and s["env_steps"] == 60 + s["scaler_steps"]
    assert s["evaluation"]["stochastic"]["mean_length"] == 30  # the env's limit, not ARS's


def test_ars_checks_end_the_round_with_full_length_episodes_of_the_last_centres(smoke):
    """collect.ars.checks 3 with 10-step training episodes in a 20-step env: the learner
    trains 16 - 3 x 2 = 10 episodes (exactly what a round of 10 does), then its final centre
    and the centres of its last two iterations act for one 20-step episode each (theta: that
    centre's M s, sigma nu ||s||); env steps stay 16 x 10; the round's policy is the centre
    whose check scored highest."""
    import torch

    from gaac.envs import check_env_id, fit_scaler

    spec = check_env_id("Swimmer-v5", 20)
    scaler = fit_scaler(spec, 50, 0)[0]
    cfg = _ars_cfg(smoke, 16, steps=20, rollout_steps=10, checks=3, theta="acting")
    out = collect_sb3(spec, cfg.collect, scaler, seed=4)
    plain = collect_sb3(spec, _ars_cfg(smoke, 10, steps=20, rollout_steps=10).collect, scaler, 4)
    res, d, p = out.stage1, out.stage1.data, plain.stage1.data
    assert res.env_steps == len(d) == 10 * 10 + 3 * 20 == 16 * 10
    np.testing.assert_array_equal(res.lengths[0][:13], [10] * 10 + [20] * 3)
    train = d.episode < 10
    np.testing.assert_array_equal(d.action[train], p.action)  # the same learner, unchanged
    final = plain.final_actor.act(torch.as_tensor(d.obs), deterministic=True).numpy()
    last = d.episode == 10  # the final centre: the no-check round's policy
    np.testing.assert_allclose(d.action[last], final[last], atol=1e-5)
    learners, win, _ = ars_race(spec, _ars_cfg(smoke, 10, steps=20, rollout_steps=10).collect, 4, 0)
    weights = torch.stack(learners[win][0].weights).numpy().reshape(5, 2, 2, -1)  # [it, +-, A, S]
    for k, it in ((11, 4), (12, 3)):  # iterations 4, 3: their candidates are w +- nu d
        rows = d.episode == k
        np.testing.assert_allclose(
            d.theta[rows, :2], d.obs[rows] @ weights[it].mean(0).T, atol=1e-5
        )
    checks = d.episode >= 10
    sigma = 0.3 * np.linalg.norm(d.obs[checks], axis=1)
    np.testing.assert_allclose(d.theta[checks, 2], sigma, rtol=1e-5)
    r = res.returns[0][10:13]
    best = d.episode == 10 + int(np.argmax(r))
    own = out.final_actor.act(torch.as_tensor(d.obs[best]), deterministic=True).numpy()
    np.testing.assert_allclose(own, d.action[best], atol=1e-5)  # the best check's centre
    assert not np.allclose(r, r[0])  # the centres differ: a real choice


def test_ars_checks_deploy_the_best_check(smoke):
    """The checks: the env steps stay N x rollout, and the round's policy acts as the best
    check's centre did."""
    import torch

    from gaac.envs import check_env_id, fit_scaler

    spec = check_env_id("Swimmer-v5", 20)
    ars = {"rollout_steps": 10, "checks": 2}
    cfg = _ars_cfg(smoke, 8, steps=20, **ars)
    out = collect_sb3(spec, cfg.collect, fit_scaler(spec, 50, 0)[0], seed=3)
    res, d = out.stage1, out.stage1.data
    assert res.env_steps == len(d) == 8 * 10 == 4 * 10 + 2 * 20
    best = d.episode == 4 + int(np.argmax(res.returns[0][4:6]))
    own = out.final_actor.act(torch.as_tensor(d.obs[best]), deterministic=True).numpy()
    np.testing.assert_allclose(own, np.clip(d.action[best], -1, 1), atol=1e-5)


def test_ars_race_by_check_lets_each_learners_centre_act_over_the_full_limit(smoke):
    """collect.ars.race_by 'check': after its 2-episode trial each of 3 learners' centre acts for
    one 20-step episode (in place of 2 training episodes of 10 steps), the best of those checks
    wins and goes on; env steps stay 16 x 10, the checks are D_o's episodes in the order they
    ran, and a check acted as its learner's centre at the end of the trial."""
    import torch

    from gaac.envs import check_env_id, fit_scaler

    spec = check_env_id("Swimmer-v5", 20)
    ars = {"rollout_steps": 10, "learners": 3, "trial_episodes": 2, "race_by": "check"}
    cfg = _ars_cfg(smoke, 16, steps=20, theta="acting", **ars)
    out = collect_sb3(spec, cfg.collect, fit_scaler(spec, 50, 0)[0], seed=4)
    res, d = out.stage1, out.stage1.data
    assert res.env_steps == len(d) == 16 * 10
    np.testing.assert_array_equal(res.lengths[0][:13], [10, 10, 20] * 3 + [10] * 4)
    learners, win, _ = ars_race(spec, cfg.collect, 4, 0)
    checks = res.returns[0][[2, 5, 8]]
    assert win == int(np.argmax(checks)) and len(set(np.round(checks, 6))) == 3
    sink = learners[win][0]
    assert len(sink.episodes) == 6  # its trial, then 16 - 6 - 2 x 2 = 4 more
    centre = torch.stack(sink.weights[2:4]).numpy().reshape(2, 2, -1).mean(0)  # [A, S]
    rows = d.episode == 3 * win + 2
    np.testing.assert_allclose(d.theta[rows, :2], d.obs[rows] @ centre.T, atol=1e-5)
    with pytest.raises(ConfigError, match=r"race_by='check' is invalid with one learner"):
        _ars_cfg(smoke, 8, race_by="check")


def test_ars_pool_checks_deploys_the_centre_with_the_best_of_every_check(smoke):
    """collect.ars.pool_checks: on seed 2 learner 0 wins the race with a check of 11.7 and then
    its two final checks score 1.3 and 3.9; pooled, the round's policy (and the centre labels)
    is learner 0's trial-end centre, which acted in that race check, where without pooling it
    is the best final check's centre.  The episodes are the same either way."""
    import torch

    from gaac.envs import check_env_id, fit_scaler

    spec = check_env_id("Swimmer-v5", 20)
    scaler = fit_scaler(spec, 50, 0)[0]
    ars = {"rollout_steps": 10, "learners": 3, "trial_episodes": 2, "race_by": "check"}
    ars |= {"checks": 2}
    plain = collect_sb3(
        spec, _ars_cfg(smoke, 20, steps=20, theta="final", **ars).collect, scaler, seed=2
    )
    cfg = _ars_cfg(smoke, 20, steps=20, theta="final", pool_checks=True, **ars)
    out = collect_sb3(spec, cfg.collect, scaler, seed=2)
    d, r = out.stage1.data, out.stage1.returns[0]
    np.testing.assert_array_equal(d.action, plain.stage1.data.action)
    race, final = r[[2, 5, 8]], r[-2:]
    assert int(np.argmax(race)) == 0 and race.max() > final.max()  # the pooled case
    for actor, ep in ((out.final_actor, 2), (plain.final_actor, 13 + int(np.argmax(final)))):
        rows = d.episode == ep
        own = actor.act(torch.as_tensor(d.obs[rows]), deterministic=True).numpy()
        np.testing.assert_allclose(own, d.action[rows], atol=1e-5)  # acts as that check did
    rows = d.episode == 2
    np.testing.assert_allclose(np.clip(d.theta[rows, :2], -1, 1), d.action[rows], atol=1e-5)
    with pytest.raises(ConfigError, match=r"pool_checks=True is invalid with race_by='episode'"):
        _ars_cfg(smoke, 20, steps=20, checks=2, pool_checks=True)


def test_pooled_pick_takes_any_learners_race_check_above_the_winners_checks():
    def learner(race):
        return (SimpleNamespace(race_checks=[[(None, None, None, race)]]), None, None, None)

    learners = [learner(5.0), learner(9.0), learner(7.0)]
    check = [[(None, None, None, 6.0)], [(None, None, None, 8.0)]]
    assert pooled_pick(learners, check) == 1
    assert pooled_pick(learners, [[(None, None, None, 9.0)]]) is None  # a tie: the winner's


def test_ars_checks_that_leave_the_winner_too_few_episodes_are_refused(smoke):
    from gaac.envs import check_env_id
    from gaac.limits import check_run

    cfg = _ars_cfg(smoke, 16, steps=20, rollout_steps=10, checks=6)
    with pytest.raises(ConfigError, match=r"checks=6 .*20 steps takes 2 .*leaves .*4 of"):
        check_run(cfg, check_env_id("Swimmer-v5", 20))
    race = _ars_cfg(smoke, 16, steps=20, rollout_steps=10, checks=3, learners=3, trial_episodes=4)
    with pytest.raises(ConfigError, match=r"checks=3 .*leaves the winning learner 2 of .*16"):
        check_run(race, check_env_id("Swimmer-v5", 20))
    with pytest.raises(ConfigError, match=r"checks=-1"):
        _ars_cfg(smoke, 4, checks=-1)


def test_ars_rollout_steps_longer_than_the_episode_limit_are_refused(smoke):
    from gaac.envs import check_env_id
    from gaac.limits import check_run

    cfg = _ars_cfg(smoke, 4, rollout_steps=31)
    with pytest.raises(ConfigError, match=r"rollout_steps=31 .*at most .*30 steps"):
        check_run(cfg, check_env_id("Swimmer-v5", 30))
    with pytest.raises(ConfigError, match="rollout_steps=0"):
        _ars_cfg(smoke, 4, rollout_steps=0)


def test_ars_centre_over_rounds_is_the_best_rounds_final_centre(smoke):
    """Two ARS learners (rounds) with theta 'final': every state of both rounds is labelled
    by the collector's policy, the final centre of the round with stage 1's highest-return
    episode (not the last round's)."""
    import torch

    from gaac.envs import check_env_id, fit_scaler

    spec = check_env_id("Swimmer-v5", 30)
    scaler = fit_scaler(spec, 50, 0)[0]
    over = {"collect": {"rounds": 2}}
    from gaac.config import apply_overrides

    acting = collect_sb3(spec, apply_overrides(_ars_cfg(smoke, 6), over).collect, scaler, 4)
    d = acting.stage1.data
    r = acting.stage1.returns  # [2, 6]
    m_best, _ = np.unravel_index(int(np.argmax(r)), r.shape)
    assert set(np.unique(d.round)) == {0, 1}
    assert m_best == 0  # seed 4: the first round's, so the last round's policy differs
    # theta 'final' with rounds: the collector's policy (the best round's final centre) at
    # every state of both rounds -- round 0's centre, as a one-round run of the seed has it
    centre = collect_sb3(
        spec, apply_overrides(_ars_cfg(smoke, 6, theta="final"), over).collect, scaler, 4
    )
    one = collect_sb3(spec, _ars_cfg(smoke, 6, theta="final").collect, scaler, 4).stage1.data
    c = centre.stage1.data
    np.testing.assert_allclose(c.theta[c.round == 0], one.theta, atol=1e-6)
    own = centre.final_actor.act(torch.as_tensor(c.obs), deterministic=True).numpy()
    np.testing.assert_allclose(own, np.clip(c.theta[:, :2], -1, 1), atol=1e-5)
    np.testing.assert_array_equal(c.action, d.action)  # the label changes, never the data


def test_ars_learners_race_then_the_winner_goes_on_uninterrupted(smoke):
    """collect.ars.learners 3 x trial_episodes 2 in a round of 12: exactly 12 episodes and
    12 x 30 env steps, in the order they ran (trials 0-1, 2-3, 4-5, then the winner's 6);
    the winner's trial held the best episode, and its 8 episodes are what that learner does
    without the pause (seed 2: learner 0 wins, so they equal a one-learner round of 8
    episodes); the collector's policy and the centre labels are its."""
    import torch

    from gaac.envs import check_env_id, fit_scaler

    spec = check_env_id("Swimmer-v5", 30)
    scaler = fit_scaler(spec, 50, 0)[0]
    race = collect_sb3(
        spec, _ars_cfg(smoke, 12, learners=3, trial_episodes=2, theta="final").collect, scaler, 2
    )
    one = collect_sb3(spec, _ars_cfg(smoke, 8, theta="final").collect, scaler, 2).stage1
    res, d, o = race.stage1, race.stage1.data, one.data
    assert res.env_steps == len(d) == 12 * 30
    r = res.returns[0]
    assert r[:2].max() > r[2:6].max()  # learner 0's trial (episodes 0-1) holds the best
    won = (d.episode < 2) | (d.episode >= 6)
    np.testing.assert_array_equal(d.action[won], o.action)  # learner 0, never paused
    np.testing.assert_allclose(d.theta[won], o.theta, atol=1e-6)  # its final centre's labels
    other = (d.episode >= 2) & (d.episode < 4)  # another learner (another seed)
    assert not np.array_equal(d.action[other], o.action[o.episode < 2])
    own = race.final_actor.act(torch.as_tensor(d.obs), deterministic=True).numpy()
    np.testing.assert_allclose(own, np.clip(d.theta[:, :2], -1, 1), atol=1e-5)


def test_ars_learner_trials_that_do_not_fit_are_refused(smoke):
    with pytest.raises(ConfigError, match=r"trial_episodes=6 .*multiple of 4"):
        _ars_cfg(smoke, 12, learners=2, trial_episodes=6, n_delta=2)
    with pytest.raises(ConfigError, match=r"trial_episodes=4 .*one learner"):
        _ars_cfg(smoke, 12, trial_episodes=4)
    with pytest.raises(ConfigError, match=r"learners=3 x trial_episodes=6 .*episodes_per_round=12"):
        _ars_cfg(smoke, 12, learners=3, trial_episodes=6)
    with pytest.raises(ConfigError, match=r"trial_episodes=None"):
        _ars_cfg(smoke, 12, learners=2)


def test_a_learner_run_without_a_scaler_rollout_fits_it_on_its_own_states(smoke, tmp_path):
    """Protects collect.scaler_steps 0: a learner collector's stage 1 gets the rollout's steps,
    and the scaler every later network reads is the one of the states stage 1 visited; the
    paper's AC, whose networks read it from the first step, is refused it."""
    from gaac.envs import scaler_of
    from gaac.io.artifacts import load_arrays

    cfg = _cfg(smoke, "ppo")
    cfg = dataclasses.replace(cfg, collect=dataclasses.replace(cfg.collect, scaler_steps=0))
    res = run(cfg, tmp_path / "run", progress=False)
    summary = res.summary()
    assert summary["scaler_steps"] == 0 and summary["env_steps"] == summary["stage1_steps"]
    d, _ = Transitions.load(tmp_path / "run" / "stage1_dataset.safetensors")
    want = scaler_of(d.obs)
    got = load_arrays(tmp_path / "run" / "scaler.safetensors")
    np.testing.assert_array_equal(got["mean"], want.mean)
    np.testing.assert_array_equal(got["std"], want.std)
    with pytest.raises(ConfigError, match="scaler_steps=0 .* needs a learner collector"):
        dataclasses.replace(smoke.collect, scaler_steps=0)
