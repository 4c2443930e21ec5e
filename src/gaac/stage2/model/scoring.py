"""What a candidate policy scores in the learned model: the start states and action noise of
one search, and the pessimistic model return over them (stage 2's model route).

A :class:`Scorer` holds a search's draws, fixed for the whole search (common random numbers:
the fitness is deterministic, as the GA assumes): K start states drawn like D_o's first states,
their action noise, and as many held-out ones for validation.  A candidate's score is
``mean - kappa * std`` over the ensemble's members of its mean return from the starts, with
the balance probes and the balance radius's penalty where the preset asks
(:mod:`gaac.stage2.model.balance`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from gaac import streams
from gaac.config import BALANCE_OFFSET, BALANCE_WEIGHT, SearchConfig
from gaac.dataset import Transitions
from gaac.nets import GaussianPolicy
from gaac.stage2.model.balance import balance_points, closed_loop_rho, probe_starts
from gaac.stage2.model.dynamics import DynamicsModel
from gaac.stage2.model.rollouts import Draws, Tally, batched_mu, pessimistic, returns_of
from gaac.stage2.model.value import Tail


def _first_box(d_o: Transitions) -> tuple[np.ndarray, np.ndarray]:
    first = d_o.obs[d_o.step == 0]
    return first.min(0), first.max(0)


def start_states(d_o: Transitions, k: int, gen: np.random.Generator) -> np.ndarray:
    """[k, S] drawn like D_o's first states: uniform per dimension over their observed range."""
    lo, hi = _first_box(d_o)
    return (lo + (hi - lo) * gen.random((k, lo.shape[0]))).astype(np.float32)


BALANCE_INITS = 8
"""Stratified start points of the balance-point search (``model.search.balance_probes``)."""


def stratified_starts(d_o: Transitions, k: int, gen: np.random.Generator) -> np.ndarray:
    """[k, S] a Latin hypercube over D_o's first-state box: each dimension's range cut in k
    equal strata, one state in each (no region of the start distribution wider than 1/k of a
    dimension goes unvisited, as iid draws leave some)."""
    lo, hi = _first_box(d_o)
    S = lo.shape[0]
    strata = np.stack([gen.permutation(k) for _ in range(S)], 1)  # [k, S]
    u = (strata + gen.random((k, S))) / k
    return (lo + (hi - lo) * u).astype(np.float32)


