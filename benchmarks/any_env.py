"""The ``auto`` preset on tasks nobody tuned, against a random policy, PPO and SAC (issue 21).

    python benchmarks/any_env.py [--tasks pendulum,...] [--seeds 0-4] [--workers 2]
                                 [--eval-episodes 100] [--variants NAME,...]

Tasks (``TASKS``): classic control's only continuous task besides MountainCar (Pendulum) and
MuJoCo's balancing (InvertedPendulum, InvertedDoublePendulum), reaching (Reacher) and
locomotion (Hopper, HalfCheetah) tasks: 1 to 6 action dimensions, 3 to 17 state dimensions,
episodes that end early and episodes that never do, 50 to 1000 steps.  Per task and seed the
``auto`` preset runs once (its budget from gaac.budget's rule); PPO and SAC (stable-baselines3,
the library's defaults) train for the same env steps; all are evaluated with a = mu on the same
fresh seeded episodes, and the random policy on those episodes is the auto run's own.
``--variants`` adds stage 2-3 variants on each auto run's stage 1 (tuning: seeds >= 100).
Jobs are cached under benchmarks/runs/any-env/ (resumable: a rerun adds what is missing); the
table goes to benchmarks/results/any-env.md (seeds 0-4) or any-env-seedsS.md, with .json.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gaac.artifacts import write_json, write_text
from gaac.experiments.any_env import AUTO_VERSION, BASELINES, normalised
from gaac.experiments.bench import base_parser, parse_args
from gaac.experiments.grid import GridOptions, Job, load_result, parse_seeds

ROOT = Path(__file__).parent
TASKS: dict[str, str] = {
    "pendulum": "Pendulum-v1",
    "invpend": "InvertedPendulum-v5",
    "invdpend": "InvertedDoublePendulum-v5",
    "reacher": "Reacher-v5",
    "hopper": "Hopper-v5",
    "cheetah": "HalfCheetah-v5",
}
"""Short name -> Gymnasium id, cheapest first (a grid cut short keeps whole tasks)."""
VARIANTS: dict[str, dict[str, Any]] = {
    "nomodel": {"model": {"route": "off"}},  # auto without stage 2's GA: stage 3 on D_o
    "nocheck": {"model": {"real_check": 0}},  # auto's GA in the model, no real check
    "all": {"select": {"mode": "all"}},  # every episode, not the 10 best
    "top30": {"select": {"top_k": 30}},
    "all300": {"select": {"mode": "all"}, "distill": {"epochs": 300}},  # and 3x the epochs
    "top10-300": {"distill": {"epochs": 300}},
    "model": {"model": {"route": "policy", "kappa": 2.0, "action_noise": 0.15}},
    "allmodel": {  # every episode, then the GA over the policy in a learned model
        "select": {"mode": "all"},
        "model": {"route": "policy", "kappa": 2.0, "action_noise": 0.15},
    },
    "top10": {"select": {"mode": "top-k", "top_k": 10}},  # the first auto preset's selection
    "allmodel-check2": {  # allmodel, kept only if 2 real episodes agree (model.real_check)
        "select": {"mode": "all"},
        "model": {"route": "policy", "kappa": 2.0, "action_noise": 0.15, "real_check": 2},
    },
    "squash": {"distill": {"squash": True}},  # stage 3's mean inside the box: mid + half tanh
    "squash300": {"distill": {"squash": True, "epochs": 300}},  # and 3x the epochs
    "allmodel-check5": {  # 5 real episodes of at most 200 steps (model.real_check_steps)
        "select": {"mode": "all"},
        "model": {"route": "policy", "kappa": 2.0, "action_noise": 0.15, "real_check": 5},
    },
}
"""Stage 2-3 variants of ``auto`` on the same stage 1 (overrides of the preset)."""
FULL_VARIANTS: dict[str, dict[str, Any]] = {
    "acting": {"collect": {"theta": "acting"}},  # D_o's theta: the acting policy's
}
"""Variants that change stage 1: whole runs of their own (same seeds)."""


def jobs(
    tasks: list[str],
    seeds: list[int],
    variants: list[str],
    eval_episodes: int,
    out: Path,
    budget: int | None = None,
):
    """The auto runs and baselines (task by task, cheapest first), then the variants."""
    first, variant_jobs = [], []
    for t in tasks:
        env_id = TASKS[t]
        for s in seeds:
            common = {"env_id": env_id, "seed": s, "eval_episodes": eval_episodes}
            if budget is not None:
                common["budget"] = budget
            versioned = {**common, "version": AUTO_VERSION}  # a new preset: no stale cache
            first.append(Job(f"{t}/auto/seed{s}", "gaac.experiments.any_env:auto_job", versioned))
            for a in BASELINES:
                kw = {**common, "algo": a}
                first.append(Job(f"{t}/{a}/seed{s}", "gaac.experiments.any_env:baseline_job", kw))
            for v in variants:
                if v in FULL_VARIANTS:
                    kw = {**versioned, "overrides": FULL_VARIANTS[v]}
                    first.append(Job(f"{t}/{v}/seed{s}", "gaac.experiments.any_env:auto_job", kw))
                    continue
                kw = {**versioned, "stage1_from": str(out / f"{t}/auto/seed{s}/run")}
                kw["overrides"] = VARIANTS[v]
                variant_jobs.append(
                    Job(f"{t}/{v}/seed{s}", "gaac.experiments.any_env:variant_job", kw)
                )
    return first, variant_jobs


def table(
    tasks: list[str],
    seeds: list[int],
    results: dict,
    variants: list[str],
    cmd: str,
    note: str = "",
) -> tuple[str, dict]:
    methods = ["auto", *variants]
    norm = normalised(tasks, seeds, results, methods)
    done = len(norm["tasks"])
    title = "filled so far" if done < len(tasks) else "complete"
    lines = [
        f"# GAAC's `auto` preset on tasks nobody tuned ({done} of {len(tasks)} tasks, {title})",
        "",
        f"Produced by: `{cmd}`",
        "",
        *([note, ""] if note else []),
        "Seeds " + ", ".join(map(str, seeds)) + "; a = μ on the same fresh evaluation episodes for"
        " every method; PPO and SAC are stable-baselines3 with the library's defaults, trained for"
        " the auto run's env steps (the budget rule, scaler rollout included).  Normalised score ="
        " (return − random) / (best baseline − random), from each task's mean over seeds; the"
        " random policy is uniform in the action box on the same episodes.  `SAC (collector)` is"
        " the auto run's own SAC learner's final policy (stage-1 steps only).",
        "",
        "| task | env steps | random | PPO | SAC | SAC (collector) | auto | auto normalised | "
        + " | ".join(variants)
        + (" |" if variants else "|"),
        "| --- " * (8 + len(variants)) + "|",
    ]
    for t, row in norm["tasks"].items():
        sc = row["scores"]
        vs = [f"{sum(sc[v]) / len(sc[v]):.2f}" if v in sc else "–" for v in variants]
        coll = "–" if row["collector"] is None else f"{row['collector']:.1f}"
        lines.append(
            f"| {TASKS[t]} | {row['env_steps']} | {row['random']:.1f} | {row['baselines']['ppo']:.1f} | "
            f"{row['baselines']['sac']:.1f} | {coll} | {row['auto']:.1f} | "
            f"{sum(sc['auto']) / len(sc['auto']):.2f} | " + " | ".join(vs) + (" |" if vs else "")
        )
    lines += [
        "",
        "Normalised scores over tasks × seeds (IQM, stratified bootstrap 95 % interval):",
        "",
    ]
    lines += ["| method | IQM | 95 % CI | mean | runs |", "| --- | --- | --- | --- | --- |"]
    for m, o in norm["overall"].items():
        lines.append(
            f"| {m} | {o['iqm']:.2f} | [{o['ci'][0]:.2f}, {o['ci'][1]:.2f}] | {o['mean']:.2f} | {o['runs']} |"
        )
    lines += ["", "Per seed (a = μ mean return):", ""]
    lines += [
        "| task | seed | random | PPO | SAC | SAC (collector) | auto | "
        + " | ".join(variants)
        + (" |" if variants else "|")
    ]
    lines += ["| --- " * (7 + len(variants)) + "|"]
    for t in tasks:
        for s in seeds:
            a = results.get(f"{t}/auto/seed{s}")
            if a is None:
                continue
            cell = lambda k: (
                f"{results[k]['evaluation']['deterministic']['mean']:.1f}" if k in results else "–"
            )  # noqa: E731
            vs = [cell(f"{t}/{v}/seed{s}") for v in variants]
            own = (a.get("collector_evaluation") or {}).get("deterministic", {}).get("mean")
            lines.append(
                f"| {TASKS[t]} | {s} | {a['random_policy']['mean']:.1f} | {cell(f'{t}/ppo/seed{s}')} | "
                f"{cell(f'{t}/sac/seed{s}')} | {'–' if own is None else f'{own:.1f}'} | "
                f"{cell(f'{t}/auto/seed{s}')} | " + " | ".join(vs) + (" |" if vs else "")
            )
    return "\n".join(lines) + "\n", norm


def main() -> None:
    ap = base_parser(__doc__, seeds="0-4", workers=2, out=ROOT / "runs/any-env")
    ap.add_argument("--tasks", default=",".join(TASKS), help=f"comma-separated: {', '.join(TASKS)}")
    ap.add_argument(
        "--variants", default="", help=f"comma-separated: {', '.join([*VARIANTS, *FULL_VARIANTS])}"
    )
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--results", type=Path, default=ROOT / "results")
    ap.add_argument("--no-baselines", action="store_true", help="auto runs and variants only")
    ap.add_argument("--table-only", action="store_true", help="the table from finished jobs only")
    ap.add_argument("--budget", type=int, default=None, help="env steps instead of the rule's")
    ap.add_argument("--note", default="", help="a paragraph under the table's title")
    args = parse_args(ap)
    seeds = parse_seeds(args.seeds)
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    known = {**VARIANTS, **FULL_VARIANTS}
    bad = [t for t in tasks if t not in TASKS] + [v for v in variants if v not in known]
    if bad:
        ap.error(f"unknown {bad}; tasks: {', '.join(TASKS)}; variants: {', '.join(known)}")
    first, later = jobs(tasks, seeds, variants, args.eval_episodes, args.out, args.budget)
    if args.no_baselines:
        first = [j for j in first if j.kwargs.get("algo") is None]
    cmd = f"python benchmarks/any_env.py --tasks {args.tasks} --seeds {args.seeds}"
    cmd += f" --variants {args.variants}" if variants else ""
    name = "any-env" + ("" if args.seeds == "0-4" else f"-seeds{args.seeds}")
    results: dict[str, dict] = {}

    def write(job=None, result=None) -> None:  # after every job: a cut-short grid leaves a table
        if job is not None:
            results[job.key] = result
        text, norm = table(tasks, seeds, results, variants, cmd, args.note)
        write_text(args.results / f"{name}.md", text)
        write_json(args.results / f"{name}.json", {"normalised": norm, "results": results})
        return text

    for job in first + later:  # what earlier sittings finished: in every table written below
        if (r := load_result(args.out, job)) is not None:
            results[job.key] = r
    if not args.table_only:  # task by task, its variants right after it: whole tasks first
        grid = GridOptions(args.out, workers=args.workers)
        for t in tasks:
            mine = lambda js, t=t: [j for j in js if j.key.startswith(f"{t}/")]  # noqa: E731
            results.update(grid.run(mine(first), on_result=write))
            results.update(grid.run(mine(later), on_result=write))
    print(write())


if __name__ == "__main__":
    main()
