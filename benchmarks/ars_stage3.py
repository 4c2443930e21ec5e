"""Issue 17 item 4: does stage 3 keep what the ARS collector learned?  Paired, resumably.

    OMP_NUM_THREADS=1 python benchmarks/ars_stage3.py [--seeds 100-104] [--ars '{"n_delta": 1}']

Per seed: the ARS collector of preset swimmer-ars as it was before 2026-12-17 (its ``collect``
section with presets.SWIMMER_ARS_V2: one learner, 60 episodes of 1000 steps; overridden by
``--ars``) collects D_o once; then on that same data and the same 100 fresh evaluation episodes
(a = mu, deterministic):

(a) the collector's own final centre policy (a = clip(M s));
(b) stage 3 (gaac.distill, no GA: W_2 = W_1) in several variants -- theta as recorded ('acting':
    mu = the perturbed policy that acted) or relabelled with the final centre policy ('centre':
    mu = M s, sigma kept), the selected top-k episodes or all of D_o, the paper's 4x400 network
    for 100 epochs or a 64x64 one for 300.

Reports (b) - (a) per seed.  One row per seed is appended to benchmarks/results/ars-stage3.jsonl
(a rerun skips finished seeds) and benchmarks/results/ars-stage3.md is rewritten.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from gaac.beo import select_episodes
from gaac.config import DistillConfig, SelectConfig, apply_overrides
from gaac.dataset import Transitions
from gaac.distill import distill
from gaac.envs import check_env_id, fit_scaler
from gaac.evaluate import evaluate_policy
from gaac.experiments.grid import parse_seeds
from gaac.presets import SWIMMER_ARS_V2, make_preset
from gaac.sb3_collect import _ars_action, collect_sb3

RESULTS = Path(__file__).parent / "results"
LOG = RESULTS / "ars-stage3.jsonl"
TABLE = RESULTS / "ars-stage3.md"

PAPER_NET = DistillConfig(hidden=(400, 400, 400, 400))
SMALL_NET = DistillConfig(hidden=(64, 64), epochs=300)
VARIANTS = {
    "acting, top-10, 4x400 e100": ("acting", "top", PAPER_NET),
    "acting, top-10, 64x64 e300": ("acting", "top", SMALL_NET),
    "centre, top-10, 4x400 e100": ("centre", "top", PAPER_NET),
    "centre, top-10, 64x64 e300": ("centre", "top", SMALL_NET),
    "centre, all D_o, 64x64 e100": ("centre", "all", dataclasses.replace(SMALL_NET, epochs=100)),
    # the best episode alone, its own acting policy (BEO): ARS's best perturbation, not its end
    "acting, top-1, 64x64 e300": ("acting", 1, SMALL_NET),
    "centre, top-1, 64x64 e300": ("centre", 1, SMALL_NET),
    # collect.ars.theta 'best': the best episode's policy relabels every state (a linear
    # policy's M' recovered exactly from its episode, as tests/test_collectors.py checks)
    "best, all D_o, 64x64 e100": ("best", "all", dataclasses.replace(SMALL_NET, epochs=100)),
    "best, top-10, 64x64 e300": ("best", "top", SMALL_NET),
}


ALL_VARIANTS = tuple(VARIANTS)


def centre_relabel(data: Transitions, actor) -> Transitions:
    """theta with mu = the final centre policy's pre-clip action at each state (sigma kept)."""
    obs = data.obs if actor.vecnorm is None else actor.vecnorm.normalize_obs(data.obs)
    pol, box = actor.model.policy, actor.model.action_space
    mu = _ars_action(pol, torch.as_tensor(np.asarray(obs, np.float32)), box.low, box.high)
    A = mu.shape[1]
    theta = np.concatenate([mu, data.theta[:, A:]], axis=1).astype(np.float32)
    return dataclasses.replace(data, theta=theta)


def best_relabel(data: Transitions) -> Transitions:
    """theta with mu = the highest-return episode's linear policy at every state (sigma kept):
    collect.ars.theta 'best' for the linear, unnormalised, bias-free policy."""
    keys = data.episode_keys()
    ids = np.unique(keys)
    returns = np.array([data.reward[keys == k].sum() for k in ids])
    rows = keys == ids[int(np.argmax(returns))]
    A = data.action.shape[1]
    m, *_ = np.linalg.lstsq(data.obs[rows].astype(np.float64), data.theta[rows, :A], rcond=None)
    theta = np.concatenate([data.obs @ m, data.theta[:, A:]], axis=1).astype(np.float32)
    return dataclasses.replace(data, theta=theta)


