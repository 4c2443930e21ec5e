"""Batched rollouts of whole policies in the learned dynamics model: the machinery that scores
stage 2's candidates (:mod:`gaac.stage2.model.search`).

A candidate is a weight vector in the layout of :func:`flat_weights`; :func:`batched_mu` acts
with P of them at once, and :func:`returns_of` rolls them out under each member of the
ensemble from each :class:`Draws`' K start states under the same action noise (common random
numbers), [P, E, K].  Where the candidates share their hidden layers (the GA's 'head' genes) one
shared body acts for all, every draw in one batch, and the columns that have ended leave it
(:func:`shared_rollout`); otherwise each candidate runs its own network
(:func:`_grouped_returns`).  :func:`pessimistic` turns the
returns into the GA's fitness, ``mean - kappa * std`` over the members.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import torch

from gaac.nets import GaussianPolicy
from gaac.stage2.model.dynamics import DynamicsModel
from gaac.stage2.model.value import Tail


def flat_weights(policy: GaussianPolicy) -> torch.Tensor:
    """[D] every weight and bias of the policy network, in parameter order, then the mean's
    amplitude [A] where the policy has one (``model.search.amplitude_gene``)."""
    parts = [p.detach().reshape(-1) for p in policy.net.parameters()]
    if policy.amplitude is not None:
        parts.append(policy.amplitude.detach().reshape(-1))
    return torch.cat(parts)


def amplitude_index(policy: GaussianPolicy) -> torch.Tensor | None:
    """Positions in :func:`flat_weights` of the mean's amplitude (None where it has none)."""
    if policy.amplitude is None:
        return None
    total = sum(p.numel() for p in policy.net.parameters())
    return total + torch.arange(policy.act_dim)


def _amplitudes(policy: GaussianPolicy, flat: torch.Tensor) -> torch.Tensor | None:
    """[P, A] each candidate's amplitude (None where the policy has none)."""
    return None if policy.amplitude is None else flat[:, -policy.act_dim :]


def gene_index(policy: GaussianPolicy, genes: str) -> torch.Tensor:
    """Positions in :func:`flat_weights` the GA may change: all, or the last layer's mean part."""
    sizes = [p.numel() for p in policy.net.parameters()]
    total = sum(sizes)
    if genes == "all":
        return torch.arange(total)
    A = policy.act_dim
    w, b = policy.net.weights[-1], policy.net.biases[-1]  # [1, H, 2A], [1, 1, 2A]
    w_start = sum(sizes[: len(policy.net.weights) - 1])  # weights come first, then biases
    w_idx = w_start + torch.arange(w.numel()).reshape(w.shape)[..., :A].reshape(-1)
    b_start = total - b.numel()
    b_idx = b_start + torch.arange(b.numel()).reshape(b.shape)[..., :A].reshape(-1)
    return torch.cat([w_idx, b_idx])


