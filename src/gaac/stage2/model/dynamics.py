"""A learned dynamics and reward model of the environment, fitted on D_o (issue: a model in
which stage 2 judges whole policies; beyond the paper).

An ensemble of ``E`` MLPs (one :class:`BatchedMLP`) maps a standardised ``(s, a)`` to the
standardised state change ``s' - s``, the reward of a step that does not end the episode, and
the logit of ``terminated``; a state dimension the data never change keeps its value.  Each
member trains on its own bootstrap resample of the training episodes; whole episodes are held
out for early stopping (each member keeps its best epoch).
The state-change and reward errors are squared (``model.ensemble.loss`` 'mse') or Huber ('huber': squared
within :data:`HUBER_DELTA` standard deviations, linear beyond), so a few steps the dynamics do
not explain (MountainCar's left wall zeroes the velocity: a 20-sigma jump) neither drag the fit
nor, held out, decide the early stop; under 'huber' the held-out loss also counts the reward
(under 'mse' it never did, and stays so for reproducibility).
A terminating step's reward is the live reward plus one learned constant, ``bonus`` (MountainCar:
the goal's +100), so the model's return is ``sum_t alive_t (r_t + p_t bonus)`` with
``alive_{t+1} = alive_t (1 - p_t)``: a smooth, deterministic expectation over termination.
Predicted states are kept inside the observation box where the environment bounds it; where it
does not, the search's rollouts keep them inside the data's support (D_o's range widened by
:data:`SUPPORT_MARGIN` of it on each side), where the model's rewards stay bounded.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from gaac import streams
from gaac.config import EnsembleConfig
from gaac.dataset import Transitions
from gaac.errors import NumericalError
from gaac.nets import BatchedMLP, fast_elu, member_generators

HOLDOUT = 0.2
"""Share of D_o's episodes held out for early stopping and the reported errors."""
HUBER_DELTA = 1.0
"""Loss 'huber': the error, in standard deviations of the target, beyond which it counts linearly."""


