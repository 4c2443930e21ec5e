"""Stage 3 (paper Sec. III-C, SPEC "Stage 3"): the optimal policy network trained on W_2.

Same input and output as the actor (``s -> [mu, sigma]``), its own size, trained by MSE
between its output and theta-bar of W_2 with Adam over shuffled minibatches.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from gaac import streams
from gaac.config import DistillConfig
from gaac.dataset import Transitions
from gaac.envs import EnvSpec, StateScaler
from gaac.errors import NumericalError
from gaac.nets import GaussianPolicy


@dataclass(frozen=True)
class Stage3Result:
    policy: GaussianPolicy
    loss: np.ndarray
    """[epochs] mean training MSE of each epoch."""


def new_policy(
    spec: EnvSpec,
    hidden: tuple[int, ...],
    scaler: StateScaler,
    generator: torch.Generator | None = None,
    squash: bool = False,
    skip: bool = False,
    amplitude: bool = False,
) -> GaussianPolicy:
    """A fresh stage-3 policy for ``spec`` (``squash``: its mean inside the action box, which
    is bounded: :func:`gaac.envs.check_env_id` refuses any other; ``skip``: a linear map of the
    state beside the network; ``amplitude``: a bound on the mean, ``model.amplitude_gene``)."""
    return GaussianPolicy(
        spec.obs_dim,
        spec.act_dim,
        hidden,
        torch.as_tensor(scaler.mean),
        torch.as_tensor(scaler.std),
        torch.as_tensor(spec.act_low),
        torch.as_tensor(spec.act_high),
        generator,
        squash,
        skip,
        amplitude,
    )


@torch.no_grad()
def linear_start(policy: GaussianPolicy, states: torch.Tensor, mu: torch.Tensor) -> None:
    """Set ``policy``'s skip and mean bias to the least-squares fit of ``mu`` [N, A] on the
    scaled ``states`` [N, obs] and its mean-output weights to zero: its mu is then that fit."""
    x = torch.cat([states, torch.ones(len(states), 1, device=states.device)], 1).double()
    fit = torch.linalg.lstsq(x.cpu(), mu.double().cpu(), driver="gelsd").solution
    fit = fit.to(states.device, torch.float32)
    A = policy.act_dim
    policy.skip.copy_(fit[:-1])
    policy.net.weights[-1][..., :A] = 0.0
    policy.net.biases[-1][..., :A] = fit[-1]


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

    ``init`` starts from that policy instead of fresh weights (the model route's kept policy,
    whose own labels W_2 are: its loss starts, and stays, at zero)."""
    dev = torch.device(device)
    gen = streams.POLICY_INIT.torch(seed)
    amp = init is not None and init.amplitude is not None  # the kept policy's bound stays
    policy = new_policy(spec, cfg.hidden, scaler, gen, cfg.squash, cfg.linear_skip, amp).to(dev)
    states = torch.as_tensor(scaler(w2.obs), device=dev)
    target = torch.as_tensor(w2.theta, device=dev)
    if init is not None:
        policy.load_state_dict(init.state_dict())
    elif cfg.linear_skip:
        linear_start(policy, states, target[:, : spec.act_dim])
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
