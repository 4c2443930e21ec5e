"""The per-seed rows of a study: one per job result, the fields its table reads.

Also what the conversion of stored results uses, so it imports nothing of the pipeline.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from studies import Study

Row = dict[str, Any]
REFERENCE = Path(__file__).resolve().parent / "reference"
"""Published learning curves (per seed), with where each came from."""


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
    work, search_s = model.get("search_work"), secs.get("stage2.search")
    if work and search_s:  # the search's work: its GA, its candidates, its rollouts' rate
        row.update(generations=work["generations"], candidates=work["candidates"])
        row["search_msteps_per_s"] = work["rollout_steps"] / search_s / 1e6  # millions
        row["fit_epochs"] = int(max(model["epochs"]))  # the latest member's kept epoch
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
        rows = normalise(rows, tuple(a.name for a in study.arms if a.algo))
    if "group" in study.extra:
        rows = grouped(rows)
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


def grouped(rows: list[Row]) -> list[Row]:
    """Rows without a ``group`` (a fresh run's; stored rows name theirs) labelled by the seeds
    of their arm on that task in that mode: 'seeds 0-2', 'paper protocol, seeds 0-4'."""
    seeds: dict[tuple, list[int]] = {}
    for r in rows:
        if r.get("group") is None:
            seeds.setdefault((r["env"], r["arm"], r["mode"]), []).append(int(r["seed"]))
    label = {}
    for key, s in seeds.items():
        s = sorted(set(s))
        span = f"{s[0]}-{s[-1]}" if s == list(range(s[0], s[-1] + 1)) and len(s) > 1 else None
        text = f"seeds {span or ','.join(map(str, s))}"
        label[key] = f"paper protocol, {text}" if key[2] == "online" else text
    return [
        r if r.get("group") is not None else {**r, "group": label[(r["env"], r["arm"], r["mode"])]}
        for r in rows
    ]


def normalise(
    rows: list[Row], baselines: tuple[str, ...] = ("sac-default", "ppo-default")
) -> list[Row]:
    """Each row's return as (x - random) / (best baseline - random), per env: random is the mean
    random-policy return of the env's GAAC rows, best the best mean over seeds of the
    ``baselines`` that have rows on the env (none yet: no normalised score)."""
    out = []
    for env in dict.fromkeys(r["env"] for r in rows):
        mine = [r for r in rows if r["env"] == env]
        rand = np.mean([r["random"] for r in mine if r.get("random") is not None])
        ran = [b for b in baselines if any(r["arm"] == b for r in mine)]
        means = [np.mean([r["return"] for r in mine if r["arm"] == b]) for b in ran]
        best = max(means, default=rand)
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


def merged(
    study: Study,
    new: list[Row],
    stored: list[Row],
    only: tuple[str, ...] | None,
    envs: tuple[str, ...] | None,
    seeds: list[int] | None = None,
) -> list[Row]:
    """The rows of a run of some arms (``only``) on some envs (``envs``) and seeds (``seeds``:
    ``new``) and the ``stored`` rows of the others, in the study's order: env, protocol (the
    paper protocol's rows are 'online'), arm (stored rows of arms the study no longer has:
    dropped)."""
    arms = [a.name for a in study.arms]
    kept = {a.name for a in study.arms if a.stored}  # a stored arm's rows: always kept

    def ran(r: Row) -> bool:
        mine = (only is None or r["arm"] in only) and (envs is None or r["env"] in envs)
        return mine and (seeds is None or r["seed"] in seeds) and r["arm"] not in kept

    rows = [r for r in stored if not ran(r) and r["arm"] in arms and r["env"] in study.envs]
    return sorted(
        rows + new,
        key=lambda r: (study.envs.index(r["env"]), r["mode"] == "online", arms.index(r["arm"])),
    )


def published_rows(study: Study, rows: list[Row]) -> list[Row]:
    """The study's reference curves as rows: per env with a published twin (the same task,
    Gym v4), each seed's return at the logged env step nearest the mean env steps of the rows
    of the study's first GAAC arm there."""
    if study.reference is None:
        return []
    ref = json.loads((REFERENCE / study.reference).read_text())
    first = next(a.name for a in study.arms if a.preset)
    out = []
    for env in study.envs:
        twin = ref["envs"].get(env.rsplit("-v", 1)[0] + "-v" + ref["version"])
        steps = [r["env_steps"] for r in rows if r["env"] == env and r["arm"] == first]
        if twin is None or not steps:
            continue
        at = int(np.argmin(np.abs(np.array(twin["steps"]) - np.mean(steps))))
        out += [
            {
                "seed": int(seed),
                "env": env,
                "arm": ref["label"],
                "mode": "published",
                "return": float(curve[at]),
                "failed": None,
                "episodes": None,
                "env_steps": int(twin["steps"][at]),
                "seconds": None,
            }
            for seed, curve in twin["seeds"].items()
        ]
    return out


def summary_notes(study: Study, rows: list[Row]) -> list[str]:
    """The page's notes: for a normalised study, each arm's normalised IQM over tasks x seeds
    with its stratified bootstrap interval, on the tasks every row of the arm covers."""
    if "normalised" not in study.extra:
        return []
    from gaac.experiments.stats import iqm

    notes = [
        "Random: the mean random-policy return of the task's GAAC rows; normalised = (return - "
        "random) / (the best baseline's mean - random), the baselines: "
        + ", ".join(a.name for a in study.arms if a.algo)
        + "."
    ]
    for arm in dict.fromkeys(r["arm"] for r in rows):
        mine = [r for r in rows if r["arm"] == arm and r.get("normalised") is not None]
        envs = list(dict.fromkeys(r["env"] for r in mine))
        strata = [np.array([r["normalised"] for r in mine if r["env"] == e]) for e in envs]
        if not strata:
            continue
        lo, hi = stratified_ci(strata)
        value = iqm(np.concatenate(strata))
        notes.append(
            f"{arm}: normalised IQM {value:.2f} [{lo:.2f}, {hi:.2f}] over {len(mine)} runs "
            f"on {len(envs)} tasks"
        )
    return notes
