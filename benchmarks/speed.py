"""Issue 7 speed benchmark: every figure a ratio measured in the same run.

    python benchmarks/speed.py [--quick] [--out DIR]        (make bench-speed)
    python benchmarks/speed.py --improved mcc-model,swimmer-ars
    python benchmarks/speed.py --model-stage mcc-model [--model-seeds 0,1,2]

``--improved`` measures only the named presets' whole runs (stage 1 to evaluation) against
the SB3 reference of their env trained for the same env steps (Swimmer: PPO zoo,
MountainCar: TRPO zoo), and adds them to the existing speed.json / speed.md.
``--model-stage`` times stage 2's model route of the named presets in parts (the dynamics
fit, and the model rollouts of one GA population with and without the compaction of ended
rollouts), also added to the existing files.

Writes benchmarks/results/speed.md (and speed.json).  Run it on a quiet machine: other
processes on the two cores change every number.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from gaac import apply_overrides, run
from gaac.collect import collect
from gaac.config import GAConfig
from gaac.distill import new_policy
from gaac.envs import StateScaler, check_env_id, fit_scaler, make_env
from gaac.evaluate import evaluate
from gaac.experiments.baselines import train
from gaac.experiments.bench import base_parser, clock, thread_settings, time_rounds, warm_up
from gaac.fitness import fit_fitness
from gaac.ga import evolve
from gaac.presets import make_preset

ROOT = Path(__file__).parent / "results"
STAGES = ("scaler", "stage1", "stage2", "stage3", "evaluation", "total")


def train_seconds(sec: dict) -> float:
    """Stages 1-3 with the scaler's rollout, evaluation excluded."""
    return sec["scaler"] + sec["stage1"] + sec["stage2"] + sec["stage3"]


def raw_sim(env_id: str, steps: int, limit: int, min_steps: int = 50_000) -> float:
    """Seconds for ``steps`` random-action steps of the bare environment (the limit).

    Timed over at least ``min_steps`` steps and scaled, so a short row is not a few
    milliseconds of noise.
    """
    env = make_env(env_id, limit)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    low, high = env.action_space.low, env.action_space.high
    n = max(steps, min_steps)
    actions = rng.uniform(low, high, (n, *low.shape)).astype(np.float32)
    t = time.perf_counter()
    for a in actions:
        _, _, te, tr, _ = env.step(a)
        if te or tr:
            env.reset()
    return (time.perf_counter() - t) * steps / n


