"""The cores' share (gaac.cores): a run beside other gaac processes uses cores // live torch
threads, a dead process is not counted, SB3 learners keep the run's starting count, and the
thread count never changes gaac's own results (which is what makes the share safe)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import torch

from gaac import cores
from gaac.cli import main

HOLD = (
    "import sys, time; from pathlib import Path; from gaac import cores\n"
    "with cores.Share(adapt=False, folder=Path(sys.argv[1])):\n"
    "    print('ready', flush=True); sys.stdin.read()\n"
)


@pytest.fixture
def two_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def sibling(tmp_path):
    """Another live gaac process registered in ``tmp_path`` (until the test ends)."""
    p = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(tmp_path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert p.stdout.readline().strip() == "ready"
    yield p
    p.kill()
    p.wait()


def test_a_process_beside_another_uses_half_the_cores_and_all_once_it_ends(
    tmp_path, two_threads, sibling
):
    with cores.Share(folder=tmp_path, cores=2) as share:
        assert share.live() == 2 and torch.get_num_threads() == 1
        sibling.kill()
        sibling.wait()
        share.tick(force=True)
        assert torch.get_num_threads() == 2
        assert sorted(p.name for p in tmp_path.iterdir()) == [str(os.getpid())]
    assert torch.get_num_threads() == 2 and not any(tmp_path.iterdir())


def test_a_dead_processes_file_is_removed_and_not_counted(tmp_path, two_threads):
    (tmp_path / "999999999").write_text("")  # nobody holds its lock
    with cores.Share(folder=tmp_path, cores=2) as share:
        assert share.live() == 1 and torch.get_num_threads() == 2
    assert not (tmp_path / "999999999").exists()


def test_an_sb3_learner_trains_at_the_count_the_run_started_with(tmp_path, two_threads, sibling):
    with cores.Share(folder=tmp_path, cores=2):
        assert torch.get_num_threads() == 1
        with cores.pinned():
            assert torch.get_num_threads() == 2
            cores.tick()  # a progress tick inside does not change it
            assert torch.get_num_threads() == 2
        assert torch.get_num_threads() == 1


def test_the_cores_a_process_may_keep_busy_halve_beside_another(tmp_path, sibling, monkeypatch):
    monkeypatch.setattr(cores, "machine_cores", lambda: 2)
    assert cores.share() == 2  # not registered: all the machine's (gaac.vector's workers)
    with cores.Share(adapt=False, folder=tmp_path, cores=2):
        assert cores.share() == 1
        sibling.kill()
        sibling.wait()
        assert cores.share() == 2


def test_a_fixed_share_counts_for_others_but_keeps_its_own_count(tmp_path, two_threads, sibling):
    with cores.Share(adapt=False, folder=tmp_path, cores=2) as share:
        assert share.live() == 2 and torch.get_num_threads() == 2


def test_ticks_count_the_live_processes_at_most_once_a_second(tmp_path, two_threads, monkeypatch):
    with cores.Share(folder=tmp_path, cores=2) as share:
        counts = []
        monkeypatch.setattr(share, "live", lambda: counts.append(1) or 1)
        for _ in range(100):  # within a second of the count on entry: none
            cores.tick()
        assert counts == [] and time.monotonic() - share.last < cores.EVERY_S


def test_gaac_run_follows_the_load_from_its_progress_ticks(tmp_path, two_threads, monkeypatch):
    """The CLI's run registers, and its stages run on the share beside a live sibling."""
    monkeypatch.setenv(cores.FOLDER_ENV, str(tmp_path / "reg"))
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(cores, "machine_cores", lambda: 2)
    monkeypatch.setattr(cores, "EVERY_S", 0.0)
    (tmp_path / "reg").mkdir()
    hold = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(tmp_path / "reg")],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert hold.stdout.readline().strip() == "ready"
    seen, tick = [], cores.tick
    monkeypatch.setattr(cores, "tick", lambda: (tick(), seen.append(torch.get_num_threads())))
    try:
        argv = ["run", "--preset", "smoke", "--out", str(tmp_path / "run"), "--quiet"]
        assert main([*argv, "--evaluation.episodes", "2"]) == 0
    finally:
        hold.kill()
        hold.wait()
    assert seen and set(seen) == {1}  # every stage beside the sibling: 2 cores // 2
    assert torch.get_num_threads() == 2  # given back


@pytest.mark.parametrize("case", ["improved", "paper"])
def test_gaacs_own_stages_give_the_same_bits_at_one_and_two_threads(case, tmp_path):
    from test_pinned_artifacts import smoke_run

    before = torch.get_num_threads()
    try:
        got = []
        for n in (1, 2):
            torch.set_num_threads(n)
            got.append(smoke_run(case, tmp_path / f"threads{n}")[0])
    finally:
        torch.set_num_threads(before)
    assert got[0] == got[1]


def test_shares_nested_in_one_process_hold_one_registration(tmp_path, two_threads):
    """A grid job's share inside another share of the same process: one file, kept until the
    outer share ends (the inner one must not unregister the process)."""
    with cores.Share(folder=tmp_path, cores=2) as outer:
        with cores.Share(adapt=False, folder=tmp_path, cores=2):
            assert [p.name for p in tmp_path.iterdir()] == [str(os.getpid())]
        assert [p.name for p in tmp_path.iterdir()] == [str(os.getpid())]
        assert outer.live() == 1
    assert not any(tmp_path.iterdir())