def one_seed(seed: int, ars: dict, top_k: int) -> dict:
    over = {"seed": seed, "collect": {"ars": {**ars, "theta": "acting"}}}  # relabelled below
    cfg = apply_overrides(apply_overrides(make_preset("swimmer-ars"), SWIMMER_ARS_V2), over)
    only = dataclasses.replace(cfg.evaluation, modes=("deterministic",), primary="deterministic")
    cfg = dataclasses.replace(cfg, evaluation=only)
    spec = check_env_id(cfg.env_id, cfg.collect.max_episode_steps)
    scaler, scaler_steps = fit_scaler(spec, cfg.collect.scaler_steps, seed, cfg.collect.scaler)
    clock = time.perf_counter()
    run = collect_sb3(spec, cfg.collect, scaler, seed)
    row = {"seed": seed, "ars": ars, "top_k": top_k, "collect_s": time.perf_counter() - clock}
    row["env_steps"] = scaler_steps + run.stage1.env_steps
    own = evaluate_policy(run.final_actor, spec, cfg)["deterministic"]
    row["own"] = float(own.returns.mean())
    data = {
        "acting": run.stage1.data,
        "centre": centre_relabel(run.stage1.data, run.final_actor),
        "best": best_relabel(run.stage1.data),
    }
    beo = select_episodes(run.stage1.data, SelectConfig(mode="top-k", top_k=top_k))
    row["top_returns"] = [float(r) for r in beo.returns]
    row["variants"] = {}
    for name, (theta, which, dcfg) in VARIANTS.items():
        d = data[theta]
        if isinstance(which, int):  # its own k
            w = d.select(select_episodes(d, SelectConfig(mode="top-k", top_k=which)).mask)
        else:
            w = d.select(beo.mask) if which == "top" else d
        clock = time.perf_counter()
        s3 = distill(w, spec, scaler, dcfg, seed)
        ev = evaluate_policy(s3.policy, spec, cfg)["deterministic"]
        row["variants"][name] = {
            "mean": float(ev.returns.mean()),
            "final_mse": float(s3.loss[-1]),
            "seconds": time.perf_counter() - clock,
        }
        print(seed, name, row["variants"][name], "own", row["own"], flush=True)
    return row


def write_table(rows: list[dict], command: str, table: Path = TABLE) -> None:
    rows = sorted(rows, key=lambda r: r["seed"])
    seeds = [r["seed"] for r in rows]
    own = np.array([r["own"] for r in rows])
    lines = [
        "# Stage 3 vs the ARS collector's own policy (issue 17 item 4), paired on the same D_o\n",
        f"Produced by: `{command}` (the last command; the table holds every stored seed: its "
        "earlier runs named their own)\n",
        f"Swimmer-v5, ARS settings {json.dumps(rows[0]['ars']) if rows else ''} over preset "
        "swimmer-ars's collect section as it was before 2026-12-17 (presets.SWIMMER_ARS_V2: one learner, 60 episodes of 1000 steps); the same 100 fresh evaluation episodes, a = mu;"
        " (a) the collector's final centre policy, (b) stage 3 without the GA.\n",
        "| policy | " + " | ".join(f"seed {s}" for s in seeds) + " | mean | (b) − (a) mean "
        "| seeds (b) ≥ (a) |",
        "| --- | " + " | ".join("---" for _ in seeds) + " | --- | --- | --- |",
        "| (a) own centre policy | "
        + " | ".join(f"{v:.1f}" for v in own)
        + f" | {own.mean():.1f} | | |",
    ]
    for name in ALL_VARIANTS:
        have = [name in r["variants"] for r in rows]
        b = np.array(
            [r["variants"][name]["mean"] if h else np.nan for r, h in zip(rows, have, strict=True)]
        )
        d = (b - own)[have]
        lines.append(
            f"| (b) {name} | "
            + " | ".join(f"{v:.1f}" if h else "—" for v, h in zip(b, have, strict=True))
            + f" | {np.nanmean(b):.1f} | {d.mean():+.1f} | {int((d >= 0).sum())}/{len(d)} |"
        )
    table.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", default="100-104")
    ap.add_argument("--ars", default="{}", help="JSON overrides of collect.ars")
    ap.add_argument("--top-k", type=int, default=10)
    ap.add_argument("--tag", default="", help="a name for this pass (rows of other passes kept)")
    ap.add_argument(
        "--variants", default=None, help="names of VARIANTS joined by ';' (default all)"
    )
    args = ap.parse_args()
    if args.variants:
        keep = args.variants.split(";")
        for name in [n for n in VARIANTS if n not in keep]:
            del VARIANTS[name]
    torch.set_num_threads(1)
    ars = json.loads(args.ars)
    rows = [json.loads(x) for x in LOG.read_text().splitlines()] if LOG.exists() else []
    rows = [
        r
        for r in rows
        if r["ars"] == ars and r["top_k"] == args.top_k and r.get("tag", "") == args.tag
    ]
    done = {r["seed"] for r in rows}
    command = f"OMP_NUM_THREADS=1 python benchmarks/ars_stage3.py --seeds {args.seeds}"
    if args.tag:
        command += f" --tag {args.tag} --variants '{args.variants}'"
    table = TABLE.with_name(f"ars-stage3-{args.tag}.md") if args.tag else TABLE
    for seed in parse_seeds(args.seeds):
        if seed in done:
            continue
        row = {**one_seed(seed, ars, args.top_k), **({"tag": args.tag} if args.tag else {})}
        with LOG.open("a") as f:
            f.write(json.dumps(row) + "\n")
        rows.append(row)
        write_table(rows, command, table)


if __name__ == "__main__":
    main()
