"""The whole pipeline on the smoke preset: CLI, run folder, eval, determinism, bad input."""

import csv
import json

import numpy as np
import pytest

from gaac import make_preset, run
from gaac.cli import main
from gaac.dataset import Transitions
from gaac.io.artifacts import load_arrays, read_json, sha256

EXPECTED_FILES = [
    "config.json",
    "manifest.json",
    "scaler.safetensors",
    "stage1_dataset.safetensors",
    "stage1_actor.safetensors",
    "stage1_critic.safetensors",
    "pfm.safetensors",
    "stage2_w2.safetensors",
    "selection.safetensors",
    "policy.safetensors",
    "evaluation.json",
    "summary.json",
    "logs/stage1_episodes.csv",
    "logs/pfm_cv.csv",
    "logs/pfm_folds.csv",
    "logs/ga_generations.csv",
    "logs/stage3_loss.csv",
]


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "smoke"
    code = main(["run", "--preset", "smoke", "--out", str(out), "--quiet", "--seed", "1"])
    assert code == 0
    return out


def test_cli_run_writes_the_run_folder(cli_run):
    for name in EXPECTED_FILES:
        assert (cli_run / name).is_file(), name
    manifest = read_json(cli_run / "manifest.json")
    assert manifest["stages_done"] == ["stage1", "stage2", "stage3", "evaluation"]
    assert manifest["seed"] == 1 and manifest["env_steps"] > 100
    for name, digest in manifest["artifacts"].items():
        assert sha256(cli_run / name) == digest
    ev = read_json(cli_run / "evaluation.json")
    for mode in ("stochastic", "deterministic"):
        assert set(ev[mode]) >= {"episodes", "mean", "std", "min", "max", "failures"}
        assert ev[mode]["episodes"] == 4


def test_run_folder_datasets_are_consistent(cli_run):
    d_o, _ = Transitions.load(cli_run / "stage1_dataset.safetensors")
    extra = {"beo_mask": load_arrays(cli_run / "selection.safetensors")["d1_mask"]}
    w2, extra2 = Transitions.load(cli_run / "stage2_w2.safetensors")
    beo = extra["beo_mask"].astype(bool)
    assert len(w2) == beo.sum()
    changed = (w2.theta != d_o.select(beo).theta).any(1)
    assert not changed[~extra2["selected"].astype(bool)].any()  # outside D' untouched
    np.testing.assert_array_equal(changed, extra2["improved"].astype(bool))
    lo, hi = extra2["box_lo"], extra2["box_hi"]
    assert ((w2.theta >= lo) & (w2.theta <= hi)).all()
    rows = list(csv.DictReader(open(cli_run / "logs/stage1_episodes.csv")))
    assert len(rows) == 4 and {"return", "length", "actor_loss", "critic_loss"} <= set(rows[0])
    assert load_arrays(cli_run / "scaler.safetensors")["std"].shape == (2,)


def test_eval_command_reproduces_the_saved_evaluation(cli_run, capsys):
    assert main(["eval", str(cli_run), "--quiet"]) == 0
    printed = capsys.readouterr().out
    saved = read_json(cli_run / "evaluation.json")
    assert f"{saved['deterministic']['mean']:.2f}" in printed


def test_existing_run_is_never_overwritten(cli_run, capsys):
    before = (cli_run / "manifest.json").read_bytes()
    assert main(["run", "--preset", "smoke", "--out", str(cli_run), "--quiet"]) == 2
    assert "already holds a run" in capsys.readouterr().out
    assert (cli_run / "manifest.json").read_bytes() == before


def test_same_seed_same_results_different_seed_differs():
    cfg = make_preset("smoke")
    a, b = run(cfg, progress=False), run(cfg, progress=False)
    np.testing.assert_array_equal(a.stage2.w2.theta, b.stage2.w2.theta)
    assert a.summary()["evaluation"] == b.summary()["evaluation"]
    for (k, v), w in zip(
        a.policy.state_dict().items(), b.policy.state_dict().values(), strict=True
    ):
        assert (v == w).all(), k
    c = run(cfg.__class__(**{**cfg.__dict__, "seed": 5}), progress=False)
    assert not np.array_equal(a.stage1.data.theta[:50], c.stage1.data.theta[:50])


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--env", "CartPole-v1"], "Discrete action space"),
        (["--env", "NoSuchEnv-v0"], "unknown environment id 'NoSuchEnv-v0'"),
        (["--ga.eta", "1.5"], "GAConfig.eta=1.5"),
        (["--ga.population", "11"], "population=11"),
        (["--ga.parents", "12"], "parents=12"),
        (["--collect.critic-hidden", "0"], "critic_hidden=(0,)"),
        (["--preset", "nope"], "unknown preset 'nope'"),
    ],
)
def test_bad_input_is_refused_before_any_work(argv, needle, tmp_path, capsys):
    out = tmp_path / "r"
    code = main(["run", "--preset", "smoke", "--out", str(out), "--quiet", *argv])
    assert code == 2
    printed = capsys.readouterr()
    assert needle in (printed.out + printed.err).replace("\n", "")
    assert not (out / "stage1_dataset.safetensors").exists()


def test_eval_of_a_missing_folder_names_it(tmp_path, capsys):
    assert main(["eval", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().out


def test_help_lists_every_flag(capsys):
    assert main(["run", "--help"]) == 0
    text = capsys.readouterr().out
    for flag in (
        "--env",
        "--preset",
        "--seed",
        "--out",
        "--device",
        "--config",
        "--ga.eta",
        "--collect.rounds",
        "--fitness.folds",
        "--distill.epochs",
    ):
        assert flag in text
    assert "Fraction of D_1" in text  # field docstrings are the help


def test_summary_json_matches_result(cli_run):
    s = json.loads((cli_run / "summary.json").read_text())
    assert s["d_1"] >= s["d_prime"] > 0 and s["best_episodes"] == 2


def test_cuda_request_without_a_gpu_is_refused(capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("a GPU is present: the refusal does not apply")
    assert main(["run", "--preset", "smoke", "--device", "cuda", "--quiet"]) == 2
    assert "no CUDA GPU is available" in capsys.readouterr().out.replace("\n", "")


def test_smoke_run_on_gpu_matches_the_cpu_pipeline_shape(tmp_path):
    import torch

    if not torch.cuda.is_available():
        pytest.skip("no CUDA GPU on this machine (the GPU path runs only where one is present)")
    cfg = make_preset("smoke").__class__(**{**make_preset("smoke").__dict__, "device": "cuda"})
    res = run(cfg, out_dir=tmp_path / "gpu", progress=False)
    assert res.summary()["evaluation"]["deterministic"]["episodes"] == 4


def test_tensorboard_mirrors_the_csv_curves(tmp_path):
    pytest.importorskip("tensorboard", reason="the tensorboard extra is not installed")
    out = tmp_path / "tb"
    assert main(["run", "--preset", "smoke", "--out", str(out), "--quiet", "--tensorboard"]) == 0
    events = list((out / "tensorboard").glob("events.out.tfevents.*"))
    assert events and events[0].stat().st_size > 0