def stage1_table(rounds: list[int], limit: int) -> list[dict]:
    """Per M: the batched learner, the same M rounds one after the other, and the raw sim.

    Both learners are timed with torch's default threads and with one thread (small
    single-round steps run faster on one thread; the batched one on all cores), and each
    side's best is compared, so neither is handicapped by the setting.
    """
    cfg = make_preset("mcc-paper")
    spec = check_env_id(cfg.env_id, limit)
    scaler, _ = fit_scaler(spec, 1000, 0)
    warm_up(spec, cfg.collect, scaler)
    settings = thread_settings()
    rows = []
    for m in rounds:
        c = dataclasses.replace(
            cfg.collect, rounds=m, episodes_per_round=1, max_episode_steps=limit
        )
        t_b, t_s, res = time_rounds(spec, c, scaler, 0, settings)
        t_raw = raw_sim(spec.env_id, res.env_steps, limit)
        best_b, best_s = min(t_b.values()), min(t_s.values())
        rows.append(
            {
                "rounds": m,
                "steps": res.env_steps,
                "batched_s": t_b,
                "sequential_s": t_s,
                "batched_steps_per_s": res.env_steps / best_b,
                "sequential_steps_per_s": res.env_steps / best_s,
                "raw_sim_steps_per_s": res.env_steps / t_raw,
                "batched_vs_sequential": best_s / best_b,
                "batched_vs_raw": best_b / t_raw,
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


def sb3_rate(algo: str, hp: str, steps: int) -> float:
    """SB3 training steps per second on MountainCar (``hp``: 'default' or 'zoo')."""
    spec = check_env_id("MountainCarContinuous-v0")
    _, _, _, secs = train(spec, algo, hp, 0, steps)
    return steps / secs


def pipeline_seconds(preset: str, seed: int = 0, episodes: int = 100) -> dict:
    """Wall-clock per stage of one whole ``gaac run --preset PRESET`` in this process."""
    cfg = apply_overrides(make_preset(preset), {"seed": seed, "evaluation": {"episodes": episodes}})
    summary = run(cfg, progress=False).summary()
    return {"preset": preset, "seconds": summary["seconds"], "env_steps": summary["env_steps"]}


IMPROVED_REFERENCE = {"Swimmer-v5": ("ppo", "zoo"), "MountainCarContinuous-v0": ("trpo", "zoo")}
"""The SB3 run each improved preset's whole run is timed against (the issues' references)."""


def improved_row(preset: str, seed: int = 0, episodes: int = 100) -> dict:
    """One improved preset's whole run, and its env's SB3 reference trained (really, not
    extrapolated) for the same env steps, in this process; the load average says how busy
    the machine was."""
    e = pipeline_seconds(preset, seed, episodes)
    cfg = make_preset(preset)
    env_id = cfg.env_id
    algo, hp = IMPROVED_REFERENCE[env_id]
    spec = check_env_id(env_id, cfg.collect.max_episode_steps)
    _, _, _, secs = train(spec, algo, hp, seed, e["env_steps"])
    return {**e, "env_id": env_id, "reference": f"{algo}/{hp}", "reference_s": secs,
            "load": os.getloadavg()[0]}  # fmt: skip


def profile_top(fn, rows: int = 8) -> list[dict]:
    """torch.profiler over one call of ``fn``: the ops with the most self CPU time."""
    from torch.profiler import ProfilerActivity, profile

    fn()  # warm
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        t, _ = clock(fn)
    ops = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    return [
        {
            "op": e.key,
            "calls": e.count,
            "self_ms": e.self_cpu_time_total / 1e3,
            "share": e.self_cpu_time_total / 1e6 / t,
        }
        for e in ops[:rows]
    ] + [{"op": "(wall clock of the profiled call)", "calls": 1, "self_ms": t * 1e3, "share": 1.0}]


def profiles(quick: bool) -> dict[str, list[dict]]:
    """Where the time goes: stage 1 at M = 10 (300-step rounds) and the 200-sample GA."""
    cfg = make_preset("mcc-paper")
    limit = 100 if quick else 300
    spec = check_env_id(cfg.env_id, limit)
    scaler, _ = fit_scaler(spec, 1000, 0)
    c = dataclasses.replace(cfg.collect, rounds=10, episodes_per_round=1, max_episode_steps=limit)
    data = collect(spec, c, scaler, 0).data
    model = fit_fitness(data, dataclasses.replace(cfg.fitness, max_epochs=5), 0).model
    lo, hi = torch.as_tensor(data.theta.min(0)), torch.as_tensor(data.theta.max(0))
    idx = np.arange(200) % len(data)
    st, th = torch.as_tensor(data.obs[idx]), torch.as_tensor(data.theta[idx])
    g = GAConfig(stop_tol=0.0)
    return {
        "stage 1, M = 10": profile_top(lambda: collect(spec, c, scaler, 0)),
        "GA, 200 samples": profile_top(
            lambda: evolve(st, th, model, lo, hi, g, torch.Generator().manual_seed(0))
        ),
    }


SB3_RATES = [("sac", "default"), ("td3", "default"), ("ppo", "default"), ("trpo", "zoo")]
"""The issue's references: SB3 SAC (and TD3, PPO) with library defaults, TRPO with the zoo's
MountainCar settings."""


def targets(o: dict) -> list[dict]:
    """Issue 7's targets, each with the measured figure and whether it is met."""
    m10 = next((r for r in o["stage1"] if r["rounds"] == 10), o["stage1"][-1])
    rows = [
        {
            "target": f"stage 1 at M = {m10['rounds']} within 4x of the raw simulation of its steps",
            "measured": f"{m10['batched_vs_raw']:.0f}x the raw simulation time",
            "met": m10["batched_vs_raw"] <= 4.0,
        },
        {
            "target": "vectorised GA at least 50x faster than the per-sample loop",
            "measured": f"{o['ga_loop']['speedup']:.1f}x",
            "met": o["ga_loop"]["speedup"] >= 50.0,
        },
    ]
    mcc = next((e for e in o["end_to_end"] if e["preset"] == "mcc-paper"), None)
    if mcc is not None:
        train_s = train_seconds(mcc["seconds"])
        rates = o["sb3_steps_per_s"]
        trpo = mcc["env_steps"] / rates["trpo/zoo"]
        sac = mcc["env_steps"] / rates["sac/default"]
        rows += [
            {
                "target": "mcc-paper stages 1-3 no slower than zoo TRPO on the same steps",
                "measured": f"{train_s:.1f} s vs {trpo:.1f} s ({trpo / train_s:.2f}x)",
                "met": train_s <= trpo,
            },
            {
                "target": "mcc-paper stages 1-3 at least 10x faster than SB3 SAC on the same steps",
                "measured": f"{train_s:.1f} s vs {sac:.0f} s ({sac / train_s:.1f}x)",
                "met": sac / train_s >= 10.0,
            },
        ]
    return rows


def model_stage_row(preset: str, seed: int = 0, population: int = 32) -> dict:
    """The model route's parts on ``preset``'s stage 1 (seed ``seed``): the dynamics fit, and
    one GA population (``population`` head perturbations of the starting policy inside the
    preset's box, its training start states and noise) scored with the rollouts that drop
    ended (candidate, start) columns and with the grouped ones that run every column."""
    from gaac.policy_search import fit_search_model, scorer
    from gaac.progress import Reporter
    from gaac.rollouts import _grouped_returns, flat_weights, gene_index, model_returns

    cfg = apply_overrides(
        make_preset(preset),
        {
            "seed": seed,
            "ga": {"enabled": False},
            "model": {"route": "off"},
            "evaluation": {"episodes": 1},
        },
    )
    res = run(cfg, progress=False)  # stage 1 and the policy trained on W_1: the search's start
    m = make_preset(preset).model
    start = time.perf_counter()
    dyn = fit_search_model(res.stage1.data, res.spec, m, seed, "cpu", Reporter(False))
    fit_s = time.perf_counter() - start
    sc = scorer(res.policy, dyn.model, res.stage1.data, res.spec.max_episode_steps, m, seed)
    base, idx = flat_weights(res.policy), gene_index(res.policy, m.genes)
    gen = torch.Generator().manual_seed(seed)
    flats = base.expand(population, -1).clone()
    flats[:, idx] += m.radius * (2 * torch.rand(population, len(idx), generator=gen) - 1)
    row = {"preset": preset, "seed": seed, "fit_s": fit_s, "fit_epochs": dyn.epochs.tolist()}
    T, K, E = res.spec.max_episode_steps, m.starts, m.members
    for _ in range(2):  # alternating, the faster of two each: less at the mercy of the load
        for name, fn in (("compacted", model_returns), ("grouped", _grouped_returns)):
            clock_s = time.perf_counter()
            fn(dyn.model, res.policy, flats, sc.train_starts, sc.train_noise, m.action_noise)
            took = time.perf_counter() - clock_s
            row[f"{name}_s"] = min(row.get(f"{name}_s", took), took)
    row["rows"] = population * K * E
    row["nominal_row_steps"] = population * K * E * T
    row["load"] = os.getloadavg()[0]
    return row


def main() -> None:
    ap = base_parser(__doc__, out=ROOT)
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke check)")
    ap.add_argument("--improved", default="", help="comma-separated presets: only these, added")
    ap.add_argument(
        "--model-stage",
        default="",
        help="comma-separated presets: their model route's parts, added",
    )
    ap.add_argument("--model-seeds", default="0,1,2", help="the seeds of --model-stage's rows")
    args = ap.parse_args()
    if args.model_stage:
        path = args.out / "speed.json"
        out = json.loads(path.read_text())
        rows = {(r["preset"], r["seed"]): r for r in out.get("model_stage", [])}
        for preset in args.model_stage.split(","):
            for seed in (int(v) for v in args.model_seeds.split(",")):
                rows[preset, seed] = model_stage_row(preset, seed)
                print(rows[preset, seed], flush=True)
        out["model_stage"] = list(rows.values())
        path.write_text(json.dumps(out, indent=1))
        (args.out / "speed.md").write_text(render(out))
        return
    if args.improved:
        path = args.out / "speed.json"
        out = json.loads(path.read_text())
        rows = {r["preset"]: r for r in out.get("improved", [])}
        for preset in args.improved.split(","):
            rows[preset] = improved_row(preset)
            print(rows[preset], flush=True)
        out["improved"] = list(rows.values())
        path.write_text(json.dumps(out, indent=1))
        (args.out / "speed.md").write_text(render(out))
        return
    q = args.quick
    out: dict = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, torch "
        f"{torch.__version__}, {torch.get_num_threads()} threads"
    }
    out["stage1"] = stage1_table([1, 2, 5] if q else [1, 2, 5, 10, 20], 100 if q else 300)
    out["ga"], out["ga_loop"] = ga_table([50, 200] if q else [100, 500, 2000], [20, 50])
    out["evaluation"] = eval_table(20 if q else 100)
    presets = ["smoke"] if q else ["mcc-paper", "swimmer-paper"]
    out["end_to_end"] = [pipeline_seconds(p, 0, 10 if q else 100) for p in presets]
    out["sb3_steps_per_s"] = {
        f"{a}/{hp}": sb3_rate(a, hp, 500 if q or a in ("sac", "td3") else 10000)
        for a, hp in SB3_RATES
    }
    out["targets"] = targets(out)
    out["profiles"] = profiles(q)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "speed.json").write_text(json.dumps(out, indent=1))
    (args.out / "speed.md").write_text(render(out))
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
    settings = list(o["stage1"][0]["batched_s"])
    lines += [
        "",
        "Each learner's steps/s is its best over torch thread counts "
        f"({', '.join(settings)}); seconds per setting (batched / one after the other):",
        "",
        "| rounds M | " + " | ".join(f"{n} thread(s)" for n in settings) + " |",
        "| --- | " + " | ".join("---" for _ in settings) + " |",
    ]
    for r in o["stage1"]:
        cells = [f"{r['batched_s'][n]:.2f} / {r['sequential_s'][n]:.2f}" for n in settings]
        lines.append(f"| {r['rounds']} | " + " | ".join(cells) + " |")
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
    lines += [
        "",
        "## End to end: wall-clock per stage (seed 0, measured in this run)",
        "",
        "| preset | env steps | " + " | ".join(STAGES) + " |",
        "| --- | --- | " + " | ".join("---" for _ in STAGES) + " |",
    ]
    for e in o["end_to_end"]:
        sec = e["seconds"]
        lines.append(
            f"| {e['preset']} | {e['env_steps']} | "
            + " | ".join(f"{sec.get(k, float('nan')):.1f}" for k in STAGES)
            + " |"
        )
    lines += [
        "",
        "GAAC stages 1-3 (scaler included, evaluation excluded) against SB3 on MountainCar at "
        "its rate measured here, extrapolated to the same env steps:",
        "",
        "| preset | algorithm | hyper-parameters | SB3 steps/s | SB3 seconds | GAAC seconds "
        "| GAAC faster by |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for e in o["end_to_end"]:
        if not e["preset"].startswith(("mcc", "smoke")):
            continue
        train_s = train_seconds(e["seconds"])
        for key, rate in o["sb3_steps_per_s"].items():
            algo, hp = key.split("/")
            t = e["env_steps"] / rate
            lines.append(
                f"| {e['preset']} | {algo} | {hp} | {rate:.0f} | {t:.1f} | {train_s:.1f} | "
                f"{t / train_s:.2f}x |"
            )
    if o.get("improved"):
        lines += [
            "",
            "## Improved presets: the whole run against SB3 on the same env steps",
            "",
            "Measured by `python benchmarks/speed.py --improved PRESETS` (seed 0, 100 evaluation"
            " episodes; the SB3 reference trained for the run's env steps in the same process;"
            " load = the 1-minute load average at the end: about 2 is this job alone on the 2 cores).",
            "",
            "| preset | env steps | stage 1 s | stage 2 s | stage 3 s | evaluation s | whole run s "
            "| SB3 reference | its training s | GAAC / SB3 | load |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for e in o["improved"]:
            sec = e["seconds"]
            lines.append(
                f"| {e['preset']} | {e['env_steps']} | {sec['stage1']:.1f} | {sec['stage2']:.1f} "
                f"| {sec['stage3']:.1f} | {sec['evaluation']:.1f} | {sec['total']:.1f} | "
                f"{e['reference']} | {e['reference_s']:.1f} | "
                f"{sec['total'] / e['reference_s']:.2f}x | {e['load']:.1f} |"
            )
    if o.get("model_stage"):
        lines += [
            "",
            "## Stage 2's model route in parts",
            "",
            "Measured by `python benchmarks/speed.py --model-stage PRESETS --model-seeds 0,1,2`: the dynamics"
            " ensemble's fit on D_o, then one GA population of 32 head perturbations scored in the"
            " model (32 training start states × 5 members each, up to the time limit): rollouts"
            " that drop a (candidate, start) once every member's survival is exactly 0, and the"
            " grouped rollouts that run every column to the common stop (the same returns; the"
            " faster of two alternating timings each).  A column ends only once every member's"
            " termination probability has reached exactly 1 on the way, so the gain depends on"
            " the fitted model."
            " Row-steps/s counts every column to the time limit, so both rates are comparable.",
            "",
            "| preset | seed | model fit s | epochs (members) | population score s, compacted "
            "| grouped | speed-up | row-steps/s, compacted | load |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for e in o["model_stage"]:
            lines.append(
                f"| {e['preset']} | {e['seed']} | {e['fit_s']:.1f} | {', '.join(map(str, e['fit_epochs']))} | "
                f"{e['compacted_s']:.2f} | {e['grouped_s']:.2f} | "
                f"{e['grouped_s'] / e['compacted_s']:.2f}x | "
                f"{e['nominal_row_steps'] / e['compacted_s']:.3g} | {e['load']:.1f} |"
            )
    for name, ops in o.get("profiles", {}).items():
        lines += [
            "",
            f"## Profile: {name} (torch.profiler, self CPU time of the top ops)",
            "",
            "| op | calls | self ms | share of wall clock |",
            "| --- | --- | --- | --- |",
        ]
        lines += [
            f"| `{e['op']}` | {e['calls']} | {e['self_ms']:.1f} | {e['share']:.0%} |" for e in ops
        ]
    lines += ["", "## Targets (issue 7)", "", "| target | measured | met |", "| --- | --- | --- |"]
    lines += [
        f"| {t['target']} | {t['measured']} | {'yes' if t['met'] else 'no'} |" for t in o["targets"]
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
