"""Figures of the paper's Section V (matplotlib, PNG and SVG, readable in black and white).

Every figure distinguishes its series by line style and marker as well as colour.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gaac.experiments.jobs import VARIANTS
from gaac.io.artifacts import write_output

# (line style, marker): 12 distinct pairs, so up to 12 series stay apart in black and white
STYLES = [
    *[("-", "o"), ("--", "s"), ("-.", "^"), (":", "d"), ((0, (5, 1)), "v"), ((0, (1, 1)), "x")],
    *[("-", "s"), ("--", "^"), ("-.", "d"), (":", "v"), ((0, (5, 1)), "x"), ((0, (1, 1)), "o")],
]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, base: Path) -> list[Path]:
    """Write BASE.png and BASE.svg, byte-identical for the same data (no date, fixed ids)."""
    import matplotlib

    paths = []
    for ext in ("png", "svg"):
        path = Path(f"{base}.{ext}")
        meta = {"Date": None} if ext == "svg" else None

        def draw(tmp: Path, ext: str = ext, meta: dict | None = meta) -> None:
            with matplotlib.rc_context({"svg.hashsalt": "gaac"}):
                fig.savefig(tmp, format=ext, dpi=120, metadata=meta)

        write_output(path, draw)
        paths.append(path)
    _plt().close(fig)
    return paths


def _by_variant(results: dict[str, dict[str, Any]], env_id: str) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in results.values():
        if r.get("kind") == "ablate" and r["env_id"] == env_id:
            out.setdefault(r["variant"], []).append(r)
    return {v: sorted(out[v], key=lambda r: r["seed"]) for v in VARIANTS if v in out}


def phase_plane(results, env_id: str, base: Path) -> list[Path]:
    """MountainCar: position vs velocity of test episodes, one panel per variant."""
    plt = _plt()
    groups = {v: g for v, g in _by_variant(results, env_id).items() if g and "trajectories" in g[0]}
    if not groups:
        return []
    fig, axes = plt.subplots(1, len(groups), figsize=(4 * len(groups), 3.6), squeeze=False)
    for ax, (variant, g) in zip(axes[0], groups.items(), strict=True):
        for r in g:
            for traj in r["trajectories"]["states"]:
                t = np.asarray(traj)
                ax.plot(t[:, 0], t[:, 1], "k-", lw=0.6, alpha=0.5)
                ax.plot(t[-1, 0], t[-1, 1], "kx", ms=4)
        ax.axvline(0.45, color="0.4", ls="--", lw=0.8)
        ax.set_title(variant)
        ax.set_xlabel("position")
    axes[0][0].set_ylabel("velocity")
    fig.suptitle(f"{env_id}: test-episode trajectories (dashed: goal)")
    fig.tight_layout()
    return _save(fig, base)


def swimmer_xy(results, env_id: str, base: Path) -> list[Path]:
    """Swimmer: centre-of-body x-y trajectories of test episodes per variant."""
    plt = _plt()
    groups = {
        v: g
        for v, g in _by_variant(results, env_id).items()
        if g and "xy" in g[0].get("trajectories", {})
    }
    if not groups:
        return []
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, (variant, g) in enumerate(groups.items()):
        ls, marker = STYLES[i % len(STYLES)]
        first = True
        for r in g:
            for xy in r["trajectories"]["xy"]:
                p = np.asarray(xy)
                ax.plot(
                    p[:, 0], p[:, 1], ls=ls, color=f"C{i}", lw=0.8, label=variant if first else None
                )
                ax.plot(p[-1, 0], p[-1, 1], marker=marker, color=f"C{i}", ms=4)
                first = False
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.legend(fontsize=8)
    ax.set_title(f"{env_id}: centre-of-body trajectories of test episodes")
    fig.tight_layout()
    return _save(fig, base)


def episode_rewards(results, env_id: str, base: Path) -> list[Path]:
    """Reward per episode for the four variants: training episodes, then evaluation ones."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    budget = None
    for i, (variant, g) in enumerate(_by_variant(results, env_id).items()):
        curves = []
        for r in g:
            budget = r["budget_episodes"]
            if variant == "AC":
                curves.append(np.asarray(r["curve"]))
            else:
                ev = r["eval_returns"].get("stochastic", next(iter(r["eval_returns"].values())))
                curves.append(np.concatenate([r["curve"], ev]))
        n = min(len(c) for c in curves)
        arr = np.array([c[:n] for c in curves])
        x = np.arange(1, n + 1)
        ls, marker = STYLES[i % len(STYLES)]
        ax.plot(
            x,
            arr.mean(0),
            ls=ls,
            marker=marker,
            markevery=max(n // 10, 1),
            ms=4,
            color=f"C{i}",
            label=variant,
        )
        ax.fill_between(x, arr.min(0), arr.max(0), color=f"C{i}", alpha=0.12)
    if budget:
        ax.axvline(budget + 0.5, color="k", lw=0.8, ls=":")
    ax.set_xlabel("episode (training, then evaluation)")
    ax.set_ylabel("episode reward")
    ax.legend(fontsize=8)
    ax.set_title(f"{env_id}: reward per episode\n(mean; shaded: min-max over seeds)", fontsize=10)
    fig.tight_layout()
    return _save(fig, base)


def eta_sweep(results, env_id: str, base: Path) -> list[Path]:
    plt = _plt()
    rows = [r for r in results.values() if r.get("kind") == "sweep" and r["env_id"] == env_id]
    if not rows:
        return []
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, mode in enumerate(("stochastic", "deterministic")):
        etas = sorted({r["eta"] for r in rows})
        vals = [
            np.array(
                [
                    r["evaluation"][mode]["mean"]
                    for r in rows
                    if r["eta"] == e and mode in r["evaluation"]
                ]
            )
            for e in etas
        ]
        if not all(len(v) for v in vals):
            continue
        mean = np.array([v.mean() for v in vals])
        std = np.array([v.std() for v in vals])
        ls, marker = STYLES[i]
        ax.plot(etas, mean, ls=ls, marker=marker, color=f"C{i}", label=mode)
        ax.fill_between(etas, mean - std, mean + std, color=f"C{i}", alpha=0.15)
    ax.set_xscale("log")
    ax.set_xlabel("eta (fraction of D_1 optimised by the GA)")
    ax.set_ylabel("evaluation return")
    ax.legend(fontsize=8)
    ax.set_title(f"{env_id}: eta sweep (mean ± std over repeats)")
    fig.tight_layout()
    return _save(fig, base)


def ac_learning_curve(results, env_id: str, base: Path) -> list[Path]:
    """The conventional AC's learning curve (paper Fig. 5)."""
    plt = _plt()
    g = _by_variant(results, env_id).get("AC", [])
    if not g:
        return []
    n = min(len(r["curve"]) for r in g)
    arr = np.array([r["curve"][:n] for r in g])
    x = np.arange(1, n + 1)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(x, arr.mean(0), "k-", label="mean")
    ax.fill_between(x, arr.min(0), arr.max(0), color="0.6", alpha=0.3, label="min-max")
    budget, total = g[0].get("budget_episodes"), g[0].get("total_episodes")
    if budget:
        ax.axvline(budget + 0.5, color="k", ls="--", lw=0.8, label="GAAC's budget")
    if total and total < n:
        ax.axvline(total + 0.5, color="k", ls=":", lw=0.8, label="end of the AC's evaluation")
    ax.set_xlabel("episode")
    ax.set_ylabel("episode reward")
    ax.legend(fontsize=8)
    ax.set_title(
        f"{env_id}: conventional actor-critic (paper Fig. 5)\n(mean; shaded: min-max over seeds)",
        fontsize=10,
    )
    fig.tight_layout()
    return _save(fig, base)


def all_figures(results: dict[str, dict[str, Any]], out: Path) -> list[Path]:
    paths: list[Path] = []
    envs = sorted({r["env_id"] for r in results.values() if "env_id" in r})
    for env_id in envs:
        stem = Path(out) / env_id
        paths += (
            phase_plane(results, env_id, Path(f"{stem}-phase-plane"))
            if "MountainCar" in env_id
            else []
        )
        paths += swimmer_xy(results, env_id, Path(f"{stem}-xy"))
        if _by_variant(results, env_id):
            paths += episode_rewards(results, env_id, Path(f"{stem}-episode-rewards"))
        paths += eta_sweep(results, env_id, Path(f"{stem}-eta-sweep"))
        paths += ac_learning_curve(results, env_id, Path(f"{stem}-ac-curve"))
    return paths
