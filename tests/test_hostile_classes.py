"""Hostile input, by class: each class of failure is closed by one mechanism, and these cases
keep it closed (tiny budgets; the range walk of every config field is tests/test_schema.py).

* numbers that mean something -- every env gaac makes is wrapped (``gaac.envs.Checked``): a
  non-finite reward is an error naming the env and the step; JSON is strict (``NaN`` is
  written ``null``);
* whose fault -- an exception of the env's own code says "the environment ... raised";
  a full disk says "no space left writing PATH"; the error handler never fails and echoes no
  control character; an error line is short;
* Ctrl-C at any time is one line and exit code 130.
"""

from __future__ import annotations

import errno
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from gaac.cli import MAX_ERROR, main, printable
from gaac.envs import check_env_id
from gaac.errors import EnvironmentFault, NoSpaceError
from gaac.io import artifacts

REPO = Path(__file__).resolve().parents[1]


class _Faulty(gym.Env):
    """A 1-D task whose reward or step goes wrong at step ``at`` in the way ``fault`` says."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self, fault: str = "nan", at: int = 3):
        self.fault, self.at, self.t = fault, at, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        if self.fault == "reset":
            raise RuntimeError("the simulator lost its licence")
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        reward = 0.0
        if self.t >= self.at:
            if self.fault == "raise":
                raise ValueError("joint 7 out of range")
            if self.fault == "assert":
                raise AssertionError  # what a bare assert raises outside pytest: no word
            reward = {"nan": math.nan, "inf": math.inf, "-inf": -math.inf}.get(self.fault, 0.0)
            if self.fault == "none":
                reward = None
        return np.zeros(2, np.float32), reward, False, False, {}


for _fault in ("nan", "inf", "-inf", "none", "raise", "reset", "assert"):
    gym.register(
        f"GaacFault/{_fault}-v0",
        entry_point=_Faulty,
        kwargs={"fault": _fault},
        max_episode_steps=20,
    )


def said(capsys) -> str:
    out = capsys.readouterr()
    return " ".join((out.out + out.err).split())


# ------------------------------------------------------------- numbers that mean something


@pytest.mark.parametrize("fault", ["nan", "inf", "-inf", "none"])
def test_a_non_finite_reward_is_an_error_naming_the_env_and_the_step(fault):
    env = check_env_id(f"GaacFault/{fault}-v0").make()
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))
    env.step(np.zeros(1, np.float32))
    with pytest.raises(EnvironmentFault, match=rf"GaacFault/{fault}-v0.*at step 3 of an episode"):
        env.step(np.zeros(1, np.float32))


@pytest.mark.parametrize("fault", ["nan", "inf"])
def test_a_run_on_a_nan_reward_env_stops_in_one_line_and_writes_no_nan(tmp_path, capsys, fault):
    out = tmp_path / "run"
    code = main(["run", "--env", f"GaacFault/{fault}-v0", "--preset", "smoke", "--out", str(out)])
    text = said(capsys)
    assert code == 2 and "needs a finite reward" in text and "a bug in gaac" not in text
    for path in out.rglob("*.json"):
        json.loads(path.read_text(), parse_constant=pytest.fail)  # strict JSON, no NaN


@pytest.mark.parametrize(
    "value", [math.nan, math.inf, -math.inf, np.float32("nan"), np.float64("inf")]
)
def test_json_is_strict_a_non_finite_number_is_written_null(tmp_path, value):
    path = tmp_path / "m.json"
    artifacts.write_json(path, {"r2": value, "nested": [1.0, value, {"x": value}]})
    data = json.loads(path.read_text(), parse_constant=pytest.fail)
    assert data == {"r2": None, "nested": [1.0, None, {"x": None}]}


# ------------------------------------------------------------------------ whose fault


@pytest.mark.parametrize(
    ("fault", "needle"),
    [
        ("raise", "raised ValueError: joint 7 out of range at step 3"),
        ("reset", "raised RuntimeError: the simulator lost its licence in reset()"),
        (
            "assert",
            "raised AssertionError at test_hostile_classes.py:",
        ),  # where, as it has no words
    ],
)
def test_an_exception_of_the_env_says_the_environment_raised(tmp_path, capsys, fault, needle):
    out = tmp_path / "run"
    argv = ["run", "--env", f"GaacFault/{fault}-v0", "--preset", "smoke", "--out", str(out)]
    assert main(argv) == 2
    text = said(capsys)
    assert f"the environment 'GaacFault/{fault}-v0'" in text or "cannot be created" in text
    assert needle.split(" at step")[0].split(" in reset")[0] in text
    assert "a bug in gaac" not in text


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT, errno.EFBIG])
def test_a_full_disk_says_no_space_left_writing_the_path(tmp_path, code):
    def full(tmp: Path) -> None:
        raise OSError(code, "No space left on device")

    target = tmp_path / "keep.json"
    target.write_text("{}")
    with pytest.raises(NoSpaceError, match=r"no space left writing .*keep\.json"):
        artifacts.atomic_write(target, full)
    assert target.read_text() == "{}"  # what was there is kept
    assert [p.name for p in tmp_path.iterdir()] == ["keep.json"]  # no temporary file left


def test_a_library_error_carrying_the_disk_full_text_is_no_space_too(tmp_path):
    def full(tmp: Path) -> None:
        raise RuntimeError("Error while serializing: IoError(Os { code: 28, os error 28 })")

    with pytest.raises(NoSpaceError):
        artifacts.atomic_write(tmp_path / "x.safetensors", full)


def test_a_file_size_limit_is_reported_as_no_space_not_a_bug(tmp_path):
    script = (
        "import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (2500, 2500));"
        "from gaac.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    done = subprocess.run(
        [sys.executable, "-c", script, "run", "--preset", "smoke", "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=300,
    )
    text = " ".join((done.stdout + done.stderr).split())
    assert done.returncode == 2, text[-500:]
    assert "no space left writing" in text and "a bug in gaac" not in text


@pytest.mark.parametrize(
    "text",
    ["\x1b[31mred\x1b[0m", "a\nb\rc", "bell\x07", "\x9b2J", "zero\x00byte", "tab\there"],
)
def test_control_characters_in_echoed_text_are_escaped(text):
    line = printable(f"unknown environment id {text!r} {text}")
    assert line.isprintable() and "\x1b" not in line and "\n" not in line


def test_an_env_id_with_terminal_escapes_is_echoed_escaped(capsys):
    assert main(["run", "--env", "\x1b]0;pwned\x07Evil-v0", "--dry-run"]) == 2
    out = capsys.readouterr()
    assert "\x1b" not in out.out + out.err and "\x07" not in out.out + out.err


def test_an_error_line_is_at_most_a_few_hundred_characters(capsys):
    assert main(["run", "--env", "x" * 150 + "-v0", "--preset", "nope" * 3000]) == 2
    out = capsys.readouterr()
    line = next(ln for ln in (out.out + out.err).splitlines() if "error" in ln)
    assert len(line) <= MAX_ERROR + 20
    assert len(printable("y" * 13_000_000)) == MAX_ERROR


class _Broken(io.TextIOBase):
    def write(self, s):
        raise BrokenPipeError(errno.EPIPE, "Broken pipe")

    def flush(self):
        raise BrokenPipeError(errno.EPIPE, "Broken pipe")


@pytest.mark.parametrize("closed", ["stdout", "both"])
def test_the_error_handler_survives_a_closed_stdout(monkeypatch, closed):
    monkeypatch.setattr(sys, "stdout", _Broken())
    if closed == "both":
        monkeypatch.setattr(sys, "stderr", _Broken())
    assert main(["run", "--preset", "no-such-preset", "--dry-run"]) == 2


def test_an_exception_whose_text_fails_is_still_reported(monkeypatch, capsys):
    class Weird(Exception):
        def __str__(self):
            raise RuntimeError("no text for you")

    import gaac.cli as cli

    def boom(argv, console):
        raise Weird()

    monkeypatch.setitem(cli.__dict__, "cmd_eval", boom)
    assert main(["eval", "somewhere"]) == 1
    assert "internal error Weird" in said(capsys)


def test_ctrl_c_while_the_command_imports_is_one_line_and_130():
    script = (
        "import builtins, sys\n"
        "real = builtins.__import__\n"
        "def imp(name, *a, **k):\n"
        "    if name == 'torch':\n"
        "        raise KeyboardInterrupt\n"
        "    return real(name, *a, **k)\n"
        "builtins.__import__ = imp\n"
        "from gaac.command import main\n"
        "sys.exit(main())\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script, "run", "--dry-run"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert done.returncode == 130, done.stderr[-800:]
    assert "Traceback" not in done.stderr and done.stderr.strip() == "error: interrupted"


# ------------------------------------------------------------ one way to write into a folder


def test_a_second_process_is_refused_while_the_first_holds_the_run_folder(tmp_path):
    from gaac.io.runfolder import RunFolder
    from gaac.presets import make_preset

    folder = RunFolder.create(tmp_path / "run", make_preset("smoke"))
    script = (
        "import sys; from pathlib import Path; from gaac.cli import main;"
        f"sys.exit(main(['run', '--resume', {str(tmp_path / 'run')!r}, '--quiet']))"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO, timeout=300
    )
    text = " ".join((done.stdout + done.stderr).split())
    assert done.returncode == 2 and "is in use by another gaac process" in text
    folder.release()
    again = subprocess.run(
        [sys.executable, "-c", script.replace("'--quiet'", "'--quiet', '--tensorboard'")],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=300,
    )
    assert "in use" not in again.stdout + again.stderr  # released: the resume may run


def test_resume_deletes_only_gaacs_own_temporary_files(tmp_path):
    from gaac.io.runfolder import RunFolder
    from gaac.presets import make_preset

    folder = RunFolder.create(tmp_path / "run", make_preset("smoke"))
    folder.release()
    mine = tmp_path / "run" / ".policy.safetensors.gaac-abc123.tmp"
    yours = tmp_path / "run" / ".notes.tmp"
    mine.write_text("half written")
    yours.write_text("the user's")
    RunFolder.open(tmp_path / "run").release()
    assert not mine.exists() and yours.read_text() == "the user's"


# ------------------------------------------------------------ refusals before any work


def test_a_bad_collectors_list_is_refused_before_the_benchmark_runs(tmp_path, capsys):
    import time

    out = tmp_path / "bench"
    start = time.perf_counter()
    argv = ["benchmark", "--preset", "smoke", "--seeds", "0", "--out", str(out)]
    assert main([*argv, "--collectors", "ppo,bogus"]) == 2
    assert "unknown collectors ['bogus']" in said(capsys)
    assert not out.exists() and time.perf_counter() - start < 30


def test_report_never_replaces_a_file_gaac_did_not_write_unless_forced(tmp_path, capsys):
    from gaac.io.artifacts import write_output_text

    out = tmp_path / "out"
    write_output_text(out / "report.md", "gaac's\n")
    write_output_text(out / "report.md", "gaac's again\n")  # its own file: replaced
    (out / "report.md").write_text("the user's edit\n")
    with pytest.raises(Exception, match="not a file gaac wrote there"):
        write_output_text(out / "report.md", "gaac's\n")
    assert (out / "report.md").read_text() == "the user's edit\n"
    (out / "table.md").write_text("the user's table\n")
    with pytest.raises(Exception, match="pass --force"):
        write_output_text(out / "table.md", "x\n")


def test_a_linked_figures_folder_is_refused(tmp_path):
    from gaac.io.artifacts import write_output_text

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "figures").symlink_to(elsewhere)
    with pytest.raises(Exception, match="is a symbolic link"):
        write_output_text(tmp_path / "out" / "figures" / "a.svg", "<svg/>")
    assert list(elsewhere.iterdir()) == []


def test_gaac_report_refuses_to_replace_a_users_report_and_force_replaces_it(tmp_path, capsys):
    results = tmp_path / "results"
    job = results / "x" / "result.json"
    job.parent.mkdir(parents=True)
    job.write_text(json.dumps({"kind": "nothing", "env_id": "Pendulum-v1"}))
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.md").write_text("mine\n")
    assert main(["report", str(results), "--out", str(out)]) == 2
    assert "pass --force" in said(capsys) and (out / "report.md").read_text() == "mine\n"
    assert main(["report", str(results), "--out", str(out), "--force"]) == 0
    assert (out / "report.md").read_text() != "mine\n"


# ------------------------------------------------------------ one way to read a dataset


@pytest.mark.timeout(60)
@pytest.mark.parametrize("kind", ["fifo", "huge", "link"])
def test_a_minari_metadata_that_is_no_small_regular_file_is_refused_unread(tmp_path, capsys, kind):
    import os

    pytest.importorskip("minari")
    meta = tmp_path / "root" / "gaac" / "evil-v0" / "data" / "metadata.json"
    meta.parent.mkdir(parents=True)
    if kind == "fifo":
        os.mkfifo(meta)  # a read would block forever
    elif kind == "huge":
        with open(meta, "wb") as f:
            f.truncate(3 * 2**30)  # 3 GB, sparse
    else:
        meta.symlink_to("/etc/passwd")
    argv = ["run", "--from-minari", "gaac/evil-v0", "--minari-root", str(tmp_path / "root")]
    assert main([*argv, "--dry-run"]) == 2
    text = said(capsys)
    assert "not a regular file" in text or "larger than the limit" in text


@pytest.mark.timeout(60)
@pytest.mark.parametrize("kind", ["fifo", "link", "linked folder"])
def test_a_minari_data_file_that_is_no_regular_file_is_refused_unread(tmp_path, capsys, kind):
    import os

    pytest.importorskip("minari")
    data = tmp_path / "root" / "gaac" / "evil-v0" / "data"
    data.mkdir(parents=True)
    (data / "metadata.json").write_text("{}")
    if kind == "fifo":
        os.mkfifo(data / "main_data.hdf5")  # opening it would block forever
    elif kind == "link":
        (data / "main_data.hdf5").symlink_to("/etc/passwd")
    else:
        (data / "episode_0").symlink_to(tmp_path)
    argv = ["run", "--from-minari", "gaac/evil-v0", "--minari-root", str(tmp_path / "root")]
    assert main([*argv, "--dry-run"]) == 2
    text = said(capsys)
    assert "not a regular file" in text or "is a link" in text


@pytest.mark.timeout(60)
def test_a_huge_sibling_dataset_is_never_read(tmp_path, capsys):
    pytest.importorskip("minari")
    sibling = tmp_path / "root" / "other" / "big-v0" / "data" / "metadata.json"
    sibling.parent.mkdir(parents=True)
    with open(sibling, "wb") as f:
        f.truncate(3 * 2**30)
    argv = ["run", "--from-minari", "gaac/missing-v0", "--minari-root", str(tmp_path / "root")]
    assert main([*argv, "--dry-run"]) == 2
    assert "no local Minari dataset 'gaac/missing-v0'" in said(capsys)


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    "metadata", ['{"dataset_id": 3}', "[]", '{"total_steps": "many"}', "{not json"]
)
def test_malformed_minari_metadata_is_an_artifact_error_not_a_bug(tmp_path, capsys, metadata):
    pytest.importorskip("minari")
    meta = tmp_path / "root" / "gaac" / "bad-v0" / "data" / "metadata.json"
    meta.parent.mkdir(parents=True)
    meta.write_text(metadata)
    argv = ["run", "--from-minari", "gaac/bad-v0", "--minari-root", str(tmp_path / "root")]
    assert main([*argv, "--dry-run"]) == 2
    text = said(capsys)
    assert "a bug in gaac" not in text and "gaac/bad-v0" in text


@pytest.mark.parametrize(
    "stray",
    [
        {"kind": "ablate", "env_id": "Pendulum-v1"},
        {"kind": "sweep", "env_id": "Pendulum-v1", "eta": "x"},
        {"env_id": "Pendulum-v1", "protocol": "budget"},
    ],
)
def test_a_stray_result_json_under_report_is_named_not_a_bug(tmp_path, capsys, stray):
    job = tmp_path / "results" / "stray" / "result.json"
    job.parent.mkdir(parents=True)
    job.write_text(json.dumps(stray))
    code = main(["report", str(tmp_path / "results"), "--out", str(tmp_path / "out")])
    assert code in (0, 2) and "a bug in gaac" not in said(capsys)


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["run", "--seed", "9" * 5000, "--dry-run"], "--seed"),
        (["run", "--collect.rounds", "1.5", "--dry-run"], "--collect.rounds"),
        (["run", "--ga.eta", "lots", "--dry-run"], "--ga.eta"),
        (["run", "--no-such-flag", "--dry-run"], "--no-such-flag"),
        (["eval", "somewhere", "--episodes", "many"], "--episodes"),
        (["report"], "folder"),
    ],
)
def test_a_flag_tyro_cannot_read_is_one_line_naming_it(capsys, argv, flag):
    assert main(argv) == 2
    out = capsys.readouterr()
    lines = [ln for ln in (out.out + out.err).splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), lines[:5]
    assert flag.lower() in lines[0].lower() and len(lines[0]) <= MAX_ERROR + 10


# ------------------------------------------------------------ one way to read any file

READERS = {"open", "read_text", "read_bytes", "safe_open", "load_file", "fromfile"}
"""Calls that read a file's bytes."""
WRITERS = {"write_text", "write_bytes"}
"""Path methods that write a file in place (gaac writes through ``artifacts.atomic_write``)."""
OWN_READS = {
    ("limits.py", "open"): "read_bounded itself, after check_file",
    ("io/artifacts.py", "open"): "sha256's chunks after check_file; the lock file (os.open)",
    ("io/deploy.py", "load"): "onnx reads back the temporary file gaac just wrote",
    ("io/artifacts.py", "write_text"): "atomic_write's temporary file, then os.replace",
    ("cores.py", "open"): "the cores' lock files: opened to be locked, never read",
}
"""The reads allowed outside ``limits.read_bounded``, each with its reason."""


