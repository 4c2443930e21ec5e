"""Check at full scale that a paper-protocol SAC/TD3 job may continue its budget job's run.

    python benchmarks/handoff_check.py --env mcc --algo sac --hp zoo --seed 1

``benchmarks/compare.py`` lets the paper protocol's run (100 episodes) start from the state
where the budget protocol's run of the same algorithm, settings and seed stopped
(``compare.HANDOFF``), because SB3's off-policy loop takes the same rollouts and gradient
steps whatever the run's length.  ``tests/test_sb3_resume.py`` checks this on a few hundred
steps; this script checks it on a real cached job: it reruns the budget job in a scratch
folder, then (1) its training episodes must be the first episodes of the cached paper job's
learning curve, bit for bit, and (2) the paper job continued from its hand-off must give the
cached paper result exactly (curve, online evaluation, env steps).  It also says whether the
rerun budget job reproduces the cached budget result (it will not where that was made with
another torch thread count).  Results: ``benchmarks/results/handoff-check.md`` (appended).
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

from gaac.experiments.bench import ENVS, base_parser, parse_args
from gaac.experiments.compare import HANDOFF
from gaac.experiments.grid import Job, current_fn, run_grid
from gaac.sb3 import ALGOS, HP_SETS, ON_POLICY

ROOT = Path(__file__).parent
RUNS = ROOT / "runs" / "compare"


def main() -> None:
    ap = base_parser(__doc__, env="mcc")
    ap.add_argument("--algo", default="sac", choices=[a for a in ALGOS if a not in ON_POLICY])
    ap.add_argument("--hp", default="zoo", choices=HP_SETS)
    ap.add_argument("--seed", type=int, default=1)
    args = parse_args(ap)
    env_id, tail = ENVS[args.env].env_id, f"{args.algo}-{args.hp}/seed{args.seed}"
    cached = {
        p: json.loads((RUNS / args.env / env_id / p / tail / "result.json").read_text())
        for p in ("budget", "paper")
    }
    scratch = Path(tempfile.mkdtemp(prefix="handoff-check-"))
    try:
        rows = check(env_id, tail, cached, scratch)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    out = ROOT / "results" / "handoff-check.md"
    if not out.exists():
        out.write_text("# Paper-protocol SAC/TD3 runs continued from the budget run\n\n")
    with out.open("a") as f:
        f.write(f"## {env_id} {tail} ({time.strftime('%Y-%m-%d')})\n\n")
        f.write(f"`python benchmarks/handoff_check.py --env {args.env} --algo {args.algo} ")
        f.write(f"--hp {args.hp} --seed {args.seed}`\n\n")
        f.writelines(f"- {r}\n" for r in rows)
        f.write("\n")
    print("\n".join(rows))


def check(env_id: str, tail: str, cached: dict, scratch: Path) -> list[str]:
    rows = []

    def run(protocol: str) -> dict:
        job = cached[protocol]["_job"]
        j = Job(f"{env_id}/{protocol}/{tail}", current_fn(job["fn"]), job["kwargs"])
        clock = time.perf_counter()
        result = run_grid([j], scratch, workers=1, progress=False)[j.key]
        rows.append(f"{protocol} job rerun: {time.perf_counter() - clock:.0f} s")
        return result

    budget, paper = run("budget"), cached["paper"]
    n = len(budget["curve"])
    prefix = min(n, len(paper["curve"]))
    same = budget["curve"][:prefix] == paper["curve"][:prefix]
    rows.append(
        f"(1) the rerun budget job's {n} training episodes ({budget['env_steps']} steps) are "
        f"the cached paper curve's first {prefix}: {same}"
    )
    repro = all(budget[k] == cached["budget"][k] for k in ("curve", "evaluation", "env_steps"))
    means = [r["evaluation"]["deterministic"]["mean"] for r in (budget, cached["budget"])]
    rows.append(
        f"rerun budget job == cached budget result: {repro} (deterministic evaluation "
        f"{means[0]:.2f} rerun, {means[1]:.2f} cached)"
    )
    handoff = scratch / env_id / "budget" / tail / HANDOFF
    if n >= len(paper["curve"]):
        rows.append("(2) not applicable: the budget run already holds the paper run's episodes")
        return rows
    rows.append(f"hand-off written: {handoff.is_file()}")
    again = run("paper")
    used = not handoff.exists()
    equal = {k: again[k] == paper[k] for k in ("curve", "evaluation", "env_steps")}
    rows.append(
        f"(2) paper job continued from the hand-off (consumed: {used}) == cached paper result: "
        f"{equal}; its train seconds {again['train_seconds']:.0f} include the budget run's"
    )
    return rows


if __name__ == "__main__":
    main()
