"""The shared front of the scripts under ``benchmarks/``: their environments, their common flags
and the stage-1 timings two of them take.

In the package (not in ``benchmarks/``) so that the scripts, run as ``python benchmarks/X.py``,
import it without adding the repository to ``sys.path``, and so that nothing a grid worker
imports by name lives in a script.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch

from gaac.collect import Stage1Result, collect
from gaac.config import CollectConfig
from gaac.envs import EnvSpec, StateScaler
from gaac.errors import ConfigError
from gaac.experiments.grid import SEED_GRAMMAR, parse_seeds, threads

T = TypeVar("T")


@dataclass(frozen=True)
class BenchEnv:
    """One of the paper's environments as the benchmarks name it."""

    env_id: str
    paper: str
    """The faithful preset (the paper's settings)."""
    plus: str
    """The improved preset."""


ENVS: dict[str, BenchEnv] = {
    "mcc": BenchEnv("MountainCarContinuous-v0", "mcc-paper", "mcc-plus"),
    "swimmer": BenchEnv("Swimmer-v5", "swimmer-paper", "swimmer-plus"),
}
"""The short names of ``--env`` / ``--envs``."""


def env_names(text: str, flag: str = "--envs") -> list[str]:
    """'mcc,swimmer' -> ['mcc', 'swimmer']; an unknown name is refused, naming the accepted."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in ENVS]
    if bad or not names:
        raise ConfigError(
            f"{flag} {text!r} is invalid: unknown {bad}; accepted: {', '.join(ENVS)}"
            if bad
            else f"{flag} {text!r} is invalid: name at least one of {', '.join(ENVS)}"
        )
    return names


def base_parser(
    doc: str | None,
    *,
    seeds: str | None = None,
    envs: str | None = None,
    env: str | None = None,
    workers: int | None = None,
    out: Path | None = None,
) -> argparse.ArgumentParser:
    """An argument parser with the benchmarks' common flags, each only where a default is given:
    ``--seeds`` (:func:`parse_seeds`'s grammar), ``--envs`` (a list of :data:`ENVS` names),
    ``--env`` (one of them), ``--workers`` and ``--out``.  Read it with :func:`parse_args`."""
    ap = argparse.ArgumentParser(description=doc)
    if envs is not None:
        ap.add_argument("--envs", default=envs, help=f"comma-separated: {', '.join(ENVS)}")
    if env is not None:
        ap.add_argument("--env", default=env, choices=sorted(ENVS))
    if seeds is not None:
        ap.add_argument("--seeds", default=seeds, help=f"seeds: {SEED_GRAMMAR}")
    if workers is not None:
        ap.add_argument("--workers", type=int, default=workers, help="parallel worker processes")
    if out is not None:
        ap.add_argument("--out", type=Path, default=out, help="output folder")
    return ap


def parse_args(
    ap: argparse.ArgumentParser,
    argv: Sequence[str] | None = None,
    seed_flags: Sequence[str] = ("seeds",),
) -> argparse.Namespace:
    """``ap.parse_args``, then every seed list (``seed_flags``: their argparse names) and the
    ``--envs`` list checked up front: bad text ends the script with the grammar, before any job."""
    args = ap.parse_args(argv)
    try:
        for name in seed_flags:
            if getattr(args, name, None) is not None:
                parse_seeds(getattr(args, name), "--" + name.replace("_", "-"))
        if getattr(args, "envs", None) is not None:
            env_names(args.envs)
    except ConfigError as exc:
        ap.error(str(exc))
    return args


# ------------------------------------------------------ stage-1 timings (speed, pipeline)


def clock(fn: Callable[[], T]) -> tuple[float, T]:
    """Seconds of one call of ``fn``, and its result."""
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def thread_settings() -> list[int]:
    """Torch's default thread count and one thread (both learners are timed at each)."""
    return sorted({torch.get_num_threads(), 1}, reverse=True)


def warm_up(spec: EnvSpec, cfg_collect: CollectConfig, scaler: StateScaler, seed: int = 0) -> None:
    """One tiny batched run, so one-time start-up costs stay out of the first timing."""
    collect(
        spec,
        dataclasses.replace(cfg_collect, rounds=2, episodes_per_round=1, max_episode_steps=20),
        scaler,
        seed,
    )


def time_rounds(
    spec: EnvSpec, c: CollectConfig, scaler: StateScaler, seed: int, settings: list[int]
) -> tuple[dict[str, float], dict[str, float], Stage1Result]:
    """Seconds of the batched learner over ``c.rounds`` rounds and of the same rounds one
    after the other, per torch thread count (keys: the count as text), and the batched result.
    """
    t_b: dict[str, float] = {}
    t_s: dict[str, float] = {}
    res: Any = None
    for n in settings:
        with threads(n):
            t_b[str(n)], res = clock(lambda: collect(spec, c, scaler, seed))
            t_s[str(n)] = sum(
                clock(lambda r=r: collect(spec, c, scaler, seed, round_ids=[r]))[0]
                for r in range(c.rounds)
            )
    return t_b, t_s, res
