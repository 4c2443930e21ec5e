"""The three stages of GAAC in order (paper Fig. 2), with one typed result.

``run(config)`` = stage 1 (scaler rollout + batched AC over M rounds, D_o) -> BEO (D_1) ->
stage 2 (PFM + GA, or the GA over policies in a learned model: W_2) -> stage 3 (optimal
policy) -> evaluation, each one step.  Where
stage 1 comes from is resolved first (:mod:`gaac.io.sources`); the run folder saves each stage
as it ends and, on resume, loads the stages it holds (:mod:`gaac.io.runfolder`; without
``out_dir`` a folder that keeps nothing).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from gaac.budget import explain
from gaac.config import DEFAULT_ENV, RunConfig, apply_overrides, canonical_env_kwargs
from gaac.dataset import Transitions
from gaac.envs import EnvSpec, StateScaler, register
from gaac.errors import GaacError
from gaac.evaluate import EvalResult, evaluate_policy, evaluate_random, versus_random
from gaac.io.logs import RunLog
from gaac.io.runfolder import RunFolder, Stage2
from gaac.io.sources import open_run
from gaac.nets import GaussianPolicy
from gaac.presets import make_preset, preset_for_env
from gaac.progress import Reporter
from gaac.stage1.beo import BestEpisodes, select_episodes
from gaac.stage1.collect import Stage1Result
from gaac.stage1.td0 import with_td_errors
from gaac.stage2.fitness import FitnessResult, fit_pfm
from gaac.stage2.model.route import ModelStage2, optimise_in_model
from gaac.stage2.optimise import PFMStage2, optimise_dataset
from gaac.stage3.distill import Stage3Result, distill
from gaac.trained import TrainedPolicy


@dataclass(frozen=True)
class RunResult:
    """Everything a run produced: the policy, the datasets of each stage and the metrics."""

    config: RunConfig
    spec: EnvSpec
    scaler: StateScaler
    scaler_steps: int
    stage1: Stage1Result
    beo: BestEpisodes
    stage2: Stage2
    """The paper's route (:class:`gaac.stage2.optimise.PFMStage2`) or the model route
    (:class:`gaac.stage2.model.route.ModelStage2`)."""
    stage3: Stage3Result
    evaluation: dict[str, EvalResult]
    timings: dict[str, float]
    out_dir: Path | None
    collector_evaluation: dict[str, Any] | None = None
    """Evaluation summary of an SB3 collector's own last policy (None for 'ac')."""
    random: EvalResult | None = None
    """A uniform random policy on the same evaluation episodes (None: evaluation.random off)."""

    @property
    def policy(self) -> GaussianPolicy:
        return self.stage3.policy

    @property
    def fitness(self) -> FitnessResult | None:
        """The PFM (None on the model route, which does not fit one)."""
        return self.stage2.fitness if isinstance(self.stage2, PFMStage2) else None

    @property
    def env_steps(self) -> int:
        """Every environment step of training: the scaler rollout, stage 1 and the real
        episodes that checked stage 2's policy (``model.guards.real_check``)."""
        return self.scaler_steps + self.stage1.env_steps + self.stage2_steps

    @property
    def stage2_steps(self) -> int:
        """Real env steps of stage 2 (its real check; 0 without one)."""
        if not isinstance(self.stage2, ModelStage2):
            return 0
        return int((self.stage2.metrics.get("real_check") or {}).get("steps", 0))

    def summary(self) -> dict[str, Any]:
        cfg = self.config
        d1 = int(self.beo.mask.sum())
        return {
            "env_id": cfg.env_id,
            "preset": cfg.preset,
            "seed": cfg.seed,
            "episodes": cfg.collect.episodes
            if cfg.collect.steps is None
            else int((self.stage1.lengths > 0).sum()),
            "best_episodes": len(self.beo.rounds),
            "successful_best_episodes": int(self.beo.successes.sum())
            if self.spec.has_success
            else None,
            "best_episode_returns": [float(r) for r in self.beo.returns],
            "failed_rounds": self.stage1.failed_rounds,
            "d_o": len(self.stage1.data),
            "d_1": d1,
            **self.stage2.summary(self.stage1.data.select(self.beo.mask)),
            "evaluation": {m: e.summary() for m, e in self.evaluation.items()},
            "collector": cfg.collect.collector,
            "collector_evaluation": self.collector_evaluation,
            "primary_mode": cfg.evaluation.primary,
            "env_steps": self.env_steps,
            "scaler_steps": self.scaler_steps,
            "stage1_steps": self.stage1.env_steps,
            **({"stage2_steps": self.stage2_steps} if self.stage2_steps else {}),
            "seconds": self.timings,
            **self._versus_random(),
            **({"budget_rule": explain(self.spec)} if cfg.collect.steps is not None else {}),
        }

    def _versus_random(self) -> dict[str, Any]:
        if self.random is None:
            return {}
        primary = self.evaluation[self.config.evaluation.primary]
        return {
            "random_policy": self.random.summary(),
            "versus_random": versus_random(primary, self.random),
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

    Stage 1 comes from ``stage1_from`` (another run folder's, same env, seed and stage-1
    config: ablations compare variants on the same data), from the Minari dataset
    ``from_minari`` (infos with theta and delta; ``minari_root`` overrides
    MINARI_DATASETS_PATH), or is collected.  ``resume=True`` continues the run in ``out_dir``
    from its last complete stage with its saved config (``config`` None); every stage draws
    from its own named stream (:mod:`gaac.streams`), so the artifacts equal an uninterrupted
    run's.
    """
    opened = open_run(config, out_dir, resume, stage1_from, from_minari, minari_root)
    try:
        return _stages(opened, progress, tensorboard)
    except GaacError as exc:  # a later stage's: say where the finished stage 1 is kept
        if isinstance(opened.folder, RunFolder) and "stage1" in opened.folder.stages_done:
            path = str(opened.folder.path)
            exc.add_note(
                f"stage 1 is kept in {path}: 'gaac run --stage1-from {path}' with other "
                "stage-2/3 settings (run(..., stage1_from=...)) runs stages 2-3 on it"
            )
        raise
    finally:
        opened.folder.release()  # the folder's lock: another process may resume it now


def _pfm_stage2(d_o: Transitions, d1: Transitions, cfg: RunConfig, reporter: Reporter) -> Stage2:
    """The paper's stage 2: the PFM fitted on D_o, then the GA over D_1's actions under it."""
    seed, dev, clock = cfg.seed, cfg.device, time.perf_counter()
    with reporter.stage("stage 2: fitness model", cfg.fitness.max_epochs, "stage2") as bar:
        fitness = fit_pfm(d_o, d1, cfg.fitness, seed, dev, on_epoch=bar)
    pfm_seconds, clock = time.perf_counter() - clock, time.perf_counter()
    with reporter.stage("stage 2: GA", cfg.ga.generations) as bar:
        ga = optimise_dataset(d1, fitness.model, cfg.ga, seed, dev, lambda u, _: bar(u))
    parts = {"stage2.pfm": pfm_seconds, "stage2.ga": time.perf_counter() - clock}
    return PFMStage2(fitness, ga, timings=parts)


def _stages(opened: Any, progress: bool, tensorboard: bool) -> RunResult:
    cfg, spec, folder, source = opened.config, opened.spec, opened.folder, opened.source
    seed, dev, reporter = cfg.seed, cfg.device, Reporter(progress)
    log = RunLog(folder.path, tensorboard)
    torch.manual_seed(seed)  # nothing should draw from it; a fixed value all the same

    s1 = folder.step(
        "stage1",
        lambda: source.take(spec, cfg, reporter, folder.checkpoints()),
        folder.save_stage1,
        lambda: folder.load_stage1(spec, cfg),
    )
    folder.drop_checkpoints()  # stage 1 is saved: its collection's checkpoints are done with
    stage1 = s1.result
    if cfg.reads_td_errors and not stage1.data.has_td_errors:  # a stage 1 made without them
        data = with_td_errors(stage1.data, s1.scaler, cfg.collect.gamma, seed)
        stage1 = dataclasses.replace(stage1, data=data)
    beo = select_episodes(stage1.data, cfg.select)
    d1 = stage1.data.select(beo.mask)
    log.stage1(stage1)

    def stage2() -> Stage2:
        if cfg.model.route != "off":  # stage 2 judged in a learned model: no PFM to fit
            actor = stage1.actor_state
            return optimise_in_model(stage1.data, d1, spec, s1.scaler, cfg, dev, reporter, actor)
        return _pfm_stage2(stage1.data, d1, cfg, reporter)

    stage2_result = folder.step(
        "stage2",
        stage2,
        lambda value: folder.save_stage2(beo, value),
        lambda: folder.load_stage2(cfg, spec),
    )
    log.stage2(stage2_result)

    def stage3() -> Stage3Result:
        with reporter.stage("stage 3: policy", cfg.distill.epochs, "stage3") as bar:
            w2, init = stage2_result.w2, stage2_result.policy
            return distill(w2, spec, s1.scaler, cfg.distill, seed, dev, bar, init)

    stage3_result = folder.step(
        "stage3", stage3, folder.save_stage3, lambda: folder.load_stage3(cfg, spec)
    )
    log.stage3(stage3_result)

    def evaluation_step() -> tuple[dict[str, EvalResult], EvalResult | None]:
        policy_eval = evaluate_policy(stage3_result.policy, spec, cfg, reporter)
        rand = evaluate_random(spec, cfg, reporter) if cfg.evaluation.random else None
        return policy_eval, rand

    evaluation, random_eval = folder.step(
        "evaluation",
        evaluation_step,
        lambda _: None,  # saved below, with the summary
        lambda: (folder.load_evaluation(spec), folder.load_random(spec)),
    )
    timings = dict(folder.timings)
    timings["total"] = sum(v for k, v in timings.items() if k != "total" and "." not in k)
    result = RunResult(
        cfg, spec, s1.scaler, s1.scaler_steps, stage1, beo, stage2_result, stage3_result, evaluation, timings, folder.path, s1.collector_evaluation, random_eval,
    )  # fmt: skip
    folder.save_evaluation(result)
    log.close()
    return result


def fit(
    env: Any = DEFAULT_ENV,
    out_dir: str | Path | None = None,
    *,
    preset: str | None = None,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    overrides: dict[str, Any] | None = None,
    progress: bool = True,
) -> TrainedPolicy:
    """Train GAAC on ``env`` and return its policy (``.result``: the whole :class:`RunResult`).

    ``env`` is a registered id, 'module.path:EnvId-vN', 'module.path:factory', a function
    returning a ``gymnasium.Env`` or an instance (see :func:`gaac.envs.register`: an
    importable factory is recorded by name, anything else only for this process).  The preset
    defaults to the best measured GAAC for the task (:func:`gaac.presets.preset_for_env`);
    ``overrides`` are nested config values, e.g. ``{"ga": {"eta": 0.15}}``.
    """
    env_id, overrides = register(env), dict(overrides or {})
    collect = overrides.get("collect")
    steps = collect.get("max_episode_steps") if isinstance(collect, dict) else None
    kwargs = canonical_env_kwargs(env_kwargs or {}, "env_kwargs")
    name = preset or preset_for_env(env_id)
    cfg = make_preset(name, env_id, max_episode_steps=steps, env_kwargs=kwargs)
    cfg = apply_overrides(cfg, {"seed": seed, "env_kwargs": kwargs, **overrides})
    result = run(cfg, Path(out_dir) if out_dir is not None else None, progress=progress)
    trained = TrainedPolicy(cfg, result.spec, result.policy, result.out_dir)
    trained.result = result
    return trained
