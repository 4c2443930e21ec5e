"""Issue 2 benchmark: the faithful presets end to end, and batched vs one-after-another stage 1.

    python benchmarks/pipeline.py [--mcc-seeds 0-4] [--swimmer-seeds 0-2] [--episodes 100]

Each (preset, seed) result is cached in benchmarks/results/pipeline/ as JSON, so an
interrupted benchmark resumes where it stopped; the table is rewritten after every job to
benchmarks/results/pipeline.md.
"""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

import torch

from gaac import apply_overrides, make_preset, run
from gaac.envs import check_env_id, fit_scaler
from gaac.experiments.bench import base_parser, parse_args, thread_settings, time_rounds, warm_up
from gaac.experiments.grid import parse_seeds

ROOT = Path(__file__).parent
CACHE = ROOT / "results" / "pipeline"
TABLE = ROOT / "results" / "pipeline.md"
PAPER = {"mcc-paper": "95.68 ± 1.15 (30 episodes)", "swimmer-paper": "78.56 ± 29.9 (60 episodes)"}


def run_job(preset: str, seed: int, episodes: int) -> dict:
    path = CACHE / f"{preset}-seed{seed}.json"
    if path.exists():
        return json.loads(path.read_text())
    cfg = apply_overrides(make_preset(preset), {"seed": seed, "evaluation": {"episodes": episodes}})
    result = run(cfg, progress=False)
    summary = result.summary()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=2))
    return summary


def stage1_speed(preset: str, seed: int = 0, remeasure: bool = False) -> dict:
    """Stage 1 of ``preset``: the batched learner vs the same rounds one after the other.

    Each side is timed with torch's default thread count and with one thread, and the
    speed-up compares each side's best (single-round steps are small and run faster on one
    thread; the batched step is large and uses every core).  Measure on a quiet machine.
    """
    path = CACHE / f"stage1-speed-{preset}.json"
    if path.exists() and not remeasure:
        return json.loads(path.read_text())
    cfg = make_preset(preset)
    spec = check_env_id(cfg.env_id, cfg.collect.max_episode_steps)
    scaler, _ = fit_scaler(spec, cfg.collect.scaler_steps, seed)
    warm_up(spec, cfg.collect, scaler, seed)
    batched_s, sequential_s, batched = time_rounds(
        spec, cfg.collect, scaler, seed, thread_settings()
    )
    out = {
        "preset": preset,
        "rounds": cfg.collect.rounds,
        "batched_s": batched_s,
        "batched_steps": batched.env_steps,
        "sequential_s": sequential_s,
        "speedup": min(sequential_s.values()) / min(batched_s.values()),
        "speedup_same_threads": {n: sequential_s[n] / batched_s[n] for n in batched_s},
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}",
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    return out


def fmt_eval(e: dict) -> str:
    fails = "" if e["failures"] is None else f", {e['failures']} failed"
    return f"{e['mean']:.2f} ± {e['std']:.2f}{fails}"


