"""The figures of ``report.html`` (:mod:`gaac.experiments.run_report`), each read from the
run folder alone: stage 1's returns by round, the PFM's cross-validation curve, the GA per
generation, the model search's returns, the stage-3 loss, the evaluation returns and a few
evaluation episodes in the environment's own coordinates.  A figure that cannot be drawn
raises :class:`Omitted`, saying why.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from gaac import limits
from gaac.errors import ArtifactError
from gaac.experiments.figures import STYLES
from gaac.io import artifacts

REPLAYED_EPISODES = 3
"""Evaluation episodes replayed for the environment's picture."""
LOGS = ("stage1_episodes", "pfm_cv", "pfm_folds", "ga_generations", "search_generations")
LOGS += ("stage3_loss",)
"""The learning-curve tables of :class:`gaac.io.logs.RunLog` (``logs/NAME.csv``)."""
MOUNTAIN_CAR_GOAL = 0.45
"""MountainCar's goal position (the phase plane's dashed line)."""


class Omitted(Exception):
    """A figure that cannot be drawn from this run folder; the message says why."""


# ---------------------------------------------------------------- reading


def read_log(run_dir: Path, name: str) -> dict[str, list[str]]:
    """The columns of ``logs/NAME.csv`` (bounded read, inside the run folder); a missing
    file or one without rows is :class:`Omitted`."""
    rel = f"logs/{name}.csv"
    logs = artifacts.inside(run_dir, "logs")
    if not logs.is_dir():
        raise Omitted(f"{rel} is missing from the run folder (it has no logs/ folder)")
    path = artifacts.inside(logs, f"{name}.csv")
    if not path.exists():
        raise Omitted(f"{rel} is missing from the run folder")
    raw = limits.read_bounded(path, limits.MAX_JSON_BYTES, "log", ArtifactError)
    rows = list(csv.DictReader(io.StringIO(raw.decode("utf-8"))))
    if not rows:
        raise Omitted(f"{rel} holds no rows")
    return {key: [row[key] for row in rows] for key in rows[0]}


def column(table: dict[str, list[str]], key: str) -> np.ndarray:
    """A numeric column of a log table (empty cells NaN)."""
    if key not in table:
        raise Omitted(f"the log has no column {key!r}")
    return np.array([float(v) if v not in ("", None) else math.nan for v in table[key]])