def rollout_draws(
    k: int,
    d_o: Transitions,
    horizon: int,
    act_dim: int,
    rng: np.random.Generator,
    gen: torch.Generator,
    device,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(starts [k, S], noise [horizon, k, A])``: ``k`` start states drawn like D_o's first
    states from ``rng``, their standard-normal action noise from ``gen``."""
    starts = torch.as_tensor(start_states(d_o, k, rng), device=device)
    noise = torch.randn(horizon, k, act_dim, generator=gen).to(device)
    return starts, noise


@dataclass(frozen=True)
class Scorer:
    """A search's start states and noise: ``train(flat)`` scores candidates [P, D] for the
    GA, ``validate(flat)`` on the held-out starts (both pessimistic model returns, [P]),
    both fixed for the whole search."""

    model: DynamicsModel
    policy: GaussianPolicy
    cfg: SearchConfig
    train_starts: torch.Tensor
    train_noise: torch.Tensor
    val_starts: torch.Tensor
    val_noise: torch.Tensor
    box: tuple[torch.Tensor, torch.Tensor]
    """D_o's first-state box, where ``cfg.balance_probes`` looks for balance points."""
    balance_inits: torch.Tensor
    """[M, S] where the balance-point search starts (stratified over the box)."""
    tally: Tally = field(default_factory=Tally)
    """The work of every rollout scored so far."""
    tail: Tail | None = None
    """The H-step form's discount and terminal value (:mod:`gaac.stage2.model.value`)."""

    def _score(self, flat: torch.Tensor, starts: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        c = self.cfg
        draws = [Draws(starts, noise, c.action_noise)]
        if not (c.balance_probes or c.balance_rho > 0):
            returns = returns_of(self.model, self.policy, flat, draws, self.tally, self.tail)[0]
            return pessimistic(returns, c.kappa)
        points, found = self.balance(flat)
        if c.balance_probes:  # the probes roll out in the same batch
            draws.append(self.probe_draws(flat, noise.shape[0], points, found))
        returns = returns_of(self.model, self.policy, flat, draws, self.tally, self.tail)
        returns = torch.cat(returns, -1)
        score = pessimistic(returns, c.kappa)
        if c.balance_rho > 0:
            score = score - BALANCE_WEIGHT * self.rho_shortfall(flat, points, found)
        return score

    def _mu(self, flat: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
        pol = self.policy
        return lambda states: batched_mu(pol, flat, states)

    def balance(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each member's balance point of each candidate in D_o's first-state box
        (gaac.stage2.model.balance.balance_points): ``(points [E, P, S], found [E, P])``."""
        lo, hi = self.box
        pol = self.policy
        act_box = (pol.act_low, pol.act_high)
        return balance_points(
            self.model, self._mu(flat), flat.shape[0], lo, hi, self.balance_inits, act_box
        )

    def probe_draws(self, flat: torch.Tensor, horizon: int, points=None, found=None) -> Draws:
        """The noise-free rollouts of each candidate in each member from just beside that
        candidate's balance point in that member (gaac.stage2.model.balance), over the
        ``horizon``; ordinary start states where it has none in the box.  The balance points
        are ``points``/``found`` where given, else found here."""
        if points is None:
            points, found = self.balance(flat)
        lo, hi = self.box
        starts = probe_starts(points, found, self.balance_inits[:2], lo, hi, BALANCE_OFFSET)
        zeros = torch.zeros(horizon, 2, self.policy.act_dim, device=flat.device)
        return Draws(starts, zeros, 0.0)

    def probe_returns(self, flat: torch.Tensor, horizon: int, points=None, found=None):
        """[P, E, 2] each member's return of each candidate on :meth:`probe_draws`."""
        draws = self.probe_draws(flat, horizon, points, found)
        return returns_of(self.model, self.policy, flat, [draws], self.tally, self.tail)[0]

    def rho(self, flat: torch.Tensor, points=None, found=None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(rho [P], any_found [P])``: the spectral radius of each candidate's closed loop at
        its balance point in the model (gaac.stage2.model.balance.closed_loop_rho; 1 where no member has
        one in the box), at ``points``/``found`` where given, else found here."""
        if points is None:
            points, found = self.balance(flat)
        pol = self.policy
        act_box = (pol.act_low, pol.act_high)
        return closed_loop_rho(self.model, self._mu(flat), points, found, act_box)

    def rho_shortfall(self, flat: torch.Tensor, points, found) -> torch.Tensor:
        """[P] how far each candidate's radius falls short of ``balance_rho`` (0 where it does
        not, and where no member has a balance point in the box)."""
        rho, any_found = self.rho(flat, points, found)
        short = (self.cfg.balance_rho - rho).clamp_min(0)
        return torch.where(any_found, short, torch.zeros_like(short))

    def train(self, flat: torch.Tensor) -> torch.Tensor:
        return self._score(flat, self.train_starts, self.train_noise)

    def validate(self, flat: torch.Tensor) -> torch.Tensor:
        return self._score(flat, self.val_starts, self.val_noise)

    def validate_returns(self, flat: torch.Tensor) -> torch.Tensor:
        """[P] the pessimistic model return on the held-out starts alone: no balance probes,
        no radius penalty (``model.guards.success``)."""
        c = self.cfg
        draws = [Draws(self.val_starts, self.val_noise, c.action_noise)]
        returns = returns_of(self.model, self.policy, flat, draws, self.tally, self.tail)[0]
        return pessimistic(returns, c.kappa)


def scorer(
    policy: GaussianPolicy,
    model: DynamicsModel,
    d_o: Transitions,
    horizon: int,
    cfg: SearchConfig,
    seed: int,
    tail: Tail | None = None,
) -> Scorer:
    """The start states (drawn like D_o's first states; with a ``tail``, D_o's states of any
    step) and action noise of one search, from the run's own streams: the same seed gives
    the same scorer."""
    dev, A = policy.act_low.device, policy.act_dim
    rng, gen = streams.SEARCH_STARTS.numpy(seed), streams.SEARCH_NOISE.torch(seed)
    draw = (d_o, horizon, A, rng, gen, dev)
    train_s, train_n = rollout_draws(cfg.starts, *draw)
    val_s, val_n = rollout_draws(cfg.validation_starts, *draw)
    if tail is not None:  # the H-step form: every part of an episode, not only its start
        k, n = cfg.starts, cfg.starts + cfg.validation_starts
        rows = streams.SEARCH_DATA_STARTS.numpy(seed).choice(len(d_o), n, replace=len(d_o) < n)
        pick = lambda r: torch.as_tensor(d_o.obs[np.sort(r)], device=dev)  # noqa: E731
        train_s, val_s = pick(rows[:k]), pick(rows[k : k + cfg.validation_starts])
    lo, hi = (torch.as_tensor(b, device=dev) for b in _first_box(d_o))
    inits = stratified_starts(d_o, BALANCE_INITS, streams.SEARCH_BALANCE.numpy(seed))
    inits_t = torch.as_tensor(inits, device=dev)
    return Scorer(model, policy, cfg, train_s, train_n, val_s, val_n, (lo, hi), inits_t, tail=tail)
