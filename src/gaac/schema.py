"""The schema of a config: each numeric field's :class:`Range`, declared once on its type, and
the checks every config class runs on itself (ranges, Literal choices), with short messages.
"""

from __future__ import annotations

import functools
import reprlib
import types
import typing
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from gaac import limits
from gaac.errors import ConfigError


def check_literals(obj: object) -> None:
    """Refuse a value outside its field's Literal (or a tuple of them), naming the accepted ones."""
    for name, hint in typing.get_type_hints(type(obj)).items():
        value = getattr(obj, name)
        if (
            typing.get_origin(hint) is tuple
            and typing.get_origin(typing.get_args(hint)[0]) is Literal
        ):
            accepted, values = typing.get_args(typing.get_args(hint)[0]), value
            if not value:
                values = (None,)
        elif typing.get_origin(hint) is Literal:
            accepted, values = typing.get_args(hint), (value,)
        else:
            continue
        if any(v not in accepted for v in values):
            raise ConfigError(
                f"{type(obj).__name__}.{name}={show(value)} is invalid; accepted: "
                f"{', '.join(accepted)}"
            )


class _Repr(reprlib.Repr):
    def repr_int(self, x: int, level: int) -> str:
        if x.bit_length() > 128:  # Python refuses to write a 5,000-digit integer as text
            return f"{'-' if x < 0 else ''}<an integer of {int(x.bit_length() * 0.30103)} digits>"
        return super().repr_int(x, level)


_REPR = _Repr()
_REPR.maxstring, _REPR.maxother, _REPR.maxlong = 80, 80, 40
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = 8
_REPR.maxlevel = 3


def show(value: Any) -> str:
    """``repr(value)``, cut short: a message names a value, never prints a whole file of it."""
    return _REPR.repr(value)


@dataclass(frozen=True)
class Range:
    """The accepted values of a numeric config field, declared once on the field's type
    (``Annotated[int, Range(1, MAX_COUNT)]``): ``[low, high]``, an end open where said.  One
    check (:func:`check_ranges`) reads it wherever a config is made: flags, YAML, a resumed
    ``config.json``, Minari metadata, the Python API."""

    low: float
    high: float
    open_low: bool = False
    open_high: bool = False

    def holds(self, value: float) -> bool:
        """Whether ``value`` is in the range (NaN never is)."""
        low = value > self.low if self.open_low else value >= self.low
        high = value < self.high if self.open_high else value <= self.high
        return bool(low and high)

    def __str__(self) -> str:
        def num(x: float) -> str:
            return str(x) if isinstance(x, int) else f"{x:g}"

        left, right = "(" if self.open_low else "[", ")" if self.open_high else "]"
        return f"{left}{num(self.low)}, {num(self.high)}{right}"


Count = Annotated[int, Range(1, limits.MAX_COUNT)]
"""Episodes, rounds, epochs, population, members, batch size, ..."""
Count0 = Annotated[int, Range(0, limits.MAX_COUNT)]
"""A count where 0 means off."""
Steps = Annotated[int, Range(1, limits.MAX_STEPS)]
"""An episode length or a rollout, in environment steps."""
Steps0 = Annotated[int, Range(0, limits.MAX_STEPS)]
"""Environment steps where 0 means none."""
EnvSteps = Annotated[int, Range(1, limits.MAX_ENV_STEPS)]
"""A stage's environment steps."""
Seed = Annotated[int, Range(0, limits.MAX_SEED)]
Folds = Annotated[int, Range(2, 100)]
Rate = Annotated[float, Range(0, 10, open_low=True)]
"""A learning rate or step size."""
Positive = Annotated[float, Range(0, 1e6, open_low=True)]
NonNegative = Annotated[float, Range(0, 1e6)]
Unit = Annotated[float, Range(0, 1)]
OpenUnit = Annotated[float, Range(0, 1, open_low=True)]
Factor = Annotated[float, Range(0, 1, open_high=True)]
"""s of a factor's box [1 - s, 1 + s]; 0: off."""
Sizes = Annotated[tuple[int, ...], Range(1, limits.MAX_WIDTH)]
"""Hidden layer sizes: 1 to MAX_LAYERS layers, each width in the range."""


@functools.cache
def field_ranges(cls: type) -> dict[str, tuple[type, Range, bool]]:
    """``name -> (int, float or tuple; its Range; whether None is accepted)`` of every numeric
    field of the config class ``cls`` (a numeric field without a Range is a bug: the schema
    test walks them all)."""
    out = {}
    for name, hint in typing.get_type_hints(cls, include_extras=True).items():
        optional = typing.get_origin(hint) in (typing.Union, types.UnionType)
        if optional:
            hint = next(a for a in typing.get_args(hint) if a is not type(None))
        if typing.get_origin(hint) is Annotated:
            base, *meta = typing.get_args(hint)
            rng = next((m for m in meta if isinstance(m, Range)), None)
            if rng is not None:
                kind = tuple if typing.get_origin(base) is tuple else base
                out[name] = (kind, rng, optional)
    return out


def check_ranges(obj: object) -> None:
    """Refuse a numeric field of ``obj`` outside its declared :class:`Range`, naming it."""
    cls = type(obj).__name__
    for name, (kind, rng, optional) in field_ranges(type(obj)).items():
        value = getattr(obj, name)
        where = f"{cls}.{name}={show(value)} is invalid"
        if value is None and optional:
            continue
        if kind is tuple:
            ok = isinstance(value, tuple) and 1 <= len(value) <= limits.MAX_LAYERS
            if not ok or any(isinstance(v, bool) or not isinstance(v, int) for v in value):
                raise ConfigError(
                    f"{where}: expected 1 to {limits.MAX_LAYERS} layer sizes, each an integer "
                    f"in {rng}"
                )
            if not all(rng.holds(v) for v in value):
                raise ConfigError(f"{where}: every layer size must be in {rng}")
            continue
        number = (int,) if kind is int else (int, float)
        if isinstance(value, bool) or not isinstance(value, number):
            expected = "an integer" if kind is int else "a number"
            raise ConfigError(f"{where}: expected {expected} in {rng}")
        if not rng.holds(value):
            raise ConfigError(f"{where}: it must be in {rng}")
