"""Scan seeds for the dynamics fit that stops at once (issue 16): stage 1 of a preset, then the
model route's dynamics fit alone, capped at a few epochs, per seed.

    python benchmarks/model_fit_scan.py --seeds 132-199 [--preset mcc-model] [--max-epochs 60]
                                        [--collect '{"rounds": 30, "episodes_per_round": 1}']
                                        [--stage1-only]

A member whose held-out loss is lowest within its first ``patience`` epochs (MountainCar: the
held-out episodes hold left-wall steps, 20-sigma outliers of the state change, that the fit
explains ever worse) marks a seed whose model cannot be trusted; the search on fresh seed 15,
whose five members kept epochs 8-9, deployed a policy that failed every episode.  One line per
seed goes to benchmarks/results/model-fit-scan.jsonl (resumable: seeds already there are
skipped); benchmarks/results/model-fit-scan.md sums up every line of that file: the seeds whose
fit stopped at once, and how many of each seed's selected stage-1 episodes reached the goal.
``--collect`` overrides stage 1's settings (how often stage 1 finds the goal under them);
``--stage1-only`` skips the fit.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from gaac.beo import select_episodes
from gaac.config import apply_overrides
from gaac.dynamics import stopped_at_once
from gaac.experiments.grid import parse_seeds
from gaac.policy_search import fit_search_model
from gaac.presets import make_preset
from gaac.progress import Reporter
from gaac.sources import open_run

OUT = Path(__file__).parent / "results" / "model-fit-scan.jsonl"


def early(r: dict) -> bool:
    """The capped fit's view of :func:`gaac.dynamics.stopped_at_once`."""
    return "epochs" in r and stopped_at_once(np.asarray(r["epochs"]), r["patience"])


def ranges(seeds: list[int]) -> str:
    """Sorted seeds as '132-481, 532-581'."""
    runs: list[list[int]] = []
    for s in seeds:
        if runs and s == runs[-1][1] + 1:
            runs[-1][1] = s
        else:
            runs.append([s, s])
    return ", ".join(f"{a}-{b}" if a < b else f"{a}" for a, b in runs)


def summary(records: list[dict]) -> str:
    """Markdown: per preset, loss and stage-1 overrides, the flagged seeds and the successes."""
    out = ["# Dynamics fits that stop at once, and stage 1's successes", ""]
    out.append(
        "Produced by: `python benchmarks/model_fit_scan.py` (every line of model-fit-scan.jsonl)"
    )
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        k = (r["preset"], r["loss"] or "", json.dumps(r.get("collect", {}), sort_keys=True))
        groups.setdefault(k, []).append(r)
    for (preset, loss, collect), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["seed"])
        seeds = [r["seed"] for r in rs]
        flagged = [r for r in rs if early(r)]
        what = f"loss `{loss}`" if loss else "stage 1 only"
        over = f", collect `{collect}`" if collect != "{}" else ""
        out += ["", f"## `{preset}`, {what}{over}: {len(rs)} seeds ({ranges(seeds)})", ""]
        if loss:
            out.append(
                f"Fit stopped at once (median kept epoch below the patience): {len(flagged)} "
                + (", ".join(f"{r['seed']} {r['epochs']}" for r in flagged) or "none")
            )
        if all("successful_episodes" in r for r in rs):
            n = sum(r["successful_episodes"] for r in rs) / len(rs)
            out.append(f"Stage-1 episodes that reached the goal: {n:.2f} a seed on average.")
        out += ["", "| selected stage-1 episodes that reached the goal | seeds | which |"]
        out.append("| --- | --- | --- |")
        counts: dict[int, list[int]] = {}
        for r in rs:
            counts.setdefault(r["successful_selected"], []).append(r["seed"])
        for k in sorted(counts):
            which = ", ".join(map(str, counts[k])) if len(counts[k]) <= 20 else "–"
            out.append(f"| {k} | {len(counts[k])} | {which} |")
    return "\n".join(out) + "\n"


def scan(preset: str, seed: int, max_epochs: int, loss: str, collect: dict, fit: bool) -> dict:
    cfg = apply_overrides(make_preset(preset), {"seed": seed, "collect": collect})
    opened = open_run(cfg, None)
    t0 = time.perf_counter()
    stage1 = opened.source.take(opened.spec, cfg, Reporter(False)).result
    beo = select_episodes(stage1.data, cfg.select)
    episodes = stage1.data.episodes()
    out = {
        "preset": preset,
        "seed": seed,
        "loss": loss if fit else None,
        "max_epochs": max_epochs if fit else None,
        "collect": collect,
        "patience": cfg.model.patience,
        "successful_selected": int(beo.successes.sum()),
        "successful_episodes": int(sum(e.terminated for e in episodes)),
        "episodes": len(episodes),
    }
    if fit:
        mcfg = dataclasses.replace(cfg.model, max_epochs=max_epochs, loss=loss)
        dyn = fit_search_model(stage1.data, opened.spec, mcfg, seed, "cpu", Reporter(False))
        out.update(
            epochs=dyn.epochs.tolist(),
            epochs_run=int(len(dyn.val_curve)),
            one_step_error=dyn.one_step_error,
            horizon_error=dyn.horizon_error,
        )
    return {**out, "seconds": time.perf_counter() - t0}


def key(r: dict) -> tuple:
    """What a line of the jsonl was run with (lines before --collect had none)."""
    return (
        r["preset"],
        r["loss"],
        r["max_epochs"],
        json.dumps(r.get("collect", {}), sort_keys=True),
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="132-199", help="seeds, e.g. 132-199 or 5,7")
    p.add_argument("--preset", default="mcc-model", help="a preset with a model route")
    p.add_argument("--max-epochs", type=int, default=60, help="cap on the fit's epochs")
    p.add_argument("--loss", default="mse", choices=["mse", "huber"], help="model.loss")
    p.add_argument("--out", type=Path, default=OUT, help="the jsonl file of results")
    p.add_argument(
        "--collect", type=json.loads, default={}, help="JSON overrides of stage 1 (collect.*)"
    )
    p.add_argument("--stage1-only", action="store_true", help="skip the dynamics fit")
    a = p.parse_args()
    fit = not a.stage1_only
    done = set()
    if a.out.exists():
        done = {(key(r), r["seed"]) for r in map(json.loads, a.out.read_text().splitlines())}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    mine = key(
        {
            "preset": a.preset,
            "loss": a.loss if fit else None,
            "max_epochs": a.max_epochs if fit else None,
            "collect": a.collect,
        }
    )
    for seed in parse_seeds(a.seeds):
        if (mine, seed) in done:
            continue
        r = scan(a.preset, seed, a.max_epochs, a.loss, a.collect, fit)
        with a.out.open("a") as f:
            f.write(json.dumps(r) + "\n")
        fitted = (
            f", kept epochs {r['epochs']}, H100 {r['horizon_error']['H100']:.3f}"
            f"{'  EARLY STOP' if early(r) else ''}"
            if fit
            else ""
        )
        print(
            f"seed {seed}: {r['successful_episodes']} of {r['episodes']} episodes reached the "
            f"goal, {r['successful_selected']} selected{fitted} ({r['seconds']:.0f} s)",
            flush=True,
        )
    records = (
        [json.loads(line) for line in a.out.read_text().splitlines()] if a.out.exists() else []
    )
    md = a.out.with_suffix(".md")
    md.write_text(summary(records))
    print(f"wrote {md}")


if __name__ == "__main__":
    main()
