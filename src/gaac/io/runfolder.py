"""A run folder: what each stage writes, and how a saved policy is read back.

Layout::

    config.json            the resolved RunConfig
    manifest.json          format version, versions, seed, git revision, timings, env steps,
                           stages done and a SHA-256 per artifact
    scaler.safetensors     state scaler (mean, std)
    stage1_dataset.safetensors   D_o
    stage1_actor.safetensors / stage1_critic.safetensors   final weights of every round (a
                           sac/crossq/tqc collector: its actor, in the deployed policy's form)
    stage1_episodes.safetensors  per-episode returns, lengths, successes, losses
    collector_evaluation.json    an SB3 collector's own last policy, evaluated (ppo/sac/td3 only)
    selection.safetensors  D_1 = the rows of D_o where d1_mask (BEO or another selection)
    stage2_w2.safetensors  W_2 (the paper's route: with the D' and improved masks, fitness
                           before/after, box B)
    pfm.safetensors, stage2_metrics.json   the paper's route: the parameter-fitness model,
                           its cross-validation and the GA's history
    search_policy.safetensors, dynamics.safetensors, model_metrics.json   the model route:
                           the kept policy, the ensemble, its errors and the search's returns
    policy.safetensors     the optimal policy (scaler included); stage3_loss.safetensors
    evaluation.json        per acting mode: episodes, mean, std, min, max, failures
    evaluation_episodes.safetensors  per-episode returns, lengths, successes
    summary.json           the printed summary
    logs/*.csv             learning curves
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import functools
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from gaac.config import RunConfig, from_dict, to_dict
from gaac.envs import EnvSpec, StateScaler, env_spec, made_in_process
from gaac.errors import ArtifactError, ConfigError, GaacError
from gaac.evaluate import EvalResult
from gaac.io import artifacts
from gaac.stage1.collect import COLLECTOR_EVAL, Stage1
from gaac.stage1.collect import FILES as STAGE1_FILES
from gaac.stage2.model.route import FILES as MODEL_FILES
from gaac.stage2.model.route import METRICS as MODEL_METRICS
from gaac.stage2.model.route import ModelStage2
from gaac.stage2.optimise import PFM_FILES, PFMStage2
from gaac.stage3.distill import FILES as STAGE3_FILES
from gaac.stage3.distill import Stage3Result, new_policy

T = TypeVar("T")


def _malformed(files: Callable[[], tuple[str, ...]]):
    """A loader whose file parses but lacks a key or holds a value of the wrong kind raises an
    :class:`ArtifactError` naming the run folder and the files it reads, never a KeyError."""

    def wrap(load):
        @functools.wraps(load)
        def checked(self, *args, **kwargs):
            try:
                return load(self, *args, **kwargs)
            except GaacError:
                raise
            except (KeyError, ValueError, TypeError, IndexError, RuntimeError) as exc:
                raise ArtifactError(
                    f"run folder {str(self.path)!r}: {', '.join(files())} do not hold what "
                    f"gaac wrote ({type(exc).__name__}: {str(exc)[:200]}); start a new run "
                    "folder (the files were edited or written by another program)"
                ) from exc

        return checked

    return wrap


class RunFolder:
    """A run folder on disk: each stage is saved the moment it ends, and loaded on resume."""

    def __init__(self, path: Path, manifest: dict[str, Any], config: RunConfig) -> None:
        self.path = Path(path)
        self.manifest = manifest
        self.config = config
        self.lock: int | None = None
        """The descriptor holding the folder's lock file (None: opened to read only)."""
        self.timings: dict[str, float] = dict(manifest["timings"])
        """Seconds per stage so far (a resumed run keeps those of its earlier sittings)."""

    def step(
        self, stage: str, compute: Callable[[], T], save: Callable[[T], None], load: Callable[[], T]
    ) -> T:
        """Stage ``stage``'s value: loaded where this folder already holds it, else computed,
        timed and saved at once."""
        if stage in self.stages_done:
            return load()
        clock = time.perf_counter()
        value = compute()
        self.timings[stage] = time.perf_counter() - clock
        save(value)  # stage 1's value carries its own timings (scaler rollout, collection)
        return value

    @staticmethod
    def create(path: Path, config: RunConfig, spec: EnvSpec | None = None) -> RunFolder:
        """A new run folder at ``path``: a path that does not exist yet, or an existing empty
        folder (never the current folder, a link, or a folder holding anything); an existing
        run is never overwritten.  What this call created is removed again if it fails.
        ``spec`` records how observations are made flat and, for an env made from a Python
        object, that only this process can make it again."""
        path = Path(path)
        spec = spec or env_spec(config)
        made = _new_folder(path)
        lock = artifacts.lock_folder(path)
        others = sorted(p.name for p in path.iterdir() if p.name != artifacts.LOCK)
        if others:  # another process wrote here between the check and the lock: leave it be
            os.close(lock)
            raise ArtifactError(
                f"--out {str(path)!r} was written by another process while this run started "
                f"({', '.join(others[:3])}); choose another --out (nothing was written)"
            )
        try:
            manifest = {
                "format_version": artifacts.FORMAT_VERSION,
                "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                "versions": artifacts.versions(),
                "git_revision": artifacts.git_revision(),
                "env_id": config.env_id,
                "seed": config.seed,
                "preset": config.preset,
                "device": config.device,
                "stages_done": [],
                "timings": {},
                "env_steps": 0,
                "artifacts": {},
                "observation": spec.observation,
                "obs_dim": spec.obs_dim,
            }
            if made_in_process(config.env_id):
                manifest["made_in_process"] = made_in_process(config.env_id)
            artifacts.write_json(path / "config.json", to_dict(config))
            folder = RunFolder(path, manifest, config)
            folder.lock = lock
            folder._register("config.json")
            folder._flush()
        except BaseException as exc:
            for name in ("manifest.json", "config.json", artifacts.LOCK):
                (path / name).unlink(missing_ok=True)
            os.close(lock)
            for folder_made in reversed(made):
                with contextlib.suppress(OSError):
                    folder_made.rmdir()
            if isinstance(exc, OSError):
                raise ArtifactError(
                    f"cannot write the run folder {str(path)!r}: {exc.strerror or exc} "
                    "(nothing was left behind)"
                ) from exc
            raise
        return folder

    # ---------------------------------------------------------------- writing

    def release(self) -> None:
        """Let go of the folder's lock (a run that ended, or failed)."""
        if self.lock is not None:
            os.close(self.lock)
            self.lock = None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.release()

    def checkpoints(self) -> Path:
        """The folder where a stage in progress keeps its checkpoints (its user makes it)."""
        return self.path / CHECKPOINTS

    def drop_checkpoints(self) -> None:
        """Remove the checkpoints folder (its stage is saved)."""
        shutil.rmtree(self.path / CHECKPOINTS, ignore_errors=True)

    def _register(self, name: str) -> None:
        self.manifest["artifacts"][name] = artifacts.sha256(self.path / name)

    def _flush(self) -> None:
        artifacts.write_json(self.path / "manifest.json", self.manifest)

    def _done(self, stage: str) -> None:
        self.manifest["stages_done"].append(stage)
        self.manifest["timings"] = dict(self.timings)
        self._flush()

    def save_stage1(self, s1: Stage1) -> None:
        self.timings.update(s1.timings)
        files, fields = s1.save(self.path)
        for name in files:
            self._register(name)
        self.manifest.update(fields)
        self._done("stage1")

    def save_stage2(self, beo, stage2: Stage2) -> None:
        """D_1's selection, then the stage-2 result's own files (either route)."""
        artifacts.save_arrays(
            self.path / "selection.safetensors",
            {"d1_mask": beo.mask.astype(np.uint8), "rounds": beo.rounds, "episodes": beo.episodes},
        )
        for name in ("selection.safetensors", *stage2.save(self.path)):
            self._register(name)
        self.timings.update(getattr(stage2, "timings", {}))  # its parts' seconds
        self._done("stage2")

    def save_stage3(self, stage3: Stage3Result) -> None:
        for name in stage3.save(self.path):
            self._register(name)
        self._done("stage3")

    def save_evaluation(self, result) -> None:
        """The evaluation and the run's summary (once: a finished run is not rewritten)."""
        if "evaluation" in self.stages_done:
            return
        artifacts.write_json(
            self.path / "evaluation.json", {m: e.summary() for m, e in result.evaluation.items()}
        )
        arrays = {}
        for mode, e in result.evaluation.items():
            arrays[f"{mode}/returns"] = e.returns
            arrays[f"{mode}/lengths"] = e.lengths
            arrays[f"{mode}/successes"] = e.successes.astype(np.uint8)
        if getattr(result, "random", None) is not None:
            for name in ("returns", "lengths"):
                arrays[f"{RANDOM}/{name}"] = getattr(result.random, name)
            arrays[f"{RANDOM}/successes"] = result.random.successes.astype(np.uint8)
        artifacts.save_arrays(self.path / "evaluation_episodes.safetensors", arrays)
        artifacts.write_json(self.path / "summary.json", result.summary())
        for name in EVAL_FILES:
            self._register(name)
        self.timings = dict(result.timings)
        self._done("evaluation")

    # ---------------------------------------------------------------- resuming

    @staticmethod
    def open(path: Path, readonly: bool = False) -> RunFolder:
        """An existing run folder, for ``--resume`` (or reading): manifest and config checked."""
        manifest, cfg = load_config(path)
        folder = RunFolder(path, manifest, cfg)
        for name in manifest["artifacts"]:  # every recorded file of the folder's own
            artifacts.inside(path, name)
        if not readonly:
            for sub in WRITTEN_FOLDERS:  # where a resumed run writes: no link out
                sub_path = artifacts.inside(path, sub)
                if sub_path.exists() and not sub_path.is_dir():
                    raise ArtifactError(f"{str(sub_path)!r} must be a folder of the run")
            folder.lock = artifacts.lock_folder(path)
            for tmp in Path(path).glob(f".*.{artifacts.TMP_MARK}*.tmp"):  # a killed write's
                if tmp.is_file() or tmp.is_symlink():
                    tmp.unlink()
            manifest["resumed"] = int(manifest.get("resumed", 0)) + 1
        return folder

    def adopt_stage1(self, source: RunFolder) -> None:
        """Copy (checksum-verified) stage-1 artifacts of ``source`` into this new run folder."""
        if "stage1" not in source.stages_done:
            raise ArtifactError(f"run folder {str(source.path)!r} has no finished stage 1")
        for name in STAGE1_FILES + ((COLLECTOR_EVAL,) if source.has(COLLECTOR_EVAL) else ()):
            shutil.copyfile(source._file(name), self.path / name)
            self._register(name)
        for key in ("env_steps", "scaler_steps", "stage1_steps", "failed_rounds"):
            if key in source.manifest:
                self.manifest[key] = source.manifest[key]
        self.manifest["stage1_from"] = str(source.path)
        self.timings = _stage1_timings(source.manifest)
        self._done("stage1")

    @property
    def stages_done(self) -> list[str]:
        return list(self.manifest["stages_done"])

    def has(self, name: str) -> bool:
        return name in self.manifest["artifacts"]

    def _file(self, name: str) -> Path:
        return artifacts.verify(self.path, name, self.manifest)

    @_malformed(lambda: (*STAGE1_FILES, COLLECTOR_EVAL, "manifest.json"))
    def load_stage1(self, spec: EnvSpec, cfg: RunConfig) -> Stage1:
        return Stage1.load(spec, self.manifest, self._file, _stage1_timings(self.manifest))

    @_malformed(lambda: ("selection.safetensors",))
    def load_d1_mask(self) -> np.ndarray:
        """[len(D_o)] the rows of D_1 that stage 2 optimised (saved with stage 2)."""
        return artifacts.load_arrays(self._file("selection.safetensors"))["d1_mask"].astype(bool)

    @_malformed(lambda: ("selection.safetensors", *PFM_FILES, *MODEL_FILES, MODEL_METRICS))
    def load_stage2(self, cfg: RunConfig, spec: EnvSpec) -> Stage2:
        for name in stage2_files(cfg):
            self._file(name)  # each one checked against the manifest before it is read
        if cfg.model.route == "off":
            stage2 = PFMStage2.load(self.path, cfg, spec, cfg.device)
        else:
            shell = _policy_shell(cfg, spec)
            stage2 = ModelStage2.load(self.path, shell, spec, cfg, cfg.device)
        stage2.w2.check_finite(str(self.path / "stage2_w2.safetensors"))
        return stage2

    @_malformed(lambda: STAGE3_FILES)
    def load_stage3(self, cfg: RunConfig, spec: EnvSpec) -> Stage3Result:
        return Stage3Result.load(self._file, _policy_shell(cfg, spec), cfg.device)

    @_malformed(lambda: ("evaluation_episodes.safetensors",))
    def load_evaluation(self, spec: EnvSpec) -> dict[str, EvalResult]:
        arrays = artifacts.load_arrays(self._file("evaluation_episodes.safetensors"))
        modes = sorted({k.split("/")[0] for k in arrays} - {RANDOM})
        return {
            m: EvalResult(
                mode=m,
                returns=arrays[f"{m}/returns"],
                lengths=arrays[f"{m}/lengths"],
                successes=arrays[f"{m}/successes"].astype(bool),
                has_success=spec.has_success,
            )
            for m in modes
        }

    @_malformed(lambda: ("evaluation_episodes.safetensors",))
    def load_random(self, spec: EnvSpec) -> EvalResult | None:
        """The random policy's evaluation saved beside the policy's (None: not run)."""
        arrays = artifacts.load_arrays(self._file("evaluation_episodes.safetensors"))
        if f"{RANDOM}/returns" not in arrays:
            return None
        return EvalResult(
            mode=RANDOM,
            returns=arrays[f"{RANDOM}/returns"],
            lengths=arrays[f"{RANDOM}/lengths"],
            successes=arrays[f"{RANDOM}/successes"].astype(bool),
            has_success=spec.has_success,
        )


