"""Hostile input (issue 20): every bad value, path and file is refused with exit code 2 and one
line that names it; nothing outside the run folder is touched, nothing is overwritten, and
memory stays bounded.

Each case asserts the exit code, that the message names the value (or file), that no file
outside the case's temporary folder changed (the ``sandbox`` fixture snapshots a folder of
"the user's files" -- the targets of every link -- the shared finished run, and the
repository's top level, and checks them after the case), and that memory stayed under a bound
(this process's peak RSS after each case; the sizes that would allocate run in a subprocess
under ``RLIMIT_AS``, where an allocation beyond it would fail).  Most cases call
``gaac.cli.main`` in-process; subprocesses only where a kill or an rlimit is needed, started
at import of this module so they run while the in-process cases do.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import resource
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from gaac.cli import main
from gaac.io.artifacts import read_json, save_arrays, sha256

REPO = Path(__file__).resolve().parents[1]
PEAK_RSS = 3 * 2**30
"""Bound on this process's peak resident memory after any in-process case."""
SUBPROCESS_AS = 3 * 2**30
"""Address-space limit (RLIMIT_AS) of the subprocess that runs the huge-size cases."""
MARKER = Path("/tmp/gaac-hostile-pwned")

# ---------------------------------------------------------------------------- plumbing


def _env() -> dict[str, str]:
    env = {**os.environ, "PYTHONHASHSEED": "0", "PYTHONPATH": str(REPO / "src")}
    env.pop("GAAC_KILL_DURING", None)
    return env


RLIMIT_CASES = {
    "two wide critic layers": (
        ["run", "--preset", "smoke", "--collect.critic-hidden", "20000", "20000"],
        "would need about",
    ),  # noqa: E501
    "population 1e6 over 100 rounds": (
        ["run", "--preset", "smoke", "--ga.population", "1000000", "--collect.rounds", "100"],
        "would need about",
    ),  # noqa: E501
    "wide dynamics model": (
        [
            "run",
            "--preset",
            "smoke",
            "--model.route",
            "policy",
            "--model.ensemble.hidden",
            "60000",
            "60000",
        ],
        "would need about",
    ),  # noqa: E501
    "PFM ensemble of wide layers": (
        ["run", "--preset", "smoke", "--fitness.hidden", "60000", "60000", "--fitness.folds", "50"],
        "would need about",
    ),  # noqa: E501
    "stage-1 steps 6e10": (
        [
            "run",
            "--preset",
            "smoke",
            "--collect.rounds",
            "1000000",
            "--collect.episodes-per-round",
            "1000",
        ],
        "stage 1 plans 6e+10",
    ),  # noqa: E501
    "evaluation steps 2e10": (
        [
            "run",
            "--preset",
            "smoke",
            "--evaluation.episodes",
            "1000000",
            "--collect.max-episode-steps",
            "10000",
        ],
        "evaluation plans 2e+10",
    ),  # noqa: E501
    "YAML alias bomb": (
        ["run", "--preset", "smoke", "--config", "{d}/bomb.yaml"],
        "expands to more than 100000 nodes",
    ),  # noqa: E501
    "YAML 2 GB sparse": (
        ["run", "--preset", "smoke", "--config", "{d}/huge.yaml"],
        "larger than the limit of 1.0 MiB",
    ),  # noqa: E501
    "YAML endless device": (
        ["run", "--preset", "smoke", "--config", "/dev/zero"],
        "'/dev/zero' is not a regular file",
    ),  # noqa: E501
    "manifest 2 GB sparse": (
        ["eval", "{d}/bigrun", "--quiet"],
        "larger than the limit of 1.0 MiB",
    ),  # noqa: E501
    "safetensors 2 GB header": (["eval", "{d}/header", "--quiet"], "header claims"),
}
"""Run in one subprocess under RLIMIT_AS: name -> (argv, what the message must say)."""

_RLIMIT_SCRIPT = textwrap.dedent(
    """
    import contextlib, io, json, resource, sys
    resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))
    from gaac.cli import main
    out = {{}}
    for name, argv in json.loads(sys.argv[1]).items():
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            rc = main(argv)
        out[name] = {{"rc": rc, "text": buf.getvalue()}}
    hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1]
    out["_peak_kib"] = int(hwm)
    print("RESULT" + json.dumps(out))
    """
).format(limit=SUBPROCESS_AS)

_KILL_SCRIPT = textwrap.dedent(
    """
    import os, signal, sys
    from pathlib import Path
    target, argv = sys.argv[1], sys.argv[2:]
    real = os.replace
    def replace(src, dst, *a, **k):  # SIGKILL with the new file written, not yet renamed
        if Path(dst).name == target:
            os.kill(os.getpid(), signal.SIGKILL)
        return real(src, dst, *a, **k)
    os.replace = replace
    from gaac.cli import main
    sys.exit(main(argv))
    """
)
KILL_POINTS = {
    "stage1": "scaler.safetensors",
    "stage2": "pfm.safetensors",
    "stage3": "policy.safetensors",
    "evaluation": "evaluation.json",
}
"""Stage -> the artifact during whose write the run is SIGKILLed."""
STAGES = ["stage1", "stage2", "stage3", "evaluation"]
TIMED = {"summary.json"}
"""The artifact that holds timings (the manifest, which is no artifact, does too)."""


