"""Your own task, the way RL users bring it: every route of an env into gaac (registered id,
'module:id', 'module:factory', env_kwargs, a factory, an instance; Dict and goal-conditioned
observations) through run -> eval -> play -> export -> gaac.load().predict, on tiny budgets.

The in-repo task is examples/reach.py (Dict observations, registered on import).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import gaac
from gaac.cli import main
from gaac.envs import check_env_id, register, resolve
from gaac.errors import ArtifactError, ConfigError
from gaac.observations import flat_goal, observation_kind

REPO = Path(__file__).resolve().parents[1]
REACH = "examples.reach:Reach-v0"
SENSORS = "examples.reach:ReachSensors-v0"


@pytest.fixture(autouse=True)
def _in_repo(monkeypatch):
    monkeypatch.chdir(REPO)  # 'examples.reach' is imported from the current folder
    resolve(REACH)


def _run(out: Path, *argv: str) -> int:
    return main(["run", "--preset", "smoke", "--out", str(out), "--quiet", *argv])


@pytest.fixture(scope="module")
def reach_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reach") / "run"
    import os

    here = os.getcwd()
    os.chdir(REPO)
    try:
        assert _run(out, "--env", REACH, "--env-kwargs", '{"force": 2.0}') == 0
    finally:
        os.chdir(here)
    return out


def test_module_id_with_goal_observations_runs_and_records_how_to_make_it(reach_run):
    config = json.loads((reach_run / "config.json").read_text())
    manifest = json.loads((reach_run / "manifest.json").read_text())
    assert config["env_id"] == REACH and json.loads(config["env_kwargs"]) == {"force": 2.0}
    assert manifest["observation"] == "goal" and manifest["obs_dim"] == 6
    assert "made_in_process" not in manifest


def test_eval_play_export_and_load_use_the_saved_env_and_kwargs(reach_run, tmp_path):
    from gaac.io.deploy import export_onnx, onnx_policy, play

    assert main(["eval", str(reach_run), "--quiet"]) == 0
    stored = json.loads((reach_run / "evaluation.json").read_text())
    policy = gaac.load(reach_run)
    assert policy.spec.kwargs() == {"force": 2.0}
    again = policy.evaluate(4, deterministic=True)
    assert again["mean"] == pytest.approx(stored["deterministic"]["mean"], abs=1e-9)
    weak = gaac.trained.TrainedPolicy(
        policy.config, check_env_id(REACH, 60), policy.policy
    ).evaluate(4, deterministic=True)
    assert weak["mean"] != again["mean"]  # the kwargs reach the env: force 2 moves otherwise
    played = play(reach_run, episodes=1, seed=3)
    assert played.lengths == [60] and np.isfinite(played.returns[0])
    onnx = export_onnx(reach_run, tmp_path / "p.onnx")
    env = policy.spec.make()
    flat, _ = env.reset(seed=0)
    mu, _ = onnx_policy(onnx)(flat[None])
    raw = gym.make("Reach-v0", force=2.0)
    obs, _ = raw.reset(seed=0)
    action, state = policy.predict(obs, deterministic=True)
    assert state is None and action.shape == (2,)
    np.testing.assert_allclose(action, np.clip(mu[0], -1, 1), atol=1e-5)


def test_predict_takes_one_or_a_batch_and_clips_to_the_box(reach_run):
    policy = gaac.load(reach_run, seed=1)
    env = gym.make("Reach-v0")
    obs, _ = env.reset(seed=2)
    batch = {k: np.stack([v, v, v]) for k, v in obs.items()}
    actions, _ = policy.predict(batch, deterministic=False)
    assert actions.shape == (3, 2) and np.all(np.abs(actions) <= 1.0)
    flat = flat_goal(obs)
    assert policy.predict(flat)[0].shape == (2,)  # the flat vector is accepted too
    with pytest.raises(ConfigError, match="6 features"):
        policy.predict(np.zeros(5, np.float32))


def test_a_dict_of_sensors_is_flattened_and_predict_flattens_it_the_same_way(tmp_path):
    out = tmp_path / "sensors"
    assert _run(out, "--env", SENSORS) == 0
    policy = gaac.load(out)
    assert policy.spec.observation == "flatten" and policy.spec.obs_dim == 6
    obs, _ = gym.make("ReachSensors-v0").reset(seed=0)
    wrapped = policy.spec.make()
    flat, _ = wrapped.reset(seed=0)
    np.testing.assert_allclose(
        policy.predict(obs)[0], policy.predict(flat)[0], atol=1e-6
    )  # a raw Dict and its flat form act the same


def test_goal_observation_is_observation_then_desired_goal():
    obs = {
        "observation": np.arange(4.0),
        "desired_goal": np.array([8.0, 9.0]),
        "achieved_goal": np.array([-1.0, -1.0]),
    }
    np.testing.assert_array_equal(flat_goal(obs), [0, 1, 2, 3, 8, 9])
    assert check_env_id(REACH).observation == "goal"


def test_an_importable_factory_is_recorded_by_name_and_works_from_another_process(tmp_path):
    from examples.reach import Reach

    assert register(Reach) == "examples.reach:Reach"
    out = tmp_path / "factory"
    policy = gaac.fit(
        Reach,
        out,
        preset="smoke",
        overrides={"collect": {"max_episode_steps": 30}},
        progress=False,
    )
    assert policy.result.out_dir == out and policy.config.env_id == "examples.reach:Reach"
    done = subprocess.run(
        [sys.executable, "-m", "gaac.cli", "eval", str(out), "--quiet", "--episodes", "1"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr


def test_a_lambda_runs_here_and_another_process_says_only_this_one_can_make_it(tmp_path):
    from examples.reach import Reach

    out = tmp_path / "lambda"
    policy = gaac.fit(
        lambda **kw: gym.wrappers.TimeLimit(Reach(sensors=True, **kw), 20),
        out,
        preset="smoke",
        env_kwargs={"force": 1.5},
        progress=False,
    )
    assert policy.config.env_id.startswith("in-process/")
    assert "lambda" in json.loads((out / "manifest.json").read_text())["made_in_process"]
    assert gaac.load(out).evaluate(2)["mean"] == pytest.approx(policy.evaluate(2)["mean"])
    done = subprocess.run(
        [sys.executable, "-m", "gaac.cli", "eval", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2
    said = (done.stdout + done.stderr).strip()
    assert "only that process can make it again" in said and len(said.splitlines()) == 1


def test_an_instance_is_copied_never_stepped_and_a_plain_gym_make_is_its_id(tmp_path):
    from examples.reach import Reach

    assert register(gym.make("Pendulum-v1")) == "Pendulum-v1"  # gym.make(id) alone: the id
    instance = gym.wrappers.TimeLimit(Reach(), 20)
    env_id = register(instance)
    assert env_id.startswith("in-process/Reach-v")
    made = gym.make(resolve(env_id))
    made.reset(seed=0)
    made.step(np.ones(2, np.float32))
    assert not hasattr(instance.unwrapped, "pos")  # the user's own instance was never reset
    policy = gaac.fit(instance, tmp_path / "inst", preset="smoke", progress=False)
    assert policy.spec.observation == "goal"


@pytest.mark.parametrize(
    ("env", "kwargs", "message"),
    [
        ("nosuch_pkg.envs:Foo-v0", "{}", "module 'nosuch_pkg.envs' cannot be imported"),
        ("examples.reach:Nope-v0", "{}", "registers no environment 'Nope-v0'"),
        (REACH, '{"wrong": 1}', "unexpected keyword argument 'wrong'"),
        (REACH, "{bad}", "is not a JSON object"),
        (REACH, '{"render_mode": "human"}', "key 'render_mode' is not accepted"),
        (REACH, '{"force": NaN}', "NaN is not a JSON number"),
    ],
)
def test_a_wrong_module_or_kwargs_is_one_line(tmp_path, capsys, env, kwargs, message):
    assert _run(tmp_path / "bad", "--env", env, "--env-kwargs", kwargs) == 2
    said = capsys.readouterr()
    err = (said.out + said.err)[(said.out + said.err).index("error:") :]
    assert message in " ".join(err.split()) and err.count("error") == 1  # one message
    assert not (tmp_path / "bad").exists()


def test_a_factory_without_a_time_limit_asks_for_one(capsys):
    assert main(["run", "--env", "examples.reach:Reach", "--dry-run"]) == 2
    assert "has no time limit; set collect.max_episode_steps" in capsys.readouterr().out
    assert main(["run", "--env", "examples.reach:Reach", "--dry-run",
                 "--collect.max-episode-steps", "50"]) == 0  # fmt: skip


def test_image_and_unflattenable_observations_are_refused_by_name():
    image = gym.spaces.Dict({"pixels": gym.spaces.Box(0, 255, (8, 8, 3), np.uint8)})
    with pytest.raises(ConfigError, match=r"image observations \(\['pixels'\]"):
        observation_kind(image, "Cam-v0")
    assert observation_kind(gym.spaces.Box(-1, 1, (2, 3)), "Grid-v0") == "flatten"
    assert observation_kind(gym.spaces.Tuple((gym.spaces.Discrete(3),)), "T-v0") == "flatten"
    with pytest.raises(ConfigError, match="no fixed-size flat form"):
        observation_kind(gym.spaces.Sequence(gym.spaces.Discrete(2)), "Seq-v0")


def test_load_refuses_a_folder_of_a_newer_format_by_name(reach_run, tmp_path):
    import shutil

    copy = tmp_path / "newer"
    shutil.copytree(reach_run, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["format_version"] += 1
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ArtifactError, match="upgrade gaac"):
        gaac.load(copy)


def test_a_changed_env_is_refused_when_the_policy_is_loaded(reach_run, tmp_path):
    import shutil

    copy = tmp_path / "changed"
    shutil.copytree(reach_run, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["obs_dim"] = 7
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ArtifactError, match="the environment or its env_kwargs changed"):
        gaac.load(copy)


EXTRAS = [
    ("shimmy", "shimmy:dm_control/cartpole-swingup-v0"),
    ("gymnasium_robotics", "gymnasium_robotics:PointMaze_UMazeDense-v3"),
]


@pytest.mark.parametrize(("package", "env"), EXTRAS)
def test_dm_control_and_a_gymnasium_robotics_goal_task_run_end_to_end(tmp_path, package, env):
    pytest.importorskip(package, reason=f"the optional task package {package} is not installed")
    out = tmp_path / package
    assert _run(out, "--env", env, "--collect.max-episode-steps", "40") == 0
    policy = gaac.load(out)
    assert policy.spec.observation in ("flatten", "goal")
    raw = gym.make(resolve(env))
    obs, _ = raw.reset(seed=0)
    action, _ = policy.predict(obs)
    assert raw.action_space.contains(action.astype(raw.action_space.dtype))


def test_resume_makes_the_env_with_the_saved_kwargs(reach_run, tmp_path):
    import shutil

    copy = tmp_path / "resumed"
    shutil.copytree(reach_run, copy)
    result = gaac.run(None, out_dir=copy, resume=True, progress=False)
    assert result.spec.kwargs() == {"force": 2.0} and result.spec.observation == "goal"
    assert result.config.env_id == REACH


def test_a_registered_id_runs_and_its_policy_acts_in_your_loop(tmp_path):
    out = tmp_path / "pendulum"
    assert _run(out, "--env", "Pendulum-v1") == 0
    assert main(["eval", str(out), "--quiet", "--episodes", "2"]) == 0
    policy = gaac.load(out)
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=0)
    total = 0.0
    for _ in range(5):  # the two lines of the README, in a loop of your own
        action, _ = policy.predict(obs, deterministic=True)
        obs, reward, *_ = env.step(action)
        total += reward
    assert np.isfinite(total) and policy.predict(np.stack([obs, obs]))[0].shape == (2, 1)


def _routes():
    from examples.reach import Reach

    return {
        "registered id": lambda: "Pendulum-v1",
        "module:id": lambda: SENSORS,
        "importable factory": lambda: Reach,
        "lambda": lambda: lambda **kw: gym.wrappers.TimeLimit(Reach(**kw), 20),
        "instance": lambda: gym.wrappers.TimeLimit(Reach(sensors=True), 20),
    }


@pytest.mark.parametrize(
    "route", ["registered id", "module:id", "importable factory", "lambda", "instance"]
)
def test_every_route_goes_through_eval_play_export_and_predict(tmp_path, route):
    from gaac.io.deploy import export_onnx, onnx_policy, play

    env = _routes()[route]()
    out = tmp_path / "run"
    overrides = {"collect": {"max_episode_steps": 20}} if route == "importable factory" else {}
    policy = gaac.fit(env, out, preset="smoke", overrides=overrides, progress=False)
    assert policy.evaluate(2)["episodes"] == 2
    assert play(out, episodes=1).lengths[0] > 0  # play's loop, without drawing
    onnx = onnx_policy(export_onnx(out, tmp_path / "p.onnx"))
    made = policy.spec.make()
    flat, _ = made.reset(seed=0)
    mu, _ = onnx(np.asarray(flat, np.float32)[None])
    low, high = policy.spec.act_low, policy.spec.act_high
    np.testing.assert_allclose(
        gaac.load(out).predict(flat)[0], np.clip(mu[0], low, high), atol=1e-5
    )
