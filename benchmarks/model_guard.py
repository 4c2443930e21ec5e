"""What ``model.return_guard`` and ``model.success_guard`` would have done to stored runs of
benchmarks/model_stage2.py.

    python benchmarks/model_guard.py --variants s30 [--seeds 0-9,100-109] [--success-guard 5]
                                     [--tree benchmarks/runs/model-stage2-avx2]
                                     [--name model-guard-s30]

For each stored run of a variant with the model route (and its no-GA job, whose policy is the
search's starting one: checked against the run's own start score), the dynamics ensemble is
reloaded and :func:`gaac.policy_search.return_guard` judges the deployed policy against the
starting one on the search's own held-out start states, :func:`gaac.policy_search.success_guard`
(with ``--success-guard`` D_1 successes needed) against the floor of a goal reached.  Where a
guard refuses, the guarded
run *is* the no-GA job (the start is deployed, stage 3 warm-started on its own labels leaves
it as it is), so its evaluation is the no-GA job's on the same episodes: nothing is rerun.
Runs of several variants that are the same to the bit (same seed, same policies) count once.
A third verdict, the return guard only where the start reaches the goal in the model (its
return alone at least 0), is read off the same returns.  Without ``--seeds`` every stored seed
of each variant.  Where the run folders (kept locally, not committed) are gone, the verdicts
come from what the model job recorded (``probe.returns_alone``, since 2026-12-22; older jobs
recorded none and are left out).  MountainCar runs only.  Writes benchmarks/results/<the tree's name>/<--name>.md and
.json.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaac.artifacts import read_json, sha256, write_json, write_text
from gaac.envs import check_env_id
from gaac.experiments.bench import base_parser, parse_args
from gaac.experiments.grid import parse_seeds
from gaac.policy_search import (
    goal_episodes,
    keeps_return,
    reaches_goal,
    return_guard,
    scorer,
    search_start,
    success_guard,
)
from gaac.rollouts import flat_weights
from gaac.runfolder import RunFolder

sys.path.insert(0, str(Path(__file__).parent))
from model_stage2 import base_key  # noqa: E402  (the no-GA job each variant is paired with)

ROOT = Path(__file__).parent


def _stored_seeds(tree: Path, v: str) -> list[int]:
    folder = tree / "mcc" / v
    return sorted(int(p.name[4:]) for p in folder.glob("seed*") if (p / "result.json").is_file())


def _det(r: dict[str, Any]) -> tuple[float, int]:
    e = r.get("result", r)["evaluation"]["deterministic"]
    return float(e["mean"]), int(e["failures"] or 0)


def _verdicts(
    kept: bool, returns: list[float], successes: int, need: int, success: dict | None
) -> dict[str, bool]:
    """Which guards refuse the search's policy: the return guard (its return alone below the
    start's), the same only where the start's reaches the goal in the model, and the success
    guard (``success``: its verdict where one was reached, in the run itself or from its
    folder; else judged here off the deployed policy's return alone)."""
    r_start, r_final = returns
    fires = kept and not keeps_return(r_start, r_final)
    if success is not None:
        refused = kept and not success["deployed"]
    else:
        refused = kept and successes >= need > 0 and not reaches_goal(r_final)
    return {
        "fires": bool(fires),
        "start_fires": bool(fires and reaches_goal(r_start)),
        "success_fires": bool(refused),
    }


def _row(v, seed, key, run: dict, base: dict, score, returns, successes, kept, need, success):
    ga, ga_failed = _det(run)
    no_ga, no_ga_failed = _det(base)
    verdicts = _verdicts(kept, returns, successes, need, success)
    row = {
        "variant": v, "seed": seed, "key": key, "no_ga": no_ga, "no_ga_failed": no_ga_failed,
        "ga": ga, "ga_failed": ga_failed, "score": score, "return": returns, "kept": kept,
        "d1_successes": successes,
    }  # fmt: skip
    for name, out in (("fires", "guarded"), ("start_fires", "start_guarded"),
                      ("success_fires", "success_guarded")):  # fmt: skip
        row[name] = verdicts[name]
        row[out], row[out + "_failed"] = (
            (no_ga, no_ga_failed) if verdicts[name] else (ga, ga_failed)
        )
    return row


def judge_recorded(tree: Path, v: str, seed: int, need: int) -> dict[str, Any] | None:
    """The verdicts from what the run's job recorded (``probe.returns_alone``: the start's
    and the deployed policy's returns alone on the search's held-out starts), for runs whose
    folders are gone (None where the job recorded none).  Where the run had the success guard
    on and it refused, the deployed policy is the start's, so no other guard can refuse it."""
    run_dir, base_dir = (tree / "mcc" / k / f"seed{seed}" for k in (v, base_key(v)))
    if not all((d / "result.json").is_file() for d in (run_dir, base_dir)):
        return None
    run, base = read_json(run_dir / "result.json"), read_json(base_dir / "result.json")
    returns = run.get("probe", {}).get("returns_alone")
    if returns is None:
        return None
    metrics = run["model"]
    kept = any(it["kept"] for it in metrics["iterations"])
    successes = int(run["successful_best_episodes"])
    score = [float(x) for x in run["probe"]["predicted"][:2]]
    key = f"{seed}/{_det(run)}/{_det(base)}/recorded"
    success = metrics.get("success_guard")  # the run's own verdict, where it had the guard on
    return _row(v, seed, key, run, base, score, returns, successes, kept, need, success)


def judge(tree: Path, v: str, seed: int, need: int) -> dict[str, Any] | None:
    """The guard's verdict on variant ``v``'s run of ``seed`` (from :func:`judge_recorded`
    where its run folders are gone; None where a job is missing or recorded too little)."""
    run_dir, base_dir = (tree / "mcc" / k / f"seed{seed}" for k in (v, base_key(v)))
    if not all((d / "result.json").is_file() and (d / "run").is_dir() for d in (run_dir, base_dir)):
        return judge_recorded(tree, v, seed, need)  # a job not run, or its run folder not kept
    folder = RunFolder.open(run_dir / "run", readonly=True)
    base = RunFolder.open(base_dir / "run", readonly=True)
    cfg = folder.config
    spec = check_env_id(cfg.env_id, cfg.collect.max_episode_steps)
    d_o = folder.load_stage1(spec, cfg).result.data
    stage2 = folder.load_stage2(cfg, spec)[1]
    model, final = stage2.dynamics.cpu(), stage2.policy.cpu()
    start = search_start(base.load_stage3(base.config, spec).policy.cpu(), cfg.model)
    sc = scorer(start, model, d_o, spec.max_episode_steps, cfg.model, cfg.seed)
    flats = torch.stack([flat_weights(start), flat_weights(final)])
    successes = goal_episodes(d_o.select(folder.load_d1_mask())) if spec.has_success else 0
    with torch.no_grad():
        score = sc.validate(flats).numpy()
        verdict = return_guard(sc, flats[0], flats[1])
        floor = success_guard(sc, flats[1], successes, need)
    metrics = stage2.model_metrics
    if not np.isclose(score[0], metrics["start_validation"], rtol=1e-3, atol=0.05):
        raise SystemExit(
            f"{base_dir}: its policy scores {score[0]:.4f} in {run_dir}'s search, which started "
            f"from one scoring {metrics['start_validation']:.4f}: not the search's start"
        )
    kept = any(it["kept"] for it in metrics["iterations"])
    policies = (run_dir / "run/search_policy.safetensors", base_dir / "run/policy.safetensors")
    key = "/".join([str(seed), *map(sha256, policies)])
    returns = [verdict["start"], verdict["final"]]
    run, base = read_json(run_dir / "result.json"), read_json(base_dir / "result.json")
    score = [float(score[0]), float(score[1])]
    return _row(v, seed, key, run, base, score, returns, successes, kept, need, floor)


def _summary(rows: list[dict[str, Any]], fires: str, out: str, what: str) -> str:
    fired = [r for r in rows if r[fires]]
    named = ", ".join(f"{r['variant']} {r['seed']}" for r in fired)
    worst = min((r[out] - r["ga"] for r in fired), default=0.0)
    return (
        f"{what}: fires on {len(fired)} of {len(rows)} runs (equal ones once)"
        + (f" ({named})" if fired else "")
        + f". Mean GA {np.mean([r['ga'] for r in rows]):.2f}, guarded "
        f"{np.mean([r[out] for r in rows]):.2f}; failed episodes GA "
        f"{sum(r['ga_failed'] for r in rows)}, guarded {sum(r[out + '_failed'] for r in rows)}; "
        f"where it fires, guarded − GA worst {worst:+.2f}."
    )


def table(rows: list[dict[str, Any]], cmd: str, need: int) -> str:
    lines = [
        "# `model.return_guard` and `model.success_guard` on stored runs",
        "",
        f"Produced by: `{cmd}`",
        "",
        "score = what the search accepts by (pessimistic model return on its held-out starts, "
        "balance probes, less the radius penalty); return = the pessimistic return alone "
        "there (the return guard's measure: it fires where the GA's is the lower; 'where the start "
        "succeeds' only where the start's is at least 0). The success "
        f"guard fires where D_1 holds at least {need} episodes that reached the goal and the "
        "GA's return alone is below 0. Where a guard fires the guarded run is the no-GA job. "
        "a = μ, 100 fresh episodes, the same for every arm.",
        "",
        "| variant | seed | no GA | GA | score start → GA | return start → GA | return guard "
        "| guarded − GA | where the start succeeds | guarded − GA | D_1 successes "
        "| success guard | guarded − GA |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        f = lambda m, n: f"{m:.2f}" + (f" ({n} failed)" if n else "")  # noqa: E731
        lines.append(
            f"| {r['variant']} | {r['seed']} | {f(r['no_ga'], r['no_ga_failed'])} | "
            f"{f(r['ga'], r['ga_failed'])} | {r['score'][0]:.2f} → {r['score'][1]:.2f} | "
            f"{r['return'][0]:.2f} → {r['return'][1]:.2f} | {'**yes**' if r['fires'] else ''} | "
            f"{r['guarded'] - r['ga']:+.2f} | {'**yes**' if r['start_fires'] else ''} | "
            f"{r['start_guarded'] - r['ga']:+.2f} | {r['d1_successes']} | "
            f"{'**yes**' if r['success_fires'] else ''} | {r['success_guarded'] - r['ga']:+.2f} |"
        )
    lines += [
        "",
        _summary(rows, "fires", "guarded", "Return guard"),
        "",
        _summary(
            rows,
            "start_fires",
            "start_guarded",
            "Return guard where the start succeeds (its return alone at least 0)",
        ),
        "",
        _summary(rows, "success_fires", "success_guarded", f"Success guard ({need} successes)"),
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = base_parser(__doc__)
    ap.add_argument("--variants", required=True, help="comma-separated variants of model_stage2")
    ap.add_argument("--seeds", default=None, help="seeds (default: every stored one)")
    ap.add_argument("--tree", type=Path, default=ROOT / "runs/model-stage2-avx2")
    ap.add_argument(
        "--success-guard", type=int, default=5, help="D_1 successes the success guard needs"
    )
    ap.add_argument(
        "--name", default=None, help="results file name (default model-guard-<variants>)"
    )
    args = parse_args(ap)
    variants = [v for v in args.variants.split(",") if v]
    torch.set_num_threads(1)
    rows, seen = [], set()
    for v in variants:
        seeds = parse_seeds(args.seeds) if args.seeds else _stored_seeds(args.tree, v)
        for seed in seeds:
            r = judge(args.tree, v, seed, args.success_guard)
            if r is None or r["key"] in seen:
                continue
            seen.add(r["key"])
            rows.append(r)
            print(f"{v} {seed}: return {r['return'][0]:.2f} -> {r['return'][1]:.2f}"
                  f"{'  FIRES' if r['fires'] else ''}{'  SUCCESS-FIRES' if r['success_fires'] else ''}", flush=True)  # fmt: skip
    if not rows:
        raise SystemExit(f"no stored run pair of {variants} in {args.tree}")
    name = args.name or f"model-guard-{'-'.join(variants)}"
    results = ROOT / "results" / args.tree.name
    cmd = "python benchmarks/model_guard.py " + " ".join(sys.argv[1:])
    write_text(results / f"{name}.md", table(rows, cmd, args.success_guard))
    write_json(results / f"{name}.json", {"command": cmd, "runs": rows})
    print(table(rows, cmd, args.success_guard))


if __name__ == "__main__":
    main()
