"""The improved variant's options: each does what its docstring says, and reuse of stage 1."""

import dataclasses

import numpy as np
import pytest
import torch

from gaac import apply_overrides, make_preset, run
from gaac.config import GAConfig, SelectConfig
from gaac.dataset import Transitions
from gaac.errors import ConfigError
from gaac.io.artifacts import sha256
from gaac.stage1.beo import select_episodes
from gaac.stage2.ga import evolve, selection_probs, tempered


def episodes_dataset():
    """Three rounds x two episodes; round 1 has two successes, round 2 none."""
    rows = []
    spec = {
        (0, 0): (5, False),
        (0, 1): (3, True),
        (1, 0): (4, True),
        (1, 1): (6, True),
        (2, 0): (7, False),
        (2, 1): (2, False),
    }
    for (r, e), (n, success) in spec.items():
        for t in range(n):
            rows.append(
                (r, e, t, -1.0 + (100.0 if success and t == n - 1 else 0.0), success and t == n - 1)
            )
    n = len(rows)
    arr = np.array(rows, dtype=object)
    z = np.zeros((n, 2), np.float32)
    return Transitions(
        obs=z,
        theta=np.zeros((n, 2), np.float32),
        delta=np.zeros(n, np.float32),
        action=np.zeros((n, 1), np.float32),
        reward=arr[:, 3].astype(np.float32),
        next_obs=z,
        terminated=arr[:, 4].astype(bool),
        truncated=np.zeros(n, bool),
        round=arr[:, 0].astype(np.int64),
        episode=arr[:, 1].astype(np.int64),
        step=arr[:, 2].astype(np.int64),
    )


def test_successful_selection_keeps_only_successes_and_falls_back_to_beo():
    d = episodes_dataset()
    sel = select_episodes(d, SelectConfig(mode="successful"))
    assert list(zip(sel.rounds, sel.episodes, strict=True)) == [(0, 1), (1, 0), (1, 1)]
    assert sel.successes.all()
    failed = episodes_dataset()
    failed = dataclasses.replace(failed, terminated=np.zeros(len(failed), bool))
    fallback = select_episodes(failed, SelectConfig(mode="successful"))
    assert len(fallback.rounds) == 3  # no success anywhere: one best episode per round (BEO)
    top = select_episodes(d, SelectConfig(mode="top-k", top_k=2))
    assert (
        sorted(top.returns.tolist(), reverse=True) == top.returns[np.argsort(-top.returns)].tolist()
    )
    assert len(top.rounds) == 2 and min(top.returns) >= max(
        r for r in [s.ret for s in d.episodes()] if r not in top.returns.tolist()
    )


def test_successful_top_k_never_keeps_a_failure_beside_a_success():
    """Protects mcc-model's D_1 on seeds where fewer than k stage-1 episodes reach the goal:
    top-k then fills D_1 with failed episodes (999 steps each, most of D_1), whose distilled
    policy never reaches the goal."""
    d = episodes_dataset()  # returns: successes 97, 96, 94; failures -5, -7, -2
    mixed = select_episodes(d, SelectConfig(mode="top-k-successful", top_k=5))
    assert list(zip(mixed.rounds, mixed.episodes, strict=True)) == [(0, 1), (1, 0), (1, 1)]
    assert mixed.successes.all()
    assert len(select_episodes(d, SelectConfig(mode="top-k", top_k=5)).rounds) == 5
    # where the top k all succeeded, D_1 is top-k's, row for row
    for k in (1, 2, 3):
        a = select_episodes(d, SelectConfig(mode="top-k-successful", top_k=k))
        b = select_episodes(d, SelectConfig(mode="top-k", top_k=k))
        assert np.array_equal(a.mask, b.mask) and np.array_equal(a.returns, b.returns)
    # no success anywhere: top-k's highest returns, failures and all
    failed = dataclasses.replace(d, terminated=np.zeros(len(d), bool))
    none = select_episodes(failed, SelectConfig(mode="top-k-successful", top_k=2))
    top = select_episodes(failed, SelectConfig(mode="top-k", top_k=2))
    assert np.array_equal(none.mask, top.mask) and len(none.rounds) == 2


def test_returns_to_go_sum_the_rest_of_each_episode():
    d = episodes_dataset()
    g = d.returns_to_go(1.0)
    first = (d.round == 0) & (d.episode == 1)
    np.testing.assert_allclose(g[first], [97.0, 98.0, 99.0])  # rewards -1, -1, 99
    g9 = d.returns_to_go(0.5)
    np.testing.assert_allclose(g9[first], [-1 - 0.5 + 0.25 * 99, -1 + 0.5 * 99, 99.0])


def test_local_box_keeps_every_candidate_near_its_own_theta():
    theta = torch.rand(6, 3, generator=torch.Generator().manual_seed(0)) * 4 - 2
    lo, hi = (
        torch.maximum(theta - 0.1, torch.full((3,), -2.0)),
        torch.minimum(theta + 0.1, torch.full((3,), 2.0)),
    )
    fitness = lambda s, t: -(t**2).sum(-1)  # noqa: E731
    res = evolve(
        torch.zeros(6, 1),
        theta,
        fitness,
        lo,
        hi,
        GAConfig(population=10, parents=4, generations=5, temperature=1.0),
        torch.Generator().manual_seed(1),
    )
    assert ((res.theta >= lo - 1e-6) & (res.theta <= hi + 1e-6)).all()
    assert (res.theta - theta).abs().max() <= 0.1 + 1e-6