def _selection(run_dir: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """The (round, episode) of every episode of D_1, where the run folder records them."""
    manifest = artifacts.read_manifest(run_dir)
    if "selection.safetensors" not in manifest.get("artifacts", {}):
        return None
    arrays = artifacts.load_arrays(artifacts.verify(run_dir, "selection.safetensors", manifest))
    return np.asarray(arrays["rounds"], np.int64), np.asarray(arrays["episodes"], np.int64)


# ---------------------------------------------------------------- figures


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _whole_x(ax) -> None:
    """Ticks on whole numbers only (rounds, generations, epochs, iterations)."""
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def stage1_figure(run_dir: Path) -> tuple[Any, str]:
    """Every stage-1 episode's return over its round; the episodes of D_1 marked."""
    log = read_log(run_dir, "stage1_episodes")
    rounds, episodes, returns = (column(log, k) for k in ("round", "episode", "return"))
    one_round = len(np.unique(rounds)) == 1  # one learner (a step budget): a learning curve
    x = episodes if one_round else rounds
    fig, ax = pyplot().subplots(figsize=(7, 3.8))
    ax.plot(x, returns, "o", mfc="none", color="0.45", ms=5, label="episode (D_o)")
    caption = "Every stage-1 episode's return; filled stars: the episodes selected into D_1."
    selection = _selection(run_dir)
    if selection is None:
        caption += " The run folder records no selection, so none is marked."
    else:
        chosen = set(zip(*(a.tolist() for a in selection), strict=True))
        keep = np.array(
            [(int(r), int(e)) in chosen for r, e in zip(rounds, episodes, strict=True)], bool
        )
        ax.plot(x[keep], returns[keep], "k*", ms=10, label="selected (D_1)")
    failed = int((np.isnan(returns) & (column(log, "length") > 0)).sum())  # 0 long: padding
    if failed:
        caption += f" {failed} episodes of failed rounds have no return and are not drawn."
    ax.set_xlabel("episode (in the order they ended)" if one_round else "round")

    _whole_x(ax)
    ax.set_ylabel("episode return")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig, caption


def pfm_figure(run_dir: Path) -> tuple[Any, str]:
    """The PFM's validation MSE per epoch and fold, their mean and the refit's training MSE."""
    log = read_log(run_dir, "pfm_cv")
    epoch = column(log, "epoch")
    fig, ax = pyplot().subplots(figsize=(7, 3.8))
    folds = sorted((k for k in log if k.startswith("val_mse_fold")), key=lambda k: int(k[12:]))
    for i, key in enumerate(folds):
        ls, marker = STYLES[(i + 2) % len(STYLES)]
        ax.plot(
            epoch,
            column(log, key),
            ls=ls,
            color="0.6",
            lw=0.8,
            label=f"validation, fold {key[12:]}",
        )
    if "val_mse_mean" in log:
        ax.plot(epoch, column(log, "val_mse_mean"), "k-", lw=2, label="validation, mean of folds")
    ax.plot(epoch, column(log, "train_mse_refit"), "k--", lw=1.2, label="training (refit on all)")
    values = np.concatenate([column(log, k) for k in log if k != "epoch"])
    if np.all(values[np.isfinite(values)] > 0):
        ax.set_yscale("log")
    ax.set_xlabel("epoch")

    _whole_x(ax)
    ax.set_ylabel("MSE")
    ax.legend(fontsize=8)
    fig.tight_layout()
    caption = "The parameter-fitness model's held-out MSE per fold and epoch, and the refit's."
    if not folds:
        caption += " The run used no folds (no cross-validation curve, only the refit)."
    return fig, caption


def ga_figure(run_dir: Path, summary: dict[str, Any]) -> tuple[Any, str]:
    """The GA's mean and best fitness per generation; the share of D' still evolving and
    the share improved at the end (left: the samples' GA; model route: one policy's)."""
    model_route = summary.get("stage2_route") == "model"
    log = read_log(run_dir, "search_generations" if model_route else "ga_generations")
    mean, best = column(log, "mean_fitness"), column(log, "max_fitness")
    plt = pyplot()
    if model_route:  # one GA per search iteration, over a policy
        it = column(log, "iteration")
        x = np.arange(1, len(mean) + 1)
        fig, ax = plt.subplots(figsize=(7, 3.8))
        ax.plot(x, mean, "k-", marker="o", ms=3, label="mean fitness")
        ax.plot(x, best, "k--", marker="s", ms=3, label="best fitness")
        for b in np.nonzero(np.diff(it))[0]:
            ax.axvline(b + 1.5, color="0.6", ls=":", lw=0.8)
        ax.set_xlabel("generation (dotted: next search iteration)")

        _whole_x(ax)
        ax.set_ylabel("model return (fitness)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        return fig, (
            "Stage 2 in a learned model: per search iteration the GA evolves the policy's "
            "genes, its fitness the model's (pessimistic) return of the candidate policies."
        )
    gen, active = column(log, "generation"), column(log, "active")
    d_prime = max(int(summary.get("d_prime", 0)), 1)
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    left.plot(gen, mean, "k-", marker="o", ms=4, label="mean fitness of the populations")
    left.plot(gen, best, "k--", marker="s", ms=4, label="best fitness")
    left.set_xlabel("generation")

    _whole_x(left)
    left.set_ylabel("PFM fitness")
    left.legend(fontsize=8)
    right.plot(gen, active / d_prime, "k-", marker="^", ms=4, label="share of D' still evolving")
    share = summary.get("ga_improved_share")
    if isinstance(share, int | float):
        right.axhline(share, color="k", ls=":", lw=1.2, label="share of D' improved at the end")
    right.set_ylim(-0.03, 1.03)
    right.set_xlabel("generation")

    _whole_x(right)
    right.set_ylabel("share of D'")
    right.legend(fontsize=8)
    fig.tight_layout()
    return fig, (
        "Left: the GA's fitness per generation. Right: the share of D' whose GA had not yet "
        "stopped, and (dotted) the share whose theta it improved."
    )


def model_figure(summary: dict[str, Any]) -> tuple[Any, str]:
    """Route 'policy': the validation return of the current and the candidate policy per
    search iteration, the kept candidates marked."""
    rows = summary["model"].get("iterations") or []
    if not rows:
        raise Omitted("summary.json records no search iterations")
    x = np.array([r["iteration"] for r in rows], float)
    cur = np.array([r["validation_current"] for r in rows], float)
    cand = np.array([r["validation_best"] for r in rows], float)
    kept = np.array([bool(r["kept"]) for r in rows])
    fig, ax = pyplot().subplots(figsize=(7, 3.8))
    ax.plot(x, cur, "k-", marker="o", ms=4, label="current policy")
    ax.plot(x, cand, "k:", marker="s", mfc="none", ms=5, label="GA's candidate")
    ax.plot(x[kept], cand[kept], "k*", ms=10, label="candidate kept")
    ax.set_xlabel("search iteration")

    _whole_x(ax)
    ax.set_ylabel("validation return in the model")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return (
        fig,
        "Each search iteration's candidate is kept only where the model's validation return improves.",
    )


def stage3_figure(run_dir: Path) -> tuple[Any, str]:
    log = read_log(run_dir, "stage3_loss")
    epoch, mse = column(log, "epoch"), column(log, "mse")
    fig, ax = pyplot().subplots(figsize=(7, 3.4))
    ax.plot(epoch, mse, "k-", marker="o", ms=3, markevery=max(len(epoch) // 20, 1))
    if np.all(mse[np.isfinite(mse)] > 0):
        ax.set_yscale("log")
    ax.set_xlabel("epoch")

    _whole_x(ax)
    ax.set_ylabel("training MSE")
    fig.tight_layout()
    return fig, "The optimal policy's regression loss on W_2 per epoch."


def _spec(run_dir: Path):
    from gaac.envs import env_spec
    from gaac.io.runfolder import load_config

    _, cfg = load_config(run_dir)
    return cfg, env_spec(cfg)


def evaluation_figure(run_dir: Path) -> tuple[Any, str]:
    """A histogram of the evaluation returns, one panel per acting mode; the random
    policy's on the same episodes drawn over each where the run has them."""
    from gaac.io.runfolder import RunFolder

    cfg, spec = _spec(run_dir)
    folder = RunFolder.open(run_dir, readonly=True)
    if not folder.has("evaluation_episodes.safetensors"):
        raise Omitted("the run folder records no evaluation_episodes.safetensors")
    saved = folder.load_evaluation(spec)
    order = [m for m in cfg.evaluation.modes if m in saved] + sorted(
        set(saved) - set(cfg.evaluation.modes)
    )
    evaluation = {m: saved[m] for m in order}
    random = folder.load_random(spec)
    if not evaluation:
        raise Omitted("evaluation_episodes.safetensors holds no acting mode")
    every = np.concatenate(
        [e.returns for e in evaluation.values()] + ([random.returns] if random is not None else [])
    )
    bins = np.histogram_bin_edges(every, bins=min(40, max(8, len(every) // 8)))
    plt = pyplot()
    n = len(evaluation)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n + 0.8, 3.4), squeeze=False, sharey=True)
    for ax, (mode, e) in zip(axes[0], evaluation.items(), strict=True):
        ax.hist(e.returns, bins=bins, color="0.6", edgecolor="k", lw=0.5, label=mode)
        if random is not None:
            ax.hist(
                random.returns,
                bins=bins,
                histtype="step",
                color="k",
                ls="--",
                lw=1.2,
                label="random policy",
            )
        primary = " (the result)" if mode == cfg.evaluation.primary else ""
        ax.set_title(f"{mode}{primary}", fontsize=10)
        ax.set_xlabel("episode return")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("episodes")
    fig.tight_layout()
    caption = "The returns of the run's evaluation episodes, per acting mode"
    if random is not None:
        caption += "; dashed: a uniform random policy on the same episodes (same seeds)"
    return fig, caption + "."


def env_figure(run_dir: Path, replay: int = REPLAYED_EPISODES) -> tuple[Any, str]:
    """A few evaluation episodes of the saved policy, replayed on the run's first
    evaluation seeds in its preset's acting mode: MountainCar's phase plane, or the x-y
    path of a MuJoCo body that reports its position."""
    from gaac.evaluate import SigmaScaled, evaluate
    from gaac.io.runfolder import load_policy

    cfg, spec, policy = load_policy(run_dir)
    mode = cfg.evaluation.primary
    actor = SigmaScaled(policy, cfg.evaluation.shrink) if mode == "shrunk" else policy
    k = max(1, min(replay, cfg.evaluation.episodes))
    mountain_car = "MountainCar" in spec.env_id
    ev = evaluate(actor, spec, k, cfg.seed, deterministic=(mode == "deterministic"), record=True)
    if not mountain_car and ev.positions is None:
        raise Omitted(
            f"{spec.env_id} has no picture here: it is not MountainCar (phase plane) and "
            "reports no x/y position (info 'x_position', 'y_position') for a path"
        )
    fig, ax = pyplot().subplots(figsize=(7, 4.2))
    paths = ev.trajectories if mountain_car else ev.positions
    for i, path in enumerate(paths):
        p = np.asarray(path)
        ls, marker = STYLES[i % len(STYLES)]
        label = f"episode {i + 1} (return {ev.returns[i]:.1f})"
        ax.plot(p[:, 0], p[:, 1], ls=ls, color=f"C{i}", lw=1, label=label)
        ax.plot(p[0, 0], p[0, 1], marker="o", color=f"C{i}", ms=5, mfc="none")
        ax.plot(p[-1, 0], p[-1, 1], marker=marker, color=f"C{i}", ms=6)
    if mountain_car:
        ax.axvline(MOUNTAIN_CAR_GOAL, color="0.4", ls="--", lw=0.8, label="goal")
        ax.set_xlabel("position")
        ax.set_ylabel("velocity")
        what = "phase plane (position, velocity)"
    else:
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_aspect("equal", adjustable="datalim")
        what = "x-y path of the body"
    ax.legend(fontsize=8)
    fig.tight_layout()
    redrawn = "" if mode == "deterministic" else " (the actions' noise is drawn afresh)"
    return fig, (
        f"{spec.env_id}: {what} of {k} evaluation episodes of the saved policy, replayed on "
        f"the run's first {k} evaluation seeds, acting {mode}{redrawn}; open circle: the "
        "start, filled marker: the end."
    )