class NoFolder(RunFolder):
    """A run without a folder: nothing is saved, nothing is there to load."""

    def __init__(self, config: RunConfig) -> None:
        self.path, self.config, self.timings, self.lock = None, config, {}, None
        self.manifest = {"stages_done": [], "timings": {}, "artifacts": {}}

    def checkpoints(self) -> None:
        return None

    def drop_checkpoints(self) -> None:
        pass

    def _register(self, name: str) -> None:
        pass

    def _flush(self) -> None:
        pass

    def save_stage1(self, s1: Stage1) -> None:
        self.timings.update(s1.timings)

    def save_stage2(self, beo, stage2: Stage2) -> None:
        self.timings.update(getattr(stage2, "timings", {}))

    def save_stage3(self, stage3: Stage3Result) -> None:
        pass

    def save_evaluation(self, result) -> None:
        pass


CHECKPOINTS = "checkpoints"
"""The sub-folder of a stage's checkpoints while it runs (an SB3 collector's rounds)."""
WRITTEN_FOLDERS = ("logs", "tensorboard", CHECKPOINTS)
"""Sub-folders a run writes into (learning curves): never links."""


def _new_folder(path: Path) -> list[Path]:
    """Check that ``path`` may become a new run folder, create it; return the folders made
    (outermost first).  Refused, naming the path and why (nothing is written): the current
    folder, a symbolic link, an existing file, a folder that holds anything (a run or not)."""
    where = str(path)
    try:
        if where in ("", ".") or path.resolve() == Path.cwd().resolve():
            raise ArtifactError(
                f"--out {where!r} is the current folder; name a new folder for the run "
                "(e.g. runs/NAME): gaac writes only into a new path or an empty folder"
            )
        if path.is_symlink():
            raise ArtifactError(
                f"--out {where!r} is a symbolic link (to {os.readlink(path)!r}); name a new "
                "path or an empty folder (nothing was written)"
            )
        if (path / "manifest.json").exists():
            raise ArtifactError(
                f"{where!r} already holds a run; choose another --out (nothing was overwritten)"
            )
        if path.exists() and not path.is_dir():
            raise ArtifactError(f"--out {where!r} exists and is not a folder")
        if path.is_dir():
            entries = sorted(p.name for p in path.iterdir())
            if entries:
                shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
                raise ArtifactError(
                    f"--out {where!r} is a folder that is not empty ({len(entries)} entries: "
                    f"{shown}) and holds no run; gaac writes only into a new path or an empty "
                    "folder, so nothing of yours is replaced (nothing was written)"
                )
            return []
        made = []
        for parent in [path, *path.parents]:
            if parent.exists() or parent.is_symlink():
                break
            made.append(parent)
        made.reverse()
        try:
            path.mkdir(parents=True)
        except BaseException:
            for folder in reversed(made):
                with contextlib.suppress(OSError):
                    folder.rmdir()
            raise
        return made
    except OSError as exc:
        raise ArtifactError(
            f"--out {where!r} cannot be created: {exc.strerror or exc} (nothing was written)"
        ) from exc


