"""The held-out errors of the dynamics models saved by ``benchmarks/model_stage2.py``'s runs,
recomputed with the code of today (the runs' own ``model_metrics.json`` before commit
'Dynamics errors with the applied actions' fed unclipped actions to the model: inflated).

    python benchmarks/model_accuracy.py [--seeds 0-9] [--runs benchmarks/runs/model-stage2]

Needs the run folders (kept locally, not committed); prints a Markdown table.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gaac.dynamics import _errors, _split_episodes
from gaac.envs import check_env_id
from gaac.experiments.bench import base_parser, parse_args
from gaac.experiments.grid import parse_seeds
from gaac.runfolder import RunFolder


def main() -> None:
    ap = base_parser(__doc__, seeds="0-9", env="mcc")
    ap.add_argument("--runs", type=Path, default=Path(__file__).parent / "runs/model-stage2")
    ap.add_argument("--variant", default="probes-near")  # the preset mcc-model (since 2026-12-17)
    args = parse_args(ap)
    print(
        "| seed | one-step RMSE per state dim (σ of Δs) | reward RMSE (σ) | termination error "
        "| open-loop RMSE H=10 / 50 / 100 (σ of s) |"
    )
    print("| --- | --- | --- | --- | --- |")
    for seed in parse_seeds(args.seeds):
        folder = RunFolder.open(
            args.runs / args.env / args.variant / f"seed{seed}/run", readonly=True
        )
        cfg = folder.config
        spec = check_env_id(cfg.env_id, cfg.collect.max_episode_steps)
        data = folder.load_stage1(spec, cfg).result.data
        model = folder.load_stage2(cfg, spec)[1].dynamics.cpu()
        held = _split_episodes(data, cfg.model.holdout, cfg.seed)
        act = np.clip(data.action, spec.act_low, spec.act_high)
        one, h = _errors(model, data, act, held, model.d_std.numpy(), float(model.r_std[0]), "cpu")
        print(
            f"| {seed} | {', '.join(f'{x:.3f}' for x in one['state'])} | {one['reward'][0]:.3f} | "
            f"{one['termination'][0]:.4f} | {h['H10']:.3f} / {h['H50']:.3f} / {h['H100']:.3f} |"
        )


if __name__ == "__main__":
    main()
