"""A study's grid jobs, and the per-seed rows its results become.

Jobs run through :mod:`gaac.experiments.grid` (its cache is the one resume mechanism): GAAC
arms through :func:`gaac_arm_job` here, baselines through the package's comparison job, the
paper's ablations, eta sweep and collectors through their package grids.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from floors import floors as measure_floors
from gaac.config import to_dict
from gaac.errors import ConfigError
from gaac.experiments.ablate import run_ablation, run_sweep
from gaac.experiments.collector_study import collector_jobs
from gaac.experiments.grid import GridOptions, Job, load_result, parse_seeds
from gaac.experiments.jobs import gaac_config, run_or_resume
from gaac.presets import make_preset
from rows import (
    Row,
    ablation_row,
    collector_row,
    derive,
    merged,
    mix_row,
    published_rows,
    sweep_row,
    to_row,
)
from studies import Arm, Study


def gaac_arm_job(
    job_dir: Path,
    preset: str,
    env_id: str,
    seed: int,
    eval_episodes: int,
    overrides: dict,
    floors: bool = False,
    stage1_from: str | None = None,
) -> dict[str, Any]:
    """Grid job: one GAAC run of a preset with overrides (on the stage 1 of the run folder
    ``stage1_from``, where given); its summary (with the run's speed floors measured after it,
    where ``floors``: :mod:`floors`)."""
    over = {
        **overrides,
        "evaluation": {**overrides.get("evaluation", {}), "episodes": eval_episodes},
    }
    config = gaac_config(preset, env_id, seed, over)
    source = None if stage1_from is None else Path(stage1_from)
    summary = run_or_resume(config, Path(job_dir) / "run", source).summary()
    if floors:
        summary["floors"] = measure_floors(summary, to_dict(config))
    return summary


def slug(name: str) -> str:
    return name.replace(" ", "-")


def arms_of(study: Study, env: str, only: tuple[str, ...] | None = None) -> list[Arm]:
    """The study's arms on ``env`` (those named in ``only``, where given)."""
    return [
        a for a in study.arms if (not a.envs or env in a.envs) and (only is None or a.name in only)
    ]


def seeds_of(arm: Arm, seeds: list[int]) -> list[int]:
    """The study's seeds that ``arm`` runs (a costly baseline names fewer)."""
    own = None if arm.seeds is None else set(parse_seeds(arm.seeds))
    return [s for s in seeds if own is None or s in own]


def runs(arm: Arm, protocol: str) -> bool:
    """Whether ``arm`` runs under ``protocol`` (a costly baseline may skip the paper one)."""
    return arm.protocols is None or protocol in arm.protocols


def source_of(study: Study, env: str, arm: Arm) -> str | None:
    """The arm whose stage 1 ``arm`` adopts on ``env``: its ``stage1_of`` where that arm runs
    there; None (it collects its own) elsewhere."""
    if arm.stage1_of is None or arm.stage1_of not in {a.name for a in arms_of(study, env)}:
        return None
    return arm.stage1_of


def job_key(env: str, protocol: str, arm: str, seed: int) -> str:
    return f"{env}/{protocol}/{slug(arm)}/seed{seed}"


def gaac_jobs(
    study: Study,
    env: str,
    seeds: list[int],
    root: Path,
    protocol: str = "budget",
    only: tuple[str, ...] | None = None,
) -> list[Job]:
    """The GAAC arms' jobs; a paper-protocol job takes stage 1 from its budget job's run, an
    arm with ``stage1_of`` from that arm's job under the grid's ``root`` (required: a job named
    under another root reads as made by other arguments, and its cached result is not found)."""
    paper = {"protocol": "paper", "total_episodes": study.curve_episodes}

    def adopts(a: Arm, s: int) -> dict[str, str]:
        of = source_of(study, env, a)
        if of is None or protocol != "budget":
            return {}
        source = Path(root) / job_key(env, protocol, of, s) / "run"
        return {"stage1_from": str(source)}

    return [
        Job(
            job_key(env, protocol, a.name, s),
            "arms:gaac_arm_job" if protocol == "budget" else "gaac.experiments.compare:gaac_job",
            {
                "preset": a.preset,
                "env_id": env,
                "seed": s,
                "eval_episodes": study.eval_episodes,
                "overrides": a.overrides,
                **({"floors": True} if study.floors and protocol == "budget" else {}),
                **(paper if protocol == "paper" else {}),
                **adopts(a, s),
            },
        )
        for a in arms_of(study, env, only)
        if a.preset and runs(a, protocol)
        for s in seeds_of(a, seeds)
    ]


