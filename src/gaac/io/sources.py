"""Where a run's stage 1 comes from, resolved into one value before anything is written.

Four ways: collected now (the scaler rollout, then the configured collector: the paper's
actor-critic or an SB3 learner), resumed from the run folder's own stage 1, adopted from
another run folder (``stage1_from``: ablations and sweeps compare variants on the same
data), or imported from a Minari dataset.  :func:`open_run` checks every input, opens or
creates the run folder and returns the source; the pipeline then asks the folder for stage 1
and the folder loads it or asks the source (:meth:`Source.take`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gaac import cores
from gaac.config import RunConfig
from gaac.envs import EnvSpec, StateScaler, env_spec, fit_scaler
from gaac.errors import ConfigError, NumericalError
from gaac.evaluate import evaluate_collector
from gaac.io.runfolder import NoFolder, RunFolder
from gaac.limits import check_run
from gaac.nets import check_device
from gaac.progress import Reporter
from gaac.stage1.collect import CollectorRun, Stage1, collect
from gaac.stage1.sb3_collect import collect_sb3


def run_collector(
    spec: EnvSpec,
    cfg,
    scaler: StateScaler | None,
    seed: int,
    device: str = "cpu",
    on_progress: Callable[[int], None] | None = None,
    td_errors: bool = True,
    checkpoints: Path | None = None,
) -> CollectorRun:
    """Stage 1 with the configured collector (``cfg.collector``; ``scaler`` None: a learner's
    run fits it on its own states; ``td_errors`` False: an SB3 learner's D_o without them).
    ``on_progress`` counts :func:`progress_total`'s units; ``checkpoints``: a folder for an
    SB3 learner's exact checkpoints (:func:`gaac.stage1.sb3_collect.collect_sb3`)."""
    if cfg.collector == "ac":
        return CollectorRun(collect(spec, cfg, scaler, seed, device, on_episode=on_progress), None)
    with cores.pinned():  # an SB3 learner's bits depend on its thread count
        return collect_sb3(spec, cfg, scaler, seed, on_progress, td_errors, checkpoints)


def progress_total(cfg) -> int:
    """What stage 1's bar counts to: env steps where a round is a number of them, else episodes."""
    return cfg.rounds * cfg.steps if cfg.steps is not None else cfg.episodes


class Source:
    """Stage 1 from somewhere: :meth:`take` returns it."""

    def take(
        self, spec: EnvSpec, cfg: RunConfig, reporter: Reporter, checkpoints: Path | None = None
    ) -> Stage1:
        """``checkpoints``: a folder where a collection in progress may keep its checkpoints."""
        raise NotImplementedError


def collector_name(collector: str) -> str:
    """What collects stage 1, as a progress bar or a figure names it."""
    return "actor-critic" if collector == "ac" else collector.upper()


class Collect(Source):
    """Collect stage 1 now: the seeded scaler rollout, then the configured collector."""

    def take(
        self, spec: EnvSpec, cfg: RunConfig, reporter: Reporter, checkpoints: Path | None = None
    ) -> Stage1:
        clock = time.perf_counter()
        scaler, steps = None, 0  # scaler_steps 0: the collector fits it on its own states
        if cfg.collect.scaler_steps:
            scaler, steps = fit_scaler(spec, cfg.collect.scaler_steps, cfg.seed)
        timings = {"scaler": time.perf_counter() - clock}
        clock = time.perf_counter()
        name = f"stage 1: {collector_name(cfg.collect.collector)}"
        with reporter.stage(name, progress_total(cfg.collect), "stage1") as update:
            run = run_collector(
                spec, cfg.collect, scaler, cfg.seed, cfg.device, update, cfg.reads_td_errors,
                checkpoints,
            )  # fmt: skip
        timings["stage1"] = time.perf_counter() - clock + run.earlier_seconds
        scaler = scaler if scaler is not None else run.scaler
        if len(run.stage1.data) == 0:
            reasons = "; ".join(run.stage1.failed_rounds.values()) or "no data"
            raise NumericalError(f"stage 1 produced no usable round: {reasons}")
        own = None
        if run.final_actor is not None:  # the collector's own policy, for comparison
            with cores.pinned():
                own = evaluate_collector(run.final_actor, spec, cfg, reporter)
        return Stage1(scaler, steps, run.stage1, own, timings)


@dataclass
class FromFolder(Source):
    """The finished stage 1 of another run folder (checked to fit this run's config)."""

    folder: RunFolder

    def take(
        self, spec: EnvSpec, cfg: RunConfig, reporter: Reporter, checkpoints: Path | None = None
    ) -> Stage1:
        return self.folder.load_stage1(spec, cfg)


@dataclass
class FromMinari(Source):
    """D_o from a Minari dataset whose infos carry theta and delta (:mod:`gaac.io.minari`)."""

    dataset_id: str
    imported: Any

    def take(
        self, spec: EnvSpec, cfg: RunConfig, reporter: Reporter, checkpoints: Path | None = None
    ) -> Stage1:
        from gaac.io.minari import as_stage1

        scaler, result = as_stage1(self.imported)
        return Stage1(scaler, 0, result, None, {"stage1": 0.0}, f"minari:{self.dataset_id}")


@dataclass(frozen=True)
class OpenRun:
    """A run ready to start: its config, environment, folder and stage-1 source."""

    config: RunConfig
    spec: EnvSpec
    folder: RunFolder | NoFolder
    source: Source


def open_run(
    config: RunConfig | None,
    out_dir: Path | None,
    resume: bool = False,
    stage1_from: Path | None = None,
    from_minari: str | None = None,
    minari_root: Path | None = None,
) -> OpenRun:
    """Check every input, then create (or reopen, with ``resume``) the run folder."""
    if resume:
        if out_dir is None or config is not None:
            raise ConfigError(
                "resume needs the run folder and no new config: run(out_dir=DIR, resume=True)"
            )
        folder = RunFolder.open(out_dir)
        spec = env_spec(folder.config)
        check_run(folder.config, spec)
        return OpenRun(folder.config, spec, folder, Collect())
    if config is None:
        raise ConfigError("run() needs a config (e.g. gaac.make_preset('mcc-paper'))")
    spec = env_spec(config)
    check_device(config.device)
    if from_minari is None:  # an import is checked with its size below
        check_run(config, spec)
    source: Source = Collect()
    if stage1_from is not None and from_minari is not None:
        raise ConfigError(
            "stage 1 comes from one source: another run folder (stage1_from) or a Minari "
            "dataset (from_minari), not both"
        )
    if stage1_from is not None:
        source = FromFolder(stage1_source(stage1_from, config))
    if from_minari is not None:
        source = FromMinari(from_minari, _minari_import(from_minari, minari_root, config, spec))
        check_run(config, spec, d_o_rows=len(source.imported.data))
    folder = RunFolder.create(out_dir, config, spec) if out_dir is not None else NoFolder(config)
    if isinstance(source, FromFolder) and isinstance(folder, RunFolder):
        folder.adopt_stage1(source.folder)  # copied, so the new folder stands alone
    return OpenRun(config, spec, folder, source)


def stage1_source(path: Path, config: RunConfig) -> RunFolder:
    """The run folder whose finished stage 1 ``config`` may reuse (opened read-only), else one
    line saying why not."""
    other = RunFolder.open(path, readonly=True)
    check_same_stage1(other.config, config, path)
    if "stage1" not in other.stages_done:
        raise ConfigError(f"run folder {str(path)!r} has no finished stage 1")
    return other


def _minari_import(dataset_id: str, root: Path | None, config: RunConfig, spec: EnvSpec):
    from gaac.io.minari import load_transitions

    imported = load_transitions(dataset_id, root)
    if imported.env_id != config.env_id:
        raise ConfigError(
            f"Minari dataset {dataset_id!r} was collected on {imported.env_id!r}, "
            f"not {config.env_id!r}: pass --env {imported.env_id}"
        )
    if imported.data.obs.shape[1] != spec.obs_dim or imported.data.act_dim != spec.act_dim:
        raise ConfigError(f"Minari dataset {dataset_id!r} does not fit {spec.env_id!r}")
    return imported


def check_same_stage1(source: RunConfig, cfg: RunConfig, where: Path) -> None:
    """Stage-1 data can be shared only between configs that would have collected the same."""
    for name in ("env_id", "env_kwargs", "seed", "collect"):
        theirs, ours = getattr(source, name), getattr(cfg, name)
        if theirs != ours:
            differ = config_differences(theirs, ours, name)
            raise ConfigError(
                f"stage 1 of {str(where)!r} cannot be reused: {differ} (stage-1 data is shared "
                "only between runs of the same env, env kwargs, seed and collect settings)"
            )


def config_differences(theirs: object, ours: object, name: str) -> str:
    """'collect.steps is 500 there, 9000 here; ...': only the fields that differ."""
    if not dataclasses.is_dataclass(theirs) or type(theirs) is not type(ours):
        return f"{name} is {theirs!r} there, {ours!r} here"
    parts = [
        config_differences(getattr(theirs, f.name), getattr(ours, f.name), f"{name}.{f.name}")
        for f in dataclasses.fields(theirs)
        if getattr(theirs, f.name) != getattr(ours, f.name)
    ]
    return "; ".join(parts)
