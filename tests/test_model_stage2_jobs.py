"""The paired grid of benchmarks/model_stage2.py: a variant that collects its own way runs on
a stage 1 of its own, shared by its no-GA pair, and a variant that does not keeps the jobs
(and so the cached results) it always had."""

import importlib.util
import json
import re
from pathlib import Path

import pytest

from gaac.experiments.jobs import gaac_config
from gaac.sources import check_same_stage1

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "model_stage2.py"


def _script(name: str = SCRIPT.name):
    """A script of benchmarks/ as a module (they are run as files, not imported as a package)."""
    spec = importlib.util.spec_from_file_location(Path(name).stem, SCRIPT.with_name(name))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _by_name(jobs):
    return {j.key: j for j in jobs}


def test_a_collecting_variant_runs_on_its_own_stage1_and_is_paired_on_it(tmp_path):
    bench = _script()
    base, selected, model = bench.jobs("mcc", [100], ["succ", "s30"], 100, tmp_path)
    base, selected, model = _by_name(base), _by_name(selected), _by_name(model)
    assert set(base) == {"mcc/base/seed100", "mcc/stage1-s30/seed100"}
    assert set(selected) == {"mcc/base-succ/seed100", "mcc/base-s30/seed100"}
    own = tmp_path / "mcc/stage1-s30/seed100/run"
    assert model["mcc/s30/seed100"].kwargs["stage1_from"] == str(own)
    assert selected["mcc/base-s30/seed100"].kwargs["stage1_from"] == str(own)
    assert model["mcc/s30/seed100"].kwargs["start_from"] == str(
        tmp_path / "mcc/base-s30/seed100/run"
    )
    # every job on that stage 1 would have collected the same (the run refuses it otherwise)
    source = base["mcc/stage1-s30/seed100"].kwargs
    source_cfg = gaac_config(source["preset"], source["env_id"], 100, source.get("overrides"))
    assert (source_cfg.collect.rounds, source_cfg.collect.episodes_per_round) == (30, 1)
    for job in (selected["mcc/base-s30/seed100"], model["mcc/s30/seed100"]):
        k = job.kwargs
        check_same_stage1(
            source_cfg, gaac_config(k["preset"], k["env_id"], 100, k["overrides"]), own
        )


def test_variants_that_collect_as_the_preset_keep_their_jobs(tmp_path):
    bench = _script()
    base, selected, model = bench.jobs("mcc", [3], ["succ", "scale"], 100, tmp_path)
    assert [j.key for j in base] == ["mcc/base/seed3"]
    assert "overrides" not in base[0].kwargs  # the stored base jobs' identity
    assert selected[0].kwargs["overrides"] == {"select": {"mode": "top-k-successful"}}
    assert selected[0].kwargs["stage1_from"] == str(tmp_path / "mcc/base/seed3/run")
    scale = _by_name(model)["mcc/scale/seed3"].kwargs
    assert "start_from" not in scale and scale["stage1_from"] == str(
        tmp_path / "mcc/base/seed3/run"
    )


def _store(tree: Path, v: str, s: int, mean: float, epochs: list[int], successes: int = 5):
    d = tree / "mcc" / v / f"seed{s}"
    d.mkdir(parents=True)
    r = {
        "evaluation": {"deterministic": {"mean": mean, "failures": 0}},
        "model": {"epochs": epochs},
        "successful_best_episodes": successes,
    }
    (d / "result.json").write_text(json.dumps(r))


def test_a_stored_run_stands_for_mcc_model_only_where_it_equals_it(tmp_path):
    versus = _script("model_stage2_versus.py")
    _store(tmp_path, "s30", 1, 98.0, [300] * 5)
    _store(tmp_path, "s30", 2, 98.0, [300] * 5)
    _store(tmp_path, "s30", 3, 98.0, [300] * 5)
    _store(tmp_path, "s30", 4, 98.0, [300] * 5)
    _store(tmp_path, "scale-rho012", 1, 97.0, [300] * 5)  # stands in
    _store(tmp_path, "scale-rho012", 2, 97.0, [300] * 5, successes=3)  # other D_1
    _store(tmp_path, "succ", 3, 97.0, [9, 9, 9, 300, 300])  # 'auto' would have refitted
    _store(tmp_path, "auto-loss", 4, 96.0, [9, 9, 9, 300, 300])  # its own run wins
    _store(tmp_path, "succ", 4, 97.0, [300] * 5)
    text, summary = versus.table(tmp_path, "s30", "auto-loss", [1, 2, 3, 4], "cmd")
    assert [(r["seed"], r["b_run"]) for r in summary["rows"]] == [
        (1, "scale-rho012"),
        (4, "auto-loss"),
    ]
    assert summary["b_mean"] == 96.5 and "| 4 | 98.00 (0) | 96.00 (0) | auto-loss | +2.00 |" in text


def test_the_stratified_expectation_weights_each_stratum_by_its_share(tmp_path):
    """Protects the adoption rule of s30 (docs/experiments.md): each stratum's mean counts by
    its share of all seeds, not by how many of its seeds were run."""
    versus = _script("model_stage2_versus.py")
    for s, a, b in [(1, 98.0, 0.0), (2, 97.0, 97.5), (3, 97.0, 98.5)]:
        _store(tmp_path, "s30", s, a, [300] * 5)
        _store(tmp_path, "auto-loss", s, b, [300] * 5)
    text, summary = versus.table(tmp_path, "s30", "auto-loss", [1, 2, 3], "cmd", {1}, 0.1)
    st = summary["stratified"]
    assert st["weak"]["seeds"] == [1] and st["ordinary"]["seeds"] == [2, 3]
    assert abs(st["expected_a"] - (0.1 * 98.0 + 0.9 * 97.0)) < 1e-9
    assert abs(st["expected_b"] - (0.1 * 0.0 + 0.9 * 98.0)) < 1e-9
    assert "| **expected a seed** | | **97.10** | **88.20** |" in text
    assert versus.share("13/400") == 13 / 400
    for bad in ("1/0", "x", "1.5"):
        with pytest.raises(ValueError, match=re.escape(repr(bad))):
            versus.share(bad)
    with pytest.raises(ValueError, match="both strata"):  # a stratum with no seed
        versus.table(tmp_path, "s30", "auto-loss", [2, 3], "cmd", {1}, 0.1)


