"""Issue 8: a run's artifacts outside GAAC -- ONNX export, Minari round trip, headless video."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from gaac.cli import main
from gaac.errors import ArtifactError, ConfigError
from gaac.io.deploy import RenderError, export_onnx, onnx_policy, play
from gaac.io.minari import export_run, load_transitions
from gaac.io.runfolder import RunFolder, load_policy
from gaac.pipeline import run
from gaac.presets import make_preset


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("deploy") / "smoke"
    run(make_preset("smoke"), out_dir=out, progress=False)
    return out


# ------------------------------------------------------------------ ONNX


def test_onnx_policy_matches_pytorch_to_1e5(smoke_run, tmp_path):
    path = tmp_path / "policy.onnx"
    assert main(["export", str(smoke_run), "--onnx", str(path)]) == 0
    _, spec, policy = load_policy(smoke_run)
    rng = np.random.default_rng(0)
    # random states around the data the policy was trained on: the scaler's mean +- 3 std
    mean, std = policy.scaler_mean.numpy(), policy.scaler_std.numpy()
    states = (mean + 3 * std * rng.standard_normal((500, spec.obs_dim))).astype(np.float32)
    mu, sigma = onnx_policy(path)(states)
    with torch.no_grad():
        t_mu, t_sigma = policy(torch.from_numpy(states))
    np.testing.assert_allclose(mu, t_mu.numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(sigma, t_sigma.numpy(), rtol=0, atol=1e-5)
    assert (sigma > 0).all()
    one, _ = onnx_policy(path)(states[:1])  # the batch axis is dynamic
    assert one.shape == (1, spec.act_dim)


def test_onnx_export_refuses_a_run_without_a_policy_and_a_bad_name(smoke_run, tmp_path):
    with pytest.raises(ConfigError, match=r"\.onnx"):
        export_onnx(smoke_run, tmp_path / "policy.bin")
    with pytest.raises(ArtifactError):
        export_onnx(tmp_path / "nothing-here", tmp_path / "p.onnx")


# ------------------------------------------------------------------ Minari


def test_minari_round_trip_keeps_every_array(smoke_run, tmp_path):
    ids = export_run(smoke_run, prefix="gaac/test/rt", root=tmp_path)
    assert ids == {k: f"gaac/test/rt-{k.replace('_', '')}-v0" for k in ("d_o", "d_1", "w_2")}
    folder = RunFolder.open(smoke_run, readonly=True)
    cfg, spec = folder.config, load_policy(smoke_run)[1]
    s1 = folder.load_stage1(spec, cfg)
    stage2 = folder.load_stage2(cfg, spec)
    scaler, d_o = s1.scaler, s1.result.data
    originals = {"d_o": d_o, "d_1": d_o.select(folder.load_d1_mask()), "w_2": stage2.w2}
    for kind, dataset_id in ids.items():
        back = load_transitions(dataset_id, root=tmp_path)
        assert back.env_id == cfg.env_id and back.kind == kind
        np.testing.assert_array_equal(back.scaler.mean, scaler.mean)
        for name, value in originals[kind].arrays().items():
            np.testing.assert_array_equal(getattr(back.data, name), value, err_msg=name)
    with pytest.raises(ArtifactError, match="already exist"):  # nothing is overwritten
        export_run(smoke_run, prefix="gaac/test/rt", root=tmp_path)


def test_stages_2_3_from_a_minari_dataset_reproduce_the_run(smoke_run, tmp_path):
    ids = export_run(smoke_run, prefix="gaac/test/s23", root=tmp_path, kinds=("d_o",))
    out = tmp_path / "from-minari"
    code = main(
        ["run", "--preset", "smoke", "--from-minari", ids["d_o"], "--minari-root", str(tmp_path)]
        + ["--out", str(out), "--quiet"]
    )
    assert code == 0
    folder = RunFolder.open(smoke_run, readonly=True)
    cfg, spec = folder.config, load_policy(smoke_run)[1]
    original = folder.load_stage2(cfg, spec)
    again = RunFolder.open(out, readonly=True)
    replayed = again.load_stage2(cfg, spec)
    np.testing.assert_array_equal(replayed.w2.theta, original.w2.theta)  # same seed, same W_2
    assert again.manifest["stage1_from"] == f"minari:{ids['d_o']}"
    assert again.manifest["env_steps"] == 0  # no environment step was taken for D_o


def test_minari_dataset_without_theta_is_refused_by_name(tmp_path):
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    os.environ["MINARI_DATASETS_PATH"] = str(tmp_path)
    try:
        T = 4
        buf = EpisodeBuffer(
            id=0,
            observations=np.zeros((T + 1, 2), np.float32),
            actions=np.zeros((T, 1), np.float32),
            rewards=[0.0] * T,
            terminations=[False] * T,
            truncations=[False] * (T - 1) + [True],
        )
        minari.create_dataset_from_buffers(
            "other/plain-v0", [buf], env="MountainCarContinuous-v0", author="t",
            author_email="t@t", code_permalink="x", description="plain",
        )  # fmt: skip
    finally:
        del os.environ["MINARI_DATASETS_PATH"]
    with pytest.raises(ArtifactError, match=r"lacks \['theta', 'delta'\]"):
        load_transitions("other/plain-v0", root=tmp_path)
    with pytest.raises(ArtifactError, match="no local Minari dataset 'nope-v0'"):
        load_transitions("nope-v0", root=tmp_path)


# ------------------------------------------------------------------ video


def test_play_writes_a_video_of_every_frame(smoke_run, tmp_path):
    import imageio.v3 as iio

    video = tmp_path / "mcc.mp4"
    assert main(["play", str(smoke_run), "--episodes", "2", "--video", str(video)]) == 0
    result = play(smoke_run, episodes=2, video=video)
    frames = iio.imread(video, index=None)  # every frame back
    assert len(frames) == result.frames == sum(result.lengths) + 2  # + each final state
    assert frames.ndim == 4 and frames.shape[-1] == 3 and frames.std() > 0


def test_play_swimmer_through_mujoco_headless(tmp_path):
    out = tmp_path / "swimmer"
    cfg = make_preset("smoke", "Swimmer-v5")
    run(cfg, out_dir=out, progress=False)
    try:
        result = play(out, episodes=1, video=tmp_path / "swimmer.mp4")
    except RenderError as exc:  # a machine without EGL: the error must name the package
        assert "libegl1" in str(exc)
        pytest.skip(f"no headless OpenGL here: {exc}")
    assert result.frames == result.lengths[0] + 1 and (tmp_path / "swimmer.mp4").stat().st_size


def test_play_without_a_gl_backend_names_the_system_package(tmp_path):
    # a fresh process: MuJoCo reads MUJOCO_GL when first imported
    code = (
        "from gaac.io.deploy import _render_env, RenderError\n"
        "from gaac.envs import check_env_id\n"
        "try:\n    _render_env(check_env_id('Swimmer-v5', 5))\n    print('RENDERED')\n"
        "except RenderError as e:\n    print('ERR', e)\n"
    )
    env = {**os.environ, "MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    if "RENDERED" not in out.stdout:  # OSMesa missing, as on a bare machine
        assert "libosmesa6" in out.stdout and "MUJOCO_GL='osmesa'" in out.stdout


def test_play_refuses_bad_options(smoke_run, tmp_path):
    with pytest.raises(ConfigError, match="mp4 or .gif"):
        play(smoke_run, video=tmp_path / "x.avi")
    with pytest.raises(ConfigError, match="at least 1"):
        play(smoke_run, episodes=0)
