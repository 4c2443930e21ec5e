"""The benchmark runner (benchmarks/run.py): a tiny study end to end, every committed page
rewritten byte for byte from its JSON, and the scripts' hygiene (no private imports, no
sys.path, no argparse)."""

import ast
import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).parents[1] / "benchmarks"
STUDY_JSONS = sorted((BENCH / "results").glob("*.json"))


@pytest.fixture
def bench(monkeypatch):
    """benchmarks/ importable as the runner sees it (run as a script, its folder first)."""
    monkeypatch.syspath_prepend(str(BENCH))
    import run

    return run


@pytest.mark.parametrize("path", STUDY_JSONS, ids=[p.stem for p in STUDY_JSONS])
def test_tables_only_rewrites_every_committed_page_byte_for_byte(path, tmp_path, bench):
    shutil.copy(path, tmp_path / path.name)
    assert bench.main([path.stem, "--tables-only", "--results", str(tmp_path)]) == 0
    assert (tmp_path / f"{path.stem}.md").read_bytes() == path.with_suffix(".md").read_bytes()


def test_every_committed_study_is_a_study_of_the_runner(bench):
    from studies import STUDIES

    assert {p.stem for p in STUDY_JSONS} <= set(STUDIES) and len(STUDIES) <= 10
    for study in STUDIES.values():  # an arm adopts the stage 1 of an arm that collects its own
        by_name = {a.name: a for a in study.arms}
        for a in (a for a in study.arms if a.stage1_of):
            source = by_name[a.stage1_of]
            assert source.preset and not source.stage1_of and not source.stored, a.name
    for p in STUDY_JSONS:
        doc = json.loads(p.read_text())
        arms = {a.name for a in STUDIES[p.stem].arms}
        assert doc["study"] == p.stem and doc["rows"]
        if STUDIES[p.stem].reference:  # and its published reference rows, labelled
            ref = json.loads((BENCH / "reference" / STUDIES[p.stem].reference).read_text())
            arms.add(ref["label"])
        if STUDIES[p.stem].kind == "arms":  # the stored rows are the study's arms
            assert {r["arm"] for r in doc["rows"]} <= arms, p.stem


def test_a_tiny_study_runs_end_to_end_and_resumes_from_its_cache(tmp_path, bench):
    args = ["smoke", "--workers", "1", "--quiet", "--cache", str(tmp_path / "cache")]
    assert bench.main([*args, "--results", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "smoke.json").read_text())
    rows = doc["rows"]
    arms = ("smoke", "smoke no GA", "ppo-default")
    assert [(r["mode"] == "online", r["arm"], r["seed"]) for r in rows] == [
        (paper, a, s) for paper in (False, True) for a in arms for s in (0, 1)
    ]
    for r in rows:  # the paper protocol's 6-episode curve: the 2 after GAAC's 4 are evaluated
        assert r["env"] == "MountainCarContinuous-v0" and r["episodes"] == 2
        assert np.isfinite(r["return"]) and 0 <= r["failed"] <= 2 and r["env_steps"] > 0
    budget = [r for r in rows if r["mode"] != "online"]
    gaac = {r["seed"]: r["env_steps"] for r in budget if r["arm"] == "smoke"}
    for r in (r for r in budget if r["arm"] == "ppo-default"):  # the baseline on GAAC's steps
        assert abs(r["env_steps"] - gaac[r["seed"]]) <= 2048
    for r in (r for r in rows if r["mode"] == "online" and r["arm"] != "ppo-default"):
        assert r["env_steps"] == gaac[r["seed"]]  # stage 1 adopted from the budget run
    page = (tmp_path / "smoke.md").read_text()
    assert (
        "| MountainCarContinuous-v0 | smoke no GA |" in page
        and "python benchmarks/run.py smoke" in page
    )
    again = tmp_path / "again"  # a rerun takes every job from the cache: the same rows
    assert bench.main([*args, "--results", str(again)]) == 0
    assert json.loads((again / "smoke.json").read_text())["rows"] == rows


