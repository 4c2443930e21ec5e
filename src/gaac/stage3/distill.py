"""Stage 3 (paper Sec. III-C, SPEC "Stage 3"): the optimal policy network trained on W_2.

Same input and output as the actor (``s -> [mu, sigma]``), its own size, trained by MSE
between its output and theta-bar of W_2 with Adam over shuffled minibatches.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from gaac import streams
from gaac.config import DistillConfig
from gaac.dataset import Transitions
from gaac.envs import EnvSpec, StateScaler
from gaac.errors import NumericalError
from gaac.io import artifacts
from gaac.nets import GaussianPolicy


@dataclass(frozen=True)
class Stage3Result:
    policy: GaussianPolicy
    loss: np.ndarray
    """[epochs] mean training MSE of each epoch."""

    def save(self, path: Path) -> tuple[str, ...]:
        """Write the policy (scaler included) and its loss curve into the run folder ``path``."""
        artifacts.save_module(path / FILES[0], self.policy)
        artifacts.save_arrays(path / FILES[1], {"loss": self.loss})
        return FILES

    @staticmethod
    def load(file: Callable[[str], Path], shell: GaussianPolicy, device: str) -> Stage3Result:
        """Stage 3 from a run folder (``file(name)``: each file's checked path; ``shell``: an
        empty policy of the run's shape)."""
        artifacts.load_module(file(FILES[0]), shell)
        loss = artifacts.load_arrays(file(FILES[1]))["loss"]
        return Stage3Result(shell.to(device).eval(), loss)


FILES = ("policy.safetensors", "stage3_loss.safetensors")


def new_policy(
    spec: EnvSpec,
    hidden: tuple[int, ...],
    scaler: StateScaler,
    generator: torch.Generator | None = None,
    amplitude: bool = False,
    squashed: bool = False,
) -> GaussianPolicy:
    """A fresh stage-3 policy for ``spec`` (``amplitude``: a bound on the mean,
    ``model.search.amplitude_gene``; ``squashed``: a SAC actor's form, model.route 'collector')."""
    return GaussianPolicy(
        spec.obs_dim,
        spec.act_dim,
        hidden,
        torch.as_tensor(scaler.mean),
        torch.as_tensor(scaler.std),
        torch.as_tensor(spec.act_low),
        torch.as_tensor(spec.act_high),
        generator,
        amplitude,
        squashed,
    )


def distill(
    w2: Transitions,
    spec: EnvSpec,
    scaler: StateScaler,
    cfg: DistillConfig,
    seed: int,
    device: str = "cpu",
    on_epoch: Callable[[int], None] | None = None,
    init: GaussianPolicy | None = None,
) -> Stage3Result:
    """Train the optimal policy on ``(s, theta-bar)`` of W_2 by MSE.

    ``init`` (the model route's kept policy, whose own labels W_2 are) is deployed as it is:
    training on its own labels could only move it, since Adam scales the rounding-level
    gradients of rows batched otherwise up to its step size.  Its loss, every epoch's, is its
    MSE on W_2."""
    dev = torch.device(device)
    states = torch.as_tensor(scaler(w2.obs), device=dev)
    target = torch.as_tensor(w2.theta, device=dev)
    if init is not None:
        return _deployed_as_is(init, states, target, cfg.epochs, on_epoch)
    gen = streams.POLICY_INIT.torch(seed)
    policy = new_policy(spec, cfg.hidden, scaler, gen).to(dev)
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
    n = len(states)
    order_gen = streams.POLICY_ORDER.torch(seed)
    losses = np.zeros(cfg.epochs)
    for epoch in range(cfg.epochs):
        order = torch.randperm(n, generator=order_gen).to(dev)
        total = 0.0
        for start in range(0, n, cfg.batch_size):
            idx = order[start : start + cfg.batch_size]
            loss = torch.nn.functional.mse_loss(policy.params_scaled(states[idx]), target[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        losses[epoch] = total / max(n, 1)
        if not np.isfinite(losses[epoch]):
            raise NumericalError(
                f"stage 3: policy training diverged (non-finite loss at epoch {epoch + 1}); "
                "check theta of W_2 or lower --distill.lr"
            )
        if on_epoch is not None:
            on_epoch(epoch + 1)
    return Stage3Result(policy.eval(), losses)


def _deployed_as_is(
    init: GaussianPolicy,
    states: torch.Tensor,
    target: torch.Tensor,
    epochs: int,
    on_epoch: Callable[[int], None] | None,
) -> Stage3Result:
    """Stage 3 of a kept policy: a copy of it, its MSE on its own labels as every epoch's loss."""
    policy = copy.deepcopy(init).to(states.device).eval()
    with torch.no_grad():
        mse = torch.nn.functional.mse_loss(policy.params_scaled(states), target).item()
    if on_epoch is not None:
        on_epoch(epochs)
    return Stage3Result(policy, np.full(epochs, mse))
