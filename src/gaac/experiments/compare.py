"""GAAC against SAC, TD3, PPO and TRPO at equal environment budgets (paper Table II, Fig. 7).

Two protocols (SPEC "Evaluation, ablations and comparisons"):

* ``budget``: every algorithm trains on exactly GAAC's env steps for that seed (scaler rollout
  included), is frozen, and is evaluated on the same fresh seeded episodes as GAAC,
  stochastic and deterministic.
* ``paper``: a learning curve over ``total_episodes`` (100) episodes; the episodes after GAAC's
  budget ``E`` are the evaluation episodes (GAAC: its frozen stochastic policy; the baselines
  keep learning).

Each (algorithm, hyper-parameter set, env, seed, protocol) is one grid job, cached by that key.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from gaac.envs import check_env_id, env_spec
from gaac.errors import ConfigError
from gaac.evaluate import evaluate
from gaac.experiments.baselines import train
from gaac.experiments.figures import STYLES, _plt, _save
from gaac.experiments.grid import RESULT, GridOptions, Job
from gaac.experiments.jobs import gaac_config, has_stage1, online_summary, run_or_resume
from gaac.experiments.stats import bootstrap_ci, iqm, prob_improvement
from gaac.presets import make_preset
from gaac.stage1.sb3 import BASELINE_ALGOS, HP_SETS, SB3Actor, check_hp
from gaac.stage1.zoo import zoo_hyperparams

Protocol = Literal["budget", "paper"]
PROTOCOLS: tuple[str, ...] = typing.get_args(Protocol)


def gaac_job(
    job_dir: Path,
    preset: str,
    env_id: str,
    seed: int,
    protocol: str,
    eval_episodes: int,
    total_episodes: int = 100,
    overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Grid job: GAAC under one protocol."""
    cfg = gaac_config(preset, env_id, seed, overrides)
    group = _short_episodes(cfg)
    budget_episodes = cfg.collect.episodes // group  # in episodes of the env's own length
    if protocol == "paper":
        n = max(total_episodes - budget_episodes, 1)
        cfg = dataclasses.replace(
            cfg,
            evaluation=dataclasses.replace(
                cfg.evaluation, episodes=n, modes=("stochastic",), primary="stochastic"
            ),
        )
    else:
        cfg = dataclasses.replace(
            cfg, evaluation=dataclasses.replace(cfg.evaluation, episodes=eval_episodes)
        )
    # the paper protocol differs from the budget one only in its evaluation: stage 1 (the
    # costly part, and seeded the same) is adopted from the budget job's run where it exists
    job_dir = Path(job_dir)  # ROOT/ENV/PROTOCOL/gaac-PRESET/seedN
    budget_run = job_dir.parents[2] / "budget" / job_dir.parent.name / job_dir.name / "run"
    adopt = protocol == "paper" and has_stage1(budget_run)
    res = run_or_resume(cfg, job_dir / "run", budget_run if adopt else None)
    train_s = sum(res.timings.get(k, 0.0) for k in ("scaler", "stage1", "stage2", "stage3"))
    out = {
        "algo": "gaac",
        "hp": preset,
        "env_id": env_id,
        "seed": seed,
        "protocol": protocol,
        "env_steps": res.env_steps,
        "budget_episodes": budget_episodes,
        "train_seconds": train_s,
        "steps_per_second": res.env_steps / max(train_s, 1e-9),
        "evaluation": {m: e.summary() for m, e in res.evaluation.items()},
    }
    training = res.stage1.returns.ravel()  # round-major: the order they were run in
    if group > 1:  # ARS's short training episodes: their return per env time limit of steps
        T = env_spec(cfg).max_episode_steps
        training = _per_time_limit(training, res.stage1.lengths.ravel(), T)
    training = list(map(float, training))
    if protocol == "paper":
        online = res.evaluation["stochastic"].returns.tolist()
        out["curve"] = training + online
        out["evaluation"] = {
            "online": online_summary(online, res.evaluation["stochastic"].failures)
        }
    else:
        out["curve"] = training
    return out


def _per_time_limit(returns: np.ndarray, lengths: np.ndarray, T: int) -> list[float]:
    """Training returns summed over consecutive episodes until they make ``T`` env steps (ARS's
    short episodes four to a 1000-step episode; a full-length check alone); padding skipped."""
    out, acc, steps = [], 0.0, 0
    for r, n in zip(returns, lengths, strict=True):
        if n == 0:  # past a round's last episode
            continue
        acc, steps = acc + float(r), steps + int(n)
        if steps >= T:
            out.append(acc)
            acc, steps = 0.0, 0
    return out


