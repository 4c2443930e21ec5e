"""Stage 2 as a whole (paper Sec. III-B): W_1 -> W_2 with the PFM-guided GA.

Picks D' (a seeded uniform eta fraction of D_1), builds the neighbourhood
B = [theta_min, theta_max] (element-wise over all theta of W_1), runs :func:`gaac.ga.evolve`
on every sample of D' at once, and keeps theta-bar only where rho(s, theta-bar) > rho(s, theta).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from gaac import streams
from gaac.config import GAConfig
from gaac.dataset import Transitions
from gaac.fitness import FitnessModel
from gaac.ga import GAResult, evolve


@dataclass(frozen=True)
class Stage2Result:
    w2: Transitions
    """W_2: D_1 with theta replaced by theta-bar on the improved rows of D'."""
    selected: np.ndarray
    """[len(D_1)] True for the rows of D'."""
    improved: np.ndarray
    """[len(D_1)] True where the GA's theta-bar replaced theta."""
    generations: np.ndarray
    """[|D'|] generations each sample of D' ran."""
    original_fitness: np.ndarray
    """[|D'|] rho(s, theta)."""
    final_fitness: np.ndarray
    """[|D'|] rho(s, theta-bar)."""
    lo: np.ndarray
    hi: np.ndarray
    history: list[dict[str, float]]
    policy: Any = None
    """Route 'policy' (:mod:`gaac.policy_search`): the kept policy, where stage 3 starts."""
    dynamics: Any = None
    """Route 'policy': the fitted dynamics ensemble."""
    model_metrics: dict[str, Any] | None = None
    """Route 'policy': the model's errors and the search's returns, per GA run."""


def choose_subset(n: int, eta: float, seed: int) -> np.ndarray:
    """[n] mask of a uniformly random subset of round(eta * n) rows (at least one)."""
    size = min(n, max(1, int(round(eta * n))))
    rng = streams.GA_SUBSET.numpy(seed)
    mask = np.zeros(n, bool)
    mask[rng.choice(n, size=size, replace=False)] = True
    return mask


def energy_objective(
    model: FitnessModel,
    act_dim: int,
    margin: float,
    penalty: float,
    act_low: torch.Tensor,
    act_high: torch.Tensor,
):
    """Fitness of objective 'energy': -mean(clip(mu)^2) - penalty * violation.

    The GA passes states augmented with one column, rho at the sample's original theta, so the
    constraint ``rho(s, theta) >= rho(s, theta_orig) - margin`` is known per candidate.
    """

    def fitness(states_aug: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        states, base = states_aug[:, :-1], states_aug[:, -1]
        mu = torch.maximum(torch.minimum(theta[:, :act_dim], act_high), act_low)
        energy = mu.pow(2).mean(-1)
        violation = torch.relu(base - margin - model(states, theta))
        return -energy - penalty * violation

    return fitness


def support_box(
    states: np.ndarray, theta: np.ndarray, support: Transitions, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample box spanned by theta at the ``k`` nearest support states (and theta itself).

    Distances are Euclidean over states standardised by the support's own std: the box says
    which parameters the data have used, successfully, near each state -- what the GA may
    choose from without leaving the data's support.
    """
    s = torch.as_tensor(support.obs)
    scale = s.std(0).clamp_min(1e-8)
    d = torch.cdist(torch.as_tensor(states) / scale, s / scale)  # [P, n]
    k = min(k, len(support))
    near = torch.topk(d, k, dim=1, largest=False).indices  # [P, k]
    th = torch.as_tensor(support.theta)[near]  # [P, k, D]
    own = torch.as_tensor(theta)
    lo = torch.minimum(th.min(1).values, own)
    hi = torch.maximum(th.max(1).values, own)
    return lo.numpy(), hi.numpy()


def optimise_dataset(
    d1: Transitions,
    model: FitnessModel,
    cfg: GAConfig,
    seed: int,
    device: str = "cpu",
    on_generation: Callable[[int, int], None] | None = None,
    act_bounds: tuple[np.ndarray, np.ndarray] | None = None,
    d_o: Transitions | None = None,
) -> Stage2Result:
    """W_1 -> W_2; with ``cfg.enabled`` False, W_2 = W_1 (the AC+BEO ablation).

    ``act_bounds`` (the action box) is needed by the 'energy' objective; ``d_o`` by box
    'support', whose rows are D_o's successful episodes (D_1 where none succeeded or no D_o
    is given).
    """
    dev = torch.device(device)
    lo_np, hi_np = d1.theta.min(0), d1.theta.max(0)
    if not cfg.enabled:
        none = np.zeros(len(d1), bool)
        empty = np.zeros(0, np.float32)
        return Stage2Result(d1, none, none, np.zeros(0, np.int64), empty, empty, lo_np, hi_np, [])
    selected = choose_subset(len(d1), cfg.eta, seed)
    states = torch.as_tensor(d1.obs[selected], device=dev)
    theta = torch.as_tensor(d1.theta[selected], device=dev)
    lo, hi = torch.as_tensor(lo_np, device=dev), torch.as_tensor(hi_np, device=dev)
    if cfg.box == "local":  # theta +- r, inside the global box
        lo = torch.maximum(theta - cfg.local_radius, lo)
        hi = torch.minimum(theta + cfg.local_radius, hi)
    elif cfg.box == "support":
        success = d_o.episode_success() if d_o is not None else None
        support = d_o.select(success) if success is not None and success.any() else d1
        lo, hi = support_box(d1.obs[selected], d1.theta[selected], support, cfg.support_k)
        lo, hi = torch.as_tensor(lo, device=dev), torch.as_tensor(hi, device=dev)
    act_dim = d1.act_dim
    if cfg.genes == "mu":  # sigma pinned: a zero-width box for its genes
        lo, hi = lo.expand_as(theta).clone(), hi.expand_as(theta).clone()
        lo[:, act_dim:] = theta[:, act_dim:]
        hi[:, act_dim:] = theta[:, act_dim:]
    gen = streams.GA_SEARCH.torch(seed)
    model = model.to(dev).eval()
    fitness, ga_states = model, states
    if cfg.objective == "energy":
        if act_bounds is None:
            raise ValueError("objective 'energy' needs the action bounds")
        low, high = (torch.as_tensor(b, device=dev) for b in act_bounds)
        fitness = energy_objective(model, act_dim, cfg.margin, cfg.penalty, low, high)
        with torch.no_grad():
            base = model(states, theta)
        ga_states = torch.cat([states, base[:, None]], dim=1)
    res: GAResult = evolve(ga_states, theta, fitness, lo, hi, cfg, gen, on_generation)
    theta_bar = d1.theta.copy()
    theta_bar[selected] = res.theta.cpu().numpy()
    improved = np.zeros(len(d1), bool)
    improved[selected] = res.improved.cpu().numpy()
    return Stage2Result(
        w2=d1.with_theta(theta_bar),
        selected=selected,
        improved=improved,
        generations=res.generations.cpu().numpy(),
        original_fitness=res.original_fitness.cpu().numpy(),
        final_fitness=res.final_fitness.cpu().numpy(),
        lo=lo_np,
        hi=hi_np,
        history=res.history,
    )
