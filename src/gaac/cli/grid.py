"""The grid commands of ``gaac``: benchmark, ablate, sweep-eta and report (see :mod:`gaac.cli`).

Each builds its jobs for :func:`gaac.experiments.grid.run_grid` (local worker processes or Ray),
whose cached results make every grid resumable, and prints the tables it writes.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro
from rich.console import Console

from gaac.cli.parse import parse
from gaac.config import DEFAULT_ENV, GAConfig
from gaac.envs import check_env_id
from gaac.errors import ArtifactError, ConfigError
from gaac.experiments.ablate import run_ablation, run_sweep
from gaac.experiments.collector_study import collector_jobs, collector_table
from gaac.experiments.compare import comparison_table, learning_curves_figure, run_benchmark
from gaac.experiments.grid import Backend, GridOptions, parse_seeds
from gaac.experiments.report import build_report
from gaac.experiments.run_report import build_run_report, is_run_folder
from gaac.io.artifacts import FORCE_OUTPUTS, finite_json, write_output_text
from gaac.limits import MAX_COUNT, MAX_SEED, array_bound, read_bounded
from gaac.presets import make_preset, paper_preset_for_env


@dataclass(frozen=True)
class GridArgs:
    """Options every experiment grid takes."""

    env: str = DEFAULT_ENV
    """Gymnasium environment id."""
    preset: str | None = None
    """GAAC preset (faithful or improved); default: the env's paper preset, else auto."""
    seeds: str = "0-4"
    """Seeds: a range '0-4' or a list '0,2,5'."""
    out: Path = Path("runs/experiments")
    """Folder of the job results (a rerun skips finished jobs) and the report."""
    eval_episodes: int = 80
    """Fresh evaluation episodes per acting mode."""
    workers: int | None = None
    """Parallel worker processes (default: one per core)."""
    backend: Backend = "local"
    """Where jobs run: local worker processes or a Ray cluster."""
    address: str | None = None
    """Ray cluster address (with --backend ray); default: start a local Ray instance."""
    quiet: bool = False
    """No progress bars."""
    force: bool = False
    """Replace output files in --out (tables, reports, figures) that gaac did not write there."""


@dataclass(frozen=True)
class BenchmarkArgs(GridArgs):
    """GAAC against SB3 SAC, TD3, PPO and sb3-contrib TRPO (and CrossQ, TQC, ARS) at equal env budgets (paper Table II)."""

    algos: str = "gaac,sac,td3,ppo,trpo"
    """Comma-separated algorithms: gaac, sac, td3, ppo, trpo, crossq, tqc, ars (sb3-contrib's ARS, a linear policy)."""
    protocol: str = "budget,paper"
    """Comma-separated protocols: 'budget' (train GAAC's steps, freeze, evaluate) and/or 'paper' (100-episode learning curve)."""
    hp: str = "default,zoo"
    """Comma-separated baseline hyper-parameter sets: 'default' (library), 'zoo' (tuned; MountainCar and Swimmer, not CrossQ or TQC), 'zoo-norm99' (the zoo's, VecNormalize's reward statistics at its default gamma 0.99; run only where the zoo normalises) and/or 'default-256' (an off-policy learner's defaults with 256x256 critics)."""
    eval_episodes: int = 100
    """Fresh evaluation episodes per acting mode (budget protocol)."""
    total_episodes: int = 100
    """Length of the paper protocol's learning curve, in episodes."""
    out: Path = Path("runs/benchmark")
    """Folder of the job results (cached: a rerun reuses finished jobs) and the tables."""
    collectors: str = ""
    """Also SB3 algorithms as stage-1 collectors (ppo, trpo, sac, td3, crossq, tqc), per --hp: their own policy vs stage 3 on their data without / with the GA -> collectors.md."""


@dataclass(frozen=True)
class AblateArgs(GridArgs):
    """The paper's ablations: AC, AC+GA, AC+BEO and GAAC (AC+BEO shares GAAC's stage-1 data)."""

    total_episodes: int = 100
    """The conventional AC's episodes after the budget, up to this one, are its evaluation (paper: 100)."""
    curve_episodes: int = 200
    """The conventional AC's continuous run goes on to this many episodes for its learning curve (paper Fig. 5: 200; 0: stop at --total-episodes)."""


