"""Config values are checked where they enter; presets match the paper's Table III."""

import pytest

from gaac.cli import resolve_run_config
from gaac.config import GAConfig, RunConfig, apply_overrides, from_dict, load_yaml, to_dict
from gaac.errors import ConfigError
from gaac.presets import make_preset, paper_preset_for_env, preset_for_env


def test_paper_presets_match_table_iii():
    mcc = make_preset("mcc-paper")
    assert (mcc.collect.rounds, mcc.collect.episodes_per_round) == (10, 3)
    assert mcc.collect.actor_hidden == (40, 40) and mcc.collect.actor_lr == 1e-5
    assert mcc.collect.critic_hidden == (400, 400) and mcc.collect.critic_lr == 5.6e-4
    assert (mcc.ga.eta, mcc.ga.population, mcc.ga.parents, mcc.ga.stop_tol) == (0.25, 50, 25, 0.1)
    sw = make_preset("swimmer-paper")
    assert sw.env_id == "Swimmer-v5" and sw.collect.episodes == 60
    assert sw.fitness.hidden == (64, 64, 64) and sw.distill.hidden == (400,) * 4
    assert (sw.ga.eta, sw.ga.stop_tol) == (0.15, 0.01)


def test_env_picks_its_paper_preset_else_auto():
    # gaac run's default: the best measured GAAC; the paper's grids' default: the paper preset
    assert preset_for_env("Swimmer-v5") == "swimmer-ars"
    assert preset_for_env("MountainCarContinuous-v0") == "mcc-model"
    assert preset_for_env("Pendulum-v1") == "auto"
    assert paper_preset_for_env("Swimmer-v5") == "swimmer-paper"
    assert paper_preset_for_env("MountainCarContinuous-v0") == "mcc-paper"
    assert paper_preset_for_env("Pendulum-v1") == "auto"


@pytest.mark.parametrize(
    "overrides, needle",
    [
        ({"ga": {"eta": 0.0}}, "GAConfig.eta=0.0"),
        ({"ga": {"eta": 1.5}}, "GAConfig.eta=1.5"),
        ({"ga": {"population": 51}}, "population=51"),
        ({"ga": {"parents": 60}}, "parents=60"),
        ({"collect": {"actor_hidden": [40, 0]}}, "actor_hidden=(40, 0)"),
        ({"collect": {"rounds": -1}}, "rounds=-1"),
        ({"ga": {"etaa": 0.1}}, "unknown config key 'ga.etaa'"),
        ({"ga": {"eta": "high"}}, "ga.eta='high'"),
        ({"evaluation": {"modes": ["greedy"]}}, "greedy"),
    ],
)
def test_bad_values_are_refused_with_their_name(overrides, needle):
    with pytest.raises(ConfigError, match=None) as err:
        apply_overrides(make_preset("mcc-paper"), overrides)
    assert needle in str(err.value)


def test_unknown_preset_suggests_the_closest():
    with pytest.raises(ConfigError, match="did you mean 'mcc-paper'"):
        make_preset("mcc-papr")


def test_config_round_trips_through_a_dict():
    cfg = make_preset("swimmer-paper")
    assert from_dict(to_dict(cfg)) == cfg


def test_yaml_overrides_then_flags_take_precedence(tmp_path):
    path = tmp_path / "o.yaml"
    path.write_text("ga: {eta: 0.15, population: 26}\ncollect:\n  rounds: 4\n")
    cfg, _ = resolve_run_config(["--config", str(path), "--ga.population", "30", "--seed", "3"])
    assert (cfg.ga.eta, cfg.ga.population, cfg.collect.rounds, cfg.seed) == (0.15, 30, 4, 3)
    assert cfg.preset == "mcc-model"  # no --preset: the best measured GAAC for the default env