def _short_episodes(cfg: Any) -> int:
    """How many of stage 1's training episodes make one episode of the env's time limit: 1,
    or ``T / collect.ars.rollout_steps`` where ARS trains on shorter ones (the protocols'
    budgets are in episodes of T steps: the paper's 60 Swimmer episodes are 60,000 steps)."""
    c = cfg.collect
    if c.collector != "ars" or c.ars.rollout_steps is None:
        return 1
    T = check_env_id(cfg.env_id, c.max_episode_steps).max_episode_steps
    short = c.episode_steps(T, cfg.env_id)
    if T % short or c.episodes_per_round % (T // short):
        raise ConfigError(
            f"collect.ars.rollout_steps={short} must divide the episode limit {T} and make "
            f"whole episodes of each round's {c.episodes_per_round} for the comparison's "
            "protocols"
        )
    return T // short


def baseline_job(
    job_dir: Path,
    env_id: str,
    algo: str,
    hp: str,
    seed: int,
    protocol: str,
    budget_steps: int,
    budget_episodes: int | None,
    eval_episodes: int,
    total_episodes: int = 100,
    max_episode_steps: int | None = None,
) -> dict[str, Any]:
    """Grid job: one SB3 baseline under one protocol (GAAC's time limit, if its preset sets one);
    ``budget_episodes`` (GAAC's episodes) is read by the paper protocol alone."""
    spec = check_env_id(env_id, max_episode_steps)
    out: dict[str, Any] = {
        "algo": algo,
        "hp": hp,
        "env_id": env_id,
        "seed": seed,
        "protocol": protocol,
        "budget_episodes": budget_episodes,
    }
    # off-policy runs take up to hours here: a killed job resumes where it was saved
    job_dir = Path(job_dir)
    ck = {"checkpoint": job_dir / "checkpoint.safetensors"}
    if protocol == "budget":
        if not (_sibling(job_dir, "paper") / RESULT).exists():  # the paper run continues it
            ck["handoff"] = job_dir / HANDOFF
        model, vecnorm, log, secs = train(spec, algo, hp, seed, budget_steps, **ck)
        actor = SB3Actor(model, vecnorm)
        out["evaluation"] = {
            mode: evaluate(
                actor, spec, eval_episodes, seed, deterministic=(mode == "deterministic")
            ).summary()
            for mode in ("stochastic", "deterministic")
        }
    else:
        cap = total_episodes * spec.max_episode_steps
        handoff = _sibling(job_dir, "budget") / HANDOFF
        model, vecnorm, log, secs = train(
            spec, algo, hp, seed, cap, stop_after_episodes=total_episodes, warm_start=handoff, **ck
        )
        handoff.unlink(missing_ok=True)
        online = log.returns[budget_episodes:total_episodes]
        lengths = log.lengths[budget_episodes:total_episodes]
        # an online MountainCar episode that ran out of time never reached the goal
        fails = sum(n >= spec.max_episode_steps for n in lengths) if spec.has_success else None
        out["evaluation"] = {"online": online_summary(online, fails)}
    out.update(
        env_steps=int(model.num_timesteps),
        train_seconds=secs,
        steps_per_second=model.num_timesteps / max(secs, 1e-9),
        torch_threads=torch.get_num_threads(),  # other counts round differently: other runs
        curve=log.returns,
    )
    return out


HANDOFF = "handoff.safetensors"
"""A budget-protocol off-policy job's state at its end, where its paper-protocol run goes on."""


def _sibling(job_dir: Path, protocol: str) -> Path:
    """The job of the same env, algorithm, hyper-parameters and seed under ``protocol``."""
    return job_dir.parents[1].parent / protocol / job_dir.parent.name / job_dir.name


CHAINED = ("sac", "td3", "crossq", "tqc")
"""The baselines whose paper-protocol run continues the budget run (gaac.stage1.sb3_resume)."""


def same_as_zoo(env_id: str, algo: str, hp: str) -> bool:
    """Whether ``hp`` is 'zoo-norm99' where the zoo normalises nothing: the 'zoo' run itself
    (such jobs are not run twice)."""
    if hp != "zoo-norm99":
        return False
    try:
        return not zoo_hyperparams(env_id, algo).get("normalize")
    except ConfigError:
        return False


def check_benchmark(
    env_id: str, algos: Sequence[str], protocols: Sequence[str], hps: Sequence[str]
) -> None:
    """Refuse an unknown algorithm, protocol or hyper-parameter set, or one a learner cannot
    take on ``env_id``, in one line, before GAAC's runs (not after them)."""
    bad = [a for a in algos if a != "gaac" and a not in BASELINE_ALGOS]
    if bad:
        raise ConfigError(f"unknown algorithms {bad}; accepted: gaac, {', '.join(BASELINE_ALGOS)}")
    for p in protocols:
        if p not in PROTOCOLS:
            raise ConfigError(f"unknown protocol {p!r}; accepted: {', '.join(PROTOCOLS)}")
    for h in hps:
        if h not in HP_SETS:
            raise ConfigError(f"unknown hyper-parameter set {h!r}; accepted: {', '.join(HP_SETS)}")
    for a in (a for a in algos if a != "gaac"):
        for h in hps:
            check_hp(env_id, a, h)


def benchmark_jobs(
    env_id: str,
    preset: str,
    algos: Sequence[str],
    seeds: Sequence[int],
    protocols: Sequence[str],
    hps: Sequence[str],
    eval_episodes: int,
    total_episodes: int,
) -> tuple[list[Job], Any]:
    """Phase-1 GAAC jobs, and a function making the phase-2 baseline jobs from their results."""
    check_benchmark(env_id, algos, protocols, hps)
    gaac_jobs = [
        Job(
            f"{env_id}/{protocol}/gaac-{preset}/seed{s}",
            "gaac.experiments.compare:gaac_job",
            {
                "preset": preset,
                "env_id": env_id,
                "seed": s,
                "protocol": protocol,
                "eval_episodes": eval_episodes,
                "total_episodes": total_episodes,
            },
        )
        for protocol in ("budget", *protocols)
        for s in seeds
    ]
    gaac_jobs = list({j.key: j for j in gaac_jobs}.values())  # the budget run is always needed

    limit = make_preset(preset, env_id).collect.max_episode_steps

    def baseline_jobs(results: dict[str, dict[str, Any]]) -> list[Job]:
        """Seed by seed, the budget job first: an off-policy paper job continues its run."""
        jobs = []
        for algo in (a for a in algos if a != "gaac"):
            for hp in (h for h in hps if not same_as_zoo(env_id, algo, h)):
                for s in seeds:
                    ref = results[f"{env_id}/budget/gaac-{preset}/seed{s}"]
                    key = f"{env_id}/{{}}/{algo}-{hp}/seed{s}"
                    chained = algo in CHAINED and "budget" in protocols
                    for protocol in (p for p in PROTOCOLS if p in protocols):
                        kwargs = {
                            "env_id": env_id,
                            "algo": algo,
                            "hp": hp,
                            "seed": s,
                            "protocol": protocol,
                            "budget_steps": int(ref["env_steps"]),
                            "budget_episodes": int(ref["budget_episodes"]),
                            "eval_episodes": eval_episodes,
                            "total_episodes": total_episodes,
                            "max_episode_steps": limit,
                        }
                        after = key.format("budget") if chained and protocol == "paper" else None
                        fn = "gaac.experiments.compare:baseline_job"
                        jobs.append(Job(key.format(protocol), fn, kwargs, after))
        return jobs

    return gaac_jobs, baseline_jobs


def run_benchmark(
    grid: GridOptions,
    env_id: str,
    preset: str,
    *,
    algos: Sequence[str],
    seeds: Sequence[int],
    protocols: Sequence[str],
    hps: Sequence[str],
    eval_episodes: int = 100,
    total_episodes: int = 100,
) -> dict[str, dict[str, Any]]:
    """The GAAC jobs, then the baselines' (they train on GAAC's env steps per seed)."""
    gaac_jobs, make_baselines = benchmark_jobs(
        env_id, preset, algos, seeds, protocols, hps, eval_episodes, total_episodes
    )
    results = grid.run(gaac_jobs)
    results.update(grid.run(make_baselines(results)))
    return results


# ------------------------------------------------------------------------- the table


def group_results(results: dict[str, dict[str, Any]]) -> dict[tuple, list[dict[str, Any]]]:
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in results.values():
        groups.setdefault((r["env_id"], r["protocol"], r["algo"], r["hp"]), []).append(r)
    for rows in groups.values():
        rows.sort(key=lambda r: r["seed"])
    return groups


def _scores(rows: list[dict[str, Any]], mode: str) -> np.ndarray:
    return np.array([r["evaluation"][mode]["mean"] for r in rows if mode in r["evaluation"]])


def comparison_table(results: dict[str, dict[str, Any]], command: str) -> str:
    """Markdown like the paper's Table II, plus IQM (bootstrap 95 % CI) and P(GAAC > X)."""
    groups = group_results(results)
    lines = [f"Produced by: `{command}`", ""]
    for env_id in sorted({k[0] for k in groups}):
        for protocol in PROTOCOLS:
            keys = [k for k in groups if k[0] == env_id and k[1] == protocol]
            if not keys:
                continue
            modes = ("online",) if protocol == "paper" else ("deterministic", "stochastic")
            gaac_keys = [k for k in keys if k[2] == "gaac"]
            lines += [
                f"## {env_id}, {protocol} protocol",
                "",
                "| algorithm | hyper-parameters | seeds | "
                + " | ".join(f"{m} mean ± std | {m} IQM [95 % CI] | failed ({m})" for m in modes)
                + " | P(GAAC > it), per GAAC preset | env steps | train s | steps/s |",
                "| --- | --- | --- | "
                + " | ".join("--- | --- | ---" for _ in modes)
                + " | --- | --- | --- | --- |",
            ]
            ordered = gaac_keys + sorted(set(keys) - set(gaac_keys), key=lambda k: (k[2], k[3]))
            lines += [_table_row(key, groups, modes, gaac_keys) for key in ordered]
            if protocol == "budget" and any(k[2] == "td3" for k in keys):
                lines += [
                    "",
                    "TD3's policy is deterministic (SB3's TD3 acts with μ(s) in both modes, its"
                    " exploration noise is for training only), so its stochastic columns repeat"
                    " its deterministic ones.",
                ]
            lines.append("")
    return "\n".join(lines)


def _table_row(key: tuple, groups: dict, modes: tuple[str, ...], gaac_keys: list) -> str:
    """One algorithm's row of :func:`comparison_table`: per mode its mean, IQM and failures,
    P(each GAAC preset > it), and its env steps and speed."""
    rows = groups[key]
    cells = []
    for m in modes:
        sc = _scores(rows, m)
        lo, hi = bootstrap_ci(sc)
        fails = [r["evaluation"][m]["failures"] for r in rows if m in r["evaluation"]]
        eps = sum(r["evaluation"][m]["episodes"] for r in rows if m in r["evaluation"])
        fail_txt = "n/a" if not fails or fails[0] is None else f"{sum(fails)}/{eps}"
        cells += [
            f"{sc.mean():.2f} ± {sc.std():.2f}",
            f"{iqm(sc):.2f} [{lo:.2f}, {hi:.2f}]",
            fail_txt,
        ]
    if key[2] == "gaac" or not gaac_keys:
        poi = "—"
    else:
        m0 = modes[0]  # one P per GAAC preset in the table
        poi = ", ".join(
            f"{g[3]} {prob_improvement(_scores(groups[g], m0), _scores(rows, m0)):.2f}"
            for g in gaac_keys
        )
    steps = np.mean([r["env_steps"] for r in rows])
    secs = np.mean([r["train_seconds"] for r in rows])
    sps = np.mean([r["steps_per_second"] for r in rows])
    return (
        f"| {key[2]} | {key[3]} | {len(rows)} | "
        + " | ".join(cells)
        + f" | {poi} | {steps:.0f} | {secs:.1f} | {sps:.0f} |"
    )


def learning_curves_figure(results: dict[str, dict[str, Any]], out_base: Path) -> list[Path]:
    """Fig. 7-style learning curves (paper protocol): mean line, shaded min-max over seeds."""
    plt = _plt()
    groups = group_results(results)
    paths = []
    for env_id in sorted({k[0] for k in groups}):
        keys = sorted(k for k in groups if k[0] == env_id and k[1] == "paper")
        if not keys:
            continue
        fig, ax = plt.subplots(figsize=(8.5, 4))
        for i, key in enumerate(keys):
            curves = [r["curve"] for r in groups[key]]
            n = min(len(c) for c in curves)
            if n == 0:
                continue
            arr = np.array([c[:n] for c in curves])
            x = np.arange(1, n + 1)
            (line,) = ax.plot(
                x,
                arr.mean(0),
                ls=STYLES[i % len(STYLES)][0],
                marker=STYLES[i % len(STYLES)][1],
                markevery=max(1, n // 10),
                ms=4,
                label=f"{key[2]} ({key[3]})",
                color=f"C{i}",
                lw=1.5,
            )
            ax.fill_between(x, arr.min(0), arr.max(0), color=line.get_color(), alpha=0.15)
        budget = groups[keys[0]][0]["budget_episodes"]
        ax.axvline(budget + 0.5, color="k", lw=0.8, ls=":")
        ax.set_xlabel("episode")
        ax.set_ylabel("episode return")
        ax.set_title(f"{env_id}: learning curves (GAAC budget {budget} episodes)")
        ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
        fig.tight_layout()
        paths += _save(fig, Path(f"{out_base}-{env_id}"))
    return paths
