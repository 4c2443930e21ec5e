"""Issue 4 benchmark: fill the GAAC-vs-baselines table, cheapest jobs first, resumably.

    python benchmarks/compare.py [--envs mcc,swimmer] [--seeds 0-4] [--workers 1]

Job results are cached under benchmarks/runs/compare/KEY/result.json (committed: they are
hours of SAC/TD3, and any clone can rewrite the tables from them); every finished batch
rewrites benchmarks/results/compare-ENV.md, results JSON and learning-curve figures, so the
table fills up over several sittings.  SAC/TD3 jobs checkpoint every 5000 env steps
(KEY/checkpoint.safetensors, not committed), so a stopped sitting resumes its running jobs
exactly where they were.  Each table names the equivalent `gaac benchmark` command.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from gaac.experiments.bench import ENVS, base_parser, env_names, parse_args
from gaac.experiments.compare import (
    PROTOCOLS,
    comparison_table,
    learning_curves_figure,
    run_benchmark,
    same_as_zoo,
)
from gaac.experiments.grid import GridOptions, parse_seeds
from gaac.sb3 import BASELINE_ALGOS

ROOT = Path(__file__).parent
RUNS = ROOT / "runs" / "compare"
RESULTS = ROOT / "results"
# cheapest first: GAAC and the on-policy baselines take seconds, SAC/TD3 minutes per run
BATCHES = [
    (["gaac", "trpo", "ppo", "ars"], ["budget"]),
    (["gaac", "trpo", "ppo", "ars"], ["paper"]),
    # seed by seed, each paper job right after its budget job: it continues that run from
    # where it stopped (compare.HANDOFF, a local file), saving GAAC's budget of env steps
    (["td3", "sac"], ["budget", "paper"]),
]

# GAAC presets beside each env's paper and plus ones: the best measured improved preset
# (mcc-model has its own paired table, model-stage2-mcc.md: its rows here would rerun it)
BEST = {"swimmer": ["swimmer-ars"]}
HP_ALL = "default,zoo,zoo-norm99"

# The paper's Table II (mean episode return of the evaluation episodes, paper protocol)
PAPER_TABLE_II = {
    "mcc": {"gaac": 95.68, "sac": 86.2, "td3": 26.2, "trpo": 66.5, "ppo": -5.9},
    "swimmer": {"gaac": 78.6, "sac": 21.9, "td3": 24.5, "trpo": 26.4, "ppo": 32.2},
}


def summary_table(by_env: dict[str, dict[str, dict]]) -> str:
    """One table over both envs and protocols (a = μ at the budget, online in the paper
    protocol), each cell mean ± std over seeds, next to the paper's Table II."""
    cells: dict[tuple[str, str], dict[str, str]] = {}
    for name, results in by_env.items():
        groups: dict[tuple, list[float]] = {}
        for r in results.values():
            mode = "online" if r["protocol"] == "paper" else "deterministic"
            hp = r["hp"] if r["algo"] != "gaac" else r["hp"].split("-")[1]
            groups.setdefault((r["algo"], hp, r["protocol"]), []).append(
                r["evaluation"][mode]["mean"]
            )
        full = max(map(len, groups.values()))  # a cell with fewer seeds says how many
        for (algo, hp, protocol), scores in groups.items():
            sc = np.array(scores)
            txt = f"{sc.mean():.2f} ± {sc.std():.2f}" + (
                "" if len(sc) == full else f" ({len(sc)} of {full} seeds)"
            )
            cells.setdefault((algo, hp), {})[f"{name}-{protocol}"] = txt
    names = list(by_env)
    head = ["algorithm", "hyper-parameters"]
    for n in names:
        env = ENVS[n].env_id
        head += [f"{env} budget (a = μ)", f"{env} paper protocol", f"{env} paper's Table II"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    order = sorted(cells, key=lambda k: (k[0] != "gaac", k[0], k[1] != "paper", k[1]))
    for algo, hp in order:
        row = [algo, "`" + hp + "`" if algo == "gaac" else hp]
        for n in names:
            paper = PAPER_TABLE_II.get(n, {}).get(algo)
            shown = paper is not None and hp in ("default", "paper")
            row += [
                cells[(algo, hp)].get(f"{n}-budget", "—"),
                cells[(algo, hp)].get(f"{n}-paper", "—"),
                f"{paper}" if shown else "—",
            ]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def write_summary() -> None:
    """benchmarks/results/compare-summary.md from the committed per-env JSON files."""
    by_env = {
        name: json.loads((RESULTS / f"compare-{name}.json").read_text())
        for name in ENVS
        if (RESULTS / f"compare-{name}.json").exists()
    }
    (RESULTS / "compare-summary.md").write_text(
        "# GAAC vs baselines: summary\n\n"
        "Produced by: `python benchmarks/compare.py --tables-only` (from compare-mcc.json and "
        "compare-swimmer.json; 100 fresh episodes per seed at the budget, a = μ; the paper "
        "protocol's online episodes after GAAC's budget, up to 100; mean ± std over seeds). "
        "GAAC's paper preset is `mcc-paper` / `swimmer-paper` (faithful), `plus` the improved "
        "one; the paper ran the library defaults, so its Table II stands beside those rows.\n\n"
        + summary_table(by_env)
        + "\n"
    )


def presets(name: str) -> list[str]:
    """The GAAC presets of an env's table: paper, plus and the best improved one(s)."""
    return [ENVS[name].paper, ENVS[name].plus, *BEST.get(name, [])]


def expected_jobs(name: str, seeds: str, hp: str) -> set[str]:
    """Every job key of the full grid: both GAAC presets and each baseline x hp, per seed."""
    env_id = ENVS[name].env_id
    rows = [f"gaac-{p}" for p in presets(name)]
    rows += [
        f"{a}-{h}" for a in BASELINE_ALGOS for h in hp.split(",") if not same_as_zoo(env_id, a, h)
    ]
    return {
        f"{env_id}/{protocol}/{row}/seed{s}"
        for protocol in PROTOCOLS
        for row in rows
        for s in parse_seeds(seeds)
    }


def write_tables(name: str, seeds: str, hp: str) -> int:
    """Rewrite benchmarks/results/compare-NAME.* from every cached job result."""
    env_id, preset = ENVS[name].env_id, ENVS[name].paper
    out = RUNS / name
    results = {
        str(p.parent.relative_to(out)): json.loads(p.read_text())
        for p in sorted(out.rglob("result.json"))
    }
    command = (
        f"python benchmarks/compare.py --envs {name} --seeds {seeds} --hp {hp} (the cached jobs "
        f"of gaac benchmark --env {env_id} --preset {preset} (and --preset "
        f"{', '.join(presets(name)[1:])}) --algos gaac,sac,td3,ppo,trpo,ars --protocol "
        f"budget,paper --hp {hp} --out {out.relative_to(ROOT.parent)})"
    )
    expected = expected_jobs(name, seeds, hp)
    done = len(expected & set(results))
    status = f" (filled so far: {done} of {len(expected)} jobs)" if done < len(expected) else ""
    (RESULTS / f"compare-{name}.md").write_text(
        f"# GAAC vs baselines on {env_id}{status}\n\n" + comparison_table(results, command) + "\n"
    )
    slim = {
        k: {kk: vv for kk, vv in v.items() if kk not in ("curve", "_job")}
        for k, v in results.items()
    }
    (RESULTS / f"compare-{name}.json").write_text(json.dumps(slim, indent=1))
    for fig in learning_curves_figure(results, out / "learning-curves"):
        shutil.copy(fig, RESULTS / fig.name)
    return len(results)


def main() -> None:
    ap = base_parser(__doc__, envs="mcc,swimmer", seeds="0-4", workers=1)
    ap.add_argument("--hp", default=HP_ALL)
    ap.add_argument("--algos", default="gaac,trpo,ppo,ars,td3,sac", help="baselines to run")
    ap.add_argument("--protocols", default="budget,paper")
    ap.add_argument(
        "--tables-only",
        action="store_true",
        help="rewrite the tables from the cached jobs, run nothing",
    )
    args = parse_args(ap)
    seeds, names = parse_seeds(args.seeds), env_names(args.envs)
    if args.tables_only:
        for name in names:
            print(f"{name}: {write_tables(name, args.seeds, args.hp)} jobs in the table")
        write_summary()
        return
    wanted, wanted_protocols = set(args.algos.split(",")), set(args.protocols.split(","))
    for batch_algos, protocols in BATCHES:
        batch_algos = [a for a in batch_algos if a in wanted]
        protocols = [p for p in protocols if p in wanted_protocols]
        if not batch_algos or not protocols:
            continue
        for name in names:
            grid = GridOptions(out=RUNS / name, workers=args.workers, progress=False)
            for preset in presets(name):
                run_benchmark(
                    grid,
                    ENVS[name].env_id,
                    preset,
                    algos=["gaac", *batch_algos],
                    seeds=seeds,
                    protocols=protocols,
                    hps=args.hp.split(","),
                )
            n = write_tables(name, args.seeds, args.hp)
            print(f"{name}: {n} jobs done ({batch_algos}, {protocols})", flush=True)
            write_summary()


if __name__ == "__main__":
    main()