def test_the_guard_script_reads_a_refused_run_as_its_no_ga_job(tmp_path, monkeypatch):
    """benchmarks/model_guard.py: a stored model run is judged against its no-GA job (the
    search's start, checked by its score), and where a guard fires the guarded result is
    the no-GA job's evaluation, elsewhere the run's own."""
    from gaac import apply_overrides, make_preset, run

    guard = _script("model_guard.py")
    model = {"route": "policy", "max_epochs": 4, "starts": 4, "validation_starts": 4}
    model["ga"] = {"population": 6, "parents": 4, "generations": 2}
    smoke = make_preset("smoke")
    arms = {
        "s30": apply_overrides(smoke, {"seed": 1, "model": model}),
        "base-s30": apply_overrides(smoke, {"seed": 1, "ga": {"enabled": False}}),
    }
    for v, cfg in arms.items():
        d = tmp_path / "mcc" / v / "seed1"
        res = run(cfg, out_dir=d / "run", progress=False)
        (d / "result.json").write_text(json.dumps({"result": res.summary()}))
    row = guard.judge(tmp_path, "s30", 1, 5)
    summaries = {
        v: json.loads((tmp_path / "mcc" / v / "seed1/result.json").read_text())["result"]
        for v in arms
    }
    ga, no_ga = (summaries[v]["evaluation"]["deterministic"]["mean"] for v in arms)
    assert row["kept"], "the tiny search must keep something for this test to say anything"
    assert (row["ga"], row["no_ga"]) == (ga, no_ga)
    assert row["guarded"] == (no_ga if row["fires"] else ga)
    assert row["fires"] == (row["kept"] and row["return"][1] < row["return"][0])
    with_wins = guard.judge(tmp_path, "s30", 1, 0)  # a guard needing no success never applies
    assert not with_wins["success_fires"] and with_wins["success_guarded"] == ga
    monkeypatch.setattr(guard, "success_guard", lambda sc, f, wins, need: {"deployed": False})
    forced = guard.judge(tmp_path, "s30", 1, 5)
    assert forced["success_fires"] == forced["kept"]
    assert forced["success_guarded"] == (no_ga if forced["kept"] else ga)
    text = guard.table([row], "cmd", 5)
    assert "Return guard: fires on" in text and "Success guard (5 successes)" in text


def test_the_guard_script_judges_a_run_from_what_its_job_recorded(tmp_path):
    """Without run folders, benchmarks/model_guard.py reads the returns alone a model job
    recorded (probe.returns_alone); the return guard where the start succeeds fires only where
    the start's return alone is at least 0 (a start that fails in the model measures only
    energy), and a success guard the run itself applied is read from its metrics."""
    guard = _script("model_guard.py")

    def store(v, seed, mean, failed=0, **extra):
        d = tmp_path / "mcc" / v / f"seed{seed}"
        d.mkdir(parents=True)
        res = {"evaluation": {"deterministic": {"mean": mean, "failures": failed}}, **extra}
        (d / "result.json").write_text(json.dumps(res))

    def model(kept=True, **more):
        return {"iterations": [{"kept": kept}], **more}

    cases = {  # seed: (returns alone start -> deployed, kept, the run's own success verdict)
        1: ([96.62, 96.35], True, None),  # the start succeeds and the GA's return is lower
        2: ([-2.65, -10.63], True, None),  # the start fails in the model: only energy
        3: ([95.0, 96.0], True, None),  # the GA's return is higher
        4: ([96.62, 96.35], False, None),  # nothing kept: the start is deployed anyway
        5: ([-55.8, -55.8], True, {"successes": 5, "final": -3.7, "deployed": False}),
    }
    for seed, (alone, kept, recorded) in cases.items():
        metrics = model(kept, **({"success_guard": recorded} if recorded else {}))
        probe = {"predicted": [90.0, 91.0], "returns_alone": alone}
        store("success-guard", seed, 97.0, model=metrics, probe=probe, successful_best_episodes=5)
        store("base-s30", seed, 98.0, 1)
    rows = {s: guard.judge(tmp_path, "success-guard", s, 5) for s in cases}
    assert [rows[s]["fires"] for s in cases] == [True, True, False, False, False]
    assert [rows[s]["start_fires"] for s in cases] == [True, False, False, False, False]
    # 2: D_1's 5 successes and a deployed policy the model rates below 0; 5: the run's own
    assert [rows[s]["success_fires"] for s in cases] == [False, True, False, False, True]
    assert (rows[1]["start_guarded"], rows[1]["start_guarded_failed"]) == (98.0, 1)
    assert (rows[2]["start_guarded"], rows[2]["start_guarded_failed"]) == (97.0, 0)
    store("success-guard", 6, 97.0, model=model(), successful_best_episodes=5)  # no record
    store("base-s30", 6, 98.0)
    assert guard.judge(tmp_path, "success-guard", 6, 5) is None
    text = guard.table(list(rows.values()), "cmd", 5)
    assert "Return guard where the start succeeds (its return alone at least 0): fires on 1" in text