def _raw_reads(path: Path) -> list[str]:
    """The file-reading calls in one module (a method of gaac's own, like RunFolder.open, not)."""
    import ast

    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Name):
            name, owner = f.id, ""
        elif isinstance(f, ast.Attribute):
            name, owner = f.attr, f.value.id if isinstance(f.value, ast.Name) else ""
        else:
            continue
        if owner == "RunFolder":
            continue
        if name in READERS or (name == "load" and owner in {"np", "torch", "onnx", "pickle"}):
            out.append(name)
        if name in WRITERS and isinstance(f, ast.Attribute):  # Path.write_*, not the helper
            out.append(name)
    return out


def test_every_file_gaac_reads_goes_through_read_bounded():
    """No module opens, reads or parses a file itself: a new read that skips the size cap and
    the regular-file check (a FIFO would block, a link leave the folder), or a write that
    skips the temporary name and the rename, fails here."""
    src = REPO / "src" / "gaac"
    found = {(str(p.relative_to(src)), name) for p in src.rglob("*.py") for name in _raw_reads(p)}
    assert found - set(OWN_READS) == set()
    assert set(OWN_READS) <= found  # no stale exemption


@pytest.mark.timeout(60)
@pytest.mark.parametrize("kind", ["fifo", "garbage", "no state"])
def test_a_checkpoint_that_is_no_valid_file_is_refused_naming_it(tmp_path, kind):
    import os

    from gaac.errors import ArtifactError
    from gaac.stage1 import sb3_state

    path = tmp_path / "checkpoint.safetensors"
    if kind == "fifo":
        os.mkfifo(path)  # a read would block forever
    elif kind == "garbage":
        path.write_bytes(b"\xff" * 64)
    else:
        artifacts.save_arrays(path, {"x": np.zeros(2, np.float32)})
    with pytest.raises(ArtifactError, match="checkpoint"):
        sb3_state.load(path)
