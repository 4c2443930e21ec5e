"""Stage 2 as a whole (paper Sec. III-B): W_1 -> W_2 with the PFM-guided GA.

Picks D' (a seeded uniform eta fraction of D_1), builds the neighbourhood
B = [theta_min, theta_max] (element-wise over all theta of W_1), runs :func:`gaac.stage2.ga.evolve`
on every sample of D' at once, and keeps theta-bar only where rho(s, theta-bar) > rho(s, theta).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaac import streams
from gaac.config import GAConfig
from gaac.dataset import Transitions
from gaac.io import artifacts
from gaac.stage2.fitness import FitnessModel, FitnessResult
from gaac.stage2.ga import GAResult, evolve


@dataclass(frozen=True)
class Stage2Result:
    w2: Transitions
    """W_2: D_1 with theta replaced by theta-bar on the improved rows of D'."""
    selected: np.ndarray
    """[len(D_1)] True for the rows of D'."""
    improved: np.ndarray
    """[len(D_1)] True where the GA's theta-bar replaced theta."""
    generations: np.ndarray
    """[|D'|] generations each sample of D' ran."""
    original_fitness: np.ndarray
    """[|D'|] rho(s, theta)."""
    final_fitness: np.ndarray
    """[|D'|] rho(s, theta-bar)."""
    lo: np.ndarray
    hi: np.ndarray
    history: list[dict[str, float]]


@dataclass(frozen=True)
class PFMStage2:
    """The paper's stage 2: the parameter-fitness model and the GA's result under it."""

    fitness: FitnessResult
    ga: Stage2Result
    policy: None = None
    """Stage 3 starts from fresh weights on this route."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds of the PFM fit and of the GA (``stage2.pfm``, ``stage2.ga``)."""

    @property
    def w2(self) -> Transitions:
        return self.ga.w2

    def improved_rows(self, d1: Transitions) -> np.ndarray:
        """[len(D_1)] True where the GA's theta-bar replaced theta."""
        return np.asarray(self.ga.improved, bool)

    def summary(self, d1: Transitions) -> dict[str, Any]:
        """The run summary's stage-2 fields: the PFM's cross-validation and what the GA changed."""
        f, g = self.fitness, self.ga
        selected = int(g.selected.sum())
        return {
            "stage2_route": "pfm",
            "d_prime": selected,
            "pfm_epochs": f.epochs,
            "pfm_cv_mse": f.cv_mse,
            "pfm_cv_r2": f.cv_r2,
            "ga_improved": int(g.improved.sum()),
            "ga_improved_share": float(g.improved.sum() / max(selected, 1)),
            "ga_generations_mean": float(np.mean(g.generations)) if selected else 0.0,
        }

    def save(self, path: Path) -> tuple[str, ...]:
        """Write the PFM, W_2 (with D', the improved rows, fitness and box) and the metrics
        into the run folder ``path``; their names."""
        f, g = self.fitness, self.ga
        artifacts.save_module(path / PFM_FILES[0], f.model)
        extra = {
            "selected": g.selected.astype(np.uint8),
            "improved": g.improved.astype(np.uint8),
            "generations": g.generations.astype(np.int64),
            "original_fitness": g.original_fitness,
            "final_fitness": g.final_fitness,
            "box_lo": g.lo,
            "box_hi": g.hi,
        }
        g.w2.save(path / PFM_FILES[1], extra)
        pfm = {k: getattr(f, k) for k in _PFM_FIELDS}
        artifacts.write_json(path / PFM_FILES[2], {"pfm": pfm, "ga_history": g.history})
        return PFM_FILES

    @staticmethod
    def load(path: Path, cfg, spec, device: str) -> PFMStage2:
        model = FitnessModel(spec.obs_dim, 2 * spec.act_dim, cfg.fitness.hidden)
        artifacts.load_module(path / PFM_FILES[0], model)
        w2, extra = Transitions.load(path / PFM_FILES[1])
        metrics = artifacts.read_json(path / PFM_FILES[2])
        pfm = metrics["pfm"]
        fitness = FitnessResult(
            model=model.to(device).eval(),
            epochs=int(pfm["epochs"]),
            folds=int(pfm["folds"]),
            fold_mse=np.asarray(pfm["fold_mse"], float),
            fold_r2=np.asarray(pfm["fold_r2"], float),
            cv_mse=float(pfm["cv_mse"]),
            cv_r2=float(pfm["cv_r2"]),
            val_curve=np.asarray(pfm["val_curve"], float),
            train_curve=np.asarray(pfm["train_curve"], float),
        )
        ga = Stage2Result(
            w2=w2,
            selected=extra["selected"].astype(bool),
            improved=extra["improved"].astype(bool),
            generations=extra["generations"],
            original_fitness=extra["original_fitness"],
            final_fitness=extra["final_fitness"],
            lo=extra["box_lo"],
            hi=extra["box_hi"],
            history=list(metrics["ga_history"]),
        )
        return PFMStage2(fitness, ga)


PFM_FILES = ("pfm.safetensors", "stage2_w2.safetensors", "stage2_metrics.json")
_PFM_FIELDS = ("epochs", "folds", "fold_mse", "fold_r2", "cv_mse", "cv_r2")
_PFM_FIELDS += ("val_curve", "train_curve")


def choose_subset(n: int, eta: float, seed: int) -> np.ndarray:
    """[n] mask of a uniformly random subset of round(eta * n) rows (at least one)."""
    size = min(n, max(1, int(round(eta * n))))
    rng = streams.GA_SUBSET.numpy(seed)
    mask = np.zeros(n, bool)
    mask[rng.choice(n, size=size, replace=False)] = True
    return mask


def optimise_dataset(
    d1: Transitions,
    model: FitnessModel,
    cfg: GAConfig,
    seed: int,
    device: str = "cpu",
    on_generation: Callable[[int, int], None] | None = None,
) -> Stage2Result:
    """W_1 -> W_2; with ``cfg.enabled`` False, W_2 = W_1 (the AC+BEO ablation)."""
    dev = torch.device(device)
    lo_np, hi_np = d1.theta.min(0), d1.theta.max(0)
    if not cfg.enabled:
        none = np.zeros(len(d1), bool)
        empty = np.zeros(0, np.float32)
        return Stage2Result(d1, none, none, np.zeros(0, np.int64), empty, empty, lo_np, hi_np, [])
    selected = choose_subset(len(d1), cfg.eta, seed)
    states = torch.as_tensor(d1.obs[selected], device=dev)
    theta = torch.as_tensor(d1.theta[selected], device=dev)
    lo, hi = torch.as_tensor(lo_np, device=dev), torch.as_tensor(hi_np, device=dev)
    if cfg.box == "local":  # theta +- r, inside the global box
        lo = torch.maximum(theta - cfg.local_radius, lo)
        hi = torch.minimum(theta + cfg.local_radius, hi)
    gen = streams.GA_SEARCH.torch(seed)
    model = model.to(dev).eval()
    res: GAResult = evolve(states, theta, model, lo, hi, cfg, gen, on_generation)
    theta_bar = d1.theta.copy()
    theta_bar[selected] = res.theta.cpu().numpy()
    improved = np.zeros(len(d1), bool)
    improved[selected] = res.improved.cpu().numpy()
    return Stage2Result(
        w2=d1.with_theta(theta_bar),
        selected=selected,
        improved=improved,
        generations=res.generations.cpu().numpy(),
        original_fitness=res.original_fitness.cpu().numpy(),
        final_fitness=res.final_fitness.cpu().numpy(),
        lo=lo_np,
        hi=hi_np,
        history=res.history,
    )
