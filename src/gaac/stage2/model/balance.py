"""Closed-loop balance points of policies in a learned model (beyond the paper).

A deterministic policy ``a = mu(s)`` can hold a state still: where the model's step under
``mu(s)`` leaves ``s`` where it is, a rollout started there (or close by) stays, or escapes only
slowly.  On MountainCar such a point sits in the start distribution wherever ``mu(x, 0)`` just
balances gravity; an energy-saving policy escapes it so slowly that a narrow band of start
states never reaches the goal within the time limit -- rare failures that noisy rollouts from
random start states do not see (the noise kicks them out, and a band a thousandth of the box
wide is missed).  Each member of the ensemble puts its balance point a little elsewhere, so
each member is probed at its own: :func:`balance_points` finds them inside the start box by
Levenberg-Marquardt, :func:`probe_starts` places start states just beside them.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from gaac.stage2.model.dynamics import DynamicsModel

STEPS = 10
"""Levenberg-Marquardt iterations of the balance-point search."""
FD_STEP = 1e-3
"""Its finite-difference step for the step's Jacobian, in box widths per dimension."""
MAX_STEP = 0.1
"""Its largest step, in box widths per dimension (where the pull saturates, a full step from
the slope alone would leave the box)."""
DAMPING = 1e-3
"""Its first damping (Marquardt's: on the diagonal of J^T J), divided by 3 after an accepted
step and multiplied by 4 after a refused one."""
TOLERANCE = 0.05
"""A point counts as a balance point where the model's step moves it by less than this, in
units of the model's state-change std (root mean square over the dimensions)."""


