"""Ranges from the schema: every numeric config field declares its range once, on its type
(``gaac.schema.Range``), and one check refuses a value outside it, naming the field -- by
every way a config is made: the Python API's constructors and ``apply_overrides`` (the path
of YAML files, a resumed ``config.json`` and Minari metadata).  A new numeric field without
a range fails here.
"""

from __future__ import annotations

import dataclasses
import math
import typing

import pytest

from gaac.config import RunConfig, apply_overrides
from gaac.errors import ConfigError
from gaac.schema import field_ranges

HOSTILE = [math.nan, math.inf, -math.inf, 0, -1, 10**15, 10**5000]
IDS = ["nan", "inf", "-inf", "0", "-1", "1e15", "5000-digits"]


def config_classes(cls=RunConfig, path=()):
    """(dotted path, class) of RunConfig and every config class nested in it."""
    yield path, cls
    for f in dataclasses.fields(cls):
        default = getattr(cls(), f.name)
        if dataclasses.is_dataclass(default):
            yield from config_classes(type(default), (*path, f.name))


def numeric(hint) -> bool:
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, __import__("types").UnionType):
        return any(numeric(a) for a in args if a is not type(None))
    if typing.get_origin(hint) is typing.Annotated:
        return numeric(args[0])
    if typing.get_origin(hint) is tuple:
        return args[0] is int
    return hint in (int, float)


FIELDS = [
    (path, cls, name)
    for path, cls in config_classes()
    for name, hint in typing.get_type_hints(cls, include_extras=True).items()
    if numeric(hint)
]


def test_every_numeric_field_declares_its_range():
    missing = [f"{cls.__name__}.{name}" for _, cls, name in FIELDS if name not in field_ranges(cls)]
    assert not missing, f"numeric config fields without a Range: {missing}"
    assert len(FIELDS) >= 60


def nested(path, name, value):
    out = {name: value}
    for key in reversed(path):
        out = {key: out}
    return out


def in_range(cls, name, value) -> bool:
    kind, rng, _ = field_ranges(cls)[name]
    if isinstance(value, float) and not math.isfinite(value):
        return False
    if kind is not float and not isinstance(value, int):
        return False
    return rng.holds(value)


CASES = [(p, c, n, v) for p, c, n in FIELDS for v in HOSTILE]
CASE_IDS = [f"{c.__name__}.{n}={i}" for p, c, n in FIELDS for i in IDS]


def _expect(make, cls, name, value, where):
    kind = field_ranges(cls)[name][0]
    given = [value] if kind is tuple else value
    try:
        made = make(given)
    except ConfigError as exc:
        text = str(exc)
        assert f"{name}=" in text or f"{name}:" in text, (
            f"{where}: refusal names another field: {text}"
        )
        assert len(text) < 400 and "\n" not in text, f"{where}: not one short line: {text}"
        return
    assert in_range(cls, name, value), f"{where}={value!r} was accepted, outside its range"
    assert made is not None


@pytest.mark.parametrize(("path", "cls", "name", "value"), CASES, ids=CASE_IDS)
def test_overrides_refuse_every_value_outside_the_range_naming_the_field(path, cls, name, value):
    _expect(
        lambda v: apply_overrides(RunConfig(), nested(path, name, v)),
        cls,
        name,
        value,
        ".".join((*path, name)),
    )


@pytest.mark.parametrize(("path", "cls", "name", "value"), CASES, ids=CASE_IDS)
def test_constructors_refuse_every_value_outside_the_range_naming_the_field(path, cls, name, value):
    _expect(lambda v: cls(**{name: v}), cls, name, value, f"{cls.__name__}.{name}")


def test_a_value_inside_the_range_is_accepted():
    cfg = apply_overrides(RunConfig(), {"collect": {"ars": {"learning_rate": 10.0, "checks": 0}}})
    assert cfg.collect.ars.learning_rate == 10.0
    with pytest.raises(
        ConfigError, match=r"ARSConfig.learning_rate=10.5 is invalid: it must be in \(0, 10\]"
    ):
        apply_overrides(RunConfig(), {"collect": {"ars": {"learning_rate": 10.5}}})


# ----------------------------------------------- the estimate covers every field that sizes work

BOUNDED = {
    "SelectConfig.top_k": "selects among the episodes already collected",
    "FitnessConfig.batch_size": "a minibatch is at most the rows there are",
    "DistillConfig.batch_size": "a minibatch is at most the rows there are",
    "EnsembleConfig.batch_size": "a minibatch is at most the rows there are",
    "EnsembleConfig.patience": "early stopping within max_epochs, which is counted",
    "GAConfig.parents": "at most the population, which is counted",
    "SearchGAConfig.parents": "at most the population, which is counted",
    "GuardsConfig.success": "a count compared, nothing made",
    "ARSConfig.rollout_steps": "shorter ARS episodes within the round's env steps",
    "ARSConfig.trial_episodes": "part of the round's episodes",
    "ARSConfig.checks": "in place of the round's training episodes",
    "ARSConfig.n_top": "at most n_delta, which is counted",
    "RunConfig.seed": "a seed sizes nothing",
}
"""Integer fields that size no allocation or loop of their own, and why."""


def _base(path):
    from gaac.presets import make_preset

    if path[:2] == ("collect", "ars"):
        return make_preset("swimmer-ars")
    if path[:1] == ("model",):  # episodes longer than the real check's cap
        return make_preset("auto", "InvertedPendulum-v5")
    return make_preset("mcc-paper")


def footprint(cfg):
    from gaac.envs import env_spec
    from gaac.limits import estimate_bytes, estimate_work, planned_env_steps

    spec = env_spec(cfg)
    parts = {
        "bytes": estimate_bytes(cfg, spec),
        "rows": {k: v[0] for k, v in estimate_work(cfg, spec).items()},
        "env steps": planned_env_steps(cfg, spec),
    }
    return {f"{kind} of {k}": v for kind, d in parts.items() for k, v in d.items()}


SIZING = [(p, c, n) for p, c, n in FIELDS if field_ranges(c)[n][0] in (int, tuple)]


@pytest.mark.parametrize(
    ("path", "cls", "name"), SIZING, ids=[f"{c.__name__}.{n}" for _, c, n in SIZING]
)
def test_the_estimates_count_every_field_that_sizes_an_allocation_or_a_loop(path, cls, name):
    """Doubling the field grows the memory, work or env-step estimate that check_run bounds
    (unless BOUNDED says why it sizes nothing of its own)."""
    where = f"{cls.__name__}.{name}"
    if where in BOUNDED:
        return
    base = _base(path)
    if path == ("collect",) and name == "steps":
        from gaac.presets import make_preset

        base = make_preset("auto", "Pendulum-v1")
    here = base
    for key in path:
        here = getattr(here, key)
    value = getattr(here, name)
    if value is None or value == 0:
        base = apply_overrides(base, nested(path, name, 2))
        value = 2
    bigger = tuple(2 * v for v in value) if isinstance(value, tuple) else 2 * value
    before, after = footprint(base), footprint(apply_overrides(base, nested(path, name, bigger)))
    assert any(after[k] > before[k] for k in before), f"{where}: no estimate counts it"