def test_yaml_loader_refuses_python_objects(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("ga: !!python/object/apply:os.system ['echo pwned > %s']\n" % (tmp_path / "x"))
    with pytest.raises(ConfigError, match="not valid safe YAML"):
        load_yaml(path)
    assert not (tmp_path / "x").exists()


def test_run_config_refuses_bad_seed_and_device():
    with pytest.raises(ConfigError, match="seed=-1"):
        RunConfig(seed=-1)
    with pytest.raises(ConfigError, match="device='tpu'"):
        RunConfig(device="tpu")
    with pytest.raises(ConfigError, match="GAConfig.box='x'"):
        GAConfig(box="x")


@pytest.mark.parametrize("name", ["mcc-paper", "swimmer-paper"])
def test_faithful_presets_keep_every_improvement_off(name):
    cfg = make_preset(name)
    assert cfg.select.mode == "per-round"
    assert (cfg.fitness.target, cfg.fitness.data, cfg.fitness.standardise_target) == (
        "td",
        "selected",
        False,
    )
    assert (cfg.ga.enabled, cfg.ga.box, cfg.ga.temperature) == (True, "global", None)
    assert cfg.model.route == "off"
    assert cfg.evaluation.primary == "stochastic"


@pytest.mark.parametrize(
    "name, env",
    [
        ("mcc-plus", "MountainCarContinuous-v0"),
        ("swimmer-plus", "Swimmer-v5"),
        ("plus", "MountainCarContinuous-v0"),
    ],
)
def test_improved_presets_differ_only_by_the_improvement_options(name, env):
    plus = make_preset(name)
    assert plus.env_id == env and plus.evaluation.modes == ("stochastic", "shrunk", "deterministic")
    assert plus.evaluation.primary == ("stochastic" if name == "swimmer-plus" else "deterministic")
    paper = make_preset(
        {"mcc-plus": "mcc-paper", "swimmer-plus": "swimmer-paper", "plus": "generic"}[name], env
    )
    assert plus.fitness.hidden == paper.fitness.hidden and plus.distill == paper.distill
    assert plus.collect.rounds == paper.collect.rounds  # same episode budget
    assert plus.collect.episodes == paper.collect.episodes


def test_every_preset_says_what_it_is():
    from gaac.presets import DESCRIPTIONS, PRESETS, describe

    assert set(DESCRIPTIONS) == set(PRESETS)
    assert describe("mcc-paper").startswith("mcc-paper: faithful GAAC")
    assert "improved GAAC" in describe("mcc-model")


def test_a_preset_without_env_runs_on_its_own_environment():
    """`gaac run --preset swimmer-ars` is Swimmer (it once ran on the default MountainCar);
    --env still wins, and no preset falls back to the default env's."""
    assert resolve_run_config(["--preset", "swimmer-ars"])[0].env_id == "Swimmer-v5"
    assert resolve_run_config(["--preset", "mcc-model"])[0].env_id == "MountainCarContinuous-v0"
    cfg, _ = resolve_run_config(["--preset", "swimmer-paper", "--env", "Swimmer-v5", "--seed", "2"])
    assert (cfg.env_id, cfg.seed) == ("Swimmer-v5", 2)
    cfg, _ = resolve_run_config(["--preset", "mcc-paper", "--env", "Swimmer-v5"])
    assert cfg.env_id == "Swimmer-v5"
    cfg, _ = resolve_run_config([])
    assert (cfg.env_id, cfg.preset) == ("MountainCarContinuous-v0", "mcc-model")
    assert resolve_run_config(["--env", "Swimmer-v5"])[0].preset == "swimmer-ars"
    assert resolve_run_config(["--env", "Pendulum-v1"])[0].preset == "auto"


def test_the_model_route_is_set_by_its_nested_groups():
    """model.ensemble / model.search (its GA under model.search.ga) / model.guards, as overrides
    and as flags alike; the options of the variants that lost are refused by name."""
    over = {
        "model": {
            "route": "policy",
            "ensemble": {"members": 3},
            "search": {"kappa": 2, "ga": {"generations": 2}},
            "guards": {"success": 5},
        }
    }
    cfg = apply_overrides(make_preset("mcc-paper"), over)
    m = cfg.model
    assert (m.route, m.ensemble.members, m.search.kappa, m.search.ga.generations) == (
        "policy", 3, 2.0, 2,
    )  # fmt: skip
    assert m.guards.success == 5 and from_dict(to_dict(cfg)) == cfg
    flags = [
        "--preset", "mcc-paper",
        "--model.route", "policy", "--model.ensemble.members", "3", "--model.search.kappa", "2",
        "--model.search.ga.generations", "2", "--model.guards.success", "5",
    ]  # fmt: skip
    assert resolve_run_config(flags)[0].model == m
    for removed in (
        {"model": {"kappa": 2}},
        {"model": {"route": "state"}},
        {"fitness": {"pessimism": 1.0}},
        {"fitness": {"target": "success"}},
        {"fitness": {"target_gamma": 0.9}},
        {"ga": {"objective": "energy"}},
        {"ga": {"genes": "all"}},
        {"ga": {"mutation": "gauss"}},
        {"ga": {"box": "support"}},
        {"distill": {"squash": True}},
        {"collect": {"scaler": False}},
        {"collect": {"ars": {"policy": "mlp"}}},
    ):
        with pytest.raises(ConfigError):
            apply_overrides(make_preset("mcc-paper"), removed)


def test_the_config_stays_a_size_a_reader_can_hold():
    """At most 90 options in all and 20 in one class (issue 43's targets): a new option must
    earn its place against one that goes."""
    import dataclasses
    import typing

    def leaves(cls) -> list[str]:
        hints = typing.get_type_hints(cls)
        assert len(dataclasses.fields(cls)) <= 20, cls.__name__
        out = []
        for f in dataclasses.fields(cls):
            t = hints[f.name]
            out += [f"{f.name}.{x}" for x in leaves(t)] if dataclasses.is_dataclass(t) else [f.name]
        return out

    assert len(leaves(RunConfig)) <= 90


def test_a_run_folder_of_a_retired_option_still_loads_unless_its_result_needed_it():
    """``model.search.balance_offset`` became a constant (mcc-model's 1e-4): an older run's
    config with it loads where its value changed nothing (no balance probes, or the constant's
    value), and is refused, naming it, where the run probed at another offset."""
    from gaac.config import BALANCE_OFFSET, from_dict, to_dict

    old = to_dict(make_preset("mcc-model", "MountainCarContinuous-v0"))
    old["model"]["search"]["balance_offset"] = BALANCE_OFFSET
    assert from_dict(old) == make_preset("mcc-model", "MountainCarContinuous-v0")
    old["model"]["search"]["balance_offset"] = 1e-3
    with pytest.raises(ConfigError, match="balance_offset=0.001 is retired"):
        from_dict(old)
    old["model"]["search"]["balance_probes"] = False  # then the offset was never read
    assert from_dict(old).model.search.balance_probes is False