def reference_arm(study: Study, env: str) -> Arm:
    """The env's first GAAC arm: the baselines train on its env steps, seed by seed."""
    return next(a for a in arms_of(study, env) if a.preset)


def baseline_jobs(
    study: Study,
    env: str,
    seeds: list[int],
    done: dict[str, dict],
    protocol: str = "budget",
    only: tuple[str, ...] | None = None,
) -> list[Job]:
    """SB3 arms on the env steps (budget) or after the episodes (paper) of the env's first
    GAAC arm, seed by seed (``done``: its results by job key)."""
    ref = reference_arm(study, env)
    limit = make_preset(ref.preset, env).collect.max_episode_steps
    jobs = []
    for a in (a for a in arms_of(study, env, only) if a.algo and runs(a, protocol)):
        for s in seeds_of(a, seeds):
            r = done[f"{env}/budget/{slug(ref.name)}/seed{s}"]
            episodes = r.get("episodes")  # None: a stored row's budget (budget protocol only)
            if protocol == "paper":  # its budget in episodes of the env's limit (ARS's: shorter)
                episodes = done[f"{env}/paper/{slug(ref.name)}/seed{s}"]["budget_episodes"]
            kwargs = {
                "env_id": env,
                "algo": a.algo,
                "hp": a.hp,
                "seed": s,
                "protocol": protocol,
                "budget_steps": int(r["env_steps"]),
                "budget_episodes": None if episodes is None else int(episodes),
                "eval_episodes": study.eval_episodes,
                "max_episode_steps": limit,
                **({"total_episodes": study.curve_episodes} if protocol == "paper" else {}),
            }
            jobs.append(
                Job(
                    f"{env}/{protocol}/{slug(a.name)}/seed{s}",
                    "gaac.experiments.compare:baseline_job",
                    kwargs,
                )
            )
    return jobs


def reference_results(
    study: Study,
    grid: GridOptions,
    env: str,
    seeds: list[int],
    stored: list[Row],
    protocols: list[str],
) -> dict[str, dict]:
    """The reference arm's results under ``protocols`` where it is not run: its cached jobs'
    results, else (the budget protocol) its stored row's env steps, a result kept from an
    earlier study run."""
    ref = reference_arm(study, env)
    out = {}
    for protocol in protocols:
        for job in gaac_jobs(study, env, seeds, grid.out, protocol, only=(ref.name,)):
            seed = job.kwargs["seed"]
            cached = load_result(grid.out, job)
            row = next(
                (
                    r
                    for r in stored
                    if (r["env"], r["arm"], r["seed"]) == (env, ref.name, seed)
                    and r.get("env_steps") is not None
                    and protocol == "budget"
                ),
                None,
            )
            if cached is None and row is None:
                raise ConfigError(
                    f"--arms: no {protocol}-protocol result of arm {ref.name!r} on {env} seed "
                    f"{seed} to take the baselines' budget from; add {ref.name!r} to --arms"
                )
            out[job.key] = cached if cached is not None else {"env_steps": row["env_steps"]}
    return out