def test_temperature_makes_selection_independent_of_fitness_units():
    f = torch.tensor([[0.0, 0.001, 0.002, 0.003]])
    assert torch.allclose(
        selection_probs(tempered(f, 1.0)), selection_probs(tempered(f * 1e4, 1.0))
    )
    assert selection_probs(tempered(f, 0.1))[0, -1] > selection_probs(tempered(f, 1.0))[0, -1]


def test_bad_option_values_are_refused():
    with pytest.raises(ConfigError, match="SelectConfig.mode='best'"):
        SelectConfig(mode="best")
    with pytest.raises(ConfigError, match="temperature=0"):
        GAConfig(temperature=0)
    with pytest.raises(ConfigError, match="GAConfig.local_radius=0.0"):
        GAConfig(local_radius=0.0)
    with pytest.raises(
        ConfigError, match="fitness.target='success' is invalid: accepted 'td', 'return'"
    ):
        apply_overrides(make_preset("smoke"), {"fitness": {"target": "success"}})
    with pytest.raises(
        ConfigError, match="ga.box='support' is invalid: accepted 'global', 'local'"
    ):
        apply_overrides(make_preset("smoke"), {"ga": {"box": "support"}})


def test_variant_reuses_stage1_and_no_ga_keeps_w1(tmp_path):
    base = tmp_path / "base"
    first = run(make_preset("smoke"), out_dir=base, progress=False)
    cfg = apply_overrides(
        make_preset("smoke"),
        {
            "select": {"mode": "successful"},
            "ga": {"enabled": False},
            "fitness": {"target": "return", "data": "all", "standardise_target": True},
            "evaluation": {"modes": ["stochastic", "shrunk", "deterministic"]},
        },
    )
    other = tmp_path / "v"
    res = run(cfg, out_dir=other, progress=False, stage1_from=base)
    assert sha256(other / "stage1_dataset.safetensors") == sha256(
        base / "stage1_dataset.safetensors"
    )
    assert res.stage1.env_steps == first.stage1.env_steps
    d1 = res.stage1.data.select(res.beo.mask)
    np.testing.assert_array_equal(res.stage2.w2.theta, d1.theta)  # GA off: W_2 = W_1
    assert set(res.evaluation) == {"stochastic", "shrunk", "deterministic"}
    assert res.evaluation["shrunk"].mode == "shrunk"
    changed = dataclasses.replace(make_preset("smoke"), seed=9)
    with pytest.raises(ConfigError, match="cannot be reused: seed is 0 there, 9 here"):
        run(changed, out_dir=tmp_path / "w", progress=False, stage1_from=base)
    assert not (tmp_path / "w").exists()  # refused before anything was written
    other = apply_overrides(make_preset("smoke"), {"collect": {"actor_lr": 0.5, "rounds": 3}})
    with pytest.raises(
        ConfigError, match=r"collect.rounds is 2 there, 3 here; collect.actor_lr"
    ) as e:
        run(other, out_dir=tmp_path / "w", progress=False, stage1_from=base)
    assert "critic_hidden" not in str(e.value)  # only the fields that differ are named
    kwargs = dataclasses.replace(make_preset("smoke"), env_kwargs='{"goal_velocity": 0.1}')
    with pytest.raises(ConfigError, match="cannot be reused: env_kwargs is '{}' there"):
        run(kwargs, out_dir=tmp_path / "w", progress=False, stage1_from=base)
    with pytest.raises(ConfigError, match="from one source"):
        run(make_preset("smoke"), progress=False, stage1_from=base, from_minari="gaac/x-v0")
    assert not (tmp_path / "w").exists()


def test_a_run_failing_after_stage_1_names_the_folder_that_keeps_it_and_the_flag_reuses_it(
    tmp_path, capsys
):
    from gaac.cli import main

    # one 200-step Pendulum episode in 250 steps: the model's fit needs two, after stage 1
    first, second = tmp_path / "first", tmp_path / "second"
    flags = ["--env", "Pendulum-v1", "--collect.steps", "250", "--evaluation.episodes", "2"]
    assert main(["run", *flags, "--out", str(first), "--quiet"]) == 2
    said = capsys.readouterr().out
    lines = [ln for ln in said.splitlines() if ln.strip()]
    assert lines[-2].startswith("error: stage 2's dynamics model needs at least two episodes")
    assert lines[-1].startswith(f"stage 1 is kept in {first}: 'gaac run --stage1-from {first}'")
    again = [*flags, "--stage1-from", str(first), "--model.route", "off", "--out", str(second)]
    other = [*flags[:3], "300", *flags[4:], "--stage1-from", str(first)]
    assert main(["run", *other, "--dry-run"]) == 2  # checked as the run would, before it
    assert "collect.steps is 250 there, 300 here" in " ".join(capsys.readouterr().out.split())
    assert main(["run", *again, "--dry-run"]) == 0
    assert f"# stage 1 from {first}: no env step collected" in capsys.readouterr().out
    assert main(["run", *again, "--quiet"]) == 0
    assert sha256(second / "stage1_dataset.safetensors") == sha256(
        first / "stage1_dataset.safetensors"
    )
