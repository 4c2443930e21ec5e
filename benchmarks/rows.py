"""The per-seed rows of a study: one per job result, the fields its table reads.

Also what the conversion of stored results uses, so it imports nothing of the pipeline.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from studies import Study

Row = dict[str, Any]


def _mode(ev: dict[str, Any], primary: str | None) -> str:
    return next(m for m in (primary, "deterministic", "online", "stochastic") if m in ev)


def base_row(seed: Any, env: str, arm: str, ev: dict[str, Any], mode: str) -> Row:
    e = ev[mode]
    return {
        "seed": seed,
        "env": env,
        "arm": arm,
        "mode": mode,
        "return": float(e["mean"]),
        "failed": e.get("failures"),
        "episodes": int(e["episodes"]),
    }


def to_row(r: dict[str, Any], arm: str, env: str, seed: int, **extra: Any) -> Row:
    """The row of a GAAC summary or a baseline/comparison job's result."""
    ev = r["evaluation"]
    row = base_row(seed, env, arm, ev, _mode(ev, r.get("primary_mode")))
    secs = r.get("seconds") or {}
    total = secs.get("total", r.get("train_seconds"))
    row.update(env_steps=r.get("env_steps"), seconds=None if total is None else float(total))
    train = r.get("train_seconds") or sum(
        secs.get(k, 0.0) for k in ("scaler", "stage1", "stage2", "stage3")
    )
    row["steps_per_s"] = r["env_steps"] / train if train else None
    for k in ("stage1", "stage2", "stage3", "evaluation"):
        if k in secs:
            row[f"{k}_s"] = float(secs[k])
    for k, name in (("stage2.model fit", "model_fit_s"), ("stage2.search", "search_s")):
        if k in secs:
            row[name] = float(secs[k])
    for k, v in (r.get("floors") or {}).items():
        row[k] = v
    if "random_policy" in r:
        row["random"] = float(r["random_policy"]["mean"])
    model = r.get("model") or {}
    if "horizon_error" in model:
        h = model["horizon_error"]
        row.update(h10=h.get("H10"), h50=h.get("H50"), h100=h.get("H100"))
        row["reward_rmse"] = float(np.mean(model["one_step_error"]["reward"]))
    return {**row, **extra}


def ablation_row(r: dict[str, Any]) -> Row | None:
    if r.get("kind") != "ablate":
        return None
    ev = r["evaluation"]
    row = base_row(
        r["seed"],
        r["env_id"],
        r["variant"],
        ev,
        _mode(ev, "online" if "online" in ev else "stochastic"),
    )  # the paper's acting
    det = ev.get("deterministic")
    return {**row, "env_steps": r.get("env_steps"), "deterministic": det and det["mean"]}


def mix_row(r: dict[str, Any]) -> Row | None:
    k = r.get("successful_best_episodes")
    if r.get("kind") != "ablate" or r.get("variant") != "GAAC" or k is None:
        return None
    row = base_row(r["seed"], r["env_id"], "GAAC", r["evaluation"], "stochastic")
    return {
        **row,
        "env_steps": r.get("env_steps"),
        "mix": f"{k}:{r['best_episodes'] - k}",
        "d_1": r["d_1"],
        "d_prime": r["d_prime"],
    }


def sweep_row(r: dict[str, Any]) -> Row:
    row = base_row(r["seed"], r["env_id"], f"eta {r['eta']:g}", r["evaluation"], "stochastic")
    det = r["evaluation"].get("deterministic")
    return {
        **row,
        "env_steps": r.get("env_steps"),
        "eta": r["eta"],
        "deterministic": det and det["mean"],
    }


def collector_row(r: dict[str, Any]) -> Row:
    mode = r.get("primary") or "deterministic"
    row = base_row(r["seed"], r["env_id"], f"{r['collector']}-{r['hp']}", r["ga"], mode)
    own = (r.get("own") or {}).get(mode)
    return {
        **row,
        "env_steps": r.get("env_steps"),
        "seconds": r.get("collector_seconds"),
        "own": own and own["mean"],
        "no_ga": r["no_ga"][mode]["mean"],
    }


def derive(study: Study, rows: list[Row]) -> list[Row]:
    """The study's extra columns computed over rows (any-env's normalised score); only the
    study's columns are kept."""
    if "normalised" in study.extra:
        rows = normalise(rows)
    keep = {
        "seed",
        "env",
        "arm",
        "mode",
        "return",
        "failed",
        "episodes",
        "env_steps",
        "seconds",
        *study.extra,
    }
    return [{k: v for k, v in r.items() if k in keep} for r in rows]


def normalise(
    rows: list[Row], baselines: tuple[str, ...] = ("sac-default", "ppo-default")
) -> list[Row]:
    """Each row's return as (x - random) / (best baseline - random), per env: random is the mean
    random-policy return of the env's GAAC rows, best the better baseline's mean over seeds."""
    out = []
    for env in dict.fromkeys(r["env"] for r in rows):
        mine = [r for r in rows if r["env"] == env]
        rand = np.mean([r["random"] for r in mine if r.get("random") is not None])
        best = max(np.mean([r["return"] for r in mine if r["arm"] == b]) for b in baselines)
        gap = best - rand
        out += [
            {
                **r,
                "random": float(rand),
                "normalised": float((r["return"] - rand) / gap) if gap > 0 else None,
            }
            for r in mine
        ]
    return out


def stratified_ci(
    strata: list[np.ndarray], reps: int = 2000, level: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Percentile interval of the IQM over all runs, resampling runs within each task
    (rliable's stratified bootstrap: every resample keeps every task)."""
    from gaac.experiments.stats import iqm

    if not strata:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    stats = [
        iqm(np.concatenate([x[rng.integers(0, len(x), len(x))] for x in strata]))
        for _ in range(reps)
    ]
    alpha = (1 - level) / 2
    return float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha))