@dataclass(frozen=True)
class SweepArgs(GridArgs):
    """The eta sweep (paper Fig. 9): one stage-1 dataset per repeat, stages 2-3 rerun per eta."""

    etas: str = "0.05,0.1,0.15,0.25,0.5,1.0"
    """Comma-separated GA fractions eta in (0, 1]."""
    repeats: int | None = None
    """Repeats per eta: seeds 0..repeats-1 (default: the seeds of --seeds)."""


@dataclass(frozen=True)
class ReportArgs:
    """Build the report of a run folder (its self-contained report.html: every stage's curve, the evaluation, the key numbers), or turn a folder of grid results into report.md and a self-contained report.html."""

    folder: Annotated[Path, tyro.conf.Positional]
    """A run folder of 'gaac run' (it holds manifest.json and summary.json: its report.html is rebuilt), or a folder holding result.json files (from ablate, sweep-eta, benchmark)."""
    out: Path | None = None
    """Folder to write the report into (default: the folder itself)."""
    note: str = ""
    """A paragraph under the report's title (e.g. the command that produced the results)."""
    force: bool = False
    """Replace output files (report, figures) that gaac did not write there."""


MAX_GRID_SEEDS = 10_000
"""Most seeds of one grid."""


def _in_range(flag: str, value: int, low: int, high: int) -> None:
    if not low <= value <= high:
        raise ConfigError(f"{flag} {value!r} is invalid: it must be in [{low}, {high}]")


def _seeds(text: str, flag: str = "--seeds") -> list[int]:
    """parse_seeds, after checking that the list is not absurdly long or large (a range
    '0-99999999999' would otherwise be built in memory)."""
    if len(text) > 10_000:
        raise ConfigError(f"{flag} is {len(text)} characters long; give at most 10000")
    total = 0
    for a, b in re.findall(r"([0-9]+)(?:-([0-9]+))?", text):
        low, high = int(a), int(b or a)
        if high > MAX_SEED:
            raise ConfigError(f"{flag} {text!r} is invalid: a seed is at most {MAX_SEED}")
        total += max(high - low + 1, 1)
    if total > MAX_GRID_SEEDS:
        raise ConfigError(
            f"{flag} {text!r} names {total} seeds; a grid takes at most {MAX_GRID_SEEDS}"
        )
    return parse_seeds(text, flag)


def _grid_common(args: GridArgs) -> str:
    preset = args.preset or paper_preset_for_env(args.env)
    make_preset(preset, args.env)
    check_env_id(args.env)
    _seeds(args.seeds)
    _in_range("--eval-episodes", args.eval_episodes, 1, MAX_COUNT)
    for name in ("total_episodes", "curve_episodes"):
        if hasattr(args, name):
            _in_range(f"--{name.replace('_', '-')}", getattr(args, name), 0, MAX_COUNT)
    _grid(args)  # --workers, --backend
    return preset


def _grid_folder(out: Path) -> None:
    """A grid's --out: a folder (its cached results are reused), or one that can be made."""
    try:
        if str(out) in ("", "."):
            raise ConfigError(f"--out {str(out)!r} is the current folder; name a folder")
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {str(out)!r} exists and is not a folder")
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ArtifactError(f"--out {str(out)!r} cannot be created: {exc.strerror or exc}") from exc


def _grid(args: GridArgs) -> GridOptions:
    """The grid's options (checked); its --out is made when the grid starts."""
    return GridOptions(
        out=args.out,
        workers=args.workers,
        backend=args.backend,
        address=args.address,
        progress=not args.quiet,
    )


def cmd_ablate(argv: Sequence[str], console: Console) -> int:
    args = parse(AblateArgs, argv, prog="gaac ablate", description=AblateArgs.__doc__)
    FORCE_OUTPUTS.set(args.force)
    preset = _grid_common(args)
    budget = make_preset(preset, args.env).collect.episodes
    if args.total_episodes <= budget:
        raise ConfigError(
            f"--total-episodes={args.total_episodes} is invalid: it must exceed {preset}'s "
            f"budget of {budget} episodes (the AC's episodes after the budget are its evaluation)"
        )
    if args.curve_episodes < 0:
        raise ConfigError(
            f"--curve-episodes={args.curve_episodes} is invalid: accepted 0 (no extension) or more"
        )
    _grid_folder(args.out)
    run_ablation(
        _grid(args),
        args.env,
        preset,
        seeds=_seeds(args.seeds),
        eval_episodes=args.eval_episodes,
        total_episodes=args.total_episodes,
        curve_episodes=args.curve_episodes or None,
    )
    return _print_report(build_report(args.out), console)


