"""Networks: an ensemble of M independent MLPs evaluated with batched matmuls.

Stage 1 runs its M rounds as one learner (SPEC "Stage 1"): member m of a
:class:`BatchedMLP` is round m's network.  Member weights never mix: the loss is a sum of
per-member losses, so each member's gradient is its own, and Adam is element-wise, so one
optimiser over the stacked weights equals M independent ones.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F

from gaac.errors import ConfigError

SIGMA_MIN = 1e-5
"""sigma = softplus(.) + SIGMA_MIN (SPEC "Stage 1")."""
LOG_STD_RANGE = (-20.0, 2.0)
"""A squashed policy's log-std clamp (stable-baselines3's SAC actor)."""


def fast_elu(x: torch.Tensor) -> torch.Tensor:
    """ELU as ``exp(min(x, 0)) - 1 + max(x, 0)``, overwriting ``x`` (a fresh layer output): on
    CPU about 1.5x faster than torch's ``elu`` (whose ``expm1`` dominates a model rollout's
    step), equal to it within one float32 ulp of 1; for no-grad hot loops only."""
    neg = x.clamp_max(0.0).exp_().sub_(1.0)
    return neg.add_(x.clamp_min_(0.0))


class BatchedMLP(nn.Module):
    """``members`` independent MLPs ``sizes[0] -> ... -> sizes[-1]`` with ELU hidden layers
    (``relu``: ReLU, the hidden layers of stable-baselines3's actors).

    Input ``[M, B, in]`` -> output ``[M, B, out]``.  Weights are Xavier-normal, biases zero;
    member m is initialised from ``generators[m]`` so that a member's weights do not depend
    on how many other members share the ensemble.
    """

    def __init__(
        self,
        members: int,
        sizes: Sequence[int],
        generators: Sequence[torch.Generator] | None = None,
        relu: bool = False,
    ) -> None:
        super().__init__()
        self.members, self.act = members, F.relu if relu else F.elu
        self.sizes = tuple(int(s) for s in sizes)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:], strict=True):
            std = math.sqrt(2.0 / (fan_in + fan_out))
            w = torch.empty(members, fan_in, fan_out)
            for m in range(members):  # set-up only, never in a hot path
                gen = generators[m] if generators is not None else None
                w[m] = torch.randn(fan_in, fan_out, generator=gen) * std
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.zeros(members, 1, fan_out)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = self.act(x)
        return x

    def member_state(self, m: int) -> dict[str, torch.Tensor]:
        """Weights of member ``m`` alone, as a flat name -> tensor dict (for saving)."""
        return {name: p[m : m + 1].detach().clone() for name, p in self.named_parameters()}


def gaussian_head(out: torch.Tensor, act_dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Split an actor output into (mu, sigma): mu linear, sigma = softplus + 1e-5."""
    mu = out[..., :act_dim]
    sigma = F.softplus(out[..., act_dim:]) + SIGMA_MIN
    return mu, sigma


def member_generators(seeds: Sequence[int]) -> list[torch.Generator]:
    """One CPU torch generator per ensemble member."""
    return [torch.Generator().manual_seed(int(s)) for s in seeds]


class GaussianPolicy(nn.Module):
    """A frozen-able policy ``s -> [mu, sigma]`` with the run's state scaler built in.

    Used for the stage-3 optimal policy (paper Sec. III-C); ``act`` samples
    ``a ~ N(mu, sigma)`` (stochastic) or returns ``mu`` (deterministic), clipped to the box.
    The mean is linear (``mu = z``, the network's output; the paper's).
    ``amplitude``: ``mu = clamp(z, mid - amp, mid + amp)`` with ``amp`` [A] a buffer (the action
    box's half-range unless set, so the policy acts as it would without it; absent otherwise):
    a bound on the linear mean's size that leaves its slope where it does not bind
    (``model.search.amplitude_gene`` sets it; the env clips only at the box).
    ``squashed``: the form of a SAC actor (stable-baselines3's), so that one can be copied
    exactly (model.route 'collector'): ReLU hidden layers, ``mu = mid + half tanh(z)`` and
    ``sigma`` its action-space std to first order, ``half (1 - tanh(z)^2) exp(log_std)``.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        scaler_mean: torch.Tensor,
        scaler_std: torch.Tensor,
        act_low: torch.Tensor,
        act_high: torch.Tensor,
        generator: torch.Generator | None = None,
        amplitude: bool = False,
        squashed: bool = False,
    ) -> None:
        super().__init__()
        if amplitude and squashed:
            raise ConfigError("a squashed policy's mean is bounded by its tanh: no amplitude")
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.hidden, self.squashed = tuple(hidden), squashed
        self.net = BatchedMLP(
            1, [obs_dim, *hidden, 2 * act_dim], [generator] if generator else None, squashed
        )
        self.register_buffer("scaler_mean", scaler_mean.float().clone())
        self.register_buffer("scaler_std", scaler_std.float().clone())
        self.register_buffer("act_low", act_low.float().clone())
        self.register_buffer("act_high", act_high.float().clone())
        half = (self.act_high - self.act_low) / 2
        self.register_buffer("amplitude", half.clone() if amplitude else None)

    def mean_out(self, z: torch.Tensor, amplitude: torch.Tensor | None = None) -> torch.Tensor:
        """The network's mean outputs ``z`` [..., A] -> mu: ``z`` itself, clamped to the
        amplitude where the policy has one (``amplitude`` [..., A] overrides the policy's own,
        for candidates that differ in it); a squashed policy's ``mid + half tanh(z)``."""
        amp = self.amplitude if amplitude is None else amplitude
        if amp is None and not self.squashed:
            return z
        half = (self.act_high - self.act_low) / 2
        mid = self.act_low + half
        if self.squashed:
            return torch.addcmul(mid, half, torch.tanh(z))
        return torch.maximum(torch.minimum(z, mid + amp), mid - amp)

    def activation(self, fast: bool = False):
        """The hidden layers' activation (``fast``: :func:`fast_elu` for an ELU policy, for
        no-grad hot loops)."""
        if self.squashed:
            return F.relu
        return fast_elu if fast else F.elu

    def params_scaled(self, scaled_states: torch.Tensor) -> torch.Tensor:
        """[B, obs] already-scaled states -> [B, 2A] (mu | sigma)."""
        out = self.net(scaled_states[None])[0]
        if self.squashed:
            z, log_std = out[..., : self.act_dim], out[..., self.act_dim :]
            t, half = torch.tanh(z), (self.act_high - self.act_low) / 2
            sigma = log_std.clamp(*LOG_STD_RANGE).exp() * (1 - t * t) * half
            return torch.cat([self.mean_out(z), sigma.clamp_min(SIGMA_MIN)], dim=-1)
        mu, sigma = gaussian_head(out, self.act_dim)
        return torch.cat([self.mean_out(mu), sigma], dim=-1)

    def forward(self, states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw states [B, obs] -> (mu, sigma), each [B, A]."""
        scaled = (states - self.scaler_mean) / self.scaler_std
        theta = self.params_scaled(scaled)
        return theta[:, : self.act_dim], theta[:, self.act_dim :]

    @torch.no_grad()
    def act(
        self, states: torch.Tensor, deterministic: bool, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        mu, sigma = self(states)
        if deterministic:
            a = mu
        else:
            noise = torch.randn(mu.shape, generator=generator).to(
                mu.device
            )  # CPU draws: same on any device
            a = mu + sigma * noise
        return torch.maximum(torch.minimum(a, self.act_high), self.act_low)


def check_device(device: str) -> None:
    """Refuse a torch device this machine does not have, before any work starts."""
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(
            f"device {device!r} was asked for but no CUDA GPU is available; use 'cpu'"
        )
    if device == "mps" and not torch.backends.mps.is_available():
        raise ConfigError("device 'mps' was asked for but is not available; use 'cpu'")