def arm_rows(
    study: Study,
    grid: GridOptions,
    env: str,
    seeds: list[int],
    only: tuple[str, ...] | None = None,
    stored: list[Row] = (),
) -> list[Row]:
    """An 'arms' study's rows on one env: every protocol's GAAC jobs, then its baselines
    (with ``only``: those arms' jobs alone; the baselines' budgets from the reference arm's
    cached or ``stored`` results)."""
    done = run_gaac_arms(study, grid, env, seeds, only)  # baselines and paper jobs read these
    needed = [
        p for p in study.protocols if any(a.algo and runs(a, p) for a in arms_of(study, env, only))
    ]
    if only is not None and needed and reference_arm(study, env).name not in only:
        done.update(reference_results(study, grid, env, seeds, list(stored), needed))
    for protocol in study.protocols:
        if protocol != "budget":
            done.update(grid.run(gaac_jobs(study, env, seeds, grid.out, protocol, only)))
        done.update(grid.run(baseline_jobs(study, env, seeds, done, protocol, only)))
    return [
        to_row(done[f"{env}/{p}/{slug(a.name)}/seed{s}"], a.name, env, s)
        for p in study.protocols
        for a in arms_of(study, env, only)
        if runs(a, p) and not a.stored
        for s in seeds_of(a, seeds)
    ]


def run_gaac_arms(study: Study, grid, env: str, seeds: list[int], only) -> dict[str, dict]:
    """The budget jobs of the GAAC arms asked: first those that collect (with the arms whose
    stage 1 an asked one adopts), then those that adopt it."""
    asked = arms_of(study, env, only)
    names = {a.name for a in asked} | {source_of(study, env, a) for a in asked}
    arms = [a for a in arms_of(study, env) if a.name in names]
    done: dict[str, dict] = {}
    for adopting in (False, True):
        phase = tuple(a.name for a in arms if (source_of(study, env, a) is not None) == adopting)
        done.update(grid.run(gaac_jobs(study, env, seeds, grid.out, only=phase)))
    return done


def run_study(
    study: Study,
    grid: GridOptions,
    seeds_text: str | None = None,
    only: tuple[str, ...] | None = None,
    stored: list[Row] = (),
    envs: tuple[str, ...] | None = None,
) -> list[Row]:
    """Run (or resume) every job of ``study``; its rows, in the study's order.  With ``only``
    (arms) or ``envs``, the jobs of those alone: the other rows are taken from ``stored``."""
    seeds = parse_seeds(seeds_text or study.seeds)
    part = only is not None or envs is not None
    if part and study.kind != "arms":
        raise ConfigError(
            f"--arms/--envs: study {study.name!r} is of kind {study.kind!r}; they select "
            "within studies of kind 'arms'"
        )
    rows: list[Row] = []
    for env in (e for e in study.envs if envs is None or e in envs):
        arms = arms_of(study, env)
        if study.kind == "arms":
            rows += arm_rows(study, grid, env, seeds, only, stored)
        elif study.kind in ("ablations", "episode-mix"):
            done = run_ablation(
                grid, env, arms[0].preset, seeds=seeds, eval_episodes=study.eval_episodes
            )
            rows += [
                (ablation_row if study.kind == "ablations" else mix_row)(r) for r in done.values()
            ]
        elif study.kind == "eta-sweep":
            done = run_sweep(
                grid,
                env,
                arms[0].preset,
                etas=study.etas,
                seeds=seeds,
                eval_episodes=study.eval_episodes,
            )
            rows += [sweep_row(r) for r in done.values() if r.get("kind") == "sweep"]
        else:
            hps = sorted({a.hp for a in arms})
            jobs = collector_jobs(
                env, arms[0].preset, study.collectors, hps, seeds, study.eval_episodes
            )
            rows += [collector_row(r) for r in grid.run(jobs).values()]
    rows = [r for r in rows if r is not None]
    if part or any(a.stored for a in study.arms):
        rows = merged(study, rows, list(stored), only, envs, seeds)
    return derive(study, rows + published_rows(study, rows))
