"""Run one benchmark study, or rewrite its page from its stored rows.

    python benchmarks/run.py STUDY [--seeds 0-4] [--arms A,B] [--envs E,F] [--tables-only]

Jobs are cached under ``benchmarks/cache/STUDY/`` (git-ignored): a rerun skips finished jobs.
The rows land in ``benchmarks/results/STUDY.json`` and the page in ``STUDY.md``; with
``--arms`` or ``--envs``, only those arms (envs) run and the other rows are kept from the
stored JSON.
"""

from __future__ import annotations

import json
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from gaac.errors import ConfigError, GaacError
from gaac.experiments.grid import Backend, GridOptions
from rows import summary_notes
from studies import STUDIES
from tables import rewrite_page, write_study

HERE = Path(__file__).resolve().parent
StudyName = Literal[tuple(STUDIES)]  # type: ignore[valid-type]


@dataclass(frozen=True)
class Args:
    """Run a benchmark study (resumable) and write its rows and table."""

    study: Annotated[StudyName, tyro.conf.Positional]
    """The study: headline, ablations, eta-sweep, episode-mix, collectors, any-env, model-accuracy, speed, improved, smoke."""
    seeds: str | None = None
    """Seeds, '0-4' or '0,2,5' (default: the study's)."""
    arms: str | None = None
    """Run only these arms (comma-separated names, as in the table); the other arms' rows are kept from the stored STUDY.json, and a baseline trains on the env steps of its reference arm's cached job or stored row (default: every arm)."""
    envs: str | None = None
    """Run only on these envs (comma-separated ids); the other envs' rows are kept from the stored STUDY.json (default: every env of the study)."""
    tables_only: bool = False
    """Rewrite STUDY.md from the stored STUDY.json; run nothing."""
    workers: int | None = None
    """Parallel worker processes (default: one per core)."""
    backend: Backend = "local"
    """Where jobs run: local worker processes or a Ray cluster."""
    address: str | None = None
    """Ray cluster address (with --backend ray); default: start a local Ray instance."""
    cache: Path = HERE / "cache"
    """Folder of the grid's job cache (one subfolder per study)."""
    results: Path = HERE / "results"
    """Folder of the study's JSON and page."""
    quiet: bool = False
    """No progress bars."""


def start_ray(address: str | None, workers: int | None) -> None:
    """Ray workers import this folder's job functions: put it on their path."""
    import ray

    env = {"env_vars": {"PYTHONPATH": str(HERE)}}
    kwargs = {"address": address} if address else {"num_cpus": workers}
    ray.init(**kwargs, runtime_env=env, include_dashboard=False, log_to_driver=False)


def chosen(text: str, known: list[str], flag: str, study) -> tuple[str, ...]:
    """The names ``flag`` gives; an unknown one is refused, naming those of the study."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in known]
    if bad or not names:
        why = f"unknown {', '.join(bad)}" if bad else "no name"
        raise ConfigError(
            f"{flag} {text!r} is invalid ({why}): study {study.name!r} has {', '.join(known)}"
        )
    return names


def main(argv: list[str] | None = None) -> int:
    args = tyro.cli(Args, args=argv, description=__doc__)
    if args.tables_only:
        print(rewrite_page(args.results, args.study))
        return 0
    from arms import run_study  # the pipeline: only where jobs may run

    study = STUDIES[args.study]
    only, envs, stored, sources = None, None, [], []
    if args.arms is not None:
        only = chosen(args.arms, [a.name for a in study.arms if not a.stored], "--arms", study)
    if args.envs is not None:
        envs = chosen(args.envs, list(study.envs), "--envs", study)
    path = args.results / f"{study.name}.json"
    keeps = any(a.stored for a in study.arms) or only is not None or envs is not None
    if keeps and path.exists():  # the rows not rerun (none in a fresh results folder)
        old = json.loads(path.read_text())
        stored, sources = old["rows"], [old["source"]]
    grid = GridOptions(
        args.cache / study.name, args.workers, args.backend, args.address, not args.quiet
    )
    if args.backend == "ray":
        start_ray(args.address, args.workers)
    rows = run_study(study, grid, args.seeds, only, stored, envs)
    command = "python benchmarks/run.py " + shlex.join(argv if argv is not None else sys.argv[1:])
    doc = {
        "study": study.name,
        "title": study.title,
        "about": study.about,
        "source": "; ".join([*(s for s in sources if f"`{command}`" not in s), f"`{command}`"]),
        "extra": list(study.extra),
        "rows": rows,
        **({"notes": notes} if (notes := summary_notes(study, rows)) else {}),
    }
    js, md = write_study(args.results, doc)
    print(md.read_text())
    print(f"rows: {js}; page: {md}")
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except GaacError as exc:  # bad input: one line naming it; the grid's cache keeps every job
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