def test_some_arms_rerun_keep_the_other_rows_and_take_the_budget_from_the_cache(tmp_path, bench):
    """--arms: only the named arms' jobs run; the other rows are the stored ones, and a
    baseline takes its budget from the reference arm's cached result (else its stored row)."""
    cache = tmp_path / "cache"
    args = ["smoke", "--workers", "1", "--quiet", "--seeds", "0", "--results", str(tmp_path)]
    assert bench.main([*args, "--cache", str(cache)]) == 0
    whole = json.loads((tmp_path / "smoke.json").read_text())["rows"]
    ppo = cache / "smoke" / "MountainCarContinuous-v0" / "budget" / "ppo-default" / "seed0"
    shutil.rmtree(ppo)  # the baseline is trained again, on the cached reference's steps
    assert bench.main([*args, "--cache", str(cache), "--arms", "ppo-default"]) == 0
    doc = json.loads((tmp_path / "smoke.json").read_text())
    timeless = [
        [{k: v for k, v in r.items() if k != "seconds"} for r in x] for x in (doc["rows"], whole)
    ]
    assert timeless[0] == timeless[1] and (ppo / "result.json").is_file()
    assert doc["source"].endswith("--arms ppo-default`")
    # a fresh cache has no paper-protocol run of the reference arm: refused, naming it
    with pytest.raises(Exception, match="no paper-protocol result of arm 'smoke'"):
        bench.main([*args, "--cache", str(tmp_path / "fresh"), "--arms", "ppo-default"])
    with pytest.raises(Exception, match="--arms 'sac' is invalid .unknown sac.: study 'smoke'"):
        bench.main([*args, "--arms", "sac"])


def test_a_rerun_of_some_seeds_replaces_only_those_seeds_rows(bench):
    """--seeds 3-4 --arms A: arm A's stored rows of the other seeds stay (they were dropped
    with every other row of the arm, so a costly baseline's earlier seeds were lost)."""
    import rows
    import studies

    study = studies.STUDIES["smoke"]
    env = study.envs[0]

    def row(arm: str, seed: int, ret: float) -> dict:
        return {"env": env, "arm": arm, "seed": seed, "mode": "deterministic", "return": ret}

    stored = [row("ppo-default", s, 0.0) for s in range(5)] + [row("smoke", 0, 0.0)]
    new = [row("ppo-default", s, 1.0) for s in (3, 4)]
    got = rows.merged(study, new, stored, ("ppo-default",), None, [3, 4])
    ppo = sorted((r["seed"], r["return"]) for r in got if r["arm"] == "ppo-default")
    assert ppo == [(0, 0.0), (1, 0.0), (2, 0.0), (3, 1.0), (4, 1.0)]
    assert row("smoke", 0, 0.0) in got  # another arm's row: kept as before


def test_a_stored_arms_rows_survive_every_rerun_and_it_is_never_run(tmp_path, bench, monkeypatch):
    """An arm of stored rows (a variant the page still quotes, its code at a commit) keeps
    them through a whole rerun and a partial one; --arms refuses to run it."""
    import studies

    smoke = studies.STUDIES["smoke"]
    old = studies.stored("smoke before", "0000000")
    monkeypatch.setitem(
        studies.STUDIES, "smoke", dataclasses.replace(smoke, arms=(*smoke.arms, old))
    )
    args = ["smoke", "--workers", "1", "--quiet", "--seeds", "0", "--results", str(tmp_path)]
    args += ["--cache", str(tmp_path / "cache")]
    assert bench.main(args) == 0
    doc = json.loads((tmp_path / "smoke.json").read_text())
    assert "smoke before" not in {r["arm"] for r in doc["rows"]}  # nothing stored yet
    row = {**doc["rows"][0], "arm": "smoke before", "return": -1.5}
    doc["rows"].append(row)
    (tmp_path / "smoke.json").write_text(json.dumps(doc))
    for extra in ([], ["--arms", "smoke"]):
        assert bench.main([*args, *extra]) == 0
        rows = json.loads((tmp_path / "smoke.json").read_text())["rows"]
        assert [r for r in rows if r["arm"] == "smoke before"] == [row]
    assert not (tmp_path / "cache" / "smoke" / row["env"] / "budget" / "smoke-before").exists()
    with pytest.raises(Exception, match="--arms 'smoke before' is invalid .unknown smoke before."):
        bench.main([*args, "--arms", "smoke before"])