def _normal(text: str) -> str:
    """Output without line breaks, box characters (tyro's panels) or repeated spaces."""
    return re.sub(r"[\s│╭╮╰╯─]+", " ", text)


def snapshot(root: Path) -> dict[str, tuple]:
    """Every entry under ``root`` (not following links): kind, size, mtime and content hash."""
    out = {}
    if not root.exists():
        return out
    for path in sorted(root.rglob("*")):
        st = path.lstat()
        key = str(path.relative_to(root))
        if path.is_symlink():
            out[key] = ("link", os.readlink(path))
        elif path.is_file():
            out[key] = ("file", st.st_size, st.st_mtime_ns, sha256(path))
        else:
            out[key] = ("dir",)
    return out


def rehash(folder: Path) -> None:
    """Re-record every artifact's checksum in the manifest (the attacker's last step)."""
    manifest = json.loads((folder / "manifest.json").read_text())
    for name in manifest["artifacts"]:
        path = folder / name
        if path.is_file():
            manifest["artifacts"][name] = sha256(path)
    (folder / "manifest.json").write_text(json.dumps(manifest))


class _Boom:
    def __reduce__(self):
        return (os.system, (f"touch {MARKER}",))


# ---------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def hostile_root(tmp_path_factory):
    return tmp_path_factory.mktemp("hostile")


