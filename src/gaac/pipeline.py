"""The three stages of GAAC in order (paper Fig. 2), with one typed result.

``run(config)`` = scaler rollout -> stage 1 (batched AC over M rounds, D_o) -> BEO (D_1) ->
stage 2 (PFM + GA, W_2) -> stage 3 (optimal policy) -> evaluation.  With ``out_dir`` every
stage's artifacts are written as soon as the stage ends (see :mod:`gaac.runfolder`).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaac import runfolder
from gaac.beo import BestEpisodes, select_episodes
from gaac.collect import Stage1Result
from gaac.collectors import run_collector
from gaac.config import RunConfig
from gaac.distill import Stage3Result, distill
from gaac.envs import EnvSpec, StateScaler, check_env_id, fit_scaler
from gaac.errors import ConfigError
from gaac.evaluate import EvalResult, SigmaScaled, evaluate
from gaac.fitness import FitnessResult, fit_fitness
from gaac.logs import RunLog
from gaac.nets import GaussianPolicy
from gaac.optimise import Stage2Result, optimise_dataset
from gaac.progress import Reporter


@dataclass(frozen=True)
class RunResult:
    """Everything a run produced: the policy, the datasets of each stage and the metrics."""

    config: RunConfig
    spec: EnvSpec
    scaler: StateScaler
    scaler_steps: int
    stage1: Stage1Result
    beo: BestEpisodes
    fitness: FitnessResult
    stage2: Stage2Result
    stage3: Stage3Result
    evaluation: dict[str, EvalResult]
    timings: dict[str, float]
    out_dir: Path | None
    collector_evaluation: dict[str, Any] | None = None
    """Evaluation summary of an SB3 collector's own last policy (None for 'ac')."""

    @property
    def policy(self) -> GaussianPolicy:
        return self.stage3.policy

    @property
    def env_steps(self) -> int:
        """Every environment step of training: the scaler rollout plus stage 1."""
        return self.scaler_steps + self.stage1.env_steps

    def summary(self) -> dict[str, Any]:
        cfg = self.config
        d1 = int(self.beo.mask.sum())
        selected = int(self.stage2.selected.sum())
        return {
            "env_id": cfg.env_id,
            "preset": cfg.preset,
            "seed": cfg.seed,
            "episodes": cfg.collect.episodes,
            "best_episodes": len(self.beo.rounds),
            "successful_best_episodes": int(self.beo.successes.sum())
            if self.spec.has_success
            else None,
            "best_episode_returns": [float(r) for r in self.beo.returns],
            "failed_rounds": self.stage1.failed_rounds,
            "d_o": len(self.stage1.data),
            "d_1": d1,
            "d_prime": selected,
            "pfm_epochs": self.fitness.epochs,
            "pfm_cv_mse": self.fitness.cv_mse,
            "pfm_cv_r2": self.fitness.cv_r2,
            "ga_improved": int(self.stage2.improved.sum()),
            "ga_improved_share": float(self.stage2.improved.sum() / max(selected, 1)),
            "ga_generations_mean": float(np.mean(self.stage2.generations)) if selected else 0.0,
            "evaluation": {m: e.summary() for m, e in self.evaluation.items()},
            "collector": cfg.collect.collector,
            "collector_evaluation": self.collector_evaluation,
            "primary_mode": cfg.evaluation.primary,
            "env_steps": self.env_steps,
            "scaler_steps": self.scaler_steps,
            "stage1_steps": self.stage1.env_steps,
            "seconds": self.timings,
        }