def write_table(rows: list[dict], speed: list[dict], episodes: int) -> None:
    lines = [
        "# Faithful GAAC presets, end to end",
        "",
        "Produced by `python benchmarks/pipeline.py` (`make bench-pipeline`) on "
        f"{platform.machine()} with {os.cpu_count()} CPU cores, no GPU.",
        f"Evaluation: {episodes} fresh seeded episodes per acting mode.",
        "",
        "| preset | seed | successful best ep. | D_o | D_1 | D' | PFM CV R² | GA improved | "
        "stochastic | deterministic (a = μ) | env steps | s: stage1 / stage2 / stage3 / eval / total |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for s in rows:
        succ = s["successful_best_episodes"]
        succ_txt = "n/a" if succ is None else f"{succ}/{s['best_episodes']}"
        sec = s["seconds"]
        lines.append(
            f"| {s['preset']} | {s['seed']} | "
            f"{succ_txt} | "
            f"{s['d_o']} | {s['d_1']} | {s['d_prime']} | {s['pfm_cv_r2']:.3f} | "
            f"{s['ga_improved_share']:.0%} | {fmt_eval(s['evaluation']['stochastic'])} | "
            f"{fmt_eval(s['evaluation']['deterministic'])} | {s['env_steps']} | "
            f"{sec['stage1']:.1f} / {sec['stage2']:.1f} / {sec['stage3']:.1f} / "
            f"{sec['evaluation']:.1f} / {sec['total']:.1f} |"
        )
    lines += [
        "",
        "## Mean over seeds, next to the paper",
        "",
        "| preset | seeds | stochastic mean | deterministic mean | failed (stoch.) | paper |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for preset in dict.fromkeys(s["preset"] for s in rows):
        group = [s for s in rows if s["preset"] == preset]
        st = [s["evaluation"]["stochastic"] for s in group]
        de = [s["evaluation"]["deterministic"] for s in group]
        fails = [e["failures"] for e in st]
        fail_txt = (
            "n/a" if fails[0] is None else f"{sum(fails)} of {sum(e['episodes'] for e in st)}"
        )
        lines.append(
            f"| {preset} | {len(group)} | {sum(e['mean'] for e in st) / len(st):.2f} | "
            f"{sum(e['mean'] for e in de) / len(de):.2f} | {fail_txt} | {PAPER.get(preset, '')} |"
        )
    if speed:
        lines += [
            "",
            "## Stage 1: batched rounds vs the same rounds one after the other",
            "",
            "| preset | rounds | batched s | one-after-another s | speed-up |",
            "| --- | --- | --- | --- | --- |",
        ]
        for sp in speed:
            best_b, best_s = min(sp["batched_s"].values()), min(sp["sequential_s"].values())
            lines.append(
                f"| {sp['preset']} | {sp['rounds']} | {best_b:.1f} | "
                f"{best_s:.1f} | {sp['speedup']:.1f}x |"
            )
        lines += [
            "",
            "Each side's best over torch thread counts (measured on a quiet machine, "
            f"{speed[0].get('machine', '')}); per setting, batched / one after the other:",
            "",
        ]
        for sp in speed:
            cells = [
                f"{n} thread(s): {sp['batched_s'][n]:.1f} s / {sp['sequential_s'][n]:.1f} s "
                f"= {sp['speedup_same_threads'][n]:.1f}x"
                for n in sp["batched_s"]
            ]
            lines.append(f"- {sp['preset']}: " + "; ".join(cells) + ".")
        lines += [
            "",
            "The batched step is memory-bound (the ten stacked 400x400 critics and their Adam "
            "moments do not fit in cache), so each extra round adds its own memory traffic to "
            "every step; `benchmarks/stage1_limit.py` (`stage1-limit.md`) times the update "
            "step against that memory floor.",
        ]
    TABLE.write_text("\n".join(lines) + "\n")


def main() -> None:
    ap = base_parser(__doc__)
    ap.add_argument("--mcc-seeds", default="0-4", help="seeds of mcc-paper, e.g. 0-4 or 0,2,5")
    ap.add_argument("--swimmer-seeds", default="0-2", help="seeds of swimmer-paper, e.g. 0-2")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--no-speed", action="store_true")
    ap.add_argument(
        "--remeasure-speed", action="store_true", help="time stage 1 again (ignore its cache)"
    )
    args = parse_args(ap, seed_flags=("mcc_seeds", "swimmer_seeds"))
    jobs = [("mcc-paper", s) for s in parse_seeds(args.mcc_seeds, "--mcc-seeds")]
    jobs += [("swimmer-paper", s) for s in parse_seeds(args.swimmer_seeds, "--swimmer-seeds")]
    rows, speed = [], []
    for preset, seed in jobs:
        rows.append(run_job(preset, seed, args.episodes))
        s = rows[-1]
        print(
            f"{preset} seed {seed}: stoch {fmt_eval(s['evaluation']['stochastic'])}, "
            f"det {fmt_eval(s['evaluation']['deterministic'])}, {s['seconds']['total']:.1f} s",
            flush=True,
        )
        write_table(rows, speed, args.episodes)
    if not args.no_speed:
        for preset in ("mcc-paper",):
            speed.append(stage1_speed(preset, remeasure=args.remeasure_speed))
            print(f"stage 1 {preset}: speed-up {speed[-1]['speedup']:.1f}x", flush=True)
    write_table(rows, speed, args.episodes)
    print(TABLE.read_text())


if __name__ == "__main__":
    main()