def gene_weights(
    current: torch.Tensor,
    genes: torch.Tensor,
    idx: torch.Tensor,
    head: torch.Tensor | None,
    amp: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """The GA's genes [P, n] (n = ``len(idx)``; then the factor on the mean head, where
    ``head`` gives that head's positions: ``model.search.scale_gene``; then the factor on the mean's
    amplitude, where ``amp`` gives its positions and its ceiling, the action half-range:
    ``model.search.amplitude_gene``) -> whole weight vectors [P, D], ``current`` [D] elsewhere."""
    n = idx.numel()
    flat = current.expand(genes.shape[0], -1).clone()
    flat[:, idx] = genes[:, :n]
    if head is not None:
        flat[:, head] *= genes[:, n : n + 1]
    if amp is not None:
        pos, ceiling = amp
        flat[:, pos] = torch.minimum(flat[:, pos] * genes[:, -1:], ceiling)
    return flat


def _layer_parts(policy: GaussianPolicy, flat: torch.Tensor) -> list[torch.Tensor]:
    """Weights ``flat`` [P, D] (the layout of :func:`flat_weights`) -> per layer its weight
    [P, in, out], then per layer its bias [P, 1, out]."""
    shapes = [p.shape[1:] for p in policy.net.weights] + [p.shape[1:] for p in policy.net.biases]
    parts, offset = [], 0
    for shape in shapes:
        n = int(np.prod(shape))
        parts.append(flat[:, offset : offset + n].reshape(flat.shape[0], *shape))
        offset += n
    return parts


def batched_mu(
    policy: GaussianPolicy, flat: torch.Tensor, states: torch.Tensor, fast: bool = False
) -> torch.Tensor:
    """mu of P policies at once: weights ``flat`` [P, D], raw states [P, B, S] -> [P, B, A];
    ``fast`` the hidden activation's no-grad form (:meth:`GaussianPolicy.activation`)."""
    act = policy.activation(fast)
    scaled = (states - policy.scaler_mean) / policy.scaler_std
    parts = _layer_parts(policy, flat)
    layers = len(policy.net.weights)
    x = scaled
    for i in range(layers):
        x = torch.baddbmm(parts[layers + i], x, parts[i])
        if i < layers - 1:
            x = act(x)
    amp = _amplitudes(policy, flat)
    return policy.mean_out(x[..., : policy.act_dim], None if amp is None else amp[:, None])


def _shared_body(policy: GaussianPolicy, flat: torch.Tensor):
    """``(body, W, b)`` when the candidates [P, D] differ only in the output layer (the GA's
    'head' genes) and the amplitude: the shared hidden layers as ``[(W [in, out], b [1, out])]``
    and each candidate's mean head ``W`` [P, H, A], ``b`` [P, A]; None where any hidden weight
    differs."""
    layers, A = len(policy.net.weights), policy.act_dim
    parts = _layer_parts(policy, flat)
    body_parts = parts[: layers - 1] + parts[layers : 2 * layers - 1]
    if any(not torch.equal(q, q[:1].expand_as(q)) for q in body_parts):
        return None
    body = [(parts[i][0], parts[layers + i][0]) for i in range(layers - 1)]
    return body, parts[layers - 1][..., :A], parts[2 * layers - 1][:, 0, :A]


@dataclass
class Tally:
    """The work of model rollouts: candidates scored, and member steps (one ensemble member
    stepping one (candidate, start) column once)."""

    candidates: int = 0
    steps: int = 0
    rollouts: int = 0
    """Member rollouts: one member rolling one column out from its start."""
    diverged: int = 0
    """Member rollouts whose prediction overflowed (:func:`guarded`)."""


@dataclass(frozen=True)
class Draws:
    """One set of rollouts that score candidates: start states ``starts`` [K, S] (or
    [E, P, K, S]: each member and candidate its own) and standard-normal action noise ``noise``
    [T, K, A] (times ``act_scale`` x the action half-range); T is the horizon."""

    starts: torch.Tensor
    noise: torch.Tensor
    act_scale: float


@torch.no_grad()
def model_returns(
    model: DynamicsModel,
    policy: GaussianPolicy,
    flat: torch.Tensor,
    starts: torch.Tensor,
    noise: torch.Tensor,
    act_scale: float,
) -> torch.Tensor:
    """[P, E, K] model return of each candidate under each member from each start state, for
    one :class:`Draws` (:func:`returns_of`)."""
    return returns_of(model, policy, flat, [Draws(starts, noise, act_scale)])[0]


@torch.no_grad()
def returns_of(
    model: DynamicsModel,
    policy: GaussianPolicy,
    flat: torch.Tensor,
    draws: list[Draws],
    tally: Tally | None = None,
    tail: Tail | None = None,
) -> list[torch.Tensor]:
    """Per :class:`Draws` (all of one horizon), [P, E, K] the model return of each candidate
    under each member from each of its start states.  A rollout has :func:`ended` once every
    member's survival is below :data:`SURVIVAL_FLOOR`.  Where the candidates share their hidden
    layers (the 'head' genes), every draw rolls out in one batch that the ended columns leave
    (:func:`shared_rollout`); otherwise each candidate runs its own network.  ``tally`` adds
    up their work; with a ``tail`` the rewards are discounted and the last state's value
    added (the H-step form, :mod:`gaac.stage2.model.value`)."""
    if tally is not None:
        tally.candidates += flat.shape[0]
    shared = _shared_body(policy, flat)
    if shared is None:
        return [
            _grouped_returns(model, policy, flat, d.starts, d.noise, d.act_scale, tally, tail)
            for d in draws
        ]
    body, W, b = shared
    P, E, dev = flat.shape[0], model.members, flat.device
    half = (policy.act_high - policy.act_low) / 2
    amp = _amplitudes(policy, flat)
    states, heads, biases, kc, scale, amps, sizes = [], [], [], [], [], [], []
    offset = 0
    for d in draws:
        K, S = d.starts.shape[-2:]
        states.append(d.starts.expand(E, P, K, S).reshape(E, P * K, S))
        heads.append(W.repeat_interleave(K, 0))  # [P K, H, A]
        biases.append(b.repeat_interleave(K, 0))  # [P K, A]
        kc.append(offset + torch.arange(P * K, device=dev) % K)  # its start state (and noise)
        scale.append((d.act_scale * half).expand(P * K, -1))
        if amp is not None:
            amps.append(amp.repeat_interleave(K, 0))  # [P K, A]
        sizes.append(K)
        offset += K
    horizons = {d.noise.shape[0] for d in draws}
    if len(horizons) != 1:
        raise ValueError(f"returns_of: draws of horizons {sorted(horizons)}, not one")
    noise = torch.cat([d.noise for d in draws], 1)
    kick = torch.cat(scale)[None] * noise[:, torch.cat(kc)]  # [T, N, A]
    amps = torch.cat(amps) if amp is not None else None
    out = shared_rollout(
        model, policy, body, torch.cat(states, 1), torch.cat(heads), torch.cat(biases), kick, amps,
        tally, tail,
    )  # fmt: skip
    parts = out.split([P * K for K in sizes], 1)
    return [q.reshape(E, P, K).permute(1, 0, 2) for q, K in zip(parts, sizes, strict=True)]


def broken_floor(model: DynamicsModel) -> torch.Tensor:
    """The reward a diverged rollout earns per step: three reward stds below the mean."""
    return model.r_mean[0] - 3.0 * model.r_std[0]


def guarded(step, s, broken, floor):
    """One model step ``(s', r, p)`` from states ``s``, where a member whose prediction
    overflows knows nothing more of that rollout: it stays where it was (``broken`` from then
    on), earning the ``floor`` reward until the horizon -- never a NaN in the returns, and
    never a gain from leaving the model's range.  Returns ``(broken, s', r, p)``."""
    nxt, r, p = step
    broken = broken | ~torch.isfinite(nxt).all(-1) | ~torch.isfinite(r) | ~torch.isfinite(p)
    s = torch.where(broken[..., None], s, nxt)
    r = torch.where(broken, floor, r)
    p = torch.where(broken, torch.zeros_like(p), p)
    return broken, s, r, p


SURVIVAL_FLOOR = 1e-4
"""A rollout whose every member's survival is below this has ended: the rest of its return,
at most this share of the goal bonus and the horizon's rewards, is not rolled out."""


def ended(alive: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(alive, gone)``: survival [E, N] with the columns whose every member is below
    :data:`SURVIVAL_FLOOR` set to 0, and those columns [N] (the ones already at 0 too)."""
    gone = alive.max(0).values < SURVIVAL_FLOOR
    return torch.where(gone, 0.0, alive), gone


@torch.no_grad()
def shared_rollout(
    model: DynamicsModel,
    policy: GaussianPolicy,
    body: list[tuple[torch.Tensor, torch.Tensor]],
    s: torch.Tensor,
    Wc: torch.Tensor,
    bc: torch.Tensor,
    kick: torch.Tensor,
    amplitude: torch.Tensor | None = None,
    tally: Tally | None = None,
    tail: Tail | None = None,
) -> torch.Tensor:
    """[E, N] returns of N columns rolled out in the model from states ``s`` [E, N, S] for
    ``len(kick)`` steps: column n acts with the shared hidden layers ``body``, its own head
    ``Wc[n]`` [H, A], ``bc[n]`` [A] and action noise ``kick[t, n]`` [A]; its mean clamped to
    ``amplitude[n]`` [A] where given (the policy's own elsewhere).  A column that has
    :func:`ended` leaves the batch (once an eighth of them has), and the rollout stops when
    every column has.  ``tally`` counts the member steps; a ``tail`` discounts the rewards and
    adds the value of where each column stands at the end (:func:`with_tail`)."""
    low, high = policy.act_low, policy.act_high
    E, N, dev = *s.shape[:2], s.device
    cols = torch.arange(N, device=dev)
    out = torch.zeros(E, N, device=dev)
    alive, ret = torch.ones(E, N, device=dev), torch.zeros(E, N, device=dev)
    broken = torch.zeros(E, N, dtype=torch.bool, device=dev)
    bottom, top = _mean_bounds(policy, amplitude, N)
    gone = torch.zeros(N, dtype=torch.bool, device=dev)
    floor, step, layers = broken_floor(model), model.rollout_step(), folded_body(policy, body)
    act, any_broken = policy.activation(fast=True), False
    half = (high - low) / 2  # a squashed policy's mean: mid + half tanh(z), its bounds once
    mid = low + half
    gamma, disc = (1.0, 1.0) if tail is None else (tail.gamma, 1.0)
    for t in range(kick.shape[0]):
        n_gone = int(gone.sum())
        if n_gone == len(cols):
            break
        if n_gone * 8 >= len(cols):  # compact: an eighth has ended
            out[:, cols[gone]] = ret[:, gone]
            if tally is not None and any_broken:
                tally.diverged += int(broken[:, gone].sum())
            keep = ~gone
            cols, Wc, bc, kick, gone = cols[keep], Wc[keep], bc[keep], kick[:, keep], gone[keep]
            s, alive, ret, broken = s[:, keep], alive[:, keep], ret[:, keep], broken[:, keep]
            if top is not None:
                bottom, top = bottom[:, keep], top[:, keep]
        if tally is not None:
            tally.steps += E * len(cols)
        x = s
        for w_l, b_l in layers:
            x = act(torch.matmul(x, w_l) + b_l)
        mu = torch.einsum("enh,nha->ena", x, Wc) + bc
        if policy.squashed:
            mu = torch.addcmul(mid, half, torch.tanh(mu))
        elif top is not None:
            mu = torch.maximum(torch.minimum(mu, top), bottom)
        a = torch.maximum(torch.minimum(mu + kick[t], high), low)
        nxt, r, p = step(s, a)
        if any_broken or not finite(nxt, r, p):
            broken, s, r, p = guarded((nxt, r, p), s, broken, floor)
            any_broken = True
        else:
            s = nxt
        ret = torch.addcmul(ret, alive, r, value=disc)
        disc *= gamma
        alive, gone = ended(torch.addcmul(alive, alive, p, value=-1.0))
    out[:, cols] = with_tail(ret, alive, s, broken, floor, disc, tail)
    if tally is not None:
        tally.rollouts += E * N
        tally.diverged += int(broken.sum()) if any_broken else 0
    return out


def folded_body(policy: GaussianPolicy, body: list[tuple[torch.Tensor, torch.Tensor]]):
    """The shared hidden layers ``body`` with the policy's state scaler folded into the first:
    ``((s - m) / sd) @ W + b = s @ (W / sd) + (b - (m / sd) @ W)``, one operation a step less
    on raw states (equal to float rounding)."""
    if not body:
        return body
    (w, b), m, sd = body[0], policy.scaler_mean, policy.scaler_std
    return [(w / sd[:, None], b - (m / sd) @ w), *body[1:]]


def _mean_bounds(policy: GaussianPolicy, amplitude: torch.Tensor | None, n: int):
    """``(bottom, top)`` [1, n, A]: where each column's mean is clamped (its amplitude around
    the action box's centre, else the policy's own); ``(None, None)`` where neither has one."""
    amp = policy.amplitude if amplitude is None else amplitude
    if amp is None:
        return None, None
    mid = policy.act_low + (policy.act_high - policy.act_low) / 2
    amp = amp.expand(n, -1)[None]
    return mid - amp, mid + amp


def finite(nxt: torch.Tensor, r: torch.Tensor, p: torch.Tensor) -> bool:
    """Whether a model step predicted only finite states, rewards and terminations (then
    :func:`guarded` has nothing to do): one sum, which a NaN or an infinity anywhere makes
    non-finite (a sum of finite values that overflows only sends the step through
    :func:`guarded`, which checks each value).  Six dispatches; ``isfinite`` is three a tensor."""
    return math.isfinite(float(nxt.sum() + r.sum() + p.sum()))


@torch.no_grad()
def _grouped_returns(
    model: DynamicsModel,
    policy: GaussianPolicy,
    flat: torch.Tensor,
    starts: torch.Tensor,
    noise: torch.Tensor,
    act_scale: float,
    tally: Tally | None = None,
    tail: Tail | None = None,
) -> torch.Tensor:
    """:func:`model_returns` for candidates that differ anywhere: each one's own network over
    its whole block of rollouts (no compaction)."""
    P, (K, S), E = flat.shape[0], starts.shape[-2:], model.members
    T, A = noise.shape[0], policy.act_dim
    low, high = policy.act_low, policy.act_high
    half = (high - low) / 2
    s = starts.expand(E, P, K, S).reshape(E, P * K, S)
    alive = torch.ones(E, P * K, device=s.device)
    ret = torch.zeros(E, P * K, device=s.device)
    broken = torch.zeros(E, P * K, dtype=torch.bool, device=s.device)
    floor = broken_floor(model)
    step = model.rollout_step()
    gamma, disc = (1.0, 1.0) if tail is None else (tail.gamma, 1.0)
    for t in range(T):
        if tally is not None:
            tally.steps += E * P * K
        by_policy = s.reshape(E, P, K, S).permute(1, 0, 2, 3).reshape(P, E * K, S)
        mu = batched_mu(policy, flat, by_policy, fast=True).reshape(P, E, K, A).permute(1, 0, 2, 3)
        a = mu + act_scale * half * noise[t][None, None]
        a = torch.maximum(torch.minimum(a, high), low).reshape(E, P * K, A)
        broken, s, r, p = guarded(step(s, a), s, broken, floor)
        ret = ret + alive * r * disc if tail is not None else ret + alive * r
        disc *= gamma
        alive, gone = ended(alive * (1.0 - p))
        if bool(gone.all()):
            break
    ret = with_tail(ret, alive, s, broken, floor, disc, tail)
    if tally is not None:
        tally.rollouts += E * P * K
        tally.diverged += int(broken.sum())
    return ret.reshape(E, P, K).permute(1, 0, 2)


def with_tail(ret, alive, s, broken, floor, disc, tail: Tail | None) -> torch.Tensor:
    """``ret`` [E, N] plus ``alive * disc * V(s)`` where a ``tail`` is given (a diverged
    rollout's value: the floor reward's, for ever), else ``ret`` itself."""
    if tail is None:
        return ret
    v = torch.where(broken, floor / (1.0 - tail.gamma), tail.value(s))
    return torch.addcmul(ret, alive, v, value=disc)


def pessimistic(returns: torch.Tensor, kappa: float) -> torch.Tensor:
    """[P, E, K] -> [P]: per member the mean return over the start states, then
    mean - kappa * std over the members."""
    per_member = returns.mean(-1)
    return per_member.mean(-1) - kappa * per_member.std(-1, correction=0)


def with_weights(policy: GaussianPolicy, flat: torch.Tensor) -> GaussianPolicy:
    """A copy of ``policy`` whose weights are ``flat`` (the layout of :func:`flat_weights`)."""
    out = copy.deepcopy(policy)
    offset = 0
    with torch.no_grad():
        for p in out.net.parameters():
            n = p.numel()
            p.copy_(flat[offset : offset + n].reshape(p.shape).to(p.device))
            offset += n
        if out.amplitude is not None:
            out.amplitude.copy_(flat[offset : offset + out.act_dim].to(out.amplitude.device))
    return out.eval()


def with_amplitude(policy: GaussianPolicy) -> GaussianPolicy:
    """A copy of ``policy`` (a plain linear mean) whose mean carries an amplitude, at the action
    half-range: it acts as ``policy`` does wherever the env clips (``model.search.amplitude_gene``)."""
    out = GaussianPolicy(
        policy.obs_dim, policy.act_dim, policy.hidden, policy.scaler_mean, policy.scaler_std,
        policy.act_low, policy.act_high, amplitude=True,
    ).to(policy.act_low.device)  # fmt: skip
    keys = out.load_state_dict(policy.state_dict(), strict=False)
    if list(keys.missing_keys) != ["amplitude"] or keys.unexpected_keys:
        raise ValueError(f"with_amplitude: not a plain linear-mean policy ({keys})")
    return out.eval()