def run(
    config: RunConfig | None = None,
    out_dir: Path | None = None,
    progress: bool = True,
    tensorboard: bool = False,
    resume: bool = False,
    stage1_from: Path | None = None,
    from_minari: str | None = None,
    minari_root: Path | None = None,
) -> RunResult:
    """Run GAAC end to end; write the run folder when ``out_dir`` is given.

    ``stage1_from`` reuses the stage-1 artifacts of another run folder (same env, seed and
    stage-1 config) instead of collecting again: the ablations and sweeps compare variants
    on the same stage-1 data.  ``from_minari`` takes D_o from a Minari dataset whose infos
    carry theta and delta (:mod:`gaac.minari_io`; ``minari_root`` overrides
    MINARI_DATASETS_PATH) and runs stages 2-3 on it.

    With ``resume=True`` the run in ``out_dir`` continues from its last complete stage, with
    the configuration saved there (``config`` must then be None).  Every stage draws its
    randomness from generators derived from the seed and the stage, never from a shared
    stream, so a resumed run ends with the same artifacts as an uninterrupted one.
    """
    if resume:
        if out_dir is None or config is not None:
            raise ConfigError(
                "resume needs the run folder and no new config: run(out_dir=DIR, resume=True)"
            )
        folder, config = runfolder.RunFolder.open(out_dir)
    elif config is None:
        raise ConfigError("run() needs a config (e.g. gaac.make_preset('mcc-paper'))")
    spec = check_env_id(config.env_id, config.collect.max_episode_steps)
    _check_device(config.device)
    source = None
    if stage1_from is not None and not resume:  # checked before anything is written
        source, source_cfg = runfolder.RunFolder.open(stage1_from, readonly=True)
        runfolder.check_same_stage1(source_cfg, config, stage1_from)
    imported = None
    if from_minari is not None and not resume:  # checked before anything is written
        from gaac.minari_io import as_stage1, load_transitions

        imported = load_transitions(from_minari, minari_root)
        if imported.env_id != config.env_id:
            raise ConfigError(
                f"Minari dataset {from_minari!r} was collected on {imported.env_id!r}, "
                f"not {config.env_id!r}: pass --env {imported.env_id}"
            )
        if imported.data.obs.shape[1] != spec.obs_dim or imported.data.act_dim != spec.act_dim:
            raise ConfigError(f"Minari dataset {from_minari!r} does not fit {spec.env_id!r}")
    if not resume:
        folder = runfolder.RunFolder.create(out_dir, config) if out_dir is not None else None
    if source is not None:
        if folder:
            folder.adopt_stage1(source)
            source = None
    done = folder.stages_done if folder else (["stage1"] if source else [])
    reporter = Reporter(progress)
    log = RunLog(out_dir, tensorboard)
    timings: dict[str, float] = dict(folder.manifest["timings"]) if resume else {}
    cfg, dev, seed = config, config.device, config.seed
    torch.manual_seed(seed)  # nothing should draw from it; a fixed value all the same

    collector_eval = None
    if "stage1" in done:
        scaler, scaler_steps, stage1, beo = (source or folder).load_stage1(spec, cfg)
        collector_eval = (source or folder).load_collector_evaluation()
        timings.update(
            {
                k: v
                for k, v in (source or folder).manifest["timings"].items()
                if k in ("scaler", "stage1")
            }
        )
    elif imported is not None:
        scaler, stage1 = as_stage1(imported)
        scaler_steps, beo = 0, select_episodes(stage1.data, cfg.select)
        timings["stage1"] = 0.0
        if folder:
            folder.manifest["stage1_from"] = f"minari:{from_minari}"
            folder.save_stage1(scaler, 0, stage1, timings)
    else:
        clock = time.perf_counter()
        scaler, scaler_steps = fit_scaler(spec, cfg.collect.scaler_steps, seed, cfg.collect.scaler)
        timings["scaler"] = time.perf_counter() - clock
        clock = time.perf_counter()
        with reporter.stage("stage 1: actor-critic", cfg.collect.episodes) as update:
            collected = run_collector(
                spec, cfg.collect, scaler, seed, dev, on_episode=_hook(update, "stage1")
            )
        stage1 = collected.stage1
        beo = select_episodes(stage1.data, cfg.select)
        timings["stage1"] = time.perf_counter() - clock
        if len(beo.rounds) == 0:
            raise runfolder.stage_failure("stage 1", stage1.failed_rounds)
        if collected.final_actor is not None:  # the collector's own policy, for comparison
            collector_eval = evaluate_collector(collected.final_actor, spec, cfg, reporter)
        if folder:
            folder.save_stage1(scaler, scaler_steps, stage1, timings, collector_eval)
    log.table("stage1_episodes", runfolder.stage1_rows(stage1), "episode_index")
    d1 = stage1.data.select(beo.mask)

    if "stage2" in done:
        fitness, stage2 = folder.load_stage2(cfg, spec)
    else:
        clock = time.perf_counter()
        with reporter.stage("stage 2: fitness model", cfg.fitness.max_epochs) as update:
            pfm_data = d1 if cfg.fitness.data == "selected" else stage1.data
            target = None
            if cfg.fitness.target == "return":
                target = pfm_data.returns_to_go(cfg.fitness.target_gamma)
            elif cfg.fitness.target == "success":
                target = pfm_data.episode_success().astype(np.float32)
            fitness = fit_fitness(
                pfm_data, cfg.fitness, seed, dev, on_epoch=_hook(update, "stage2"), target=target
            )
        with reporter.stage("stage 2: GA", cfg.ga.generations) as update:
            stage2 = optimise_dataset(
                d1,
                fitness.model,
                cfg.ga,
                seed,
                dev,
                on_generation=lambda u, _: update(u),
                act_bounds=(spec.act_low, spec.act_high),
                support=_support(stage1.data) if cfg.ga.box == "support" else None,
            )
        timings["stage2"] = time.perf_counter() - clock
        if folder:
            folder.save_stage2(beo, fitness, stage2, timings)
    log.table("pfm_cv", runfolder.pfm_curve_rows(fitness), "epoch")
    log.table("pfm_folds", runfolder.pfm_fold_rows(fitness))
    log.table("ga_generations", stage2.history, "generation")

    if "stage3" in done:
        stage3 = folder.load_stage3(cfg, spec)
    else:
        clock = time.perf_counter()
        with reporter.stage("stage 3: policy", cfg.distill.epochs) as update:
            stage3 = distill(
                stage2.w2, spec, scaler, cfg.distill, seed, dev, on_epoch=_hook(update, "stage3")
            )
        timings["stage3"] = time.perf_counter() - clock
        if folder:
            folder.save_stage3(stage3, timings)
    log.table(
        "stage3_loss",
        [{"epoch": i + 1, "mse": float(v)} for i, v in enumerate(stage3.loss)],
        "epoch",
    )

    if "evaluation" in done:
        evaluation = folder.load_evaluation(spec)
    else:
        clock = time.perf_counter()
        evaluation = evaluate_policy(stage3.policy, spec, cfg, reporter, _hook(None, "evaluation"))
        timings["evaluation"] = time.perf_counter() - clock
    timings["total"] = sum(v for k, v in timings.items() if k != "total")
    result = RunResult(
        cfg,
        spec,
        scaler,
        scaler_steps,
        stage1,
        beo,
        fitness,
        stage2,
        stage3,
        evaluation,
        timings,
        Path(out_dir) if out_dir is not None else None,
        collector_eval,
    )
    if folder and "evaluation" not in done:
        folder.save_evaluation(result)
    log.close()
    return result