@pytest.fixture(scope="module")
def run_dir(hostile_root):
    """One tiny finished run (--preset smoke, seed 0), shared by the artifact cases."""
    out = hostile_root / "run"
    assert main(["run", "--preset", "smoke", "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def background(hostile_root, run_dir):
    """Start the subprocess cases now: the rlimit batch and one kill per stage."""
    d = hostile_root / "rlimit"
    d.mkdir()
    (d / "bomb.yaml").write_text(
        "a: &a [x, x, x, x, x, x, x, x, x, x]\n"
        + "".join(
            f"{c}: &{c} [{', '.join([f'*{p}'] * 10)}]\n"
            for p, c in zip("abcdefgh", "bcdefghi", strict=True)
        )  # noqa: E501
        + "ga: *i\n"
    )
    with open(d / "huge.yaml", "wb") as f:
        f.truncate(2 * 2**30)
    big = d / "bigrun"
    shutil.copytree(run_dir, big)
    with open(big / "manifest.json", "r+b") as f:
        f.truncate(2 * 2**30)
    header = d / "header"
    shutil.copytree(run_dir, header)
    with open(header / "policy.safetensors", "r+b") as f:
        f.write((2 * 2**30).to_bytes(8, "little"))
    rehash(header)
    cases = {
        k: [a.replace("{d}", str(d)) for a in argv]
        + (["--out", str(d / f"out{i}")] if argv[0] == "run" else [])  # noqa: E501
        for i, (k, (argv, _)) in enumerate(RLIMIT_CASES.items())
    }
    procs = {
        "rlimit": subprocess.Popen(
            [sys.executable, "-c", _RLIMIT_SCRIPT, json.dumps(cases)],
            env=_env(),
            cwd=d,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
    }
    for stage, target in KILL_POINTS.items():
        out = hostile_root / f"killed-{stage}"
        procs[stage] = subprocess.Popen(
            [
                sys.executable,
                "-c",
                _KILL_SCRIPT,
                target,
                "run",
                "--preset",
                "smoke",
                "--out",
                str(out),
                "--quiet",
            ],  # noqa: E501
            env=_env(),
            cwd=hostile_root,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
    results = {}

    def result(name):
        if name not in results:
            text, _ = procs[name].communicate(timeout=300)
            results[name] = (procs[name].returncode, text)
        return results[name]

    yield result
    for proc in procs.values():
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.fixture(autouse=True)
def sandbox(request, tmp_path, monkeypatch):
    """The case's own folder as cwd and HOME; the user's files (``outside``), the shared run
    and the repository checked unchanged afterwards, and the peak memory bounded."""
    work, outside = tmp_path / "work", tmp_path / "outside"
    work.mkdir()
    outside.mkdir()
    (outside / "notes.txt").write_text("the user's own file\n")
    (outside / "config.json").write_text('{"mine": true}\n')
    (outside / "logs").mkdir()
    (outside / "logs" / "stage1_episodes.csv").write_text("mine\n")
    (outside / "empty").mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    shared = request.getfixturevalue("run_dir") if "run_dir" in request.fixturenames else None
    before = (snapshot(outside), snapshot(shared) if shared else None, _repo_state())
    MARKER.unlink(missing_ok=True)
    yield outside
    assert snapshot(outside) == before[0], "a file outside the run folder changed"
    if shared is not None:
        assert snapshot(shared) == before[1], "the shared run folder changed"
    assert _repo_state() == before[2], "the repository changed"
    assert not MARKER.exists(), "a payload ran"
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    assert peak < PEAK_RSS, f"peak memory {peak / 2**30:.1f} GiB"


def _repo_state():
    return sorted((p.name, p.stat().st_mtime_ns) for p in REPO.iterdir() if p.name != ".git")


def gaac(capsys, *argv: str) -> tuple[int, str]:
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    text = _normal(out.out + out.err)
    assert "Traceback" not in text
    return rc, text


def refused(capsys, needle: str, *argv: str) -> str:
    rc, text = gaac(capsys, *argv)
    assert rc == 2, text
    assert _normal(needle) in text, text
    return text


def copy_run(run_dir: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    return copy


# ---------------------------------------------------------------------------- bad values


def test_subprocess_cases_start(background):
    """Requested first, so the rlimit batch and the kills run while the cases below do."""


BAD_VALUES = [
    (
        ["--seed", "9223372036854775808"],
        "seed=9223372036854775808 is invalid: it must be in [0, 9223372036854775807]",
    ),  # noqa: E501
    (["--seed", "-1"], "seed=-1 is invalid"),
    (["--collect.rounds", "100000000"], "rounds=100000000 is invalid: it must be in [1, 1000000]"),  # noqa: E501
    (["--collect.rounds", "0"], "rounds=0 is invalid"),
    (["--collect.episodes-per-round", "10000000"], "episodes_per_round=10000000"),
    (
        ["--collect.actor-hidden", "1000000000"],
        "actor_hidden=(1000000000,) is invalid: every layer size must be in [1, 65536]",
    ),  # noqa: E501
    (["--collect.critic-hidden", "0"], "critic_hidden=(0,)"),
    (
        ["--collect.max-episode-steps", "1000000000000000"],
        "max_episode_steps=1000000000000000 is invalid: it must be in [1, 10000000]",
    ),  # noqa: E501
    (["--collect.scaler-steps", "100000000000"], "scaler_steps=100000000000"),
    (["--collect.gamma", "nan"], "gamma=nan is invalid: it must be in"),
    (["--collect.actor-lr", "inf"], "actor_lr=inf is invalid: it must be in"),
    (["--collect.critic-lr", "-1"], "critic_lr=-1.0 is invalid"),
    (
        ["--ga.population", "2000000000"],
        "population=2000000000 is invalid: it must be in [1, 1000000]",
    ),  # noqa: E501
    (["--ga.grid-step", "inf"], "grid_step=inf is invalid: it must be in"),
    (["--ga.local-radius", "inf"], "local_radius=inf is invalid: it must be in"),
    (["--ga.eta", "nan"], "eta=nan is invalid"),
    (["--ga.mutation-rate", "nan"], "mutation_rate=nan is invalid"),
    (["--ga.temperature", "inf"], "temperature=inf is invalid"),
    (["--ga.gauss-std", "inf"], "gauss_std=inf is invalid"),
    (["--model.search.ga.stop-tol", "nan"], "SearchGAConfig.stop_tol=nan is invalid"),
    (["--ga.stop-tol", "inf"], "stop_tol=inf is invalid"),
    (["--ga.generations", "1000000000"], "generations=1000000000"),
    (
        ["--evaluation.episodes", "1000000000"],
        "episodes=1000000000 is invalid: it must be in [1, 1000000]",
    ),  # noqa: E501
    (["--evaluation.shrink", "inf"], "shrink=inf is invalid: it must be in"),
    (["--fitness.hidden", "1000000000"], "hidden=(1000000000,)"),
    (["--fitness.lr", "inf"], "FitnessConfig.lr=inf"),
    (["--fitness.max-epochs", "10000000000"], "max_epochs=10000000000"),
    (["--fitness.batch-size", "0"], "batch_size=0"),
    (["--distill.epochs", "100000000"], "DistillConfig.epochs=100000000"),
    (["--distill.hidden", *["8"] * 100], "is invalid: expected 1 to 64 layer sizes"),
    (
        ["--model.search.radius", "inf"],
        "SearchConfig.radius=inf is invalid: it must be in",
    ),
    (["--model.search.kappa", "nan"], "SearchConfig.kappa=nan"),
    (["--model.ensemble.members", "100000000"], "EnsembleConfig.members=100000000"),
    (["--model.guards.real-check", "-1"], "GuardsConfig.real_check=-1"),
    (["--select.top-k", "10000000"], "top_k=10000000"),
    (["--device", "cudaX"], "device='cudaX' is invalid"),
    (["--env", "E" * 1000], "a name of 1 to 200 characters"),
]


@pytest.mark.parametrize("argv, needle", BAD_VALUES, ids=[" ".join(a)[:40] for a, _ in BAD_VALUES])
def test_bad_value_is_refused_by_name_before_any_folder(argv, needle, capsys):
    refused(capsys, needle, "run", "--preset", "smoke", "--quiet", "--out", "new", *argv)
    assert not Path("new").exists()


def test_run_on_a_missing_gpu_is_refused_cleanly(capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    refused(
        capsys,
        "device 'cuda' was asked for but no CUDA GPU",
        "run",
        "--preset",
        "smoke",
        "--device",
        "cuda",
        "--out",
        "new",
    )  # noqa: E501
    assert not Path("new").exists()


def test_eval_on_a_missing_gpu_is_refused_like_run(run_dir, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    refused(
        capsys, "device 'cuda' was asked for but no CUDA GPU", "eval", run_dir, "--device", "cuda"
    )  # noqa: E501


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["eval", "{run}", "--episodes", "0"], "EvalConfig.episodes=0"),
        (
            ["eval", "{run}", "--episodes", "1000000000"],
            "EvalConfig.episodes=1000000000 is invalid: it must be in [1, 1000000]",
        ),  # noqa: E501
        (["eval", "{run}", "--device", "gpu0"], "--device='gpu0' is invalid"),
        (["play", "{run}", "--seed", "-1"], "--seed -1 is invalid"),
        (["play", "{run}", "--seed", str(2**70)], f"--seed {2**70} is invalid"),
        (
            ["play", "{run}", "--fps", "-5", "--video", "v.gif"],
            "--fps -5 is invalid: it must be in [1, 240]",
        ),  # noqa: E501
        (["play", "{run}", "--fps", "100000", "--video", "v.gif"], "--fps 100000 is invalid"),
        (["play", "{run}", "--episodes", "0"], "--episodes 0 is invalid"),
        (["play", "{run}", "--episodes", "10000000"], "--episodes 10000000 is invalid"),
        (
            ["ablate", "--preset", "smoke", "--workers", "-1", "--out", "grid"],
            "--workers -1 is invalid",
        ),  # noqa: E501
        (
            ["ablate", "--preset", "smoke", "--workers", "0", "--out", "grid"],
            "--workers 0 is invalid",
        ),  # noqa: E501
        (["benchmark", "--seeds", "0-99999999999", "--out", "grid"], "names 100000000000 seeds"),
        (["benchmark", "--seeds", "0-" + "9" * 30, "--out", "grid"], "a seed is at most"),
        (["sweep-eta", "--etas", "inf", "--out", "grid"], "GAConfig.eta=inf"),
        (["sweep-eta", "--repeats", "1000000000", "--out", "grid"], "--repeats 1000000000"),
        (
            ["ablate", "--preset", "smoke", "--eval-episodes", "1000000000", "--out", "grid"],
            "--eval-episodes 1000000000",
        ),  # noqa: E501
        (["frobnicate"], "unknown command 'frobnicate'"),
    ],
)
def test_bad_value_of_another_command_is_refused_by_name(argv, needle, run_dir, capsys):
    refused(capsys, needle, *[a.replace("{run}", str(run_dir)) for a in argv])
    assert not Path("grid").exists() and not Path("v.gif").exists()


@pytest.mark.parametrize(
    "error, code, needle",
    [
        (TypeError("boom"), 1, "internal error TypeError: boom (a bug in gaac; rerun with --debug"),
        (PermissionError(13, "Permission denied", "/x/y"), 2, "'/x/y': Permission denied"),
        (OSError(28, "No space left on device", "/x/z"), 2, "no space left writing '/x/z'"),
        (MemoryError(), 2, "out of memory"),
        (KeyboardInterrupt(), 130, "interrupted"),
        (RecursionError(), 2, "nested too deeply"),
    ],
    ids=["bug", "permission", "disk-full", "memory", "ctrl-c", "recursion"],
)
def test_every_error_is_one_line_with_an_exit_code(error, code, needle, monkeypatch, capsys):
    from gaac import cli

    def boom(argv, console):
        raise error

    monkeypatch.setattr(cli, "cmd_eval", boom)
    rc, text = gaac(capsys, "eval", "anything")
    assert rc == code and _normal(needle) in text, text


@pytest.mark.parametrize(
    "out, needle",
    [
        ("afile", "--out 'afile' exists and is not a folder"),
        ("/proc/g", "'/proc/g' cannot be created"),
    ],  # noqa: E501
)
def test_grid_out_that_cannot_be_a_folder_is_refused_before_any_job(out, needle, capsys):
    Path("afile").write_text("x")
    refused(capsys, needle, "ablate", "--preset", "smoke", "--seeds", "0", "--out", out)


def test_debug_shows_the_traceback_of_a_refusal(run_dir, capsys):
    capsys.readouterr()
    assert main(["eval", str(run_dir), "--episodes", "0", "--debug"]) == 2
    out = capsys.readouterr()
    assert "Traceback" in out.err and "EvalConfig.episodes=0" in _normal(out.out)


# ---------------------------------------------------------------------------- bad --out


def test_out_on_a_folder_of_the_users_files_replaces_nothing(sandbox, capsys):
    mine = Path("mine")
    shutil.copytree(sandbox, mine)  # config.json, logs/stage1_episodes.csv, notes.txt, ...
    before = snapshot(mine)
    refused(
        capsys, "'mine' is a folder that is not empty", "run", "--preset", "smoke", "--out", mine
    )  # noqa: E501
    assert snapshot(mine) == before


@pytest.mark.parametrize("out", ["", ".", "./"])
def test_out_is_never_the_current_folder(out, capsys):
    refused(capsys, "is the current folder", "run", "--preset", "smoke", "--out", out)
    assert list(Path.cwd().iterdir()) == []


@pytest.mark.parametrize(
    "make, needle",
    [
        (lambda: "/proc/gaac-run", "'/proc/gaac-run' cannot be created"),
        (lambda: "/proc/self/gaac/run", "cannot be created"),
        (
            lambda: (Path("afile").write_text("x"), "afile/run")[1],
            "'afile/run' cannot be created: Not a directory",
        ),  # noqa: E501
        (lambda: (Path("afile").write_text("x"), "afile")[1], "'afile' exists and is not a folder"),  # noqa: E501
        (
            lambda: (os.symlink("/nonexistent/gaac", "dangling"), "dangling")[1],
            "'dangling' is a symbolic link",
        ),  # noqa: E501
        (lambda: "x" * 300, "File name too long"),
        (lambda: "a/" + "b" * 300 + "/c", "File name too long"),
    ],
    ids=[
        "proc",
        "proc-deep",
        "under-a-file",
        "a-file",
        "dangling-link",
        "300-chars",
        "300-chars-deep",
    ],  # noqa: E501
)
def test_out_that_cannot_be_a_run_folder_is_refused(make, needle, capsys):
    out = make()
    before = snapshot(Path.cwd())
    refused(capsys, needle, "run", "--preset", "smoke", "--out", out)
    assert snapshot(Path.cwd()) == before  # no half-made folder left


def test_out_linked_to_an_empty_folder_elsewhere_is_refused(sandbox, capsys):
    os.symlink(sandbox / "empty", "link")
    refused(capsys, "'link' is a symbolic link", "run", "--preset", "smoke", "--out", "link")


def test_out_on_an_existing_run_overwrites_nothing(run_dir, capsys):
    refused(capsys, "already holds a run", "run", "--preset", "smoke", "--out", run_dir)


def test_out_on_an_existing_empty_folder_is_accepted():
    from gaac.io.runfolder import RunFolder
    from gaac.presets import make_preset

    Path("empty").mkdir()
    RunFolder.create(Path("empty"), make_preset("smoke"))
    assert read_json(Path("empty/manifest.json"))["stages_done"] == []


# ---------------------------------------------------------------------------- the jail


def _link_out(copy: Path, name: str, target: Path) -> None:
    path = copy / name
    if path.is_dir():
        shutil.copytree(path, target, dirs_exist_ok=True)
        shutil.rmtree(path)
    elif path.exists():
        shutil.copyfile(path, target)
        path.unlink()
    os.symlink(target, path)


@pytest.mark.parametrize("sub", ["logs", "tensorboard"])
def test_resume_never_writes_through_a_linked_subfolder(sub, run_dir, sandbox, tmp_path, capsys):
    copy = copy_run(run_dir, tmp_path)
    shutil.rmtree(copy / sub, ignore_errors=True)
    os.symlink(sandbox / ("logs" if sub == "logs" else "empty"), copy / sub)
    refused(capsys, f"{copy / sub}' is a symbolic link", "run", "--resume", copy, "--quiet")


@pytest.mark.parametrize(
    "name", ["policy.safetensors", "config.json", "manifest.json", "stage1_dataset.safetensors"]
)
def test_artifact_linked_outside_the_folder_is_not_followed(name, run_dir, tmp_path, capsys):
    copy = copy_run(run_dir, tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    _link_out(copy, name, elsewhere / name)  # same bytes, same checksum
    before = snapshot(elsewhere)
    command = ["run", "--resume", copy] if name.startswith("stage1") else ["eval", copy]
    refused(capsys, f"{name}' is a symbolic link", *command, "--quiet")
    assert snapshot(elsewhere) == before


@pytest.mark.parametrize("name", ["../outside/notes.txt", "/etc/passwd", "logs/../../x", "a/b", ""])
def test_artifact_name_outside_the_folder_is_refused(name, run_dir, tmp_path, capsys):
    copy = copy_run(run_dir, tmp_path)
    manifest = read_json(copy / "manifest.json")
    manifest["artifacts"][name] = "0" * 64
    (copy / "manifest.json").write_text(json.dumps(manifest))
    refused(capsys, "points outside the run folder", "eval", copy, "--quiet")


# ---------------------------------------------------------------------------- exports


def test_export_refuses_an_existing_file_unless_forced(run_dir, capsys):
    pytest.importorskip("onnx")
    Path("policy.onnx").write_text("the user's file")
    refused(
        capsys, "'policy.onnx' exists; pass --force", "export", run_dir, "--onnx", "policy.onnx"
    )  # noqa: E501
    assert Path("policy.onnx").read_text() == "the user's file"
    rc, text = gaac(capsys, "export", run_dir, "--onnx", "policy.onnx", "--force")
    assert rc == 0, text
    assert Path("policy.onnx").read_bytes()[:2] != b"th"
    assert [p.name for p in Path.cwd().iterdir()] == ["policy.onnx"]  # no temporary left


@pytest.mark.parametrize(
    "target, needle",
    [
        ("folder.onnx", "'folder.onnx' is a folder"),
        ("/proc/gaac.onnx", "'/proc/gaac.onnx' cannot be written"),
        ("afile/p.onnx", "'afile/p.onnx' cannot be written"),
        ("policy.txt", "'policy.txt' must end in .onnx"),
    ],
)
def test_export_to_a_path_that_cannot_be_written_is_refused(target, needle, run_dir, capsys):
    pytest.importorskip("onnx")
    Path("folder.onnx").mkdir()
    Path("afile").write_text("x")
    refused(capsys, needle, "export", run_dir, "--onnx", target)


@pytest.mark.parametrize(
    "target, needle",
    [
        ("taken.gif", "'taken.gif' exists; pass --force"),
        ("/proc/gaac.gif", "'/proc/gaac.gif' cannot be written"),
        ("afile/v.gif", "'afile/v.gif' cannot be written"),
        ("v.avi", "'v.avi' must end in .mp4 or .gif"),
        ("folder.gif", "'folder.gif' is a folder"),
    ],
)
def test_play_video_that_cannot_be_written_is_refused(target, needle, run_dir, capsys):
    Path("taken.gif").write_text("the user's file")
    Path("afile").write_text("x")
    Path("folder.gif").mkdir()
    refused(capsys, needle, "play", run_dir, "--video", target)
    assert Path("taken.gif").read_text() == "the user's file"


@pytest.mark.parametrize(
    "prefix", ["bad prefix", "a/../b", "/abs", "ns//x", "", "x" * 300, "ok/" * 20 + "x"]
)
def test_bad_minari_prefix_leaves_nothing_behind(prefix, run_dir, tmp_path, capsys):
    pytest.importorskip("minari")
    root = tmp_path / "datasets"
    refused(
        capsys,
        "--minari-prefix",
        "export",
        run_dir,
        "--minari",
        "--minari-prefix",
        prefix,
        "--minari-root",
        root,
    )  # noqa: E501
    assert snapshot(root) == {} and snapshot(tmp_path / "b-do-v0") == {}
    # a later import on that root is not broken by a leftover folder
    refused(
        capsys,
        "no local Minari dataset 'gaac/x-v0'",
        "run",
        "--preset",
        "smoke",
        "--from-minari",
        "gaac/x-v0",
        "--minari-root",
        root,
        "--out",
        "new",
    )  # noqa: E501


@pytest.mark.parametrize(
    "dataset, root, needle",
    [
        ("../../etc/x-v0", None, "--from-minari '../../etc/x-v0' is invalid"),
        ("no-version", None, "--from-minari 'no-version' is invalid"),
        ("gaac/x-v0", "afile", "'afile' is not a folder"),
    ],
)
def test_bad_minari_source_is_refused(dataset, root, needle, capsys):
    pytest.importorskip("minari")
    Path("afile").write_text("x")
    extra = ["--minari-root", root] if root else ["--minari-root", "datasets"]
    refused(
        capsys, needle, "run", "--preset", "smoke", "--from-minari", dataset, *extra, "--out", "new"
    )  # noqa: E501
    assert not Path("new").exists()


# ---------------------------------------------------------------------------- bad files


def _weights(copy: Path, name: str, change) -> None:
    from gaac.io.artifacts import load_arrays

    arrays = load_arrays(copy / name)
    change(arrays)
    save_arrays(copy / name, arrays)
    rehash(copy)


def _poison(key: str, value: float):
    def change(arrays):
        arrays[key] = arrays[key].copy()
        arrays[key].flat[0] = value

    return change


def _drop(key: str):
    return lambda arrays: arrays.pop(key)


ARTIFACT_CASES = {
    "pickle as policy": (
        lambda c: ((c / "policy.safetensors").write_bytes(pickle.dumps(_Boom())), rehash(c)),
        ["eval"],
        "policy.safetensors' is not a valid safetensors file",
    ),  # noqa: E501
    "torch.save as policy": (
        lambda c: (__import__("torch").save({"w": _Boom()}, c / "policy.safetensors"), rehash(c)),
        ["eval"],
        "is not a valid safetensors file",
    ),  # noqa: E501
    "pickle, not re-hashed": (
        lambda c: (c / "policy.safetensors").write_bytes(pickle.dumps(_Boom())),
        ["eval"],
        "policy.safetensors' is corrupted",
    ),  # noqa: E501
    "NaN policy weights": (
        lambda c: _weights(c, "policy.safetensors", _poison("net.weights.0", np.nan)),
        ["eval"],
        "'net.weights.0' holds NaN or infinite values",
    ),  # noqa: E501
    "inf policy scaler": (
        lambda c: _weights(c, "policy.safetensors", _poison("scaler_std", np.inf)),
        ["play"],
        "'scaler_std' holds NaN or infinite values",
    ),  # noqa: E501
    "NaN PFM weights": (
        lambda c: _weights(c, "pfm.safetensors", _poison("net.biases.0", np.nan)),
        ["resume"],
        "pfm.safetensors' : 'net.biases.0' holds NaN",
    ),  # noqa: E501
    "NaN in the dataset": (
        lambda c: _weights(c, "stage1_dataset.safetensors", _poison("obs", np.nan)),
        ["resume"],
        "stage1_dataset.safetensors' : 'obs' holds NaN",
    ),  # noqa: E501
    "inf reward in W_2": (
        lambda c: _weights(c, "stage2_w2.safetensors", _poison("reward", np.inf)),
        ["resume"],
        "stage2_w2.safetensors' : 'reward' holds NaN",
    ),  # noqa: E501
    "zero scaler std": (
        lambda c: _weights(c, "scaler.safetensors", _poison("std", 0.0)),
        ["resume"],
        "'std' must be positive",
    ),  # noqa: E501
    "episodes lack returns": (
        lambda c: _weights(c, "stage1_episodes.safetensors", _drop("returns")),
        ["resume"],
        "stage1_episodes.safetensors",
    ),  # noqa: E501
    "PFM lacks a layer": (
        lambda c: _weights(c, "pfm.safetensors", _drop("net.weights.0")),
        ["resume"],
        "pfm.safetensors",
    ),  # noqa: E501
    "loss lacks its array": (
        lambda c: _weights(c, "stage3_loss.safetensors", _drop("loss")),
        ["resume"],
        "stage3_loss.safetensors",
    ),  # noqa: E501
    "evaluation lacks returns": (
        lambda c: _weights(c, "evaluation_episodes.safetensors", _drop("stochastic/returns")),
        ["resume"],
        "evaluation_episodes.safetensors",
    ),  # noqa: E501
    "metrics lack pfm": (
        lambda c: (_json(c, "stage2_metrics.json", lambda d: d.pop("pfm")), rehash(c)),
        ["resume"],
        "stage2_metrics.json",
    ),  # noqa: E501
    "metrics are a list": (
        lambda c: ((c / "stage2_metrics.json").write_text("[1, 2]"), rehash(c)),
        ["resume"],
        "stage2_metrics.json",
    ),  # noqa: E501
    "manifest lacks stage1_steps": (
        lambda c: _json(c, "manifest.json", lambda d: d.pop("stage1_steps")),
        ["resume"],
        "manifest.json",
    ),  # noqa: E501
    "manifest format is text": (
        lambda c: _json(c, "manifest.json", lambda d: d.update(format_version="1")),
        ["eval"],
        "bad format_version '1'",
    ),  # noqa: E501
    "manifest of format 1": (
        lambda c: _json(c, "manifest.json", lambda d: d.update(format_version=1)),
        ["eval"],
        "has format version 1, written by an older gaac",
    ),  # noqa: E501
    "manifest nested 100000 deep": (
        lambda c: (c / "manifest.json").write_text("[" * 100000 + "]" * 100000),
        ["eval"],
        "manifest.json' is not valid JSON",
    ),  # noqa: E501
    "manifest 5000-digit number": (
        lambda c: (c / "manifest.json").write_text("9" * 5000),
        ["eval"],
        "manifest.json' is not valid JSON",
    ),  # noqa: E501
    "manifest is binary": (
        lambda c: (c / "manifest.json").write_bytes(b"\xff\xfe\x00"),
        ["eval"],
        "manifest.json' is not valid JSON",
    ),  # noqa: E501
    "manifest is a FIFO": (
        lambda c: ((c / "manifest.json").unlink(), os.mkfifo(c / "manifest.json")),
        ["eval"],
        "manifest.json' is not a regular file",
    ),  # noqa: E501
    "policy is a FIFO": (
        lambda c: ((c / "policy.safetensors").unlink(), os.mkfifo(c / "policy.safetensors")),
        ["eval"],
        "policy.safetensors' is missing",
    ),  # noqa: E501
    "policy is a folder": (
        lambda c: ((c / "policy.safetensors").unlink(), (c / "policy.safetensors").mkdir()),
        ["eval"],
        "policy.safetensors' is missing",
    ),  # noqa: E501
    "header longer than file": (
        lambda c: (_header(c / "policy.safetensors", 10**6), rehash(c)),
        ["eval"],
        "header claims 1000000 bytes",
    ),  # noqa: E501
    "config seed 2**64": (
        lambda c: (_json(c, "config.json", lambda d: d.update(seed=2**64)), rehash(c)),
        ["eval"],
        "seed=18446744073709551616 is invalid",
    ),  # noqa: E501
    "config width 1e9": (
        lambda c: (
            _json(c, "config.json", lambda d: d["distill"].update(hidden=[10**9])),
            rehash(c),
        ),
        ["eval"],
        "hidden=(1000000000,)",
    ),  # noqa: E501
    "config grid step Infinity": (
        lambda c: (
            _json(c, "config.json", lambda d: d["ga"].update(grid_step=float("inf"))),
            rehash(c),
        ),
        ["resume"],
        "grid_step=inf is invalid",
    ),  # noqa: E501
    "config of a removed option": (
        lambda c: (
            _json(c, "config.json", lambda d: d["ga"].update(penalty=1.0)),
            rehash(c),
        ),
        ["resume"],
        "unknown config key 'ga.penalty'",
    ),  # noqa: E501
    "config episodes 1e9": (
        lambda c: (
            _json(c, "config.json", lambda d: d["evaluation"].update(episodes=10**9)),
            rehash(c),
        ),
        ["resume"],
        "episodes=1000000000",
    ),  # noqa: E501
    "stages out of order": (
        lambda c: _json(c, "manifest.json", lambda d: d.update(stages_done=["stage3"])),
        ["eval"],
        "'stages_done' must list stage names in order",
    ),
    "5000 artifacts": (
        lambda c: _json(
            c, "manifest.json", lambda d: d["artifacts"].update({f"a{i}": "0" for i in range(5000)})
        ),
        ["eval"],
        "records 5015 artifacts; the limit is 1000",
    ),
    "manifest of 2 MiB": (
        lambda c: _json(c, "manifest.json", lambda d: d.update(pad="x" * 2**21)),
        ["eval"],
        "manifest.json' is 2.0 MiB, larger than the limit of 1.0 MiB",
    ),
    "config of 2 MiB": (
        lambda c: (_json(c, "config.json", lambda d: d.update(pad="x" * 2**21)), rehash(c)),
        ["eval"],
        "config.json' is 2.0 MiB, larger than the limit of 1.0 MiB",
    ),
}


def _json(copy: Path, name: str, change) -> None:
    data = json.loads((copy / name).read_text())
    change(data)
    (copy / name).write_text(json.dumps(data))


def _header(path: Path, n: int) -> None:
    data = bytearray(path.read_bytes())
    data[:8] = n.to_bytes(8, "little")
    path.write_bytes(bytes(data))


COMMANDS = {
    "eval": lambda c: ["eval", c, "--quiet"],
    "play": lambda c: ["play", c],
    "resume": lambda c: ["run", "--resume", c, "--quiet"],
}


@pytest.mark.parametrize("case", list(ARTIFACT_CASES))
def test_tampered_artifact_is_refused_by_name(case, run_dir, tmp_path, capsys):
    tamper, (command,), needle = ARTIFACT_CASES[case]
    copy = copy_run(run_dir, tmp_path)
    tamper(copy)
    refused(capsys, needle.replace("' :", "':"), *COMMANDS[command](copy))


YAML_CASES = {
    "python tag": (f"!!python/object/apply:os.system ['touch {MARKER}']\n", "not valid safe YAML"),
    "recursive alias": ("ga: &a [*a]\n", "recursive alias"),
    "nested 10000 deep": ("ga: " + "[" * 10000 + "]" * 10000 + "\n", "nested too deeply"),
    "nested 100 deep": ("ga: " + "[" * 100 + "]" * 100 + "\n", "nests deeper than 64 levels"),
    "not UTF-8": (b"ga: \xff\xfe\n", "is not UTF-8 text"),
    "NUL byte": (b"\x00", "not valid safe YAML"),
    "seed 10**30": (
        "seed: " + "1" + "0" * 30 + "\n",
        "seed=1000000000000000000000000000000 is invalid",
    ),  # noqa: E501
    "grid step .inf": ("ga: {grid_step: .inf}\n", "grid_step=inf is invalid"),
    "a list": ("- ga\n", "must hold a mapping"),
    "unknown key": ("ga: {etaa: 1}\n", "unknown config key 'ga.etaa'"),
    "huge key": ("? " + "k" * 5000 + "\n: 1\n", "unknown config key"),
    "float for int": (
        "collect: {rounds: 1.0e+8}\n",
        "collect.rounds=100000000.0 is invalid: expected an integer",
    ),  # noqa: E501
    "integer too big for a float": ("ga: {eta: " + "9" * 400 + "}\n", "too large a number"),
}


@pytest.mark.parametrize("case", list(YAML_CASES))
def test_hostile_yaml_is_refused_by_name(case, capsys):
    text, needle = YAML_CASES[case]
    path = Path("c.yaml")
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    refused(capsys, needle, "run", "--preset", "smoke", "--config", path, "--out", "new")
    assert not Path("new").exists()


@pytest.mark.parametrize(
    "config, needle",
    [
        ("missing.yaml", "missing config file 'missing.yaml'"),
        ("folder", "'folder' is not a regular file"),
    ],  # noqa: E501
)
def test_config_path_that_is_no_file_is_refused(config, needle, capsys):
    Path("folder").mkdir()
    refused(capsys, needle, "run", "--preset", "smoke", "--config", config)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["eval", "nowhere"], "run folder 'nowhere' does not exist"),
        (["eval", "afile"], "run folder 'afile' does not exist"),
        (["run", "--resume", ""], "--resume needs the run folder"),
        (["run", "--resume", "nowhere"], "run folder 'nowhere' does not exist"),
        (["export", "nowhere", "--onnx", "p.onnx"], "'nowhere' does not exist"),
        (["play", "nowhere"], "'nowhere' does not exist"),
    ],
)
def test_missing_run_folder_is_named(argv, needle, capsys):
    Path("afile").write_text("x")
    refused(capsys, needle, *argv)


# ---------------------------------------------------------------------------- subprocesses


@pytest.mark.parametrize("case", list(RLIMIT_CASES))
def test_huge_size_is_refused_with_its_estimate_under_an_rlimit(case, background):
    rc, text = background("rlimit")
    assert rc == 0, text[-3000:]
    results = json.loads(text.split("RESULT", 1)[1])
    assert results["_peak_kib"] * 1024 < SUBPROCESS_AS
    got = results[case]
    message = _normal(got["text"])
    assert got["rc"] == 2, message
    assert _normal(RLIMIT_CASES[case][1]) in message, message
    assert "Traceback" not in message and "out of memory" not in message


@pytest.mark.parametrize("stage", STAGES)
def test_killed_mid_write_in_each_stage_resumes_to_identical_artifacts(
    stage, background, hostile_root, run_dir, capsys
):
    rc, text = background(stage)
    assert rc == -signal.SIGKILL, text[-2000:]
    out = hostile_root / f"killed-{stage}"
    assert read_json(out / "manifest.json")["stages_done"] == STAGES[: STAGES.index(stage)]
    assert not (out / KILL_POINTS[stage]).exists()  # killed before its rename
    assert list(out.glob(f".{KILL_POINTS[stage]}.*.tmp"))  # its complete temporary is left
    rc, text = gaac(capsys, "run", "--resume", out, "--quiet")
    assert rc == 0, text
    assert not list(out.glob(".*.tmp"))
    names = set(read_json(run_dir / "manifest.json")["artifacts"]) - TIMED
    assert names == set(read_json(out / "manifest.json")["artifacts"]) - TIMED
    for name in sorted(names):
        assert sha256(out / name) == sha256(run_dir / name), f"{name} differs after {stage}"