def test_published_rows_are_each_seed_at_the_logged_step_nearest_the_budget(bench):
    from rows import published_rows
    from studies import Arm, Study

    study = Study("t", "", "", ("Hopper-v5", "Pendulum-v1"), (Arm("auto", preset="auto"),))
    rows = [{"env": "Hopper-v5", "arm": "auto", "env_steps": n} for n in (21_000, 22_314)]
    assert published_rows(study, rows) == []  # no reference file named
    ref = dataclasses.replace(study, reference="crossq-simbav2.json")
    out = published_rows(ref, rows)  # Pendulum has no published twin: no rows
    assert len(out) == 10 and {r["env_steps"] for r in out} == {22_000}
    assert {r["arm"] for r in out} == {"crossq (published, Gym v4)"}
    assert round(np.mean([r["return"] for r in out]), 1) == 1674.2  # the quoted mean


def test_normalised_scores_random_zero_best_baseline_one(bench):
    from rows import normalise

    def row(arm, ret, random=None):
        return {
            "env": "t",
            "arm": arm,
            "return": ret,
            **({"random": random} if random is not None else {}),
        }

    rows = [
        row("auto", 5.0, 0.0),
        row("auto", 6.0, 0.0),
        row("ppo-default", 2.0),
        row("sac-default", 10.0),
    ]
    out = normalise(rows)
    assert [r["normalised"] for r in out] == [0.5, 0.6, 0.2, 1.0]
    flat = normalise([row("auto", -1.0, 0.0), row("ppo-default", -2.0), row("sac-default", -3.0)])
    assert all(r["normalised"] is None for r in flat)  # no baseline above random
    # the best of the baselines that ran on the task; one that did not is no reference
    three = ("sac-default", "ppo-default", "crossq-default")
    assert normalise(rows, three) == out
    out = normalise([*rows, row("crossq-default", 20.0)], three)
    assert [r["normalised"] for r in out] == [0.25, 0.3, 0.1, 0.5, 1.0]
    # a task whose baselines have not run yet keeps its GAAC rows, unscored
    alone = normalise([row("auto", 5.0, 0.0), *rows[2:]], ("crossq-default",))
    assert [r["normalised"] for r in alone] == [None, None, None]


def test_a_fresh_row_of_a_grouped_study_is_labelled_by_its_seeds(bench):
    """Protects the headline page's group column: a freshly run arm's rows (CrossQ on seeds
    0-2) showed no group, where the stored rows name theirs; a stored row keeps its own."""
    from rows import grouped

    def row(seed, mode="deterministic", **extra):
        return {"env": "t", "arm": "crossq", "mode": mode, "seed": seed, **extra}

    rows = [row(0), row(2), row(1), row(0, "online"), row(3, "online"), row(5, group="check")]
    assert [r["group"] for r in grouped(rows)] == [
        "seeds 0-2",
        "seeds 0-2",
        "seeds 0-2",
        "paper protocol, seeds 0,3",
        "paper protocol, seeds 0,3",
        "check",
    ]


def test_stratified_interval_keeps_every_task(bench):
    from rows import stratified_ci

    assert stratified_ci([np.zeros(5), np.ones(5)]) == (0.5, 0.5)