def _support(data):
    """Rows of every successful episode of D_o (any round), or None: D_1 (box 'support')."""
    success = data.episode_success()
    return data.select(success) if success.any() else None


KILL_ENV = "GAAC_KILL_DURING"
"""Fault injection for the kill-and-resume tests: the process SIGKILLs itself at the first
progress tick of the named stage (stage1, stage2, stage3, evaluation)."""


def _hook(update, stage: str):
    if os.environ.get(KILL_ENV) != stage:
        return update

    def tick(done: int) -> None:
        if update is not None:
            update(done)
        os.kill(os.getpid(), signal.SIGKILL)

    return tick


def evaluate_policy(
    policy: GaussianPolicy,
    spec: EnvSpec,
    cfg: RunConfig,
    reporter: Reporter | None = None,
    tick=None,
) -> dict[str, EvalResult]:
    """Evaluate ``policy`` in every configured acting mode on fresh seeded episodes."""
    reporter = reporter or Reporter(False)
    out = {}
    for mode in cfg.evaluation.modes:
        actor = SigmaScaled(policy, cfg.evaluation.shrink) if mode == "shrunk" else policy
        with reporter.stage(f"evaluation: {mode}", cfg.evaluation.episodes) as bar:
            update = bar if tick is None else (lambda k, bar=bar: (bar(k), tick(k)))
            out[mode] = evaluate(
                actor,
                spec,
                cfg.evaluation.episodes,
                cfg.seed,
                deterministic=(mode == "deterministic"),
                device=cfg.device,
                on_episodes=update,
            )
            out[mode] = dataclasses.replace(out[mode], mode=mode)
    return out


def evaluate_collector(actor, spec: EnvSpec, cfg: RunConfig, reporter=None) -> dict[str, Any]:
    """Summary of an SB3 collector's own policy on the same evaluation episodes as GAAC's."""
    modes = tuple(m for m in cfg.evaluation.modes if m != "shrunk") or ("stochastic",)
    cfg = dataclasses.replace(cfg, evaluation=dataclasses.replace(cfg.evaluation, modes=modes))
    return {m: e.summary() for m, e in evaluate_policy(actor, spec, cfg, reporter).items()}


def _check_device(device: str) -> None:
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(
            f"device {device!r} was asked for but no CUDA GPU is available; use 'cpu'"
        )
    if device == "mps" and not torch.backends.mps.is_available():
        raise ConfigError("device 'mps' was asked for but is not available; use 'cpu'")
