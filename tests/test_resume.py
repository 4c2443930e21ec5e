"""Kill a run during each stage, resume it, and get the same artifacts as an uninterrupted run."""

import os
import signal
import subprocess
import sys

import pytest

from gaac.cli import main
from gaac.io.artifacts import read_json, sha256
from gaac.progress import KILL_ENV

# artifacts whose bytes depend only on the seed (manifest and summary hold timings)
DETERMINISTIC = [
    "config.json",
    "scaler.safetensors",
    "stage1_dataset.safetensors",
    "stage1_actor.safetensors",
    "stage1_critic.safetensors",
    "stage1_episodes.safetensors",
    "selection.safetensors",
    "pfm.safetensors",
    "stage2_w2.safetensors",
    "stage2_metrics.json",
    "policy.safetensors",
    "stage3_loss.safetensors",
    "evaluation.json",
    "evaluation_episodes.safetensors",
]
STAGES = ["stage1", "stage2", "stage3", "evaluation"]


def gaac(*args, kill=None):
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    env.pop(KILL_ENV, None)
    if kill:
        env[KILL_ENV] = kill
    return subprocess.run(
        [sys.executable, "-m", "gaac.cli", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "run"
    proc = gaac("run", "--preset", "smoke", "--seed", "2", "--out", str(out), "--quiet")
    assert proc.returncode == 0, proc.stderr
    return {name: sha256(out / name) for name in DETERMINISTIC}


@pytest.mark.parametrize("stage", STAGES)
def test_killed_during_a_stage_resumes_to_identical_artifacts(stage, reference, tmp_path):
    out = tmp_path / "run"
    killed = gaac(
        "run", "--preset", "smoke", "--seed", "2", "--out", str(out), "--quiet", kill=stage
    )
    assert killed.returncode == -signal.SIGKILL
    done = read_json(out / "manifest.json")["stages_done"]
    assert done == STAGES[: STAGES.index(stage)]  # the killed stage left nothing half-done
    resumed = gaac("run", "--resume", str(out), "--quiet")
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert read_json(out / "manifest.json")["stages_done"] == STAGES
    for name, digest in reference.items():
        assert sha256(out / name) == digest, f"{name} differs after resuming from {stage}"
    assert not list(out.glob(".*.tmp"))


def test_corrupted_artifact_is_named_and_never_used(tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        gaac("run", "--preset", "smoke", "--out", str(out), "--quiet", kill="stage3").returncode
        == -signal.SIGKILL
    )
    pfm = out / "pfm.safetensors"
    data = bytearray(pfm.read_bytes())
    data[-3] ^= 0xFF
    pfm.write_bytes(bytes(data))
    before = sha256(out / "stage1_dataset.safetensors")
    assert main(["run", "--resume", str(out), "--quiet"]) == 2
    text = capsys.readouterr().out.replace("\n", "")
    assert "pfm.safetensors" in text and "corrupted" in text
    assert sha256(out / "stage1_dataset.safetensors") == before  # earlier results untouched
    assert not (out / "policy.safetensors").exists()


def test_truncated_artifact_is_detected(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--preset", "smoke", "--out", str(out), "--quiet"]) == 0
    policy = out / "policy.safetensors"
    policy.write_bytes(policy.read_bytes()[:40])
    capsys.readouterr()
    assert main(["eval", str(out), "--quiet"]) == 2
    assert "policy.safetensors" in capsys.readouterr().out.replace("\n", "")


def test_resume_refuses_new_settings(tmp_path, capsys):
    assert main(["run", "--resume", str(tmp_path), "--ga.eta", "0.5"]) == 2
    assert "not accepted with it: --ga.eta 0.5" in capsys.readouterr().out.replace("\n", "")


def test_resume_of_a_missing_folder_names_it(tmp_path, capsys):
    assert main(["run", "--resume", str(tmp_path / "nope"), "--quiet"]) == 2
    assert "does not exist" in capsys.readouterr().out.replace("\n", "")
