"""Stage 2 judged in a learned model (preset mcc-model) against no GA, paired by seed.

    python benchmarks/model_stage2.py [--env mcc] [--seeds 0-9] [--variants model,...]
                                      [--workers 1] [--eval-episodes 100]

Per seed, the base preset runs once with the GA off (``base``: stage 3 on W_1, a = mu); every
variant reruns stages 2-3 with the model route on that same stage-1 data, starting from that
same policy, so each difference is the variant's own.  A variant that collects its own way
(``collect``) gets a stage 1 of its own (``stage1-<variant>``: the base preset with it), and
its no-GA pair and model route run on that.  Jobs are cached under
benchmarks/runs/model-stage2/ (resumable); the tables go to
benchmarks/results/model-stage2-ENV.md and .json: the paired returns per seed, and the
model's accuracy (one-step and H-step errors, how its returns rank real ones).
Tune on seeds >= 100; report on 0-9.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from gaac.artifacts import write_json, write_text
from gaac.experiments.bench import ENVS, base_parser, parse_args
from gaac.experiments.grid import GridOptions, Job, parse_seeds
from gaac.presets import MCC_MODEL_V1

ROOT = Path(__file__).parent
SWIM = {"route": "policy"}
VARIANTS: dict[str, dict[str, Any]] = {
    # every variant is an override of mcc-model as it was before the scale gene
    # (presets.MCC_MODEL_V1, stage 1 in 10 rounds of 3, no success guard); 'success-guard' is
    # mcc-model since late 2026-12-22 ('s30' from earlier that day, 'auto-loss' from
    # 2026-12-20, 'succ' from 2026-12-19, 'scale-rho012' from 2026-12-18, 'scale' earlier that
    # day)
    "model": {},  # mcc-model before the scale gene (balance probes since 2026-12-17: = probes-near)
    "model-2runs": {"model": {"iterations": 2}},  # mcc-model before: 2 GA runs
    "robust": {"model": {"action_noise": 0.15, "kappa": 2.0}},
    "cvar": {"model": {"tail": 0.25}},
    "cvar-robust": {"model": {"tail": 0.25, "action_noise": 0.15}},
    "more": {"model": {"iterations": 4}},
    "more-cvar": {"model": {"iterations": 4, "tail": 0.25}},
    "iter8": {"model": {"iterations": 8}},  # twice the GA runs of the preset
    # the best of the start and the kept policies on 128 fresh start states (model.final_starts)
    "final128": {"model": {"final_starts": 128}},
    # the model trained to convergence: members stop at the 300-epoch cap on most seeds
    "fit600": {"model": {"max_epochs": 600, "patience": 30}},
    # twice the training and held-out start states of a candidate's score
    "starts64": {"model": {"starts": 64, "validation_starts": 64}},
    "iter8-fit600": {"model": {"iterations": 8, "max_epochs": 600, "patience": 30}},
    # 32 more start states per set rolled out with no action noise (model.clean_starts)
    "clean32": {"model": {"clean_starts": 32}},
    "clean32-fit600": {"model": {"clean_starts": 32, "max_epochs": 600, "patience": 30}},
    # each candidate also probed from beside its own balance points in each member (gaac.balance)
    "probes": {"model": {"balance_probes": True}},
    "probes-near": {"model": {"balance_probes": True, "balance_offset": 1e-4}},
    # probes ten times nearer: escaping from there in time asks a more unstable balance point
    "probes-1e-5": {"model": {"balance_probes": True, "balance_offset": 1e-5}},
    # the probes must escape within half the time limit (model.balance_horizon)
    "probes-half": {
        "model": {"balance_probes": True, "balance_offset": 1e-4, "balance_horizon": 0.5}
    },
    "probes-90": {
        "model": {"balance_probes": True, "balance_offset": 1e-4, "balance_horizon": 0.9}
    },
    "probes-75": {
        "model": {"balance_probes": True, "balance_offset": 1e-4, "balance_horizon": 0.75}
    },
    # up to 8 GA runs, ending after 2 rejected in a row (model.stop_after): a search still
    # being kept goes on, one refused twice stops
    "patient": {"model": {"iterations": 8, "stop_after": 2}},
    # the same, a run kept only if it gains more than 0.2 on the held-out starts (model.margin)
    "patient-m02": {"model": {"iterations": 8, "stop_after": 2, "margin": 0.2}},
    # each GA run after the first trains on fresh start states and noise (model.resample)
    "resample": {"model": {"resample": True}},
    # the GA also scales the mean head by a factor in [0.5, 1.5] (model.scale_gene): a policy
    # whose actions saturate can find the smaller amplitude that spends less energy
    "scale": {"model": {"scale_gene": 0.5}},
    "scale03": {"model": {"scale_gene": 0.3}},
    # the scale gene with rho012's radius floor: can the energy the factor saves pay for
    # escaping the balance point fast enough that no band of start states fails?
    "scale-rho012": {"model": {"scale_gene": 0.5, "balance_rho": 1.012}},
    # the same, D_1 the 5 best episodes that reached the goal (select.mode top-k-successful):
    # where fewer than 5 did, top-5 fills D_1 with failed 999-step episodes whose distilled
    # policy never reaches it (report seeds 5, 6, fresh seed 15); elsewhere D_1, and so the
    # run, is scale-rho012's.  Paired with its own no-GA job (base_key), whose policy is also
    # the start its ρ column perturbs.
    "succ": {
        "model": {"scale_gene": 0.5, "balance_rho": 1.012},
        "select": {"mode": "top-k-successful"},
    },
    # succ, the dynamics model fitted under a Huber loss (model.loss): MountainCar's left wall
    # stops the car dead, a velocity change ~20 standard deviations off the smooth dynamics;
    # a few dozen such steps bent the squared-error fit around them, its held-out loss rose
    # from epoch 9 and every member stopped there (fresh seed 15)
    "huber": {
        "model": {"scale_gene": 0.5, "balance_rho": 1.012, "loss": "huber"},
        "select": {"mode": "top-k-successful"},
    },
    # succ, refitted under the Huber loss only where the squared-error fit stopped at once
    # (model.loss 'auto': most members kept an epoch before the patience of 20); elsewhere the
    # run is succ's to the bit (huber lost 1.39 and an episode on tuning seed 101)
    "auto-loss": {
        "model": {"scale_gene": 0.5, "balance_rho": 1.012, "loss": "auto"},
        "select": {"mode": "top-k-successful"},
    },
    # auto-loss on its own stage 1 of 30 rounds of 1 episode (a variant's 'collect': stage-1
    # overrides, run by its own stage-1 job, stage1-s30): the same 30 episodes, but at the
    # preset's actor step a round's episodes reach the goal, or fail, together, and 10 rounds
    # of 3 found it once or never on 10 of 400 tuning seeds (model-fit-scan.md); 30 x 1 found
    # it 4-10 times on each of them and on 131; mcc-model from 2026-12-22 (docs/experiments.md)
    "s30": {
        "model": {"scale_gene": 0.5, "balance_rho": 1.012, "loss": "auto"},
        "select": {"mode": "top-k-successful"},
        "collect": {"rounds": 30, "episodes_per_round": 1},
    },
    # s30 with model.success_guard 5: where D_1 holds 5 successful episodes and the model
    # rates the search's policy below 0 (it fails), the starting policy is deployed;
    # mcc-model since late 2026-12-22 (docs/experiments.md, "A guard for the break on 248")
    "success-guard": {
        "model": {"scale_gene": 0.5, "balance_rho": 1.012, "loss": "auto", "success_guard": 5},
        "select": {"mode": "top-k-successful"},
        "collect": {"rounds": 30, "episodes_per_round": 1},
    },
    # success-guard with model.amplitude_gene 0.5: the deployed mean clamped to an amplitude
    # the GA also searches (a factor in [0.5, 1.5] a run, from the action half-range), beside
    # the scale gene's slope (docs/experiments.md, "An amplitude for the mean")
    "amplitude": {
        "model": {
            "scale_gene": 0.5,
            "balance_rho": 1.012,
            "loss": "auto",
            "success_guard": 5,
            "amplitude_gene": 0.5,
        },
        "select": {"mode": "top-k-successful"},
        "collect": {"rounds": 30, "episodes_per_round": 1},
    },
    "patient-resample": {"model": {"iterations": 8, "stop_after": 2, "resample": True}},
    # the same, with the radius floor of rho012 (a candidate whose closed loop escapes its
    # balance point slower than 1.012 a step in the model loses 1000 per unit short)
    "patient-resample-rho012": {
        "model": {"iterations": 8, "stop_after": 2, "resample": True, "balance_rho": 1.012}
    },
    # the preset, each candidate's score also losing 1000 per unit its closed loop's spectral
    # radius at its balance point falls short of 1.02 in the model (model.balance_rho)
    "rho": {"model": {"balance_probes": True, "balance_offset": 1e-4, "balance_rho": 1.02}},
    # a floor at the edge of the failures measured on the env (radius <= 1.0125 failed, >= 1.013
    # did not; start-grid.md)
    "rho012": {"model": {"balance_probes": True, "balance_offset": 1e-4, "balance_rho": 1.012}},
    # every weight a gene (radius 0.05, as all-genes), over the preset's probes; then with the
    # radius floor: can a wider search keep the balance point unstable at less cost in energy?
    "all-probes": {
        "model": {"balance_probes": True, "balance_offset": 1e-4, "genes": "all", "radius": 0.05}
    },
    "all-rho012": {
        "model": {
            "balance_probes": True,
            "balance_offset": 1e-4,
            "genes": "all",
            "radius": 0.05,
            "balance_rho": 1.012,
        }
    },
    # a stronger search per GA run: twice the generations; a box and mutations twice as wide
    "gen30": {"model": {"ga": {"generations": 30}}},
    "wide": {"model": {"radius": 0.4, "ga": {"gauss_std": 0.1, "grid_step": 0.04}}},
    # the per-state route (model.route 'state'): per-state GA in the model, policy-accepted
    "state": {"model": {"route": "state"}},
    "all-genes": {"model": {"genes": "all", "radius": 0.05}},
    "robust-more": {"model": {"iterations": 4, "action_noise": 0.15, "kappa": 2.0}},
    # the real check (issue 21's auto v2): kept only where 5 real episodes of <= 200 steps agree
    "check5": {"model": {"real_check": 5, "real_check_steps": 200}},
    # Swimmer (--env swimmer): swimmer-ars's stage 1, the model route switched on over it
    "swim-model": {"model": {**SWIM, "action_noise": 0.15, "kappa": 2.0}},
    "swim-all": {"model": {**SWIM, "action_noise": 0.15, "kappa": 2.0, "genes": "all"}},
    "swim-wide": {"model": {**SWIM, "action_noise": 0.15, "kappa": 2.0, "radius": 0.5}},
    "swim-k0": {"model": {**SWIM, "action_noise": 0.05, "kappa": 0.0}},
    # the model's states clipped to D_o's range (+10 %), trained longer and wider
    "swim-box": {"model": {**SWIM, "action_noise": 0.15, "kappa": 2.0, "state_box": "data"}},
    "swim-box-long": {
        "model": {
            **SWIM,
            "action_noise": 0.15,
            "kappa": 2.0,
            "state_box": "data",
            "hidden": [128, 128],
            "max_epochs": 1000,
            "patience": 50,
        }
    },  # fmt: skip
}
"""Overrides of the model preset (each over the preset's own model settings)."""
PRE_PROBES = [
    *("model-2runs", "robust", "cvar", "cvar-robust", "more", "more-cvar", "iter8", "final128"),
    *("state", "all-genes", "robust-more", "check5", "fit600", "starts64", "iter8-fit600"),
    *("clean32", "clean32-fit600", "gen30", "wide"),
]
"""MountainCar variants measured before mcc-model probed balance points (2026-12-17): they
name ``balance_probes: false``, as their runs had it, so each keeps its meaning."""
for _name in PRE_PROBES:
    VARIANTS[_name] = {"model": {**VARIANTS[_name].get("model", {}), "balance_probes": False}}
MODEL_PRESET = {"mcc": "mcc-model", "swimmer": "swimmer-ars"}
BASE_PRESET = {"mcc": "mcc-plus", "swimmer": "swimmer-ars"}


def variant_overrides(env: str, v: str) -> dict[str, Any]:
    """Variant ``v``'s overrides of the env's model preset: on MountainCar, of mcc-model as it
    was before the scale gene (presets.MCC_MODEL_V1), the variant's own values winning."""
    over = VARIANTS[v]
    if env != "mcc":
        return over
    rest = {k: v for k, v in MCC_MODEL_V1.items() if k != "model"}
    return {**rest, **over, "model": {**MCC_MODEL_V1["model"], **over.get("model", {})}}


def stage1_key(v: str) -> str:
    """The job whose stage 1 variant ``v`` runs on: ``base``, or where the variant collects
    its own way (its ``collect`` overrides), ``stage1-<w>`` for the first variant ``w`` with
    that collection (the base preset with it, GA off): variants that collect alike share it."""
    collect = VARIANTS[v].get("collect")
    if collect is None:
        return "base"
    return "stage1-" + next(w for w, over in VARIANTS.items() if over.get("collect") == collect)


def base_key(v: str) -> str:
    """The no-GA job a variant is paired with: its stage-1 job, or where the variant selects
    D_1 its own way, ``base-<w>`` for the first variant ``w`` with that selection and
    collection (the base preset with both, on the stage-1 job's data): variants that select
    and collect alike share one no-GA job."""
    select, collect = VARIANTS[v].get("select"), VARIANTS[v].get("collect")
    if select is None:
        return stage1_key(v)
    return "base-" + next(
        w
        for w, over in VARIANTS.items()
        if over.get("select") == select and over.get("collect") == collect
    )


def _stage1_overrides(v: str) -> dict[str, Any]:
    collect = VARIANTS[v].get("collect")
    return {} if collect is None else {"collect": collect}


def jobs(env: str, seeds: list[int], variants: list[str], eval_episodes: int, out: Path):
    """(base, selected, model) jobs: the base preset without the GA, on its own stage 1 and
    on each collecting variant's; the same with each selecting variant's D_1 on its stage-1
    job's data; each variant's model route on its stage-1 job's data."""
    env_id = ENVS[env].env_id

    def run_of(key: str, s: int) -> str:
        return str(out / f"{env}/{key}/seed{s}/run")

    collecting = {stage1_key(v): v for v in ["model", *variants]}
    base = [
        Job(
            f"{env}/{key}/seed{s}",
            "gaac.experiments.model_study:base_job",
            {
                "preset": BASE_PRESET[env],
                "env_id": env_id,
                "seed": s,
                "eval_episodes": eval_episodes,
                **({"overrides": _stage1_overrides(v)} if key != "base" else {}),
            },
        )
        for key, v in collecting.items()
        for s in seeds
    ]
    selecting = {base_key(v): v for v in variants if base_key(v) != stage1_key(v)}
    selected = [
        Job(
            f"{env}/{key}/seed{s}",
            "gaac.experiments.model_study:base_job",
            {
                "preset": BASE_PRESET[env],
                "env_id": env_id,
                "seed": s,
                "eval_episodes": eval_episodes,
                "overrides": {"select": VARIANTS[v]["select"], **_stage1_overrides(v)},
                "stage1_from": run_of(stage1_key(v), s),
            },
        )
        for key, v in selecting.items()
        for s in seeds
    ]
    model = []
    for v in variants:
        start = base_key(v)
        for s in seeds:
            kwargs = {
                "preset": MODEL_PRESET[env],
                "env_id": env_id,
                "seed": s,
                "eval_episodes": eval_episodes,
                "stage1_from": run_of(stage1_key(v), s),
                "overrides": variant_overrides(env, v),
            }
            if start != stage1_key(v):  # the search starts from that selection's policy
                kwargs["start_from"] = run_of(start, s)
            model.append(
                Job(f"{env}/{v}/seed{s}", "gaac.experiments.model_study:model_job", kwargs)
            )
    return base, selected, model


CHECK_EPISODES = 1000
"""Fresh episodes of each deployed policy in the check (the reported 100 first)."""


def checks(env: str, seeds: list[int], variants: list[str], out: Path) -> list[Job]:
    """A check job per finished base and variant job whose run folder is here (a clone has
    only the committed result.json files: a check needs the policy): 1,000 episodes."""
    return [
        Job(
            f"{env}/check-{v}/seed{s}",
            "gaac.experiments.model_study:check_job",
            {"run_dir": str(out / f"{env}/{v}/seed{s}/run"), "episodes": CHECK_EPISODES},
        )
        for v in dict.fromkeys(["base", *(base_key(x) for x in variants), *variants])
        for s in seeds
        if (out / f"{env}/{v}/seed{s}/result.json").exists()
        and (out / f"{env}/{v}/seed{s}/run/policy.safetensors").exists()
    ]


def _checked(results: dict[str, dict], env: str, v: str, s: int) -> str:
    c = results.get(f"{env}/check-{v}/seed{s}")
    if c is None:
        return "–"
    return f"{c['mean']:.2f} ({c['failures']})"


def _det(r: dict[str, Any]) -> dict[str, Any]:
    return r["evaluation"]["deterministic"]


def table(env: str, results: dict[str, dict], seeds: list[int], variants: list[str], cmd: str):
    lines = [
        f"# Stage 2 in a learned model on {ENVS[env].env_id}, paired with no GA",
        "",
        f"Produced by: `{cmd}`",
        "",
        f"Base: `{BASE_PRESET[env]}` with the GA off (stage 3 on W_1, the model route's starting policy;"
        " a variant that selects D_1 its own way is paired with that selection's, `base-<variant>`,"
        " on its own stage 1, `stage1-<variant>`, where it collects its own way); a = μ,"
        " the same fresh evaluation episodes for both.  pred = the model's pessimistic validation"
        " return (start → kept).  ρ = Spearman between predicted and real returns of the"
        " starting, kept and 8 perturbed policies (30 episodes each).  1,000 eps: the deployed"
        " policy on 1,000 fresh episodes (the reported 100 first), mean (failed): a start state"
        " the policy stays stuck from can be a few per cent of the start distribution."
        + (
            "  Every variant overrides mcc-model as it was before the scale gene"
            " (`presets.MCC_MODEL_V1`); `success-guard` is mcc-model since late 2026-12-22"
            " (`s30` from earlier that day, `auto-loss` from 2026-12-20, `succ` from 2026-12-19,"
            " `scale-rho012` from 2026-12-18, `scale` earlier that day)."
            if env == "mcc"
            else ""
        ),
        "",
    ]
    summary: dict[str, Any] = {}
    for v in variants:
        rows = [
            (s, results.get(f"{env}/{base_key(v)}/seed{s}"), results.get(f"{env}/{v}/seed{s}"))
            for s in seeds
        ]
        rows = [(s, b, m) for s, b, m in rows if b is not None and m is not None]
        if not rows:
            continue
        lines += [
            f"## variant `{v}` {json.dumps(VARIANTS[v])}",
            "",
            "| seed | no GA | GA (model) | paired | failed (GA) | pred start → kept | kept runs | ρ | error at kept | 1,000 eps: no GA | 1,000 eps: GA | stage 2 s |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        diffs, gas, fails = [], [], 0
        for s, b, m in rows:
            nb, ng = _det(b)["mean"], _det(m)["mean"]
            diffs.append(ng - nb)
            gas.append(ng)
            fails += int(_det(m)["failures"] or 0)
            mm, probe = m["model"], m["probe"]
            kept = "".join("✓" if i["kept"] else "✗" for i in mm["iterations"])
            lines.append(
                f"| {s} | {nb:.2f} | {ng:.2f} | {ng - nb:+.2f} | {_det(m)['failures']} | "
                f"{mm['start_validation']:.2f} → {mm['final_validation']:.2f} | {kept} | "
                f"{probe['spearman']:.2f} | {probe['final_error']:+.2f} | "
                f"{_checked(results, env, base_key(v), s)} | {_checked(results, env, v, s)} | "
                f"{m['seconds']['stage2']:.0f} |"
            )
        d, g = np.array(diffs), np.array(gas)
        checked = [results.get(f"{env}/check-{v}/seed{s}") for s, _, _ in rows]
        summary[v] = {
            "seeds": len(rows),
            "mean": float(g.mean()),
            "min": float(g.min()),
            "failed": fails,
            "better": int((d > 0).sum()),
            "worst_paired": float(d.min()),
            "mean_paired": float(d.mean()),
            "check_failed": (
                sum(int(c["failures"] or 0) for c in checked) if all(checked) else None
            ),
            "check_mean": (float(np.mean([c["mean"] for c in checked])) if all(checked) else None),
        }
        lines += [
            "",
            f"Mean {g.mean():.2f} (min {g.min():.2f}), failed episodes {fails}; paired "
            f"{d.mean():+.2f}, better on {(d > 0).sum()} of {len(d)} seeds, worst {d.min():+.2f}."
            + (
                f"  On 1,000 episodes a seed: mean {summary[v]['check_mean']:.2f}, "
                f"{summary[v]['check_failed']} failed."
                if summary[v]["check_failed"] is not None
                else ""
            ),
            "",
        ]
    lines += ["## The model's accuracy (held-out episodes of D_o)", ""]
    lines += [
        "| variant | seed | one-step RMSE per state dim (σ of Δs) | reward RMSE (σ) | termination error | open-loop RMSE H=10 / 50 / 100 (σ of s) | kept at epochs |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for v in variants[:1]:
        for s in seeds:
            m = results.get(f"{env}/{v}/seed{s}")
            if m is None:
                continue
            mm = m["model"]
            one, h = mm["one_step_error"], mm["horizon_error"]
            lines.append(
                f"| {v} | {s} | {', '.join(f'{x:.3f}' for x in one['state'])} | "
                f"{one['reward'][0]:.3f} | {one['termination'][0]:.4f} | "
                f"{h['H10']:.3f} / {h['H50']:.3f} / {h['H100']:.3f} | {mm['epochs']} |"
            )
    return "\n".join(lines) + "\n", summary


def main() -> None:
    ap = base_parser(__doc__, seeds="0-9", env="mcc", workers=1, out=ROOT / "runs/model-stage2")
    ap.add_argument("--variants", default="model", help=f"comma-separated: {', '.join(VARIANTS)}")
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--results", type=Path, default=ROOT / "results")
    ap.add_argument(
        "--name",
        default=None,
        help="the tables' file name (default: model-stage2-ENV, with -seedsS unless seeds 0-9;"
        " name other variants' runs of the same seeds, or their tables replace the stored ones)",
    )
    ap.add_argument(
        "--no-checks",
        action="store_true",
        help="skip the 1,000-episode check of each deployed policy (the table shows –)",
    )
    args = parse_args(ap)
    seeds = parse_seeds(args.seeds)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        ap.error(f"--variants: unknown {bad}; accepted: {', '.join(VARIANTS)}")
    grid = GridOptions(args.out, workers=args.workers)
    base, selected, model = jobs(args.env, seeds, variants, args.eval_episodes, args.out)
    results = grid.run(base)
    results.update(grid.run(selected))  # each needs its seed's base run
    results.update(grid.run(model))
    if not args.no_checks:
        results.update(grid.run(checks(args.env, seeds, variants, args.out)))
    cmd = f"python benchmarks/model_stage2.py --env {args.env} --seeds {args.seeds} --variants {args.variants}"
    name = args.name or (
        f"model-stage2-{args.env}" + ("" if args.seeds == "0-9" else f"-seeds{args.seeds}")
    )
    if args.name:
        cmd += f" --name {args.name}"
    text, summary = table(args.env, results, seeds, variants, cmd)
    write_text(args.results / f"{name}.md", text)
    write_json(args.results / f"{name}.json", {"summary": summary, "results": results})
    print(text)


if __name__ == "__main__":
    main()
