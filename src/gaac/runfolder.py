"""A run folder: what each stage writes, and how a saved policy is read back.

Layout::

    config.json            the resolved RunConfig
    manifest.json          format version, versions, seed, git revision, timings, env steps,
                           stages done and a SHA-256 per artifact
    scaler.safetensors     state scaler (mean, std)
    stage1_dataset.safetensors   D_o with its BEO mask (D_1 = rows where beo_mask)
    stage1_actor.safetensors / stage1_critic.safetensors   final weights of every round
    pfm.safetensors        parameter-fitness model
    stage2_w2.safetensors  W_2 with the D' and improved masks
    policy.safetensors     the optimal policy (scaler included)
    evaluation.json        per acting mode: episodes, mean, std, min, max, failures
    summary.json           the printed summary
    logs/*.csv             learning curves
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Any

import numpy as np

from gaac import artifacts
from gaac.config import RunConfig, from_dict, to_dict
from gaac.errors import ArtifactError, NumericalError


class RunFolder:
    def __init__(self, path: Path, manifest: dict[str, Any]) -> None:
        self.path = Path(path)
        self.manifest = manifest

    @staticmethod
    def create(path: Path, config: RunConfig) -> RunFolder:
        """A new run folder; an existing run is never overwritten."""
        path = Path(path)
        if (path / "manifest.json").exists():
            raise ArtifactError(
                f"{str(path)!r} already holds a run; choose another --out (nothing was overwritten)"
            )
        if path.exists() and not path.is_dir():
            raise ArtifactError(f"--out {str(path)!r} exists and is not a folder")
        path.mkdir(parents=True, exist_ok=True)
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
        }
        artifacts.write_json(path / "config.json", to_dict(config))
        folder = RunFolder(path, manifest)
        folder._register("config.json")
        folder._flush()
        return folder

    # ---------------------------------------------------------------- writing

    def _register(self, name: str) -> None:
        self.manifest["artifacts"][name] = artifacts.sha256(self.path / name)

    def _flush(self) -> None:
        artifacts.write_json(self.path / "manifest.json", self.manifest)

    def _done(self, stage: str, timings: dict[str, float]) -> None:
        self.manifest["stages_done"].append(stage)
        self.manifest["timings"] = dict(timings)
        self._flush()

    def save_stage1(self, scaler, scaler_steps: int, stage1, beo, timings) -> None:
        artifacts.save_arrays(
            self.path / "scaler.safetensors", {"mean": scaler.mean, "std": scaler.std}
        )
        stage1.data.save(
            self.path / "stage1_dataset.safetensors", {"beo_mask": beo.mask.astype(np.uint8)}
        )
        artifacts.save_arrays(self.path / "stage1_actor.safetensors", stage1.actor_state)
        artifacts.save_arrays(self.path / "stage1_critic.safetensors", stage1.critic_state)
        for name in (
            "scaler.safetensors",
            "stage1_dataset.safetensors",
            "stage1_actor.safetensors",
            "stage1_critic.safetensors",
        ):
            self._register(name)
        self.manifest["env_steps"] = scaler_steps + stage1.env_steps
        self.manifest["scaler_steps"] = scaler_steps
        self.manifest["stage1_steps"] = stage1.env_steps
        self.manifest["failed_rounds"] = {str(k): v for k, v in stage1.failed_rounds.items()}
        self._done("stage1", timings)

    def save_stage2(self, fitness, stage2, timings) -> None:
        artifacts.save_module(self.path / "pfm.safetensors", fitness.model)
        stage2.w2.save(
            self.path / "stage2_w2.safetensors",
            {
                "selected": stage2.selected.astype(np.uint8),
                "improved": stage2.improved.astype(np.uint8),
                "generations": stage2.generations.astype(np.int64),
                "box_lo": stage2.lo,
                "box_hi": stage2.hi,
            },
        )
        self._register("pfm.safetensors")
        self._register("stage2_w2.safetensors")
        self._done("stage2", timings)

    def save_stage3(self, stage3, timings) -> None:
        artifacts.save_module(self.path / "policy.safetensors", stage3.policy)
        self._register("policy.safetensors")
        self._done("stage3", timings)

    def save_evaluation(self, result) -> None:
        artifacts.write_json(
            self.path / "evaluation.json", {m: e.summary() for m, e in result.evaluation.items()}
        )
        artifacts.write_json(self.path / "summary.json", result.summary())
        self._register("evaluation.json")
        self._register("summary.json")
        self._done("evaluation", result.timings)


# ---------------------------------------------------------------- reading


def load_config(run_dir: Path) -> tuple[dict[str, Any], RunConfig]:
    manifest = artifacts.read_manifest(run_dir)
    path = artifacts.verify(run_dir, "config.json", manifest)
    return manifest, from_dict(artifacts.read_json(path))


def load_policy(run_dir: Path, device: str = "cpu"):
    """The optimal policy of a finished run folder, checked against its manifest."""
    from gaac.distill import new_policy
    from gaac.envs import StateScaler, check_env_id

    manifest, cfg = load_config(run_dir)
    if "stage3" not in manifest.get("stages_done", []):
        raise ArtifactError(
            f"run folder {str(run_dir)!r} has no trained policy yet (stage 3 not done)"
        )
    spec = check_env_id(cfg.env_id, cfg.collect.max_episode_steps)
    policy = new_policy(spec, cfg.distill.hidden, StateScaler.identity(spec.obs_dim))
    artifacts.load_module(artifacts.verify(run_dir, "policy.safetensors", manifest), policy)
    return cfg, spec, policy.to(device).eval()


# ---------------------------------------------------------------- log rows


def stage1_rows(stage1) -> list[dict[str, Any]]:
    rows = []
    M, N = stage1.returns.shape
    for m in range(M):
        for e in range(N):
            rows.append(
                {
                    "episode_index": m * N + e,
                    "round": stage1.round_ids[m],
                    "episode": e,
                    "return": float(stage1.returns[m, e]),
                    "length": int(stage1.lengths[m, e]),
                    "success": bool(stage1.successes[m, e]),
                    "actor_loss": float(stage1.actor_loss[m, e]),
                    "critic_loss": float(stage1.critic_loss[m, e]),
                }
            )
    return rows


def pfm_curve_rows(fitness) -> list[dict[str, Any]]:
    rows = []
    for epoch in range(len(fitness.train_curve)):
        row: dict[str, Any] = {
            "epoch": epoch + 1,
            "train_mse_refit": float(fitness.train_curve[epoch, -1]),
        }
        for k in range(fitness.folds):
            row[f"val_mse_fold{k}"] = float(fitness.val_curve[epoch, k])
        if fitness.folds:
            row["val_mse_mean"] = float(fitness.val_curve[epoch].mean())
        rows.append(row)
    return rows


def pfm_fold_rows(fitness) -> list[dict[str, Any]]:
    rows = [
        {"fold": str(k), "mse": float(fitness.fold_mse[k]), "r2": float(fitness.fold_r2[k])}
        for k in range(fitness.folds)
    ]
    rows.append({"fold": "pooled", "mse": fitness.cv_mse, "r2": fitness.cv_r2})
    return rows


def stage_failure(stage: str, failed: dict[int, str]) -> NumericalError:
    reasons = "; ".join(failed.values()) or "no data"
    return NumericalError(f"{stage} produced no usable round: {reasons}")