def _imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            yield node.module or "", [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            yield from ((a.name, []) for a in node.names)


def test_no_benchmark_script_imports_a_private_name_or_touches_sys_path():
    files = sorted(BENCH.glob("*.py"))
    assert 0 < len(files) <= 12
    for f in files:
        tree = ast.parse(f.read_text())
        for module, names in _imports(tree):
            if module == "__future__":
                continue
            assert module != "argparse", f"{f.name}: argparse (the runner uses tyro)"
            assert not any(n.startswith("_") for n in [*module.split("."), *names]), (
                f.name,
                module,
                names,
            )
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr == "path":
                assert not (isinstance(node.value, ast.Name) and node.value.id == "sys"), (
                    f"{f.name}: sys.path"
                )


def test_the_headline_pages_wide_table_is_its_stored_rows():
    """Every budget and paper-protocol cell of docs/studies/headline.md is the mean ± std of
    its per-seed rows in headline.json (the page cannot drift from the rows)."""
    rows = json.loads((BENCH / "results" / "headline.json").read_text())["rows"]
    page = (BENCH.parent / "docs" / "studies" / "headline.md").read_text().splitlines()
    start = next(i for i, line in enumerate(page) if line.startswith("| algorithm |"))
    table = [line.strip("|").split("|") for line in page[start + 2 :] if line.startswith("|")]
    gaac_arms = {"paper": ("mcc-paper", "swimmer-paper"), "ars": (None, "swimmer-ars")}
    gaac_arms["plus"] = ("mcc-plus", "swimmer-plus")
    checked = 0
    for algo, hp, *cells in ([c.strip(" `").replace("−", "-") for c in row] for row in table):
        arms = gaac_arms[hp] if algo == "gaac" else (f"{algo}-{hp}",) * 2
        envs = ("MountainCarContinuous-v0", "Swimmer-v5")
        for env, arm, budget, paper in zip(envs, arms, cells[0::3], cells[1::3], strict=True):
            for cell, mode in ((budget, "deterministic"), (paper, "online")):
                x = [
                    r["return"]
                    for r in rows
                    if (r["env"], r["arm"], r["mode"]) == (env, arm, mode)
                    and r["group"] in ("seeds 0-4", "paper protocol, seeds 0-4")
                ]
                if cell == "—":
                    assert not x, (algo, hp, env, mode)
                    continue
                assert cell == f"{np.mean(x):.2f} ± {np.std(x):.2f}", (algo, hp, env, mode)
                checked += 1
    assert checked >= 50


def test_the_repository_stays_a_product_not_a_notebook():
    """Issue 43's targets: at most 400 tracked files and 5 MB, 60 result files, 12 files of
    benchmark code (results leave git; the runner's cache is ignored)."""
    import subprocess

    root = BENCH.parent
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    files = [root / f for f in out.decode().split("\0") if f]
    assert len(files) <= 400
    assert sum(f.stat().st_size for f in files if f.is_file()) <= 5 * 2**20
    assert sum("benchmarks/results/" in str(f) for f in files) <= 60
    assert sum(f.parent == BENCH and f.suffix == ".py" for f in files) <= 12


def test_a_model_route_row_reports_the_searchs_work_beside_its_seconds():
    """The speed table's split of stage 2: the ensemble's latest kept epoch, the GA's
    generations and candidates, and the rollouts' member steps a second of search time (millions)."""
    from rows import to_row

    summary = {
        "evaluation": {"deterministic": {"mean": 1.0, "episodes": 2}},
        "env_steps": 10,
        "seconds": {"stage2": 30.0, "stage2.model fit": 10.0, "stage2.search": 20.0},
        "model": {
            "epochs": [12, 40, 7],
            "search_work": {"generations": 60, "candidates": 1098, "rollout_steps": 4_000_000},
        },
    }
    row = to_row(summary, "mcc-model", "MountainCarContinuous-v0", 0)
    assert (row["model_fit_s"], row["search_s"], row["fit_epochs"]) == (10.0, 20.0, 40)
    assert (row["generations"], row["candidates"], row["search_msteps_per_s"]) == (60, 1098, 0.2)
    no_model = to_row({**summary, "model": None}, "mcc-paper", "MountainCarContinuous-v0", 0)
    assert "search_msteps_per_s" not in no_model and "fit_epochs" not in no_model


def test_an_arm_adopting_another_arms_stage_1_runs_after_it(tmp_path, bench, monkeypatch):
    """An arm with ``stage1_of`` adopts that arm's stage 1, seed by seed: asked alone it still
    has its source run first, and its data are the source's to the byte."""
    import studies

    smoke = studies.STUDIES["smoke"]
    same = studies.variant("smoke same data", "smoke", "smoke", **studies.NO_GA)
    monkeypatch.setitem(
        studies.STUDIES, "smoke", dataclasses.replace(smoke, arms=(*smoke.arms, same))
    )
    cache = tmp_path / "cache"
    args = ["smoke", "--workers", "1", "--quiet", "--seeds", "0", "--results", str(tmp_path)]
    assert bench.main([*args, "--cache", str(cache), "--arms", "smoke same data"]) == 0
    runs = cache / "smoke" / "MountainCarContinuous-v0" / "budget"
    source, adopted = runs / "smoke" / "seed0" / "run", runs / "smoke-same-data" / "seed0" / "run"
    manifest = json.loads((adopted / "manifest.json").read_text())
    assert Path(manifest["stage1_from"]).resolve() == source.resolve()
    for name in ("stage1_dataset.safetensors", "stage1_episodes.safetensors"):
        assert (adopted / name).read_bytes() == (source / name).read_bytes()
    rows = json.loads((tmp_path / "smoke.json").read_text())["rows"]
    assert {r["arm"] for r in rows} == {"smoke same data"}  # the source ran, but was not asked
    steps = json.loads((source / "manifest.json").read_text())["env_steps"]
    assert [r["env_steps"] for r in rows if r["mode"] != "online"] == [steps]


def test_an_adopting_arm_collects_its_own_stage_1_where_its_source_does_not_run(bench):
    """``stage1_of`` binds on the envs where the source arm runs; on the others the arm is a
    collecting arm of its own (its job names no stage 1 to adopt, and it runs first)."""
    import arms
    import studies

    other = "Pendulum-v1"
    study = studies.Study(
        "adopt",
        "t",
        "a",
        (studies.MCC, other),
        (
            studies.variant("b", "a", "smoke"),
            studies.gaac("a", "smoke", (studies.MCC,)),
        ),
    )
    kwargs = {
        env: {j.key: j.kwargs for j in arms.gaac_jobs(study, env, [0], Path("cache"), only=("b",))}
        for env in study.envs
    }
    assert "stage1_from" in kwargs[studies.MCC][f"{studies.MCC}/budget/b/seed0"]
    assert "stage1_from" not in kwargs[other][f"{other}/budget/b/seed0"]
    assert arms.source_of(study, other, study.arms[0]) is None


def test_baselines_take_their_budget_from_an_adopting_reference_arms_cache(
    tmp_path, bench, monkeypatch
):
    """The reference arm (the first GAAC arm) may adopt another arm's stage 1: --arms with the
    baselines alone still finds its cached result (it was looked up as made by other args)."""
    import studies

    smoke = studies.STUDIES["smoke"]
    first = studies.variant("same data", "source", "smoke", **studies.NO_GA)
    arms = (first, studies.gaac("source", "smoke"), studies.sb3("ppo", "default"))
    study = dataclasses.replace(smoke, arms=arms, protocols=("budget",))
    monkeypatch.setitem(studies.STUDIES, "smoke", study)
    cache = tmp_path / "cache"
    args = ["smoke", "--workers", "1", "--quiet", "--seeds", "0", "--cache", str(cache)]
    assert bench.main([*args, "--results", str(tmp_path)]) == 0
    whole = json.loads((tmp_path / "smoke.json").read_text())["rows"]
    shutil.rmtree(cache / "smoke" / studies.MCC / "budget" / "ppo-default" / "seed0")
    fresh = tmp_path / "fresh"  # no stored rows: the budget can only come from the cache
    assert bench.main([*args, "--results", str(fresh), "--arms", "ppo-default"]) == 0
    again = json.loads((fresh / "smoke.json").read_text())["rows"]
    ppo = [[r["env_steps"] for r in x if r["arm"] == "ppo-default"] for x in (again, whole)]
    assert ppo[0] == ppo[1]