class DynamicsModel(nn.Module):
    """``step(s [E, B, S], a [E, B, A]) -> (s', r, p_terminated)``, member e on row block e."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: tuple[int, ...],
        members: int,
        generators: list[torch.Generator] | None = None,
    ) -> None:
        super().__init__()
        self.obs_dim, self.act_dim, self.members = obs_dim, act_dim, members
        self.net = BatchedMLP(members, [obs_dim + act_dim, *hidden, obs_dim + 2], generators)
        for name, size in (("x", obs_dim + act_dim), ("d", obs_dim), ("r", 1)):
            self.register_buffer(f"{name}_mean", torch.zeros(size))
            self.register_buffer(f"{name}_std", torch.ones(size))
        self.register_buffer("bonus", torch.zeros(1))
        self.register_buffer("obs_low", torch.full((obs_dim,), -torch.inf))
        self.register_buffer("obs_high", torch.full((obs_dim,), torch.inf))
        # set by the fit; not saved (only the search's rollouts read it)
        self.register_buffer("support_low", torch.full((obs_dim,), -torch.inf), persistent=False)
        self.register_buffer("support_high", torch.full((obs_dim,), torch.inf), persistent=False)

    def raw(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Standardised network output [E, B, S + 2]: (ds, r_live, termination logit)."""
        return self.net((torch.cat([s, a], -1) - self.x_mean) / self.x_std)

    def step(
        self, s: torch.Tensor, a: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.raw(s, a)
        S = self.obs_dim
        nxt = s + out[..., :S] * self.d_std + self.d_mean
        nxt = torch.maximum(torch.minimum(nxt, self.obs_high), self.obs_low)
        p = torch.sigmoid(out[..., S + 1])
        r = out[..., S] * self.r_std[0] + self.r_mean[0] + p * self.bonus[0]
        return nxt, r, p

    @torch.no_grad()
    def rollout_step(self) -> Callable:
        """:meth:`step` for the search's rollouts, a plain function of ``(s, a)``: the input's
        standardisation folded into the first layer (split in its state and action parts) and
        the outputs' into the last (no concatenation, no rescaling a step), and
        :func:`gaac.nets.fast_elu` between; equal to :meth:`step` to float rounding, but for
        the states also kept inside the data's support (:meth:`support`).  A subclass with its
        own :meth:`step` (a hand-written model) is stepped by that."""
        if type(self).step is not DynamicsModel.step:
            return self.step
        S = self.obs_dim
        ws = [w.detach().clone() for w in self.net.weights]
        bs = [b.detach().clone() for b in self.net.biases]
        shift = self.x_mean / self.x_std  # (x - m) / sd @ W + b = x @ (W / sd) + (b - m / sd @ W)
        bs[0] = bs[0] - torch.einsum("i,eio->eo", shift, ws[0])[:, None]
        ws[0] = ws[0] / self.x_std[:, None]
        scale = torch.cat([self.d_std, self.r_std, torch.ones(1, device=self.d_std.device)])
        offset = torch.cat([self.d_mean, self.r_mean, torch.zeros(1, device=self.d_std.device)])
        ws[-1], bs[-1] = ws[-1] * scale, bs[-1] * scale + offset
        w_s, w_a = ws[0][:, :S], ws[0][:, S:]
        low = torch.maximum(self.obs_low, self.support_low)
        high = torch.minimum(self.obs_high, self.support_high)
        bonus = self.bonus[0]
        hidden = list(zip(ws[1:], bs[1:], strict=True))

        def step(s: torch.Tensor, a: torch.Tensor):
            out = torch.baddbmm(torch.baddbmm(bs[0], s, w_s), a, w_a)
            for w, b in hidden:
                out = torch.baddbmm(b, fast_elu(out), w)
            nxt = torch.maximum(torch.minimum(s + out[..., :S], high), low)
            p = torch.sigmoid(out[..., S + 1])
            return nxt, out[..., S] + p * bonus, p

        return step


@dataclass(frozen=True)
class DynamicsResult:
    model: DynamicsModel
    epochs: np.ndarray
    """[E] the epoch each member was kept at (early stopping)."""
    val_curve: np.ndarray
    """[epochs run, E] held-out loss per epoch and member (standardised units)."""
    one_step_error: dict[str, list[float]]
    """Held-out one-step RMSE of the ensemble mean per state dimension, in units of the state
    change's std ('state'), of the reward's std ('reward'), and the termination error rate."""
    horizon_error: dict[str, float]
    """Held-out open-loop error: RMSE (in units of the state's std) after H steps replaying the
    logged actions from each held-out episode's first state, H in 10, 50, 100."""
    holdout_episodes: int
    loss: str = "mse"
    """The loss of the kept fit ('mse' or 'huber')."""
    refitted: bool = False
    """``loss`` 'auto' only: the 'mse' fit stopped at once, so this is the 'huber' refit."""
    held: np.ndarray | None = None
    """[n] True for D_o's rows held out from the fit (their episodes)."""


def _split_episodes(data: Transitions, share: float, seed: int) -> np.ndarray:
    """[n] True for rows of held-out episodes (at least one episode each side)."""
    keys = data.episode_keys()
    groups = np.unique(keys)
    rng = streams.MODEL_SPLIT.numpy(seed)
    k = min(max(1, int(round(share * len(groups)))), len(groups) - 1)
    held = rng.choice(groups, size=k, replace=False)
    return np.isin(keys, held)


def stopped_at_once(epochs: np.ndarray, patience: int) -> bool:
    """Whether most members kept an epoch before ``patience``: their held-out loss was lowest
    within the first epochs and rose after (what held-out outliers do to a squared error)."""
    return bool(np.median(epochs) < patience)


def fit_dynamics(
    data: Transitions,
    cfg: EnsembleConfig,
    seed: int,
    obs_box: tuple[np.ndarray, np.ndarray],
    act_box: tuple[np.ndarray, np.ndarray],
    device: str = "cpu",
    on_epoch=None,
) -> DynamicsResult:
    """Fit the ensemble on ``data`` (D_o): bootstrap per member, early stopping on held-out
    episodes, then the reported one-step and H-step errors on those episodes.  ``cfg.loss``
    'auto' fits 'mse' and refits with 'huber' where that fit :func:`stopped_at_once`."""
    if cfg.loss != "auto":
        return _fit(data, cfg, seed, obs_box, act_box, device, on_epoch)
    res = _fit(data, replace(cfg, loss="mse"), seed, obs_box, act_box, device, on_epoch)
    if not stopped_at_once(res.epochs, cfg.patience):
        return res
    huber, ran = replace(cfg, loss="huber"), len(res.val_curve)
    tick = None if on_epoch is None else lambda e: on_epoch(min(cfg.max_epochs, ran + e))
    return replace(_fit(data, huber, seed, obs_box, act_box, device, tick), refitted=True)


SUPPORT_MARGIN = 0.5
"""How far beyond D_o's range of each state dimension (a share of the range, on each side) the
search's rollouts let a predicted state go, where the observation box leaves that side
unbounded: past it the model extrapolates without bound (a diverging model's returns reached
-1e36 on a 7-action task)."""


def data_support(
    data: Transitions, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` [S]: D_o's range of states widened by :data:`SUPPORT_MARGIN` of it, on
    the sides the box (``lo``, ``hi``) leaves unbounded and where the data vary (else +-inf)."""
    seen = np.concatenate([data.obs, data.next_obs]).astype(np.float64)
    low, high = seen.min(0), seen.max(0)
    width = high - low
    varies = np.isfinite(width) & (width > 0)
    s_lo = np.where(varies & ~np.isfinite(lo), low - SUPPORT_MARGIN * width, -np.inf)
    s_hi = np.where(varies & ~np.isfinite(hi), high + SUPPORT_MARGIN * width, np.inf)
    return s_lo, s_hi


def _fit(data, cfg, seed, obs_box, act_box, device, on_epoch) -> DynamicsResult:
    if len(np.unique(data.episode_keys())) < 2:
        raise NumericalError(
            "stage 2's dynamics model needs at least two episodes of D_o; "
            "stage 1 ended one: raise collect.steps (or collect.episodes_per_round), or set "
            "--model.route off"
        )
    dev = torch.device(device)
    act = np.clip(data.action, act_box[0], act_box[1])
    x = np.concatenate([data.obs, act], 1).astype(np.float32)
    d = (data.next_obs - data.obs).astype(np.float32)
    r = data.reward.astype(np.float32)
    held = _split_episodes(data, HOLDOUT, seed)
    train = ~held
    live = train & ~data.terminated  # the live reward is fitted where no episode ends
    model = _standardised_model(data, cfg, seed, x, d, r, train, live, obs_box).to(dev)
    ds, rs = model.d_std.cpu().numpy().copy(), model.r_std.cpu().numpy().copy()  # before frozen
    fit = _Losses(model, x, d, r, data.terminated, cfg.loss, dev)
    weight = _bootstrap_weights(data, train, cfg.members, seed)
    # the held-out loss's reward rows: none under 'mse' (as before 'huber'), else live ones
    held_live = live if cfg.loss == "mse" else held & ~data.terminated
    best_epoch, curve = _train(fit, cfg, seed, weight, train, held, live, held_live, on_epoch)
    with torch.no_grad():
        # a state the data never change (a goal's position) stays: its change is exactly the
        # data's; a unit scale on the network's near-zero output made it drift, and a state
        # whose spread is 1e-6 drifted 1e4 input stds within a step (returns of -1e36)
        frozen = torch.as_tensor(d[train].std(0) < 1e-8, device=dev)
        model.d_std.copy_(torch.where(frozen, 0.0, model.d_std))
        # the goal's (or a failure's) reward beyond the live reward, from the training rows
        ends = np.nonzero(train & data.terminated)[0]
        if len(ends):
            out = fit.outputs(torch.as_tensor(ends, device=dev))
            r_live = (out[..., fit.S] * model.r_std[0] + model.r_mean[0]).mean(0)
            model.bonus.fill_(float((torch.as_tensor(r[ends], device=dev) - r_live).mean()))
    model = model.eval()
    one, horizon = _errors(model, data, act, held, ds, rs, dev)
    n_held, curve = _count(data, held), np.asarray(curve)
    return DynamicsResult(model, best_epoch, curve, one, horizon, n_held, cfg.loss, held=held)


def _standardised_model(data, cfg, seed, x, d, r, train, live, obs_box) -> DynamicsModel:
    """A fresh ensemble whose inputs and targets are standardised by the training rows (the
    reward by its live rows), held inside the observation box and the data's support."""

    def stats(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        std = v.std(0)
        return v.mean(0), np.where(std < 1e-8, 1.0, std)

    S, A, E = data.obs.shape[1], data.action.shape[1], cfg.members
    gens = member_generators([streams.MODEL_INIT.seed(seed, member=e) for e in range(E)])
    model = DynamicsModel(S, A, tuple(cfg.hidden), E, gens)
    rows = r[live] if live.any() else r[train]
    for name, v in (("x", x[train]), ("d", d[train]), ("r", rows)):
        mean, std = stats(v)
        getattr(model, f"{name}_mean").copy_(torch.as_tensor(np.atleast_1d(mean)))
        getattr(model, f"{name}_std").copy_(torch.as_tensor(np.atleast_1d(std)))
    lo, hi = obs_box
    model.obs_low.copy_(
        torch.as_tensor(np.where(np.isfinite(lo), lo, -np.inf), dtype=torch.float32)
    )
    model.obs_high.copy_(
        torch.as_tensor(np.where(np.isfinite(hi), hi, np.inf), dtype=torch.float32)
    )
    s_lo, s_hi = data_support(data, lo, hi)
    model.support_low.copy_(torch.as_tensor(s_lo, dtype=torch.float32))
    model.support_high.copy_(torch.as_tensor(s_hi, dtype=torch.float32))
    return model


def _bootstrap_weights(data: Transitions, train: np.ndarray, E: int, seed: int) -> np.ndarray:
    """[E, rows] member e's weight of each row: how often its episode was drawn in e's
    bootstrap resample of the training episodes (held-out rows: 0)."""
    keys = data.episode_keys()
    groups = np.unique(keys[train])
    boot = streams.MODEL_BOOT.numpy(seed)
    draws = [boot.integers(0, len(groups), len(groups)) for _ in range(E)]
    counts = np.stack([np.bincount(d, minlength=len(groups)) for d in draws])  # [E, groups]
    group_of_row = np.minimum(np.searchsorted(groups, keys), len(groups) - 1)
    return (counts[:, group_of_row] * train).astype(np.float32)


class _Losses:
    """D_o's rows as the ensemble's standardised inputs and targets, and each member's loss."""

    def __init__(self, model: DynamicsModel, x, d, r, terminated, loss: str, dev) -> None:
        t = lambda v: torch.as_tensor(v, device=dev)  # noqa: E731
        dm, ds = model.d_mean.cpu().numpy(), model.d_std.cpu().numpy()
        rm, rs = model.r_mean.cpu().numpy(), model.r_std.cpu().numpy()
        self.X, self.D, self.R = t(x), t((d - dm) / ds), t((r - rm) / rs)
        self.T = t(terminated.astype(np.float32))
        self.model, self.loss, self.dev = model, loss, dev
        self.S, self.E = model.obs_dim, model.members

    def outputs(self, idx: torch.Tensor) -> torch.Tensor:
        xb = self.X[idx].expand(self.E, -1, -1)
        return self.model.raw(xb[..., : self.S], xb[..., self.S :])

    def error(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        if self.loss == "mse":
            return (pred - target) ** 2
        # 2 x Huber: the squared error within delta, 2 delta |e| - delta^2 beyond
        target = target.expand_as(pred)
        return 2.0 * F.huber_loss(pred, target, reduction="none", delta=HUBER_DELTA)

    def __call__(self, idx: torch.Tensor, w: torch.Tensor, live_w: torch.Tensor) -> torch.Tensor:
        """[E] each member's weighted mean loss over the rows ``idx``."""
        out, S = self.outputs(idx), self.S
        err = self.error(out[..., :S], self.D[idx]).mean(-1)
        err = err + self.error(out[..., S], self.R[idx]) * live_w[idx]
        err = err + F.binary_cross_entropy_with_logits(
            out[..., S + 1], self.T[idx].expand(self.E, -1), reduction="none"
        )
        return (err * w).sum(1) / w.sum(1).clamp_min(1.0)


def _train(fit: _Losses, cfg, seed, weight, train, held, live, held_live, on_epoch):
    """Adam over the bootstrap-weighted training rows until every member has not improved its
    held-out loss for ``cfg.patience`` epochs; each member keeps its best epoch's weights.
    Returns each member's best epoch and the held-out loss curve [epochs, E]."""
    model, dev, E = fit.model, fit.dev, fit.E
    t = lambda v: torch.as_tensor(v, device=dev)  # noqa: E731
    Wt, L, LH, H = (
        t(weight),
        t(live.astype(np.float32)),
        t(held_live.astype(np.float32)),
        t(held.astype(np.float32)),
    )
    opt = torch.optim.Adam(model.net.parameters(), lr=cfg.lr)
    order_gen = streams.MODEL_ORDER.torch(seed)
    rows = torch.as_tensor(np.nonzero(train)[0])
    best, best_epoch = np.full(E, np.inf), np.zeros(E, np.int64)
    snapshot = {n: p.detach().clone() for n, p in model.net.named_parameters()}
    curve, stale = [], np.zeros(E, np.int64)
    held_idx = torch.as_tensor(np.nonzero(held)[0])
    for epoch in range(cfg.max_epochs):
        order = rows[torch.randperm(len(rows), generator=order_gen)]
        for start in range(0, len(order), cfg.batch_size):
            idx = order[start : start + cfg.batch_size].to(dev)
            loss = fit(idx, Wt[:, idx], L).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            val = fit(held_idx.to(dev), H[held_idx].expand(E, -1), LH).cpu().numpy()
        if not np.isfinite(val).all():
            raise NumericalError(
                f"the dynamics model diverged (non-finite held-out loss at epoch {epoch + 1}); "
                "lower --model.lr"
            )
        curve.append(val)
        improved = val < best
        best = np.where(improved, val, best)
        best_epoch = np.where(improved, epoch + 1, best_epoch)
        stale = np.where(improved, 0, stale + 1)
        with torch.no_grad():
            for n, p in model.net.named_parameters():
                keep = torch.as_tensor(improved, device=p.device)
                snapshot[n] = torch.where(keep.view(-1, *[1] * (p.dim() - 1)), p, snapshot[n])
        if on_epoch is not None:
            on_epoch(epoch + 1)
        if (stale >= cfg.patience).all():
            break
    with torch.no_grad():
        for n, p in model.net.named_parameters():
            p.copy_(snapshot[n])
    return best_epoch, curve


def _count(data: Transitions, held: np.ndarray) -> int:
    return len(np.unique(data.episode_keys()[held]))


@torch.no_grad()
def _errors(model, data, act, held, ds, rs, dev):
    """Held-out one-step errors of the ensemble mean and open-loop H-step errors, with the
    actions the environment applied (``act``: clipped to the box, as in training)."""
    E = model.members
    s = torch.as_tensor(data.obs[held], device=dev)
    a = torch.as_tensor(act[held], device=dev)
    nxt, r, p = model.step(s.expand(E, -1, -1), a.expand(E, -1, -1))
    d_err = ((nxt.mean(0) - s).cpu().numpy() - (data.next_obs - data.obs)[held]) / ds
    live = ~data.terminated[held]
    r_live = r.mean(0).cpu().numpy() - p.mean(0).cpu().numpy() * float(model.bonus[0])
    r_err = (r_live - data.reward[held])[live] / rs if live.any() else np.zeros(1)
    term_err = float(((p.mean(0).cpu().numpy() > 0.5) != data.terminated[held]).mean())
    one = {
        "state": np.sqrt((d_err**2).mean(0)).tolist(),
        "reward": [float(np.sqrt(np.mean(r_err**2)))],
        "termination": [term_err],
    }
    horizon = open_loop_errors(model, data, act, held, (10, 50, 100), dev)
    return one, {f"H{h}": e for h, e in horizon.items()}


@torch.no_grad()
def open_loop_errors(model, data, act, held, horizons, dev) -> dict[int, float]:
    """Per H of ``horizons``: the RMSE (in state stds) of the ensemble mean after H steps
    replaying the logged actions ``act`` from each held-out episode's first state (the
    episodes longer than H, side by side; nan where none is)."""
    E = model.members
    state_std = data.obs.std(0)
    state_std = np.where(state_std < 1e-8, 1.0, state_std)
    keys = data.episode_keys()
    starts = [np.nonzero(held & (keys == k))[0] for k in np.unique(keys[held])]
    out = {}
    for H in horizons:
        first = np.array([rows[0] for rows in starts if len(rows) > H], np.int64)
        if len(first) == 0:
            out[H] = float("nan")
            continue
        x = torch.as_tensor(data.obs[first], device=dev).expand(E, -1, -1)
        for t in range(H):  # rows of an episode are consecutive, in time order
            x, _, _ = model.step(x, torch.as_tensor(act[first + t], device=dev).expand(E, -1, -1))
        errs = (x.mean(0).cpu().numpy().astype(np.float64) - data.obs[first + H]) / state_std
        with np.errstate(over="ignore", invalid="ignore"):  # a diverged model's error: inf
            out[H] = float(np.sqrt(np.mean(np.square(errs))))
    return out