def balance_points(
    model: DynamicsModel,
    mu: Callable[[torch.Tensor], torch.Tensor],
    P: int,
    lo: torch.Tensor,
    hi: torch.Tensor,
    inits: torch.Tensor,
    act_box: tuple[torch.Tensor, torch.Tensor],
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(points [E, P, S], found [E, P])``: per member and candidate the state in the box
    ``[lo, hi]`` that its step moves least, searched from each of ``inits`` [M, S] by
    Levenberg-Marquardt on the move (forward passes only: the Jacobian by finite differences,
    all of them in one batch); ``found`` where that move is below :data:`TOLERANCE`.
    ``mu(states [P, B, S]) -> [P, B, A]`` is the candidates' mean action, clipped to
    ``act_box``.  Dimensions the box fixes (``lo == hi``) stay fixed."""
    E, (M, S) = model.members, inits.shape
    width = (hi - lo).clamp_min(0)
    free = torch.nonzero(width > 0).squeeze(1).tolist()
    move = _move(model, mu, P, act_box)
    s = torch.maximum(torch.minimum(inits, hi), lo).expand(E, P, M, S).clone()
    damping = torch.full((E, P, M), DAMPING, device=s.device)
    eye = torch.eye(len(free), device=s.device)
    h, reach = FD_STEP * width[free], MAX_STEP * width[free]
    nudges = [torch.eye(S, device=s.device)[j] * h[i] for i, j in enumerate(free)]
    with torch.no_grad():
        for _ in range(STEPS if free else 0):
            nudged = [s + e for e in nudges]
            out = move(torch.cat([s, *nudged], 2))  # [E, P, (1 + free) M, S]
            F = out[:, :, :M]
            J = torch.stack(
                [(out[:, :, (i + 1) * M : (i + 2) * M] - F) / h[i] for i in range(len(free))], -1
            )
            JT = J.transpose(-1, -2)
            A = JT @ J  # [E, P, M, free, free]
            diag = torch.diagonal(A, dim1=-2, dim2=-1)[..., None] * eye
            delta = torch.linalg.solve(
                A + damping[..., None, None] * diag + 1e-12 * eye, -(JT @ F[..., None])[..., 0]
            )
            trial = s.clone()
            trial[..., free] += torch.maximum(torch.minimum(delta, reach), -reach)
            trial = torch.maximum(torch.minimum(trial, hi), lo)
            better = move(trial).pow(2).mean(-1) < F.pow(2).mean(-1)
            s = torch.where(better[..., None], trial, s)
            damping = torch.where(better, damping / 3, damping * 4)
        loss = move(s).pow(2).mean(-1).add(1e-20).sqrt()  # [E, P, M]: RMS move, sigma units
        best = loss.argmin(-1)  # [E, P]
        points = torch.gather(s, 2, best[..., None, None].expand(E, P, 1, S))[:, :, 0]
        found = torch.gather(loss, 2, best[..., None])[..., 0] < TOLERANCE
    return points, found


def _move(model: DynamicsModel, mu, P: int, act_box):
    """``states [E, P, B, S] -> [E, P, B, S]``: how far the model's step under the closed loop
    moves each state, in units of the model's state-change std (0 where a state never moves)."""
    E = model.members
    scale = torch.where(model.d_std > 0, model.d_std, 1.0)

    def move(s: torch.Tensor) -> torch.Tensor:
        B, S = s.shape[2:]
        a = mu(s.permute(1, 0, 2, 3).reshape(P, E * B, S)).reshape(P, E, B, -1).permute(1, 0, 2, 3)
        a = torch.maximum(torch.minimum(a, act_box[1]), act_box[0])
        nxt, _, _ = model.step(s.reshape(E, P * B, S), a.reshape(E, P * B, -1))
        return (nxt.reshape(E, P, B, S) - s) / scale

    return move


def probe_starts(
    points: torch.Tensor,
    found: torch.Tensor,
    fallback: torch.Tensor,
    lo: torch.Tensor,
    hi: torch.Tensor,
    offset: float,
) -> torch.Tensor:
    """[E, P, 2, S] start states ``offset`` box widths either side of each balance point (in
    every dimension the box lets vary), clipped to the box; where a member and candidate have
    no balance point in the box, ``fallback`` [2, S] (ordinary start states)."""
    width = (hi - lo).clamp_min(0)
    step = offset * width
    pair = torch.stack([points + step, points - step], 2)  # [E, P, 2, S]
    pair = torch.maximum(torch.minimum(pair, hi), lo)
    return torch.where(found[..., None, None], pair, fallback.expand_as(pair))


def closed_loop_rho(
    model: DynamicsModel,
    mu: Callable[[torch.Tensor], torch.Tensor],
    points: torch.Tensor,
    found: torch.Tensor,
    act_box: tuple[torch.Tensor, torch.Tensor],
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(rho [P], any_found [P])``: per candidate the spectral radius of the closed-loop
    step's Jacobian ``d step(s, mu(s)) / ds`` at its balance points ``points`` [E, P, S] (from
    :func:`balance_points`), each member's Jacobian at its own point, averaged over the members
    where ``found`` [E, P]; where no member found one, rho is 1 and ``any_found`` False.

    Near a balance point the closed loop moves a small offset ``d`` to ``J d``: it escapes at
    the rate ``rho - 1`` per step.  One member's own escape carries its own error in how the
    state damps itself (MountainCar: its ``dv'/dv`` is off by up to 0.006, where the policy's
    share, ``0.0015 dmu/dv``, is 0.01-0.04); the members' mean Jacobian averages much of that
    out, and the policy's own slope ``dmu/ds`` enters it exactly."""
    S = points.shape[-1]
    with torch.enable_grad():
        s = points.detach().clone().requires_grad_(True)
        a = mu(s.permute(1, 0, 2)).permute(1, 0, 2)  # [E, P, A]
        a = torch.maximum(torch.minimum(a, act_box[1]), act_box[0])
        nxt, _, _ = model.step(s, a)
        # each (member, candidate) row's next state depends on its own state only: one
        # backward pass per state dimension gives that row of every Jacobian at once
        rows = [
            torch.autograd.grad(nxt[..., i].sum(), s, retain_graph=i < S - 1)[0] for i in range(S)
        ]
    jac = torch.stack(rows, -2)  # [E, P, S, S]: d next_i / d s_j
    w = found.to(jac.dtype)[..., None, None]
    count = w.sum(0)  # [P, 1, 1]
    mean = (jac * w).sum(0) / count.clamp_min(1)
    rho = torch.linalg.eigvals(mean.double()).abs().amax(-1).to(jac.dtype)
    any_found = count[:, 0, 0] > 0
    return torch.where(any_found, rho, torch.ones_like(rho)), any_found