def _stage1_timings(manifest: dict[str, Any]) -> dict[str, float]:
    return {k: v for k, v in manifest["timings"].items() if k in ("scaler", "stage1")}


Stage2 = PFMStage2 | ModelStage2
"""Stage 2's result: the paper's route (PFM and GA) or the model route."""


def stage2_files(cfg: RunConfig) -> tuple[str, ...]:
    """The files stage 2 writes on ``cfg``'s route."""
    route = PFM_FILES if cfg.model.route == "off" else (*MODEL_FILES, MODEL_METRICS)
    return ("selection.safetensors", *route)


EVAL_FILES = ("evaluation.json", "evaluation_episodes.safetensors", "summary.json")
RANDOM = "random"
"""Key prefix of the random policy's episodes in evaluation_episodes.safetensors."""


# ---------------------------------------------------------------- reading


def load_config(run_dir: Path) -> tuple[dict[str, Any], RunConfig]:
    from gaac.limits import MAX_MANIFEST_BYTES

    manifest = artifacts.read_manifest(run_dir)
    path = artifacts.verify(run_dir, "config.json", manifest)
    try:
        cfg = from_dict(artifacts.read_json(path, MAX_MANIFEST_BYTES))
    except ConfigError as exc:
        raise ArtifactError(f"{str(path)!r} holds an invalid config: {exc}") from exc
    if cfg.env_id != manifest["env_id"]:
        raise ArtifactError(
            f"run folder {str(run_dir)!r} is inconsistent: its manifest names environment "
            f"{manifest['env_id']!r} but its config {cfg.env_id!r}"
        )
    return manifest, cfg


