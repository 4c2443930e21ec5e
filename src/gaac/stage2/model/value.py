"""The H-step form of stage 2's model fitness: a learned terminal value and the horizon H.

A candidate's return in the model over the whole time limit is mostly the model's error once
its open-loop rollouts diverge (Hopper: 0.25 state stds after 10 steps, 200 after 100).  The
H-step form scores ``sum_{t<H} gamma^t r_t + gamma^H V(s_H)`` instead, from states of D_o
(not only its first ones), H the longest horizon whose held-out open-loop error stays within
``model.search.horizon_error`` state stds, and V a value of D_o's states fitted by
lambda-returns (the paper's TD-error fitness, in its H-step form: the candidates share
``V(s_0)``, so ranking them by ``delta_H`` is ranking them by this).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from gaac import streams
from gaac.dataset import Transitions
from gaac.nets import BatchedMLP, member_generators

GAMMA = 0.99
"""Discount of the H-step return and of the value (the SB3 learners' default)."""
LAMBDA = 0.95
"""Trace of the value's lambda-return targets."""
VALUE_HIDDEN = (256, 256)
VALUE_ROUNDS, VALUE_STEPS, VALUE_BATCH, VALUE_LR = 4, 1500, 256, 1e-3
"""Target rounds (each recomputes the lambda-returns with the last fit), Adam steps a round."""
HORIZONS = (1, 2, 5, 10, 20, 30, 50, 75, 100)
"""The horizons whose held-out open-loop error decides H: at most 100 steps, since the search's
cost grows with H while the tail still weighs gamma^100 = 0.37 there (and the real check sees 200)."""


class StateValue(nn.Module):
    """``V(s)`` [..., S] -> [...]: an MLP on standardised states, its output rescaled."""

    def __init__(self, obs_dim: int, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.net = BatchedMLP(1, [obs_dim, *VALUE_HIDDEN, 1], [generator] if generator else None)
        for name, size in (("s", obs_dim), ("v", 1)):
            self.register_buffer(f"{name}_mean", torch.zeros(size))
            self.register_buffer(f"{name}_std", torch.ones(size))

    def raw(self, s: torch.Tensor) -> torch.Tensor:
        x = ((s - self.s_mean) / self.s_std).reshape(1, -1, s.shape[-1])
        return self.net(x).reshape(s.shape[:-1])

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return self.raw(s) * self.v_std[0] + self.v_mean[0]


@dataclass(frozen=True)
class Tail:
    """What a rollout adds past its last step: ``gamma^H V(s_H)``, its rewards discounted."""

    value: StateValue
    gamma: float = GAMMA


def lambda_returns(d: Transitions, v_next: np.ndarray) -> np.ndarray:
    """[n] ``G_t = r_t + gamma (1 - term_t) ((1 - lambda) V(s_{t+1}) + lambda G_{t+1})``, where
    an episode's last row (cut by the time limit or by the end of D_o) bootstraps on
    ``V(s_{t+1})`` (``v_next``) alone; rows of an episode are consecutive, in time order.  One
    backward pass over the steps, every episode at once."""
    keys = d.episode_keys()
    last = np.ones(len(d), bool)
    last[:-1] = keys[1:] != keys[:-1]
    first = np.flatnonzero(np.r_[True, last[:-1]])  # each episode's first row
    episode = np.cumsum(np.r_[False, last[:-1]])  # [n] its episode's index
    step = np.arange(len(d)) - first[episode]
    alive = GAMMA * (1.0 - d.terminated.astype(np.float64))
    own = np.where(last, 1.0, 1 - LAMBDA) * v_next  # the value each row bootstraps on itself
    carry = np.where(last, 0.0, alive * LAMBDA)  # the share of the next row's return it takes
    shape = (len(first), int(step.max()) + 1)
    b, k = np.zeros(shape), np.zeros(shape)
    b[episode, step] = d.reward + alive * own
    k[episode, step] = carry
    g = np.zeros(shape[0])
    out = np.zeros(shape)
    for t in range(shape[1] - 1, -1, -1):
        g = b[:, t] + k[:, t] * g
        out[:, t] = g
    return out[episode, step].astype(np.float32)


def fit_value(d_o: Transitions, seed: int, device: str = "cpu") -> tuple[StateValue, float]:
    """V fitted on D_o's states by rounds of lambda-return regression (the first round's
    targets from V = 0: discounted returns to the episode's end).  Returns ``(V, the share of
    the last round's target variance its error leaves)``."""
    dev = torch.device(device)
    S = d_o.obs.shape[1]
    value = StateValue(S, member_generators([streams.VALUE_INIT.seed(seed)])[0]).to(dev)
    s = torch.as_tensor(d_o.obs, device=dev)
    s_next = torch.as_tensor(d_o.next_obs, device=dev)
    std = d_o.obs.std(0)
    value.s_mean.copy_(torch.as_tensor(d_o.obs.mean(0)))
    value.s_std.copy_(torch.as_tensor(np.where(std < 1e-8, 1.0, std)))
    opt = torch.optim.Adam(value.net.parameters(), lr=VALUE_LR)
    order = streams.VALUE_ORDER.torch(seed)
    v_next = np.zeros(len(d_o), np.float32)
    loss = float("nan")
    for rnd in range(VALUE_ROUNDS):
        target = lambda_returns(d_o, v_next)
        m, sd = float(target.mean()), max(float(target.std()), 1e-6)
        if rnd == 0:
            value.v_mean.fill_(m)
            value.v_std.fill_(sd)
        y = (torch.as_tensor(target, device=dev) - value.v_mean[0]) / value.v_std[0]
        for _ in range(VALUE_STEPS):
            idx = torch.randint(0, len(d_o), (VALUE_BATCH,), generator=order).to(dev)
            err = ((value.raw(s[idx]) - y[idx]) ** 2).mean()
            opt.zero_grad()
            err.backward()
            opt.step()
        with torch.no_grad():  # the share of the targets' variance the fit leaves
            loss = float(((value.raw(s) - y) ** 2).mean() / y.var().clamp_min(1e-12))
            v_next = value(s_next).cpu().numpy()
    return value.eval(), loss


def choose_horizon(errors: dict[int, float], threshold: float, limit: int) -> int:
    """The longest horizon of ``errors`` (held-out open-loop state error after H steps, in
    state stds) at most ``limit`` whose error is finite and at most ``threshold``; the
    shortest one where none is."""
    fine = [h for h, e in errors.items() if h <= limit and np.isfinite(e) and e <= threshold]
    return max(fine) if fine else min(min(errors), limit)
