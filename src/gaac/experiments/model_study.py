"""The jobs of ``benchmarks/model_stage2.py`` (stage 2 judged in a learned model), paired by seed.

``check_job`` evaluates a finished job's deployed policy (a = mu) on many more fresh episodes
(the reported ones first), where a policy's rare failures show: a start state it stays stuck
from is a few per cent of the start distribution, which 100 episodes can miss.
``base_job`` runs a preset without the GA (stage 3 on W_1: where the model route starts);
``model_job`` reruns stages 2-3 on that job's stage-1 data with the model route, then probes
the model as a judge: the starting policy, the kept one and ``probes`` random perturbations of
the starting policy's searched weights are scored by the search's own validation scorer and
evaluated in the real environment, so the job reports how well model returns rank real ones
(Spearman) and the model's error at the final policy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaac.evaluate import evaluate
from gaac.experiments.jobs import gaac_config, run_or_resume, summary_with_returns
from gaac.policy_search import scorer, search_start
from gaac.rollouts import flat_weights, gene_index, with_weights
from gaac.runfolder import load_policy

EVAL_MODES = {"modes": ["deterministic"], "primary": "deterministic"}


def base_job(
    job_dir: Path,
    preset: str,
    env_id: str,
    seed: int,
    eval_episodes: int,
    overrides: dict[str, Any] | None = None,
    stage1_from: str | None = None,
) -> dict:
    """``preset`` (with ``overrides``) with the GA off, a = mu on ``eval_episodes`` fresh
    episodes; on ``stage1_from``'s stage 1 where given (a variant's own D_1 selection, on the
    same data)."""
    over = {
        **(overrides or {}),
        "ga": {"enabled": False},
        "evaluation": {**EVAL_MODES, "episodes": eval_episodes},
    }
    cfg = gaac_config(preset, env_id, seed, over)
    res = run_or_resume(cfg, Path(job_dir) / "run", Path(stage1_from) if stage1_from else None)
    return summary_with_returns(res)


def check_job(job_dir: Path, run_dir: str, episodes: int) -> dict[str, Any]:
    """The deployed policy of ``run_dir`` on ``episodes`` fresh episodes, a = mu (its run's
    evaluation seeds: the first ones are the episodes its summary reports)."""
    cfg, spec, policy = load_policy(Path(run_dir))
    return evaluate(policy, spec, episodes, cfg.seed, deterministic=True).summary()


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Rank correlation (average ranks for ties)."""

    def ranks(v: np.ndarray) -> np.ndarray:
        order = np.argsort(v, kind="stable")
        r = np.empty(len(v))
        r[order] = np.arange(len(v))
        for value in np.unique(v):
            r[v == value] = r[v == value].mean()
        return r

    rx, ry = ranks(np.asarray(x, float)), ranks(np.asarray(y, float))
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def model_job(
    job_dir: Path,
    preset: str,
    env_id: str,
    seed: int,
    eval_episodes: int,
    stage1_from: str,
    overrides: dict[str, Any] | None = None,
    probes: int = 8,
    probe_episodes: int = 30,
    start_from: str | None = None,
) -> dict[str, Any]:
    """The model route on ``stage1_from``'s stage 1, and the model's accuracy as a judge,
    probed around the policy of ``start_from`` (default ``stage1_from``): the base job whose
    stage 3 is the search's start."""
    over = {**(overrides or {}), "evaluation": {**EVAL_MODES, "episodes": eval_episodes}}
    cfg = gaac_config(preset, env_id, seed, over)
    res = run_or_resume(cfg, Path(job_dir) / "run", Path(stage1_from))
    out = summary_with_returns(res)
    _, _, start = load_policy(Path(start_from or stage1_from))
    start = search_start(start, cfg.model)  # as the search scored it
    sc = scorer(
        start, res.stage2.dynamics, res.stage1.data, res.spec.max_episode_steps, cfg.model, seed
    )
    base, idx = flat_weights(start), gene_index(start, cfg.model.genes)
    gen = torch.Generator().manual_seed(seed)
    flats = [base, flat_weights(res.policy)]
    for k in range(probes):
        bump = base.clone()
        scale = cfg.model.radius * (k + 1) / probes
        bump[idx] += scale * (2 * torch.rand(len(idx), generator=gen) - 1)
        flats.append(bump)
    predicted = sc.validate(torch.stack(flats)).numpy()
    # the start's and the deployed policy's returns alone on the same held-out starts (no
    # probes, no radius penalty: model.return_guard's measure), for guards judged afterwards
    alone = sc.validate_returns(torch.stack(flats[:2])).numpy()
    real = []
    for flat in flats:
        policy = with_weights(start, flat)
        ev = evaluate(policy, res.spec, probe_episodes, seed, deterministic=True)
        real.append(float(ev.returns.mean()))
    out["probe"] = {
        "predicted": predicted.tolist(),
        "real": real,
        "spearman": spearman(predicted, np.asarray(real)),
        "final_error": float(predicted[1] - out["evaluation"]["deterministic"]["mean"]),
        "returns_alone": alone.tolist(),
    }
    return out
