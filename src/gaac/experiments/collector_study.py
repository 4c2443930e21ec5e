"""Does GAAC's dataset optimisation improve on the algorithm that collected the data?

For a collector X (an SB3 learner such as PPO or SAC, :mod:`gaac.stage1.sb3_collect`) at GAAC's episode budget ``E``,
one grid job per (env, X, hyper-parameter set, seed) measures, on the same fresh seeded
evaluation episodes:

(a) X's own policy at the end of the budget: one continuous learner (``M = 1`` round of
    ``E`` episodes), frozen;
(b) stage 3 trained on X's best episodes without the GA (W_2 = W_1);
(c) the same with the GA (stage 2 as the preset sets it).

(b) and (c) share X's data (stage 1 of (c) is adopted by (b)).  The preset's selection picks
the best episodes; the paper's per-round BEO would keep one episode of a one-round stage 1,
so a per-round preset becomes top-k with k = the preset's M.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gaac.config import apply_overrides
from gaac.errors import ConfigError
from gaac.experiments.grid import Job
from gaac.experiments.jobs import gaac_config, run_or_resume
from gaac.experiments.stats import prob_improvement
from gaac.presets import make_preset
from gaac.stage1.sb3 import ALGOS

COLLECTOR_ALGOS: tuple[str, ...] = ALGOS
"""The collectors this study compares GAAC with: every SB3 learner ('ac' is GAAC's own)."""


def collector_overrides(preset: str, env_id: str, collector: str, hp: str) -> dict[str, Any]:
    """X as the preset's stage 1: one learner over the preset's episodes -- or, where the
    preset collects with X already (swimmer-ars), its own collection (rounds included)."""
    base = make_preset(preset, env_id)
    if base.collect.collector == collector:
        return {"collect": {"collector_hp": hp}} if collector != "ars" else {}
    select: dict[str, Any] = {}
    if base.select.mode == "per-round":
        select = {"mode": "top-k", "top_k": base.collect.rounds}
    return {
        "collect": {
            "collector": collector,
            "collector_hp": hp,
            "rounds": 1,
            "episodes_per_round": base.collect.episodes,
        },
        **({"select": select} if select else {}),
    }


def collector_job(
    job_dir: Path,
    env_id: str,
    preset: str,
    collector: str,
    hp: str,
    seed: int,
    eval_episodes: int,
    overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Grid job: (a) X's own policy, (b) stage 3 on its best episodes, (c) with the GA
    (``overrides``: more changes to the preset, applied after the collector's)."""
    over = collector_overrides(preset, env_id, collector, hp)
    cfg = apply_overrides(gaac_config(preset, env_id, seed, over), overrides or {})
    cfg = dataclasses.replace(
        cfg, evaluation=dataclasses.replace(cfg.evaluation, episodes=eval_episodes)
    )
    with_ga = run_or_resume(cfg, Path(job_dir) / "ga")
    no_ga_cfg = dataclasses.replace(cfg, ga=dataclasses.replace(cfg.ga, enabled=False))
    no_ga = run_or_resume(no_ga_cfg, Path(job_dir) / "no-ga", Path(job_dir) / "ga")
    stage1_s = with_ga.timings.get("stage1", 0.0)
    return {
        "env_id": env_id,
        "preset": preset,
        "collector": collector,
        "hp": hp,
        "seed": seed,
        "primary": cfg.evaluation.primary,
        "env_steps": with_ga.env_steps,
        "collector_seconds": stage1_s,
        "own": with_ga.collector_evaluation,
        "no_ga": {m: e.summary() for m, e in no_ga.evaluation.items()},
        "ga": {m: e.summary() for m, e in with_ga.evaluation.items()},
        "successful_selected": int(with_ga.beo.successes.sum())
        if with_ga.spec.has_success
        else None,
        "selected": len(with_ga.beo.rounds),
    }


def collector_jobs(
    env_id: str,
    preset: str,
    collectors: Sequence[str],
    hps: Sequence[str],
    seeds: Sequence[int],
    eval_episodes: int,
) -> list[Job]:
    bad = [c for c in collectors if c not in COLLECTOR_ALGOS]
    if bad:
        raise ConfigError(f"unknown collectors {bad}; accepted: {', '.join(COLLECTOR_ALGOS)}")
    return [
        Job(
            f"{env_id}/collectors/{c}-{hp}/seed{s}",
            "gaac.experiments.collector_study:collector_job",
            {
                "env_id": env_id,
                "preset": preset,
                "collector": c,
                "hp": hp,
                "seed": s,
                "eval_episodes": eval_episodes,
            },
        )
        for c in collectors
        for hp in hps
        for s in seeds
    ]


def _cell(values: np.ndarray) -> str:
    return f"{values.mean():.2f} ± {values.std():.2f}" if len(values) else "—"


def collector_table(results: dict[str, dict[str, Any]], command: str) -> str:
    """Markdown: (a) own policy, (b) no GA, (c) GA per (env, collector, hp), both acting modes."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in results.values():
        groups.setdefault((r["env_id"], r["collector"], r["hp"], r["preset"]), []).append(r)
    lines = [
        f"Produced by: `{command}`",
        "",
        "(a) the collector's own policy at the end of the budget (one learner over all E episodes;"
        " with several rounds, that of the round holding the best episode; in an ARS race, the"
        " winner's);"
        " (b) stage 3 on its best episodes, no GA; (c) with the GA.  Same fresh seeded"
        " evaluation episodes for all three; mean ± std over seeds of the per-seed means.",
        "",
        "| env | collector | hp | GAAC preset | seeds | mode | (a) own policy | (b) no GA "
        "| (c) GA | (c) − (a) paired | (c) − (b) paired | P((c) > (a)) | env steps | collector s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for (env, col, hp, preset), rows in sorted(groups.items()):
        rows.sort(key=lambda r: r["seed"])
        for mode in ("deterministic", "stochastic"):
            have = [r for r in rows if mode in (r["own"] or {}) and mode in r["ga"]]
            if not have:
                continue
            a = np.array([r["own"][mode]["mean"] for r in have])
            b = np.array([r["no_ga"][mode]["mean"] for r in have])
            c = np.array([r["ga"][mode]["mean"] for r in have])
            steps = int(np.mean([r["env_steps"] for r in have]))
            secs = float(np.mean([r["collector_seconds"] for r in have]))
            lines.append(
                f"| {env} | {col} | {hp} | {preset} | {len(have)} | {mode} | {_cell(a)} | "
                f"{_cell(b)} | {_cell(c)} | {np.mean(c - a):+.2f} | {np.mean(c - b):+.2f} | "
                f"{prob_improvement(c, a):.2f} | {steps} | {secs:.0f} |"
            )
    return "\n".join(lines)
