"""Issue 21: the default for a task without a preset (``auto``), its budget rule, the step-budget
SB3 collector with final-policy relabelling, and the random-policy line (the benchmark's
normalised scores: tests/test_benchmarks.py)."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from rich.console import Console

from gaac import apply_overrides, make_preset, preset_for_env, run
from gaac.budget import budget_steps, check_reserve, explain
from gaac.cli import print_summary
from gaac.envs import check_env_id
from gaac.errors import ConfigError
from gaac.evaluate import EvalResult, RandomActor, versus_random
from gaac.stage1.sb3_collect import collect_sb3


def test_budget_rule_values_floor_and_cap():
    assert budget_steps(3, 1, 200) == 10_000  # Pendulum: the floor
    assert budget_steps(10, 2, 50) == 19_000  # Reacher: 1000 (5 + 10 + 4)
    assert budget_steps(17, 6, 1000) == 34_000  # HalfCheetah
    assert budget_steps(4, 1, 3000) == 30_000  # ten episodes of 3000 steps
    assert budget_steps(376, 17, 1000) == 50_000  # Humanoid: the cap


@given(st.integers(1, 400), st.integers(1, 40), st.integers(1, 10_000))
def test_budget_rule_is_bounded_and_grows_with_the_task(obs, act, limit):
    b = budget_steps(obs, act, limit)
    assert 10_000 <= b <= 50_000
    assert budget_steps(obs + 1, act, limit) >= b and budget_steps(obs, act + 1, limit) >= b
    assert budget_steps(obs, act, limit + 1) >= b


def test_a_task_without_a_preset_gets_auto_with_the_rule_budget():
    assert preset_for_env("Pendulum-v1") == "auto"
    cfg = make_preset("auto", "Pendulum-v1")
    spec = check_env_id("Pendulum-v1")
    reserve = check_reserve(200, cfg.model.guards.real_check, cfg.model.guards.real_check_steps)
    assert reserve == 2 * 5 * 200  # two policies, five episodes, Pendulum's 200 steps
    assert cfg.collect.steps + cfg.collect.scaler_steps + reserve == budget_steps(3, 1, 200)
    assert cfg.collect.collector == "crossq" and cfg.collect.collector_hp == "default-256"
    assert cfg.collect.theta == "final"
    assert cfg.select.mode == "all" and cfg.model.route == "collector"
    assert cfg.evaluation.primary == "deterministic" and cfg.evaluation.random
    assert "S=3, A=1, T=200: 10000 env steps" in explain(spec)


def test_auto_refuses_what_it_cannot_handle_with_the_reason():
    with pytest.raises(ConfigError, match="Discrete action space"):
        make_preset("auto", "CartPole-v1")


def test_step_budget_and_theta_flags_need_a_learner_that_collects(smoke):
    with pytest.raises(ConfigError, match="collect.steps|CollectConfig.steps=500 needs an SB3"):
        dataclasses.replace(smoke.collect, steps=500)
    with pytest.raises(ConfigError, match="CollectConfig.theta='final' needs a learner"):
        dataclasses.replace(smoke.collect, theta="final")
    with pytest.raises(ConfigError, match="'latest'.*accepted: acting, final"):
        dataclasses.replace(smoke.collect, collector="sac", theta="latest")


def test_step_budget_round_keeps_every_ended_episode_and_relabels_with_the_final_policy(
    smoke, mcc_spec, mcc_scaler
):
    cfg = dataclasses.replace(
        smoke.collect, collector="ppo", rounds=1, steps=200, theta="final"
    )  # 60-step episodes: 3 end within 200 steps, the 4th is cut
    out = collect_sb3(mcc_spec, cfg, mcc_scaler, seed=2)
    s1 = out.stage1
    assert s1.env_steps >= 200 and s1.lengths.shape == (1, s1.env_steps // 60)
    assert len(s1.data) == int(s1.lengths.sum()) == 60 * s1.lengths.shape[1]
    # every theta is the final model's [mu, sigma] at that state (acting ones would differ)
    acting = collect_sb3(mcc_spec, dataclasses.replace(cfg, theta="acting"), mcc_scaler, seed=2)
    np.testing.assert_array_equal(acting.stage1.data.obs, s1.data.obs)  # same experience
    mu = out.final_actor.act(torch.as_tensor(s1.data.obs), deterministic=True).numpy()
    np.testing.assert_allclose(s1.data.theta[:, :1], np.clip(mu, -1, 1), atol=1e-5)
    assert not np.allclose(acting.stage1.data.theta, s1.data.theta)


def test_random_actor_stays_in_the_box_and_is_seeded():
    spec = check_env_id("Pendulum-v1")
    a = RandomActor(spec, 3).act(torch.zeros(500, 3), False).numpy()
    b = RandomActor(spec, 3).act(torch.zeros(500, 3), False).numpy()
    np.testing.assert_array_equal(a, b)
    assert (a >= -2).all() and (a <= 2).all() and a.std() > 0.5


def _ev(returns, mode="deterministic"):
    r = np.asarray(returns, float)
    return EvalResult(mode, r, np.ones(len(r), int), np.zeros(len(r), bool), False)


def test_versus_random_is_paired_by_episode():
    rand = _ev([-10.0, 0.0, 10.0, 20.0])
    better = versus_random(_ev([-9.0, 1.2, 11.0, 20.9]), rand)
    assert better["difference"] == pytest.approx(1.025) and better["learned"]
    same = versus_random(_ev([-10.0, 0.5, 9.5, 20.0]), rand)
    assert same["difference"] == pytest.approx(0.0) and not same["learned"]
    worse = versus_random(_ev([-30.0, -20.0, -10.0, 0.0]), rand)
    assert worse["difference"] == pytest.approx(-20.0) and not worse["learned"]


@pytest.fixture(scope="module")
def tiny_auto(tmp_path_factory):
    cfg = apply_overrides(
        make_preset("auto", "Pendulum-v1"),
        {
            "collect": {"steps": 500, "scaler_steps": 100},  # two 200-step episodes end
            "distill": {"epochs": 3},
            "fitness": {"max_epochs": 2, "folds": 2},
            "evaluation": {"episodes": 4},
            "model": {  # the preset's stage 2 in a learned model, on a tiny budget
                "ensemble": {"max_epochs": 4},
                "search": {
                    "starts": 4,
                    "validation_starts": 4,
                    "ga": {"population": 6, "parents": 4, "generations": 2},
                },
                "guards": {"real_check": 2, "real_check_steps": 50},
            },
        },
    )
    out = tmp_path_factory.mktemp("auto") / "run"
    return run(cfg, out_dir=out, progress=False), out


def test_every_summary_prints_the_random_policy_beside_the_result(tiny_auto):
    res, out = tiny_auto
    s = json.loads((out / "summary.json").read_text())
    assert s["random_policy"]["episodes"] == 4 and s["episodes"] == 2  # two 200-step episodes
    v = s["versus_random"]
    det = res.evaluation["deterministic"].returns
    assert v["difference"] == pytest.approx(float(np.mean(det - res.random.returns)))
    assert (
        s["env_steps"] == 600 + s.get("stage2_steps", 0) and "10000 env steps" in s["budget_rule"]
    )
    assert s.get("stage2_steps", 0) <= 2 * 2 * 50  # the real check: at most its reserve
    assert s["model"]["iterations"] and s["d_1"] == s["d_o"] == 400  # all of D_o, then the model
    # resumed, the random policy's episodes come back from the folder, not rerun
    again = run(out_dir=out, resume=True, progress=False)
    np.testing.assert_array_equal(again.random.returns, res.random.returns)
    console = Console(width=200, record=True)
    print_summary(s, console)
    text = console.export_text()
    assert "random policy on the same 4 episodes" in text
    assert ("it learned" in text) == v["learned"] and ("did NOT learn" in text) != v["learned"]


def test_the_random_reference_can_be_switched_off(tiny_auto, tmp_path):
    res, _ = tiny_auto
    cfg = apply_overrides(res.config, {"evaluation": {"random": False}})
    off = run(cfg, out_dir=tmp_path / "off", progress=False)
    assert off.random is None and "versus_random" not in off.summary()
    np.testing.assert_array_equal(
        off.evaluation["deterministic"].returns, res.evaluation["deterministic"].returns
    )


def test_auto_gives_the_learner_every_step_of_the_rule_but_the_checks():
    cfg = make_preset("auto", "InvertedPendulum-v5")
    assert cfg.collect.scaler_steps == 0  # the scaler of stage 1's own states
    reserve = check_reserve(1000, 5, 200)  # episodes capped at 200 steps, not 1000
    assert cfg.collect.steps + reserve == budget_steps(4, 1, 1000) == 11_000
