"""Issue 3 ablation: variants of GAAC on the same stage-1 data, paired by seed.

    python benchmarks/improve.py [--env mcc|swimmer] [--seeds 0-4] [--variants a,b,...]

Per seed, the faithful preset runs once (its stage 1 is shared); every variant reruns
stages 2-3 on that same stage-1 data (``run(..., stage1_from=...)``), so differences between
variants are the variants' own.  Jobs are cached under benchmarks/runs/improve/ (resumable);
the table goes to benchmarks/results/improve-ENV.md.  The job function is
:func:`gaac.experiments.improve.variant_job` (grid workers import it by name).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from gaac.experiments.bench import ENVS, base_parser, parse_args
from gaac.experiments.collector_study import collector_overrides
from gaac.experiments.grid import GridOptions, Job, parse_seeds
from gaac.experiments.improve import EVAL, PRESET_KEY

ROOT = Path(__file__).parent
FN = "gaac.experiments.improve:variant_job"

SUCC = {"select": {"mode": "successful"}}


def ENERGY(radius: float, margin: float) -> dict[str, Any]:  # noqa: N802 - reads like a constant
    """GA overrides of the 'energy' objective: cheaper mu within a local box, sigma kept."""
    return {
        "objective": "energy",
        "genes": "mu",
        "box": "local",
        "local_radius": radius,
        "margin": margin,
        "temperature": 1.0,
        "eta": 1.0,
    }


RET_ALL = {"target": "return", "data": "all", "standardise_target": True}
VARIANTS: dict[str, dict[str, Any]] = {
    "paper": {},
    "paper-noGA": {"ga": {"enabled": False}},
    "noGA": {"ga": {"enabled": False}},
    "succ-noGA": {**SUCC, "ga": {"enabled": False}},
    "succ-GA": {**SUCC},
    "succ-GA-ret": {**SUCC, "fitness": RET_ALL},
    "succ-GA-ret-local": {
        **SUCC,
        "fitness": RET_ALL,
        "ga": {"box": "local", "local_radius": 0.1, "temperature": 1.0},
    },
    "succ-GA-ret-local-eta1": {
        **SUCC,
        "fitness": RET_ALL,
        "ga": {"box": "local", "local_radius": 0.1, "temperature": 1.0, "eta": 1.0},
    },
    "succ-GA-energy-succ": {
        **SUCC,
        "fitness": {"target": "success", "data": "all"},
        "ga": ENERGY(0.3, 0.05),
    },
    "succ-GA-energy-ret": {
        **SUCC,
        "fitness": RET_ALL,
        "ga": ENERGY(0.3, 2.0),
    },
    "succ-GA-energy-succ-r0.1": {
        **SUCC,
        "fitness": {"target": "success", "data": "all"},
        "ga": ENERGY(0.1, 0.0),
    },
    "succ-GA-energy-ret-r0.1": {
        **SUCC,
        "fitness": RET_ALL,
        "ga": ENERGY(0.1, 0.0),
    },
}
TOP = lambda k: {"select": {"mode": "top-k", "top_k": k}}  # noqa: E731
VARIANTS.update(
    {
        "top3-noGA": {**TOP(3), "ga": {"enabled": False}},
        "top5-noGA": {**TOP(5), "ga": {"enabled": False}},
        "top5-GA-ret-local": {
            **TOP(5),
            "fitness": RET_ALL,
            "ga": {"box": "local", "local_radius": 0.1, "temperature": 1.0},
        },
        "top8-noGA": {**TOP(8), "ga": {"enabled": False}},
        "top5-GA-energy-ret-r0.1": {
            **TOP(5),
            "fitness": RET_ALL,
            "ga": ENERGY(0.1, 0.0),
        },
        "top5-GA-energy-ret-r0.3": {
            **TOP(5),
            "fitness": RET_ALL,
            "ga": ENERGY(0.3, 2.0),
        },
        "preset-mcc-plus": {PRESET_KEY: "mcc-plus"},
    }
)
# variants over a --base preset's own selection (e.g. --base mcc-plus --collector ppo)
VARIANTS.update(
    {
        "c-GA-energy-ret-r0.1": {"fitness": RET_ALL, "ga": ENERGY(0.1, 0.0)},
        "c-GA-energy-ret-r0.3": {"fitness": RET_ALL, "ga": ENERGY(0.3, 2.0)},
        "c-GA-energy-succ-r0.3": {
            "fitness": {"target": "success", "data": "all"},
            "ga": ENERGY(0.3, 0.05),
        },
        # the box B = what successful episodes did at the 20 nearest states (data support)
        "c-GA-support-ret": {
            "fitness": RET_ALL,
            "ga": {"box": "support", "support_k": 20, "temperature": 1.0, "eta": 1.0},
        },
        "c-GA-support-energy-m2": {
            "fitness": RET_ALL,
            "ga": {**ENERGY(0.3, 2.0), "box": "support", "support_k": 20},
        },
        "c-GA-support-energy-m0.5": {
            "fitness": RET_ALL,
            "ga": {**ENERGY(0.3, 0.5), "box": "support", "support_k": 20},
        },
        "c-GA-support-energy-m0.1": {
            "fitness": RET_ALL,
            "ga": {**ENERGY(0.3, 0.1), "box": "support", "support_k": 20},
        },
        "c-GA-support-energy-m0": {
            "fitness": RET_ALL,
            "ga": {**ENERGY(0.3, 0.0), "box": "support", "support_k": 20},
        },
        # a pessimistic PFM: mean - kappa * std over the CV ensemble (distrust disagreement)
        "c-GA-pess2-energy-r0.3": {
            "fitness": {**RET_ALL, "pessimism": 2.0},
            "ga": ENERGY(0.3, 0.0),
        },
        "c-GA-pess2-support-energy": {
            "fitness": {**RET_ALL, "pessimism": 2.0},
            "ga": {**ENERGY(0.3, 0.0), "box": "support", "support_k": 20},
        },
        "c-GA-pess1-support-energy": {
            "fitness": {**RET_ALL, "pessimism": 1.0},
            "ga": {**ENERGY(0.3, 0.0), "box": "support", "support_k": 20},
        },
        "c-GA-pess2-ret-local": {
            "fitness": {**RET_ALL, "pessimism": 2.0},
            "ga": {"box": "local", "local_radius": 0.1, "temperature": 1.0},
        },
    }
)


def control(name: str) -> str | None:
    """The same pipeline without the GA: the paired control of a GA variant."""
    if "noGA" in name:
        return None
    if name == "paper":
        return "paper-noGA"
    if name == "preset-mcc-plus":
        return "top5-noGA"
    if name.startswith("c-"):  # over the base's own selection: the base without its GA
        return "noGA"
    if name.startswith("base-"):
        return f"{name}+noGA"
    head = name.split("-GA")[0]
    return f"{head}-noGA" if f"{head}-noGA" in VARIANTS else None


PAIRS = [(v, control(v)) for v in VARIANTS if control(v) is not None]


def table(
    env: str,
    results: dict[str, dict[str, Any]],
    seeds: list[int],
    names: list[str],
    pairs: list[tuple[str, str]],
) -> str:
    env_id = ENVS[env].env_id
    modes = EVAL["modes"]
    lines = [
        f"# GAAC variants on {env_id}, paired on the same stage-1 data",
        "",
        f"Produced by: `python benchmarks/improve.py {' '.join(sys.argv[1:])}` ({len(seeds)} "
        f"seeds, {EVAL['episodes']} fresh evaluation episodes per mode and seed).",
        "",
        "| variant | "
        + " | ".join(f"{m}: mean (min seed) | {m}: failed" for m in modes)
        + " | |D_1| | GA improved |",
        "| --- | " + " | ".join("--- | ---" for _ in modes) + " | --- | --- |",
    ]
    for name in names:
        rows = [results.get(f"{env}/{name}/seed{s}") for s in seeds]
        rows = [r for r in rows if r is not None]
        if not rows:
            continue
        cells = []
        for m in modes:
            means = np.array([r["evaluation"][m]["mean"] for r in rows])
            fails = [r["evaluation"][m]["failures"] for r in rows]
            cells += [
                f"{means.mean():.2f} ({means.min():.2f})",
                "n/a" if fails[0] is None else f"{sum(fails)}/{len(rows) * EVAL['episodes']}",
            ]
        d1 = np.mean([r["d_1"] for r in rows])
        imp = np.mean([r["ga_improved_share"] for r in rows])
        lines.append(
            f"| {name} ({len(rows)} seeds) | " + " | ".join(cells) + f" | {d1:.0f} | {imp:.0%} |"
        )
    lines += [
        "",
        "## Paired: GA against the same pipeline without it (same stage-1 data)",
        "",
        "| GA variant | without GA | "
        + " | ".join(f"{m}: mean diff, seeds better" for m in modes)
        + " |",
        "| --- | --- | " + " | ".join("---" for _ in modes) + " |",
    ]
    for a, b in pairs:
        ra = [results.get(f"{env}/{a}/seed{s}") for s in seeds]
        rb = [results.get(f"{env}/{b}/seed{s}") for s in seeds]
        pairs = [(x, y) for x, y in zip(ra, rb, strict=True) if x is not None and y is not None]
        if not pairs:
            continue
        cells = []
        for m in modes:
            d = np.array(
                [x["evaluation"][m]["mean"] - y["evaluation"][m]["mean"] for x, y in pairs]
            )
            cells.append(f"{d.mean():+.2f} ({int((d > 0).sum())}/{len(d)})")
        lines.append(f"| {a} | {b} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = base_parser(__doc__, env="mcc", seeds="0-4", workers=1)
    ap.add_argument("--variants", default=",".join(v for v in VARIANTS if v != "noGA"))
    ap.add_argument(
        "--base",
        default=None,
        help="preset whose stage 1 the variants share (default: the paper preset); "
        "variants then override that preset",
    )
    ap.add_argument(
        "--collector",
        default=None,
        help="stage 1 by this SB3 collector (ppo, trpo, sac, td3): one learner over the whole "
        "budget, as in benchmarks/collectors.py; the table goes to improve-ENV-COLLECTOR-HP.md",
    )
    ap.add_argument("--collector-hp", default="zoo")
    args = parse_args(ap)
    env_id, preset = ENVS[args.env].env_id, ENVS[args.env].paper
    base_name, base_over, suffix = "paper", {}, ""
    if args.base and args.base != preset:
        preset, base_name = args.base, f"base-{args.base}"
        suffix = f"-base-{args.base}"  # the paper-base table (improve-ENV.md) stays as it is
    if args.collector:
        base_over = collector_overrides(preset, env_id, args.collector, args.collector_hp)
        suffix = f"-{args.collector}-{args.collector_hp}"
        base_name = f"base-{preset}{suffix}"
    seeds = parse_seeds(args.seeds)
    names = [n if n != "paper" else base_name for n in args.variants.split(",")]
    root = ROOT / "runs" / "improve"
    grid = GridOptions(out=root, workers=args.workers, progress=False)
    base = [
        Job(
            f"{args.env}/{base_name}/seed{s}",
            FN,
            {
                "preset": preset,
                "env_id": env_id,
                "seed": s,
                "overrides": base_over,
                "stage1_from": None,
            },
        )
        for s in seeds
    ]
    results = grid.run(base)
    prefix = "" if base_name == "paper" else f"{base_name}+"
    jobs = [
        Job(
            f"{args.env}/{prefix}{name}/seed{s}",
            FN,
            {
                "preset": preset,
                "env_id": env_id,
                "seed": s,
                "overrides": {**base_over, **VARIANTS[name]},
                "stage1_from": str(root / args.env / base_name / f"seed{s}" / "run"),
            },
        )
        for name in names
        if name != base_name
        for s in seeds
    ]
    results.update(grid.run(jobs))
    names = [n if n == base_name else f"{prefix}{n}" for n in names]
    pairs = [(prefix + a, prefix + b) for a, b in PAIRS]
    if base_name != "paper":
        pairs.append((base_name, f"{prefix}noGA"))
    text = table(args.env, results, seeds, names, pairs)
    (ROOT / "results" / f"improve-{args.env}{suffix}.md").write_text(text)
    slim = {k: {kk: vv for kk, vv in v.items() if kk != "returns"} for k, v in results.items()}
    (ROOT / "results" / f"improve-{args.env}{suffix}.json").write_text(json.dumps(slim, indent=1))
    print(text)


if __name__ == "__main__":
    main()