def cmd_sweep(argv: Sequence[str], console: Console) -> int:
    args = parse(SweepArgs, argv, prog="gaac sweep-eta", description=SweepArgs.__doc__)
    FORCE_OUTPUTS.set(args.force)
    preset = _grid_common(args)
    try:
        etas = [float(e) for e in args.etas.split(",") if e.strip()]
    except ValueError as exc:
        raise ConfigError(f"--etas {args.etas!r} is invalid: give numbers in (0, 1]") from exc
    if not etas or len(etas) > 1000:
        raise ConfigError(f"--etas {args.etas!r} is invalid: give 1 to 1000 numbers in (0, 1]")
    for eta in etas:
        GAConfig(eta=eta)  # the same check as a config value
    if args.repeats is not None:
        _in_range("--repeats", args.repeats, 1, MAX_GRID_SEEDS)
    _grid_folder(args.out)
    run_sweep(
        _grid(args),
        args.env,
        preset,
        etas=etas,
        seeds=list(range(args.repeats)) if args.repeats else _seeds(args.seeds),
        eval_episodes=args.eval_episodes,
    )
    return _print_report(build_report(args.out), console)


def _print_report(paths: tuple[Path, Path], console: Console) -> int:
    md, page = paths
    text = read_bounded(md, array_bound(), "report", ArtifactError).decode(errors="replace")
    console.print(text, markup=False, soft_wrap=True)
    console.print(f"report: {md} and {page}")
    return 0


def cmd_report(argv: Sequence[str], console: Console) -> int:
    args = parse(ReportArgs, argv, prog="gaac report", description=ReportArgs.__doc__)
    FORCE_OUTPUTS.set(args.force)
    if is_run_folder(args.folder):
        page = build_run_report(args.folder, args.out, args.note)
        console.print(f"report: {page}", soft_wrap=True, highlight=False)
        return 0
    if (args.folder / "manifest.json").is_file():
        raise ArtifactError(
            f"run folder {str(args.folder)!r} is not finished (no summary.json); continue it "
            f"with 'gaac run --resume {args.folder}', then 'gaac report {args.folder}'"
        )
    md, page = build_report(args.folder, args.out, args.note)
    console.print(f"report: {md} and {page}")
    return 0


def cmd_benchmark(argv: Sequence[str], console: Console) -> int:
    args = parse(BenchmarkArgs, argv, prog="gaac benchmark", description=BenchmarkArgs.__doc__)
    FORCE_OUTPUTS.set(args.force)
    preset = _grid_common(args)
    split = lambda text: [x.strip() for x in text.split(",") if x.strip()]  # noqa: E731
    grid = _grid(args)
    collector_list = split(args.collectors)
    if collector_list:  # every job checked before any runs: a bad name is refused first
        collector_jobs(args.env, preset, collector_list, split(args.hp), _seeds(args.seeds), 1)
    _grid_folder(args.out)
    results = run_benchmark(
        grid,
        args.env,
        preset,
        algos=split(args.algos),
        seeds=_seeds(args.seeds),
        protocols=split(args.protocol),
        hps=split(args.hp),
        eval_episodes=args.eval_episodes,
        total_episodes=args.total_episodes,
    )
    command = "gaac benchmark " + " ".join(argv)
    if split(args.collectors):
        jobs = collector_jobs(
            args.env,
            preset,
            split(args.collectors),
            split(args.hp),
            _seeds(args.seeds),
            args.eval_episodes,
        )
        done = grid.run(jobs)
        write_output_text(args.out / "collectors.md", collector_table(done, command) + "\n")
        console.print(f"collectors: {args.out / 'collectors.md'}")
    table = comparison_table(results, command)
    write_output_text(args.out / "table.md", table + "\n")
    write_output_text(args.out / "results.json", json.dumps(finite_json(results), indent=2) + "\n")
    figures = learning_curves_figure(results, args.out / "learning-curves")
    console.print(table, soft_wrap=True, markup=False)
    console.print(f"tables: {args.out / 'table.md'}; figures: {', '.join(map(str, figures))}")
    return 0
