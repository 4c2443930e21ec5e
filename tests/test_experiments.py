"""ablate, sweep-eta and report on the smoke preset; the grid resumes after a kill."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from gaac.cli import main
from gaac.experiments.grid import RESULT, Job, run_grid


@pytest.fixture(scope="module")
def ablation(tmp_path_factory):
    out = tmp_path_factory.mktemp("abl") / "a"
    assert (
        main(
            [
                "ablate",
                "--preset",
                "smoke",
                "--seeds",
                "0-1",
                "--out",
                str(out),
                "--eval-episodes",
                "3",
                "--total-episodes",
                "6",
                "--curve-episodes",
                "8",
                "--workers",
                "1",
                "--quiet",
            ]
        )
        == 0
    )
    return out


def test_ablate_writes_every_variant_and_shares_stage1(ablation):
    env = ablation / "MountainCarContinuous-v0" / "ablate"
    for variant in ("AC", "AC+GA", "AC+BEO", "GAAC"):
        for s in (0, 1):
            r = json.loads((env / variant / f"seed{s}" / "result.json").read_text())
            assert r["variant"] == variant and r["seed"] == s
    gaac = json.loads((env / "GAAC" / "seed0" / "result.json").read_text())
    beo = json.loads((env / "AC+BEO" / "seed0" / "result.json").read_text())
    acga = json.loads((env / "AC+GA" / "seed0" / "result.json").read_text())
    ac = json.loads((env / "AC" / "seed0" / "result.json").read_text())
    assert beo["curve"] == gaac["curve"] and beo["ga_improved"] == 0  # same stage 1, no GA
    assert acga["best_episodes"] == 4 and acga["d_1"] == acga["d_o"]  # one round, all data
    # the AC runs on to --curve-episodes for its curve; its evaluation stops at --total-episodes
    assert len(ac["curve"]) == 8 and ac["evaluation"]["online"]["episodes"] == 2
    assert ac["evaluation"]["online"]["mean"] == pytest.approx(sum(ac["curve"][4:6]) / 2)


def test_report_has_tables_and_figures(ablation):
    md = (ablation / "report.md").read_text()
    assert "### MountainCarContinuous-v0: ablations" in md and "IQM" in md
    assert "episode mix of the best episodes" in md
    for name in ("phase-plane", "episode-rewards", "ac-curve"):
        for ext in ("png", "svg"):
            assert (ablation / "figures" / f"MountainCarContinuous-v0-{name}.{ext}").stat().st_size
    page = (ablation / "report.html").read_text()
    assert page.count("data:image/png;base64,") == 3 and "<table>" in page


def test_sweep_reuses_one_stage1_per_repeat(tmp_path):
    out = tmp_path / "s"
    assert (
        main(
            [
                "sweep-eta",
                "--preset",
                "smoke",
                "--etas",
                "0.25,1.0",
                "--repeats",
                "2",
                "--out",
                str(out),
                "--eval-episodes",
                "2",
                "--workers",
                "1",
                "--quiet",
            ]
        )
        == 0
    )
    root = out / "MountainCarContinuous-v0" / "sweep-eta"
    a = json.loads((root / "eta0.25" / "seed1" / "result.json").read_text())
    b = json.loads((root / "eta1" / "seed1" / "result.json").read_text())
    assert a["curve"] == b["curve"] and a["d_prime"] < b["d_prime"] == b["d_1"]
    assert "eta sweep (paper Fig. 9)" in (out / "report.md").read_text()
    assert (out / "figures" / "MountainCarContinuous-v0-eta-sweep.png").exists()


def test_bad_sweep_values_are_refused(tmp_path, capsys):
    assert main(["sweep-eta", "--etas", "0.5,2", "--out", str(tmp_path)]) == 2
    assert "GAConfig.eta=2.0" in capsys.readouterr().out


def test_report_elsewhere_with_a_note(ablation, tmp_path):
    out = tmp_path / "published"
    assert main(["report", str(ablation), "--out", str(out), "--note", "Produced by: `x y`"]) == 0
    md = (out / "report.md").read_text()
    assert md.startswith("# GAAC report\n\nProduced by: `x y`") and "IQM" in md
    assert "Produced by" in (out / "report.html").read_text()
    assert (out / "figures" / "MountainCarContinuous-v0-ac-curve.png").stat().st_size


def test_report_of_an_empty_folder_says_so(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "no grid results" in capsys.readouterr().out.replace("\n", "")


# ------------------------------------------------------------------ the grid itself


def count_job(job_dir, name, pause):
    """A test job: records that it ran to completion, after ``pause`` seconds."""
    time.sleep(pause)
    with open(job_dir.parent / "completions.log", "a") as f:
        f.write(name + "\n")
    return {"name": name}


def test_grid_killed_midway_restarts_and_runs_each_job_once(tmp_path):
    root = tmp_path / "grid"
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(os.path.dirname(__file__))!r})
        from gaac.experiments.grid import Job, run_grid
        jobs = [Job(f"j{{i}}", "test_experiments:count_job", {{"name": f"j{{i}}", "pause": 0.4}})
                for i in range(8)]
        run_grid(jobs, {str(root)!r}, workers=1, progress=False)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script])
    deadline = time.time() + 60
    while time.time() < deadline:
        log = root / "completions.log"
        if log.exists() and len(log.read_text().split()) >= 3:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = set((root / "completions.log").read_text().split())
    assert 3 <= len(done_before) < 8
    # a job killed after its body ended but before its result was written did not finish: it
    # runs again (a loaded machine widens that window); a job with its result never does
    finished = {p.parent.name for p in root.glob(f"*/{RESULT}")}
    assert len(finished) >= 2
    sys.path.insert(0, os.path.dirname(__file__))
    jobs = [
        Job(
            f"j{i}", "test_experiments:count_job", {"name": f"j{i}", "pause": 0.4}
        )  # the killed grid's jobs
        for i in range(8)
    ]
    results = run_grid(jobs, root, workers=1, progress=False)
    assert sorted(results) == [f"j{i}" for i in range(8)]
    completions = (root / "completions.log").read_text().split()
    assert all(completions.count(j) == 1 for j in finished)  # no finished job ran again
    assert set(completions) == {f"j{i}" for i in range(8)}
    assert len(completions) <= 8 + len(done_before - finished)


def failing_job(job_dir):
    raise RuntimeError("boom")


def test_failed_jobs_are_reported_and_the_others_kept(tmp_path):
    from gaac.experiments.grid import GridError

    sys.path.insert(0, os.path.dirname(__file__))
    jobs = [
        Job("ok", "test_experiments:count_job", {"name": "ok", "pause": 0.0}),
        Job("bad", "test_experiments:failing_job"),
    ]
    with pytest.raises(GridError, match="1 of 2 jobs failed.*bad: RuntimeError: boom"):
        run_grid(jobs, tmp_path, workers=1, progress=False)
    assert (tmp_path / "ok" / "result.json").exists()
    assert "boom" in (tmp_path / "bad" / "error.txt").read_text()


def test_a_result_made_with_other_arguments_is_not_reused(tmp_path):
    first = run_grid(
        [Job("j", "gaac.experiments.grid:echo_job", {"budget": 1})],
        tmp_path,
        workers=1,
        progress=False,
    )
    same = run_grid(
        [Job("j", "gaac.experiments.grid:echo_job", {"budget": 1})],
        tmp_path,
        workers=1,
        progress=False,
    )
    other = run_grid(
        [Job("j", "gaac.experiments.grid:echo_job", {"budget": 2})],
        tmp_path,
        workers=1,
        progress=False,
    )
    assert first == same and first["j"]["kwargs"] == {"budget": 1}
    assert other["j"]["kwargs"] == {"budget": 2}


def threads_job(job_dir):
    import torch

    return {"threads": torch.get_num_threads()}


def test_a_job_runs_on_one_torch_thread_alone_or_in_a_pool(tmp_path):
    """Thread counts change float rounding: a job alone must give what it gives among others."""
    import torch

    sys.path.insert(0, os.path.dirname(__file__))
    before = torch.get_num_threads()
    alone = run_grid([Job("a", "test_experiments:threads_job")], tmp_path, progress=False)
    pool = run_grid(
        [Job(f"p{i}", "test_experiments:threads_job") for i in range(2)],
        tmp_path,
        workers=2,
        progress=False,
    )
    assert alone["a"]["threads"] == 1
    assert [r["threads"] for r in pool.values()] == [1, 1]
    assert torch.get_num_threads() == before  # the caller's setting is given back


def timed_job(job_dir, pause):
    start = time.time()
    time.sleep(pause)
    return {"start": start, "end": time.time()}


def test_a_job_starts_only_after_the_job_it_follows(tmp_path):
    """`after`: a paper-protocol job waits for its budget job (to continue its run), while
    the pool keeps the other workers busy with jobs that are ready."""
    sys.path.insert(0, os.path.dirname(__file__))
    fn = "test_experiments:timed_job"
    jobs = [
        Job("b0", fn, {"pause": 1.0}),
        Job("p0", fn, {"pause": 0.1}, after="b0"),
        Job("b1", fn, {"pause": 1.5}),
        Job("p1", fn, {"pause": 0.1}, after="b1"),
        Job("x", fn, {"pause": 0.1}, after="done-before"),  # not in the grid: ready
    ]
    r = run_grid(jobs, tmp_path, workers=2, progress=False)
    assert r["p0"]["start"] >= r["b0"]["end"] and r["p1"]["start"] >= r["b1"]["end"]
    # Orders, not overlaps: a worker that is slow to spawn on a loaded machine may run b0 and
    # b1 one after the other, but the pool still runs jobs in the order they were given to it.
    assert r["b1"]["start"] < r["p0"]["start"]  # b1 went to the pool before p0, not after it
    assert r["x"]["start"] < r["p1"]["start"]  # a ready job fills the worker p1 cannot use


# ------------------------------------------------------------------ seeds, moved job functions

SEED_CASES = {
    "0-4": [0, 1, 2, 3, 4],
    "0,2,5": [0, 2, 5],
    "0-4,10": [0, 1, 2, 3, 4, 10],
    "7": [7],
    " 1 , 3-4": [1, 3, 4],
}


@pytest.mark.parametrize("text", SEED_CASES)
def test_seed_lists_in_the_one_grammar(text):
    from gaac.experiments.grid import parse_seeds

    assert parse_seeds(text) == SEED_CASES[text]


@pytest.mark.parametrize("text", ["", "a-b", "-1", "0,-2", "4-0", "0,0", "0-2,1", "0,", "1.5"])
def test_bad_seed_lists_are_refused_naming_the_text_and_the_grammar(text):
    from gaac.errors import ConfigError
    from gaac.experiments.grid import SEED_GRAMMAR, parse_seeds

    with pytest.raises(ConfigError) as err:
        parse_seeds(text, "--mcc-seeds")
    assert f"--mcc-seeds {text!r} is invalid" in str(err.value) and SEED_GRAMMAR in str(err.value)


def test_seed_lists_round_trip():
    from hypothesis import given
    from hypothesis import strategies as st

    from gaac.experiments.grid import parse_seeds

    @given(st.lists(st.integers(0, 10_000), min_size=1, max_size=20, unique=True))
    def check(seeds):
        # written as items: runs of consecutive seeds as ranges, the others alone
        items, i = [], 0
        while i < len(seeds):
            j = i
            while j + 1 < len(seeds) and seeds[j + 1] == seeds[j] + 1:
                j += 1
            items.append(str(seeds[i]) if i == j else f"{seeds[i]}-{seeds[j]}")
            i = j + 1
        assert parse_seeds(",".join(items)) == seeds

    check()


def test_a_cached_result_naming_a_folder_in_its_grid_is_reused_from_another_checkout(tmp_path):
    """A job naming another job's folder (a stage1_from) stays the same job when the results
    were made in another clone or worktree, or with the grid's root given relative to the
    working directory; a folder elsewhere in the grid, or another grid, does not."""
    from gaac.experiments.grid import load_result
    from gaac.io.artifacts import write_json

    root = tmp_path / "runs" / "model-stage2"
    fn = "gaac.experiments.grid:echo_job"
    made = {"seed": 1, "stage1_from": "/elsewhere/benchmarks/runs/model-stage2/mcc/base/seed1/run"}
    write_json(root / "j" / "result.json", {"d_1": 3, "_job": {"fn": fn, "kwargs": made}})
    here = {"seed": 1, "stage1_from": str(root / "mcc/base/seed1/run")}
    assert load_result(root, Job("j", fn, here)) == {"d_1": 3}
    relative = {"seed": 1, "stage1_from": "benchmarks/runs/model-stage2/mcc/base/seed1/run"}
    assert load_result(root, Job("j", fn, relative)) == {"d_1": 3}
    write_json(root / "k" / "result.json", {"d_1": 4, "_job": {"fn": fn, "kwargs": relative}})
    assert load_result(root, Job("k", fn, here)) == {"d_1": 4}
    other = {"seed": 1, "stage1_from": str(root / "mcc/base/seed2/run")}
    assert load_result(root, Job("j", fn, other)) is None
    grid = {"seed": 1, "stage1_from": str(tmp_path / "runs/any-env/mcc/base/seed1/run")}
    assert load_result(root, Job("j", fn, grid)) is None


def test_grid_options_refuse_an_unknown_backend(tmp_path):
    from gaac.errors import ConfigError
    from gaac.experiments.grid import GridOptions

    with pytest.raises(ConfigError, match="'dask'; accepted: local, ray"):
        GridOptions(out=tmp_path, backend="dask")


def test_a_job_whose_config_changed_never_takes_the_old_folders_result(tmp_path):
    """A benchmark job resumes its own run folder; a folder holding another config (an older
    preset under the same job key) is refused with the differing field named, and left as it
    was, instead of being passed off as the new job's result."""
    from gaac import apply_overrides, make_preset
    from gaac.errors import ConfigError
    from gaac.experiments.jobs import run_or_resume

    cfg = apply_overrides(make_preset("smoke"), {"seed": 3, "evaluation": {"episodes": 2}})
    first = run_or_resume(cfg, tmp_path / "run")
    again = run_or_resume(cfg, tmp_path / "run")  # the same job: its own finished folder
    assert again.summary()["evaluation"] == first.summary()["evaluation"]
    before = sorted(p.name for p in (tmp_path / "run").iterdir())
    changed = apply_overrides(cfg, {"distill": {"epochs": cfg.distill.epochs + 1}})
    with pytest.raises(ConfigError, match=r"config\.distill\.epochs is \d+ there, \d+ here"):
        run_or_resume(changed, tmp_path / "run")
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == before
