"""D_o's TD errors for a learner's stage 1: a state value fitted by TD(0) on each round's data.

PPO has a V but SAC, TD3 and the others only Q: one definition for every learner keeps their
datasets comparable (:mod:`gaac.stage1.sb3_collect`), and a stage 1 collected without them (a
stage that reads no delta) gets the same ones later, to the bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from gaac import streams
from gaac.dataset import Transitions
from gaac.envs import StateScaler
from gaac.nets import BatchedMLP, member_generators


def with_td_errors(data: Transitions, scaler: StateScaler, gamma: float, seed: int) -> Transitions:
    """``data`` with each round's TD errors, as :func:`collect_sb3` computes them (the round's
    rows, its own stream): for a stage 1 collected without them."""
    delta = np.empty(len(data), np.float32)
    for m in np.unique(data.round):
        rows = data.round == m
        value_seed = streams.TD0_VALUE.seed(seed, round=int(m))
        delta[rows] = td0_deltas(data.select(rows), scaler, gamma, value_seed)[0]
    return dataclasses.replace(data, delta=delta)


def td0_deltas(
    data: Transitions,
    scaler: StateScaler,
    gamma: float,
    seed: int,
    hidden: tuple[int, ...] = (64, 64),
    epochs: int = 30,
    batch: int = 256,
    lr: float = 1e-3,
) -> tuple[np.ndarray, float]:
    """Fit V by semi-gradient TD(0) on ``data``; return ``delta = r + gamma V(s') (1-term) - V(s)``.

    Each epoch sweeps the data in shuffled minibatches, regressing ``V(s)`` on the target
    ``r + gamma V(s') (1 - terminated)`` with the target's V detached (Sutton & Barto
    Sec. 9.3).  States are standardised with the run's scaler.  Returns the deltas of the
    final V and its last-epoch mean squared TD error.
    """
    gen = torch.Generator().manual_seed(seed)
    net = BatchedMLP(1, [data.obs.shape[1], *hidden, 1], member_generators([seed]))
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    s, s2 = torch.as_tensor(scaler(data.obs)), torch.as_tensor(scaler(data.next_obs))
    r = torch.as_tensor(data.reward)
    live = 1.0 - torch.as_tensor(data.terminated, dtype=torch.float32)
    n, last = len(data), 0.0
    for _ in range(epochs):
        order, total = torch.randperm(n, generator=gen), 0.0
        for i in range(0, n, batch):
            idx = order[i : i + batch]
            with torch.no_grad():
                target = r[idx] + gamma * net(s2[idx][None])[0, :, 0] * live[idx]
            err = net(s[idx][None])[0, :, 0] - target
            loss = (err**2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        last = total / n
    with torch.no_grad():
        v, v2 = net(s[None])[0, :, 0], net(s2[None])[0, :, 0]
        delta = r + gamma * v2 * live - v
    return delta.numpy(), last