def check_observation(run_dir: Path, manifest: dict[str, Any], spec: EnvSpec) -> None:
    """The env makes observations flat as it did when the run was trained, to as many features."""
    kind, dim = manifest.get("observation", "box"), manifest.get("obs_dim", spec.obs_dim)
    if (kind, dim) != (spec.observation, spec.obs_dim):
        raise ArtifactError(
            f"run folder {str(run_dir)!r} was trained on {str(kind)[:20]!r} observations of "
            f"{str(dim)[:20]} features; {spec.env_id!r} now gives {spec.observation!r} ones of "
            f"{spec.obs_dim} (the environment or its env_kwargs changed)"
        )


def _policy_shell(cfg: RunConfig, spec: EnvSpec):
    """A stage-3 policy of ``cfg``'s shape for saved weights (and scaler buffers) to load into."""
    d, m = cfg.distill, cfg.model
    amplitude = m.route == "policy" and m.search.amplitude_gene > 0
    identity = StateScaler.identity(spec.obs_dim)
    return new_policy(
        spec, d.hidden, identity, amplitude=amplitude, squashed=m.route == "collector"
    )


def load_policy(run_dir: Path, device: str = "cpu"):
    """The optimal policy of a finished run folder, checked against its manifest."""
    manifest, cfg = load_config(run_dir)
    if "stage3" not in manifest.get("stages_done", []):
        raise ArtifactError(
            f"run folder {str(run_dir)!r} has no trained policy yet (stage 3 not done)"
        )
    spec = env_spec(cfg)
    check_observation(run_dir, manifest, spec)
    policy = _policy_shell(cfg, spec)
    artifacts.load_module(artifacts.verify(run_dir, "policy.safetensors", manifest), policy)
    return cfg, spec, policy.to(device).eval()
