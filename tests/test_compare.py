"""The baseline comparison on a tiny budget: every algorithm, both protocols, cached reruns."""

import json

import numpy as np
import pytest

from gaac.cli import main
from gaac.errors import ConfigError
from gaac.stage1.sb3 import ALGOS as SB3_ALGOS
from gaac.stage1.zoo import zoo_hyperparams

ZOO_LEARNERS = [a for a in SB3_ALGOS if a not in ("crossq", "tqc")]  # the zoo has no CrossQ/TQC
ALGOS = ["gaac", *ZOO_LEARNERS]


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "b"
    argv = [
        "benchmark",
        "--preset",
        "smoke",
        "--seeds",
        "0",
        "--algos",
        ",".join(ALGOS),
        "--protocol",
        "budget,paper",
        "--hp",
        "default,zoo",
        "--eval-episodes",
        "2",
        "--total-episodes",
        "6",
        "--workers",
        "2",
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(argv) == 0
    return out, argv


def test_every_algorithm_and_protocol_has_a_cached_result(bench):
    out, _ = bench
    env = "MountainCarContinuous-v0"
    gaac = json.loads((out / env / "budget" / "gaac-smoke" / "seed0" / "result.json").read_text())
    for protocol in ("budget", "paper"):
        for algo in ALGOS[1:]:
            for hp in ("default", "zoo"):
                r = json.loads(
                    (out / env / protocol / f"{algo}-{hp}" / "seed0" / "result.json").read_text()
                )
                assert (r["algo"], r["hp"], r["protocol"]) == (algo, hp, protocol)
                if protocol == "budget":
                    assert set(r["evaluation"]) == {"stochastic", "deterministic"}
                    assert r["evaluation"]["deterministic"]["episodes"] == 2
                    if algo in ("sac", "td3") and hp == "default":  # step-wise: exactly
                        assert r["env_steps"] == gaac["env_steps"]
                    else:
                        assert r["env_steps"] >= gaac["env_steps"]
                else:
                    assert len(r["curve"]) == 6
                    assert r["evaluation"]["online"]["episodes"] == 6 - gaac["budget_episodes"]


def test_table_and_figure_are_written(bench):
    out, _ = bench
    table = (out / "table.md").read_text()
    assert "## MountainCarContinuous-v0, budget protocol" in table
    assert "## MountainCarContinuous-v0, paper protocol" in table
    for algo in ALGOS:
        assert f"| {algo} |" in table
    assert "IQM" in table and "P(GAAC > it)" in table and "Produced by: `gaac benchmark" in table
    assert (out / "learning-curves-MountainCarContinuous-v0.png").stat().st_size > 1000
    assert (out / "learning-curves-MountainCarContinuous-v0.svg").exists()


def test_table_says_td3_acts_deterministically(bench):
    """The table's note on TD3 holds: SB3's TD3 gives the same returns in both acting modes."""
    out, _ = bench
    paths = list(out.rglob("budget/td3-*/seed*/result.json"))
    assert paths
    for path in paths:
        ev = json.loads(path.read_text())["evaluation"]
        assert ev["stochastic"]["mean"] == ev["deterministic"]["mean"], path
    assert "TD3's policy is deterministic" in (out / "table.md").read_text()


def test_second_run_reuses_the_cache(bench):
    """A rerun trains nothing and rewrites the table and figures byte for byte (committed
    figures do not churn: no date in the SVG, fixed element ids)."""
    out, argv = bench
    results = sorted(out.rglob("result.json"))
    stamps = {p: p.stat().st_mtime_ns for p in results}
    outputs = [out / "table.md", *sorted(out.glob("learning-curves-*"))]
    before = {p: p.read_bytes() for p in outputs}
    assert main(argv) == 0
    assert {p: p.stat().st_mtime_ns for p in sorted(out.rglob("result.json"))} == stamps
    assert {p: p.read_bytes() for p in outputs} == before


def test_zoo_table_covers_both_envs_and_refuses_others():
    assert zoo_hyperparams("Swimmer-v5", "trpo")["gamma"] == 0.9999
    assert zoo_hyperparams("MountainCarContinuous-v0", "sac")["use_sde"] is True
    with pytest.raises(ConfigError, match="no zoo hyper-parameters"):
        zoo_hyperparams("Pendulum-v1", "sac")


def test_bad_benchmark_values_are_refused(capsys, tmp_path):
    assert main(["benchmark", "--algos", "gaac,dqn", "--out", str(tmp_path)]) == 2
    assert "unknown algorithms ['dqn']" in capsys.readouterr().out.replace("\n", "")
    assert main(["benchmark", "--seeds", "a-b", "--out", str(tmp_path)]) == 2
    # a learner the zoo has no values for, or 256x256 critics for one without: before any run
    assert main(["benchmark", "--algos", "gaac,crossq", "--out", str(tmp_path)]) == 2
    assert "no zoo hyper-parameters for 'crossq'" in capsys.readouterr().out.replace("\n", "")
    assert main(["benchmark", "--algos", "ppo", "--hp", "default-256", "--out", str(tmp_path)]) == 2
    assert "'default-256' is for the off-policy learners" in capsys.readouterr().out.replace(
        "\n", ""
    )
    assert not list(tmp_path.rglob("result.json"))


def test_paper_protocol_job_adopts_the_budget_jobs_stage1(tmp_path):
    from gaac.experiments.compare import gaac_job

    env = "MountainCarContinuous-v0"
    kw = {"preset": "smoke", "env_id": env, "seed": 0, "eval_episodes": 2, "total_episodes": 6}
    dirs = {p: tmp_path / env / p / "gaac-smoke" / "seed0" for p in ("budget", "paper")}
    gaac_job(dirs["budget"], protocol="budget", **kw)
    paper = gaac_job(dirs["paper"], protocol="paper", **kw)
    manifest = json.loads((dirs["paper"] / "run" / "manifest.json").read_text())
    assert manifest["stage1_from"] == str(dirs["budget"] / "run")  # the costly stage 1, once
    budget = json.loads((dirs["budget"] / "run" / "manifest.json").read_text())
    name = "stage1_dataset.safetensors"
    assert manifest["artifacts"][name] == budget["artifacts"][name]
    assert paper["env_steps"] == budget["env_steps"]


def test_killed_baseline_job_resumes_to_the_same_result(tmp_path, monkeypatch):
    """A SAC/TD3 grid job killed mid-run continues from its checkpoint on the rerun."""
    from gaac.experiments import baselines
    from gaac.experiments.compare import baseline_job
    from gaac.stage1 import sb3_resume

    kw = {
        "env_id": "MountainCarContinuous-v0",
        "algo": "td3",
        "hp": "zoo",
        "seed": 1,
        "protocol": "budget",
        "budget_steps": 260,
        "budget_episodes": 2,
        "eval_episodes": 2,
        "max_episode_steps": 100,
    }
    whole = baseline_job(tmp_path / "whole", **kw)
    monkeypatch.setattr(baselines, "CHECKPOINT_EVERY", 80)
    real = sb3_resume.save

    def save_then_die(path, state):
        real(path, state)
        raise KeyboardInterrupt  # the session ends right after a checkpoint

    monkeypatch.setattr(sb3_resume, "save", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        baseline_job(tmp_path / "job", **kw)
    assert (tmp_path / "job" / "checkpoint.safetensors").is_file()
    monkeypatch.setattr(sb3_resume, "save", real)
    again = baseline_job(tmp_path / "job", **kw)
    assert not (tmp_path / "job" / "checkpoint.safetensors").exists()
    for key in ("evaluation", "curve", "env_steps"):
        assert again[key] == whole[key], key


def test_paper_job_continues_its_budget_job_to_the_same_result(tmp_path):
    """SAC/TD3: the paper protocol's job goes on from the budget job's end (saving its steps)."""
    from gaac.experiments.compare import HANDOFF, baseline_job

    kw = {
        "env_id": "MountainCarContinuous-v0",
        "algo": "td3",
        "hp": "zoo",
        "seed": 2,
        "budget_steps": 150,
        "budget_episodes": 1,
        "eval_episodes": 2,
        "total_episodes": 4,
        "max_episode_steps": 100,
    }
    env = tmp_path / "chain" / "MountainCarContinuous-v0"
    baseline_job(env / "budget" / "td3-zoo" / "seed2", protocol="budget", **kw)
    assert (env / "budget" / "td3-zoo" / "seed2" / HANDOFF).is_file()
    paper = baseline_job(env / "paper" / "td3-zoo" / "seed2", protocol="paper", **kw)
    assert not (env / "budget" / "td3-zoo" / "seed2" / HANDOFF).exists()  # consumed
    alone = tmp_path / "alone" / "MountainCarContinuous-v0" / "paper" / "td3-zoo" / "seed2"
    fresh = baseline_job(alone, protocol="paper", **kw)
    for key in ("evaluation", "curve", "env_steps"):
        assert paper[key] == fresh[key], key
    assert paper["env_steps"] == 400 and len(paper["curve"]) == 4


def test_sac_td3_paper_jobs_follow_their_budget_jobs():
    """The grid order and `after` that let a paper job continue its budget job's run."""
    from gaac.experiments.compare import benchmark_jobs

    env = "MountainCarContinuous-v0"
    gaac, make = benchmark_jobs(
        env, "mcc-paper", ["gaac", "sac", "ppo"], [0, 1], ["paper", "budget"], ["zoo"], 5, 100
    )
    refs = {j.key: {"env_steps": 900, "budget_episodes": 3} for j in gaac}
    jobs = make(refs)
    assert [j.key for j in jobs] == [
        f"{env}/{p}/{a}-zoo/seed{s}"
        for a in ("sac", "ppo")
        for s in (0, 1)
        for p in ("budget", "paper")
    ]
    after = {j.key: j.after for j in jobs if j.after}
    assert after == {
        f"{env}/paper/sac-zoo/seed{s}": f"{env}/budget/sac-zoo/seed{s}" for s in (0, 1)
    }  # PPO/TRPO keep no state to continue


def test_ars_baseline_counts_its_steps_and_records_its_episodes(tmp_path):
    """ARS as a baseline (issue 17): sb3-contrib's own ARS, every candidate's episode in the
    curve, env steps = whole iterations (it finishes the one that crosses the budget), and the
    paper protocol stops once its episodes are in (ARS itself ignores a stopping callback)."""
    from gaac.experiments.compare import baseline_job

    kw = {"env_id": "Swimmer-v5", "algo": "ars", "seed": 0, "budget_episodes": 2}
    zoo = baseline_job(tmp_path / "z", hp="zoo", protocol="budget", budget_steps=3000,
                       eval_episodes=1, max_episode_steps=100, **kw)  # fmt: skip
    # zoo: one direction per iteration = 2 episodes of 100 steps; 3000 steps = 15 iterations
    assert zoo["env_steps"] == 3000 and len(zoo["curve"]) == 30
    default = baseline_job(tmp_path / "d", hp="default", protocol="budget", budget_steps=300,
                           eval_episodes=1, max_episode_steps=100, **kw)  # fmt: skip
    assert default["env_steps"] == 1600  # n_delta 8: one iteration is 16 episodes
    paper = baseline_job(tmp_path / "p", hp="zoo", protocol="paper", budget_steps=200,
                         eval_episodes=1, total_episodes=7, max_episode_steps=100, **kw)  # fmt: skip
    assert len(paper["curve"]) == 7 and paper["evaluation"]["online"]["episodes"] == 5


def test_zoo_norm99_changes_only_vecnormalize_gamma():
    """The third hyper-parameter set: the zoo's values, VecNormalize's own gamma 0.99."""
    from gaac.envs import check_env_id
    from gaac.experiments.compare import same_as_zoo
    from gaac.stage1.sb3 import build

    spec = check_env_id("Swimmer-v5", 100)
    zoo, vn = build(spec, "trpo", "zoo", 0, 2048)
    new, vn99 = build(spec, "trpo", "zoo-norm99", 0, 2048)
    assert (vn.gamma, vn99.gamma) == (0.9999, 0.99)
    assert new.gamma == zoo.gamma == 0.9999 and new.n_steps == zoo.n_steps
    assert same_as_zoo("Swimmer-v5", "sac", "zoo-norm99")  # the zoo normalises nothing there
    assert not same_as_zoo("Swimmer-v5", "ppo", "zoo-norm99")
    assert not same_as_zoo("Swimmer-v5", "sac", "zoo")
    with pytest.raises(ConfigError, match="accepted: default, zoo, zoo-norm99, default-256"):
        build(spec, "ppo", "tuned", 0, 100)


def test_short_ars_episodes_count_in_episodes_of_the_env_limit(tmp_path):
    """ARS training on episodes of T/4 steps: the protocols' budget is in T-step episodes (the
    paper protocol's online episodes follow from it), and the curve sums every 4 training
    returns into one per T env steps."""
    from safetensors.numpy import load_file

    from gaac.experiments.compare import gaac_job

    env = "MountainCarContinuous-v0"
    over = {
        "collect": {
            "collector": "ars",
            "rounds": 2,
            "episodes_per_round": 8,
            "max_episode_steps": 40,
            "ars": {"rollout_steps": 10},
        }
    }
    kw = {"preset": "smoke", "env_id": env, "seed": 0, "eval_episodes": 2, "total_episodes": 6}
    dirs = {p: tmp_path / env / p / "gaac-smoke" / "seed0" for p in ("budget", "paper")}
    budget = gaac_job(dirs["budget"], protocol="budget", overrides=over, **kw)
    assert budget["budget_episodes"] == 4  # 2 x 8 episodes of 10 steps = 4 of 40
    assert len(budget["curve"]) == 4
    episodes = load_file(str(dirs["budget"] / "run" / "stage1_episodes.safetensors"))
    np.testing.assert_array_equal(episodes["lengths"], np.full((2, 8), 10))
    rets = episodes["returns"].ravel()  # round-major, as run
    np.testing.assert_allclose(budget["curve"], rets.reshape(4, 4).sum(1), rtol=1e-6)
    paper = gaac_job(dirs["paper"], protocol="paper", overrides=over, **kw)
    assert paper["evaluation"]["online"]["episodes"] == 2  # 6 - 4 episodes of 40 steps
    bad = {"collect": {**over["collect"], "ars": {"rollout_steps": 15}}}
    with pytest.raises(ConfigError, match="rollout_steps=15 must divide"):
        gaac_job(
            tmp_path / "bad" / "budget" / "g" / "seed0", protocol="budget", overrides=bad, **kw
        )


def test_training_curve_groups_short_ars_episodes_per_time_limit_and_keeps_checks_whole():
    """The comparison's training curve counts episodes of the env's own length: four 250-step
    ARS episodes make one, a 1000-step check is one alone, padding past a round is skipped
    (swimmer-ars's checks broke a reshape into fours)."""
    from gaac.experiments.compare import _per_time_limit

    returns = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 100.0, 200.0, np.nan])
    lengths = np.array([250] * 8 + [1000, 1000, 0])
    assert _per_time_limit(returns, lengths, 1000) == [10.0, 26.0, 100.0, 200.0]
