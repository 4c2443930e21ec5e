"""Issue 7 speed benchmark: every figure a ratio measured in the same run.

    python benchmarks/speed.py [--quick]        (make bench-speed)

Writes benchmarks/results/speed.md (and speed.json).  Run it on a quiet machine: other
processes on the two cores change every number.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from gaac.collect import collect
from gaac.config import GAConfig, make_preset
from gaac.envs import check_env_id, fit_scaler, make_env
from gaac.evaluate import evaluate
from gaac.fitness import fit_fitness
from gaac.ga import evolve

ROOT = Path(__file__).parent / "results"


def clock(fn):
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def raw_sim(env_id: str, steps: int, limit: int) -> float:
    """Seconds for ``steps`` random-action steps of the bare environment (the limit)."""
    env = make_env(env_id, limit)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high
    actions = rng.uniform(low, high, (steps, *low.shape)).astype(np.float32)
    t = time.perf_counter()
    for a in actions:
        _, _, te, tr, _ = env.step(a)
        if te or tr:
            env.reset()
    return time.perf_counter() - t


def stage1_table(rounds: list[int], limit: int) -> list[dict]:
    cfg = make_preset("mcc-paper")
    spec = check_env_id(cfg.env_id, limit)
    scaler, _ = fit_scaler(spec, 1000, 0)
    rows = []
    for m in rounds:
        c = dataclasses.replace(
            cfg.collect, rounds=m, episodes_per_round=1, max_episode_steps=limit
        )
        t_b, res = clock(lambda c=c: collect(spec, c, scaler, 0))
        t_s = sum(
            clock(lambda c=c, r=r: collect(spec, c, scaler, 0, round_ids=[r]))[0] for r in range(m)
        )
        t_raw = raw_sim(spec.env_id, res.env_steps, limit)
        rows.append(
            {
                "rounds": m,
                "steps": res.env_steps,
                "batched_steps_per_s": res.env_steps / t_b,
                "sequential_steps_per_s": res.env_steps / t_s,
                "raw_sim_steps_per_s": res.env_steps / t_raw,
                "batched_vs_sequential": t_s / t_b,
                "batched_vs_raw": t_b / t_raw,
            }
        )
    return rows


def ga_table(sizes: list[int], populations: list[int]) -> tuple[list[dict], dict]:
    cfg = make_preset("mcc-paper")
    spec = check_env_id(cfg.env_id, 300)
    scaler, _ = fit_scaler(spec, 1000, 0)
    c = dataclasses.replace(cfg.collect, rounds=4, episodes_per_round=1, max_episode_steps=300)
    data = collect(spec, c, scaler, 0).data
    model = fit_fitness(data, dataclasses.replace(cfg.fitness, max_epochs=5), 0).model
    lo, hi = torch.as_tensor(data.theta.min(0)), torch.as_tensor(data.theta.max(0))
    rows = []
    for P in sizes:
        idx = np.arange(P) % len(data)
        s, th = torch.as_tensor(data.obs[idx]), torch.as_tensor(data.theta[idx])
        for J in populations:
            g = GAConfig(population=J, parents=J // 2, stop_tol=0.0)
            t, res = clock(
                lambda s=s, th=th, g=g: evolve(
                    s, th, model, lo, hi, g, torch.Generator().manual_seed(0)
                )
            )
            evals = P * J + int(res.generations.sum()) * g.parents + P
            rows.append({"samples": P, "J": J, "seconds": t, "evals_per_s": evals / t})
    # the reference: the same GA one sample at a time (kept only here, as the baseline)
    P = 200
    idx = np.arange(P) % len(data)
    s, th = torch.as_tensor(data.obs[idx]), torch.as_tensor(data.theta[idx])
    g = GAConfig(stop_tol=0.0)
    t_vec, _ = clock(lambda: evolve(s, th, model, lo, hi, g, torch.Generator().manual_seed(0)))
    t_loop, _ = clock(
        lambda: [
            evolve(s[i : i + 1], th[i : i + 1], model, lo, hi, g, torch.Generator().manual_seed(i))
            for i in range(P)
        ]
    )
    return rows, {"samples": P, "vectorised_s": t_vec, "loop_s": t_loop, "speedup": t_loop / t_vec}


def eval_table(episodes: int) -> dict:
    from gaac.distill import new_policy
    from gaac.envs import StateScaler

    spec = check_env_id("MountainCarContinuous-v0", 300)
    policy = new_policy(spec, (40, 40), StateScaler.identity(spec.obs_dim)).eval()
    t_vec, _ = clock(lambda: evaluate(policy, spec, episodes, 0, True, batch=episodes))
    t_one, _ = clock(lambda: evaluate(policy, spec, episodes, 0, True, batch=1))
    return {
        "episodes": episodes,
        "vector_eps_per_s": episodes / t_vec,
        "one_at_a_time_eps_per_s": episodes / t_one,
        "speedup": t_one / t_vec,
    }


def sb3_rate(algo: str, steps: int) -> float:
    from gaac.experiments.baselines import train

    spec = check_env_id("MountainCarContinuous-v0")
    _, _, _, secs = train(spec, algo, "default", 0, steps)
    return steps / secs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke check)")
    args = ap.parse_args()
    q = args.quick
    out: dict = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, torch "
        f"{torch.__version__}, {torch.get_num_threads()} threads"
    }
    out["stage1"] = stage1_table([1, 2, 5] if q else [1, 2, 5, 10, 20], 100 if q else 300)
    out["ga"], out["ga_loop"] = ga_table([50, 200] if q else [100, 500, 2000], [20, 50])
    out["evaluation"] = eval_table(20 if q else 100)
    pipe = Path(__file__).parent / "results" / "pipeline"
    runs = [json.loads(p.read_text()) for p in sorted(pipe.glob("mcc-paper-seed*.json"))]
    if runs:
        out["mcc_paper_seconds"] = {
            k: float(np.mean([r["seconds"][k] for r in runs])) for k in runs[0]["seconds"]
        }
        out["mcc_paper_steps"] = float(np.mean([r["env_steps"] for r in runs]))
    out["sb3_steps_per_s"] = {a: sb3_rate(a, 500 if q else 3000) for a in ("sac", "ppo", "trpo")}
    ROOT.mkdir(parents=True, exist_ok=True)
    (ROOT / "speed.json").write_text(json.dumps(out, indent=1))
    (ROOT / "speed.md").write_text(render(out))
    print(render(out))


def render(o: dict) -> str:
    lines = [
        "# Speed",
        "",
        f"Produced by `python benchmarks/speed.py` on {o['machine']}.",
        "",
        "## Stage 1: batched learner vs rounds one after the other vs raw simulation",
        "",
        "| rounds M | env steps | batched steps/s | one-after-another steps/s | "
        "raw env steps/s | batched speed-up | batched time / raw sim time |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in o["stage1"]:
        lines.append(
            f"| {r['rounds']} | {r['steps']} | {r['batched_steps_per_s']:.0f} | "
            f"{r['sequential_steps_per_s']:.0f} | {r['raw_sim_steps_per_s']:.0f} | "
            f"{r['batched_vs_sequential']:.1f}x | {r['batched_vs_raw']:.0f}x |"
        )
    g = o["ga_loop"]
    lines += [
        "",
        "## Stage 2: GA",
        "",
        f"Vectorised GA vs the same GA one sample at a time ({g['samples']} samples, J=50, "
        f"20 generations): {g['vectorised_s']:.2f} s vs {g['loop_s']:.2f} s, "
        f"**{g['speedup']:.0f}x**.",
        "",
        "| samples | J | seconds | PFM candidate evaluations/s |",
        "| --- | --- | --- | --- |",
    ]
    for r in o["ga"]:
        lines.append(f"| {r['samples']} | {r['J']} | {r['seconds']:.2f} | {r['evals_per_s']:.0f} |")
    e = o["evaluation"]
    lines += [
        "",
        "## Evaluation",
        "",
        f"{e['episodes']} episodes: vector env {e['vector_eps_per_s']:.1f} episodes/s, one "
        f"env at a time {e['one_at_a_time_eps_per_s']:.1f} episodes/s "
        f"(**{e['speedup']:.1f}x**).",
    ]
    if "mcc_paper_seconds" in o:
        s = o["mcc_paper_seconds"]
        train_s = s["scaler"] + s["stage1"] + s["stage2"] + s["stage3"]
        steps = o["mcc_paper_steps"]
        sb3 = o["sb3_steps_per_s"]
        lines += [
            "",
            "## End to end: mcc-paper (mean of benchmarks/results/pipeline/)",
            "",
            "| stage | seconds |",
            "| --- | --- |",
        ]
        lines += [f"| {k} | {v:.1f} |" for k, v in s.items()]
        lines += [
            "",
            f"Stages 1-3 train on {steps:.0f} env steps in {train_s:.1f} s "
            f"({steps / train_s:.0f} steps/s). SB3 on MountainCar at its measured "
            "rate, extrapolated to the same steps:",
            "",
            "| algorithm | steps/s | seconds for the same steps | GAAC faster by |",
            "| --- | --- | --- | --- |",
        ]
        for a, rate in sb3.items():
            t = steps / rate
            lines.append(f"| {a} | {rate:.0f} | {t:.0f} | {t / train_s:.1f}x |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
