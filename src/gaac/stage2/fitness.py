"""Stage 2a (paper Sec. III-B, SPEC "Stage 2"): the parameter-fitness model rho(s, theta) -> delta.

An ELU MLP with Glorot-normal init, trained by MSE on all of D_1.  The number of epochs is
chosen by k-fold cross-validation with folds grouped by episode (neighbouring steps of one
episode are nearly identical, so a per-sample split would leak); the final model is refit on
all of D_1 for that many epochs.

The k fold models and the all-data refit train together as one :class:`BatchedMLP` ensemble
of k + 1 members over shared minibatches, each member's loss masked to its own training rows;
the refit member's weights are kept after every epoch, so "refit for the chosen number of
epochs" is that member's snapshot at the chosen epoch.

Inputs ``[s, theta]`` are standardised with the mean and std of D_1 (stored in the model):
theta can span hundreds of units (Swimmer), and an unscaled input would leave the ELU
network saturated.  The target delta is left in its own units, as the paper specifies.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from gaac import streams
from gaac.config import FitnessConfig
from gaac.dataset import Transitions
from gaac.errors import NumericalError
from gaac.nets import BatchedMLP, member_generators


class FitnessModel(nn.Module):
    """rho(s, theta): raw state [n, S] and policy parameters [n, 2A] -> predicted delta [n]."""

    def __init__(
        self,
        obs_dim: int,
        theta_dim: int,
        hidden: tuple[int, ...],
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self.obs_dim, self.theta_dim, self.hidden = obs_dim, theta_dim, tuple(hidden)
        self.net = BatchedMLP(
            1, [obs_dim + theta_dim, *hidden, 1], [generator] if generator else None
        )
        self.register_buffer("x_mean", torch.zeros(obs_dim + theta_dim))
        self.register_buffer("x_std", torch.ones(obs_dim + theta_dim))
        self.register_buffer("y_mean", torch.zeros(1))  # 1-D: safetensors stores no 0-D
        self.register_buffer("y_std", torch.ones(1))

    def forward(self, states: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        x = (torch.cat([states, theta], dim=-1) - self.x_mean) / self.x_std
        return self.net(x[None])[0, :, 0] * self.y_std + self.y_mean


@dataclass(frozen=True)
class FitnessResult:
    model: FitnessModel
    epochs: int
    """Epochs chosen by cross-validation (the refit's length)."""
    folds: int
    """Folds actually used (fewer than asked when D_1 has fewer episodes)."""
    fold_mse: np.ndarray
    """[k] validation MSE of each fold at the chosen epoch."""
    fold_r2: np.ndarray
    """[k] validation R^2 of each fold at the chosen epoch."""
    cv_mse: float
    """Pooled out-of-fold MSE at the chosen epoch."""
    cv_r2: float
    """Pooled out-of-fold R^2 at the chosen epoch."""
    val_curve: np.ndarray
    """[epochs_max, k] validation MSE per epoch and fold."""
    train_curve: np.ndarray
    """[epochs_max, k + 1] training MSE per epoch, folds then the all-data refit."""


def episode_folds(data: Transitions, k: int, seed: int) -> np.ndarray:
    """[n] fold index of every row: whole episodes are assigned to folds at random."""
    keys = data.episode_keys()
    groups = np.unique(keys)
    rng = streams.PFM_FOLDS.numpy(seed)
    shuffled = rng.permutation(groups)
    fold_of_group = {}
    for fold, part in enumerate(np.array_split(shuffled, k)):
        for g in part:
            fold_of_group[int(g)] = fold
    return np.array([fold_of_group[int(g)] for g in groups])[np.searchsorted(groups, keys)]


def fit_fitness(
    data: Transitions,
    cfg: FitnessConfig,
    seed: int,
    device: str = "cpu",
    on_epoch: Callable[[int], None] | None = None,
    target: np.ndarray | None = None,
) -> FitnessResult:
    """Fit rho on ``data`` (D_1): grouped k-fold CV for the epoch count, then the refit.

    ``target`` replaces the TD error delta as what rho predicts (e.g. returns-to-go);
    ``cfg.standardise_target`` fits on z-scores.  CV MSE and R^2 are reported in target units.
    """
    dev = torch.device(device)
    n_groups = len(np.unique(data.episode_keys()))
    k = min(cfg.folds, n_groups)
    x = np.concatenate([data.obs, data.theta], axis=1)
    y = (data.delta if target is None else target).astype(np.float32)
    n = len(y)
    y_mean, y_std = (
        (float(y.mean()), float(y.std()) or 1.0) if cfg.standardise_target else (0.0, 1.0)
    )
    x_mean = x.mean(0)
    x_std = np.where(x.std(0) < 1e-6, 1.0, x.std(0))

    if k >= 2:
        fold = episode_folds(data, k, seed)
    else:  # a single episode cannot be split by episode: train on it, report no CV
        k, fold = 0, np.zeros(n, np.int64)
    members = k + 1
    train_mask = np.ones((members, n), np.float32)
    for i in range(k):
        train_mask[i, fold == i] = 0.0
    val_mask = 1.0 - train_mask[:k]

    gens = member_generators([streams.PFM_INIT.seed(seed, member=i) for i in range(members)])
    net = BatchedMLP(members, [x.shape[1], *cfg.hidden, 1], gens).to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    xs = torch.as_tensor((x - x_mean) / x_std, dtype=torch.float32, device=dev)
    ys = torch.as_tensor((y - y_mean) / y_std, dtype=torch.float32, device=dev)
    tm = torch.as_tensor(train_mask, device=dev)
    vm = torch.as_tensor(val_mask, device=dev)
    order_rng = streams.PFM_ORDER.torch(seed)

    val_sse = np.zeros((cfg.max_epochs, max(k, 1)))
    train_curve = np.zeros((cfg.max_epochs, members))
    snapshots = []
    for epoch in range(cfg.max_epochs):
        order = torch.randperm(n, generator=order_rng).to(dev)
        for start in range(0, n, cfg.batch_size):
            idx = order[start : start + cfg.batch_size]
            pred = net(xs[idx].expand(members, -1, -1))[..., 0]
            w = tm[:, idx]
            per_member = ((pred - ys[idx]) ** 2 * w).sum(1) / w.sum(1).clamp_min(1.0)
            opt.zero_grad()
            per_member.sum().backward()
            opt.step()
        with torch.no_grad():
            err = (net(xs.expand(members, -1, -1))[..., 0] - ys) ** 2
            train_curve[epoch] = ((err * tm).sum(1) / tm.sum(1)).cpu().numpy()
            if k:
                val_sse[epoch] = (err[:k] * vm).sum(1).cpu().numpy()
        if not np.isfinite(train_curve[epoch]).all():
            raise NumericalError(
                f"stage 2: the parameter-fitness model diverged (non-finite training loss at "
                f"epoch {epoch + 1}); check the TD errors of D_1 (max |delta| = "
                f"{float(np.abs(y).max()):.3g}) or lower --fitness.lr"
            )
        keep = slice(k, k + 1)  # the all-data refit
        snapshots.append({name: p[keep].detach().clone() for name, p in net.named_parameters()})
        if on_epoch is not None:
            on_epoch(epoch + 1)

    val_sse = val_sse * y_std**2  # back to target units
    train_curve = train_curve * y_std**2
    if k:
        counts = val_mask.sum(1)
        val_curve = val_sse / counts
        best = int(np.argmin(val_curve.mean(1)))
        sst_fold = np.array([((y[fold == i] - y[fold == i].mean()) ** 2).sum() for i in range(k)])
        sst = float(((y - y.mean()) ** 2).sum())
        fold_mse = val_curve[best]
        fold_r2 = 1.0 - val_sse[best] / np.maximum(sst_fold, 1e-12)
        cv_mse = float(val_sse[best].sum() / n)
        cv_r2 = float(1.0 - val_sse[best].sum() / max(sst, 1e-12))
    else:
        val_curve = np.full((cfg.max_epochs, 0), np.nan)
        best = cfg.max_epochs - 1
        fold_mse = fold_r2 = np.zeros(0)
        cv_mse = cv_r2 = float("nan")

    model = FitnessModel(data.obs.shape[1], data.theta.shape[1], cfg.hidden)
    with torch.no_grad():
        for name, p in model.net.named_parameters():
            p.copy_(snapshots[best][name].cpu())
        model.x_mean.copy_(torch.as_tensor(x_mean, dtype=torch.float32))
        model.x_std.copy_(torch.as_tensor(x_std, dtype=torch.float32))
        model.y_mean.fill_(y_mean)
        model.y_std.fill_(y_std)
    return FitnessResult(
        model=model.to(dev).eval(),
        epochs=best + 1,
        folds=k,
        fold_mse=fold_mse,
        fold_r2=fold_r2,
        cv_mse=cv_mse,
        cv_r2=cv_r2,
        val_curve=val_curve,
        train_curve=train_curve,
    )


def fit_pfm(
    d_o: Transitions,
    d1: Transitions,
    cfg: FitnessConfig,
    seed: int,
    device: str = "cpu",
    on_epoch: Callable[[int], None] | None = None,
) -> FitnessResult:
    """Stage 2's fitness model as ``cfg`` asks: trained on D_1 (paper) or all of D_o, to predict
    the TD error (paper) or the undiscounted return-to-go."""
    data = d1 if cfg.data == "selected" else d_o
    target = data.returns_to_go(1.0) if cfg.target == "return" else None
    return fit_fitness(data, cfg, seed, device, on_epoch=on_epoch, target=target)
