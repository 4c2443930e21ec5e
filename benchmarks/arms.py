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
from gaac.experiments.ablate import run_ablation, run_sweep
from gaac.experiments.collector_study import collector_jobs
from gaac.experiments.grid import GridOptions, Job, parse_seeds
from gaac.experiments.jobs import gaac_config, run_or_resume
from gaac.presets import make_preset
from rows import Row, ablation_row, collector_row, derive, mix_row, sweep_row, to_row
from studies import Arm, Study


def gaac_arm_job(
    job_dir: Path,
    preset: str,
    env_id: str,
    seed: int,
    eval_episodes: int,
    overrides: dict,
    floors: bool = False,
) -> dict[str, Any]:
    """Grid job: one GAAC run of a preset with overrides; its summary (with the run's speed
    floors measured after it, where ``floors``: :mod:`floors`)."""
    over = {
        **overrides,
        "evaluation": {**overrides.get("evaluation", {}), "episodes": eval_episodes},
    }
    config = gaac_config(preset, env_id, seed, over)
    summary = run_or_resume(config, Path(job_dir) / "run").summary()
    if floors:
        summary["floors"] = measure_floors(summary, to_dict(config))
    return summary


def slug(name: str) -> str:
    return name.replace(" ", "-")


def arms_of(study: Study, env: str) -> list[Arm]:
    return [a for a in study.arms if not a.envs or env in a.envs]


def gaac_jobs(study: Study, env: str, seeds: list[int], protocol: str = "budget") -> list[Job]:
    """The GAAC arms' jobs; a paper-protocol job takes stage 1 from its budget job's run."""
    paper = {"protocol": "paper", "total_episodes": study.curve_episodes}
    return [
        Job(
            f"{env}/{protocol}/{slug(a.name)}/seed{s}",
            "arms:gaac_arm_job" if protocol == "budget" else "gaac.experiments.compare:gaac_job",
            {
                "preset": a.preset,
                "env_id": env,
                "seed": s,
                "eval_episodes": study.eval_episodes,
                "overrides": a.overrides,
                **({"floors": True} if study.floors and protocol == "budget" else {}),
                **(paper if protocol == "paper" else {}),
            },
        )
        for a in arms_of(study, env)
        if a.preset
        for s in seeds
    ]


def baseline_jobs(
    study: Study, env: str, seeds: list[int], done: dict[str, dict], protocol: str = "budget"
) -> list[Job]:
    """SB3 arms on the env steps (budget) or after the episodes (paper) of the env's first
    GAAC arm, seed by seed."""
    ref = next(a for a in arms_of(study, env) if a.preset)
    limit = make_preset(ref.preset, env).collect.max_episode_steps
    jobs = []
    for a in (a for a in arms_of(study, env) if a.algo):
        for s in seeds:
            r = done[f"{env}/budget/{slug(ref.name)}/seed{s}"]
            episodes = r["episodes"]
            if protocol == "paper":  # its budget in episodes of the env's limit (ARS's: shorter)
                episodes = done[f"{env}/paper/{slug(ref.name)}/seed{s}"]["budget_episodes"]
            kwargs = {
                "env_id": env,
                "algo": a.algo,
                "hp": a.hp,
                "seed": s,
                "protocol": protocol,
                "budget_steps": int(r["env_steps"]),
                "budget_episodes": int(episodes),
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


def arm_rows(study: Study, grid: GridOptions, env: str, seeds: list[int]) -> list[Row]:
    """An 'arms' study's rows on one env: every protocol's GAAC jobs, then its baselines."""
    done = grid.run(gaac_jobs(study, env, seeds))  # the baselines and paper jobs read these
    for protocol in study.protocols:
        if protocol != "budget":
            done.update(grid.run(gaac_jobs(study, env, seeds, protocol)))
        done.update(grid.run(baseline_jobs(study, env, seeds, done, protocol)))
    return [
        to_row(done[f"{env}/{p}/{slug(a.name)}/seed{s}"], a.name, env, s)
        for p in study.protocols
        for a in arms_of(study, env)
        for s in seeds
    ]


def run_study(study: Study, grid: GridOptions, seeds_text: str | None = None) -> list[Row]:
    """Run (or resume) every job of ``study``; its rows, in the study's order."""
    seeds = parse_seeds(seeds_text or study.seeds)
    rows: list[Row] = []
    for env in study.envs:
        arms = arms_of(study, env)
        if study.kind == "arms":
            rows += arm_rows(study, grid, env, seeds)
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
    return derive(study, [r for r in rows if r is not None])
