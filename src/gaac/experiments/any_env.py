"""The jobs and the table of ``benchmarks/any_env.py``: the ``auto`` preset on tasks nobody tuned.

Per task and seed: ``auto_job`` runs the preset (its own evaluation, its random policy on the
same episodes, its SAC collector's own final policy); ``variant_job`` reruns stages 2-3 on an
auto job's stage 1 with overrides (the tuning variants: same data, so each difference is the
variant's own); ``baseline_job`` trains stable-baselines3's PPO or SAC with the library's
defaults for the same env steps (the budget rule's) and evaluates it, a = mu, on the same
seeded episodes.  Normalised score: (x - random) / (best baseline - random), per task with
the mean over seeds of each method; the IQM over tasks x seeds with a bootstrap interval
(:mod:`gaac.experiments.stats`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaac.budget import budget_steps
from gaac.envs import check_env_id
from gaac.evaluate import evaluate
from gaac.experiments.baselines import train
from gaac.experiments.jobs import gaac_config, run_or_resume, summary_with_returns
from gaac.experiments.stats import iqm
from gaac.presets import auto_stage1_steps
from gaac.sb3 import SB3Actor

BASELINES = ("ppo", "sac")
"""The baselines of the table: SB3's PPO and SAC with the library's defaults."""


AUTO_VERSION = 2
"""Part of every auto and variant job's identity: 1 was auto without the real check (its
results: benchmarks/results/any-env-v1.md); a changed preset gets a new number, so no cached
result of the old one is taken for it."""


def auto_job(
    job_dir: Path,
    env_id: str,
    seed: int,
    eval_episodes: int,
    overrides: dict[str, Any] | None = None,
    budget: int | None = None,
    version: int = AUTO_VERSION,
) -> dict[str, Any]:
    """The ``auto`` preset (with ``overrides``) on ``eval_episodes`` fresh episodes;
    ``budget`` replaces the rule's env steps (tests)."""
    over = {**(overrides or {}), "evaluation": {"episodes": eval_episodes}}
    if budget is not None:
        over["collect"] = {
            **over.get("collect", {}),
            "steps": auto_stage1_steps(check_env_id(env_id), budget),
        }
    res = run_or_resume(gaac_config("auto", env_id, seed, over), Path(job_dir) / "run")
    return summary_with_returns(res)


def variant_job(
    job_dir: Path,
    env_id: str,
    seed: int,
    eval_episodes: int,
    stage1_from: str,
    overrides: dict[str, Any],
    budget: int | None = None,
    version: int = AUTO_VERSION,
) -> dict[str, Any]:
    """Stages 2-3 of ``auto`` with ``overrides`` on the stage 1 of the run ``stage1_from``."""
    over = {**overrides, "evaluation": {"episodes": eval_episodes}}
    if budget is not None:
        over["collect"] = {
            **over.get("collect", {}),
            "steps": auto_stage1_steps(check_env_id(env_id), budget),
        }
    cfg = gaac_config("auto", env_id, seed, over)
    res = run_or_resume(cfg, Path(job_dir) / "run", Path(stage1_from))
    return summary_with_returns(res)


def baseline_job(
    job_dir: Path,
    env_id: str,
    algo: str,
    seed: int,
    eval_episodes: int,
    budget: int | None = None,
) -> dict[str, Any]:
    """SB3 ``algo`` with the library's defaults for the budget rule's env steps (or
    ``budget``), a = mu."""
    spec = check_env_id(env_id)
    steps = budget or budget_steps(spec.obs_dim, spec.act_dim, spec.max_episode_steps)
    ck = Path(job_dir) / "checkpoint.safetensors"  # SAC resumes where a killed job was saved
    model, vecnorm, log, secs = train(spec, algo, "default", seed, steps, checkpoint=ck)
    ev = evaluate(SB3Actor(model, vecnorm), spec, eval_episodes, seed, deterministic=True)
    return {
        "algo": algo,
        "env_id": env_id,
        "seed": seed,
        "budget_steps": steps,
        "env_steps": int(model.num_timesteps),
        "train_seconds": secs,
        "torch_threads": torch.get_num_threads(),
        "evaluation": {"deterministic": ev.summary()},
        "returns": ev.returns.tolist(),
        "curve": log.returns,
    }


def _mean(r: dict[str, Any], mode: str = "deterministic") -> float:
    return float(r["evaluation"][mode]["mean"])


def normalised(
    tasks: list[str], seeds: list[int], results: dict[str, dict], methods: list[str]
) -> dict[str, Any]:
    """Per task: each method's mean over seeds, the random policy's, the best baseline's, and
    every method's normalised score per seed; over tasks: IQM and its bootstrap interval.

    Only tasks where the auto job and both baselines finished on every seed count."""
    per_task: dict[str, Any] = {}
    for task in tasks:
        auto = [results.get(f"{task}/auto/seed{s}") for s in seeds]
        base = {a: [results.get(f"{task}/{a}/seed{s}") for s in seeds] for a in BASELINES}
        if any(r is None for r in auto) or any(r is None for v in base.values() for r in v):
            continue
        rand = float(np.mean([r["random_policy"]["mean"] for r in auto]))
        means = {a: float(np.mean([_mean(r) for r in v])) for a, v in base.items()}
        best = max(means, key=means.get)
        gap = means[best] - rand  # no baseline above random: the task cannot be normalised

        def score(r: dict[str, Any], gap: float = gap, rand: float = rand) -> float:
            return (_mean(r) - rand) / gap if gap > 0 else float("nan")

        rows: dict[str, list[float]] = {}
        for m in methods:
            runs = [results.get(f"{task}/{m}/seed{s}") for s in seeds]
            if any(r is None for r in runs):
                continue
            rows[m] = [score(r) for r in runs]
        for a, v in base.items():
            rows[a] = [score(r) for r in v]
        sac_own = [
            r.get("collector_evaluation", {}).get("deterministic", {}).get("mean") for r in auto
        ]
        per_task[task] = {
            "random": rand,
            "baselines": means,
            "best_baseline": best,
            "auto": float(np.mean([_mean(r) for r in auto])),
            "collector": float(np.mean(sac_own)) if None not in sac_own else None,
            "scores": rows,
            "env_steps": int(auto[0]["env_steps"]),
        }
    overall: dict[str, Any] = {}
    names = sorted({m for t in per_task.values() for m in t["scores"]})
    for m in names:
        strata = [np.asarray(t["scores"][m]) for t in per_task.values() if m in t["scores"]]
        strata = [x for x in strata if np.isfinite(x).all()]  # tasks no baseline learned: out
        if not strata:
            continue
        x = np.concatenate(strata)
        lo, hi = stratified_ci(strata)
        overall[m] = {"iqm": iqm(x), "ci": [lo, hi], "mean": float(np.mean(x)), "runs": len(x)}
    return {"tasks": per_task, "overall": overall}


def stratified_ci(
    strata: list[np.ndarray], reps: int = 2000, level: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Percentile interval of the IQM over all runs, resampling runs within each task
    (rliable's stratified bootstrap: every resample keeps every task)."""
    if not strata:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    stats = [
        iqm(np.concatenate([x[rng.integers(0, len(x), len(x))] for x in strata]))
        for _ in range(reps)
    ]
    alpha = (1 - level) / 2
    return float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha))
