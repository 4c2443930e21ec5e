"""Evaluation of a frozen policy (paper Sec. V, SPEC "Evaluation"): many fresh episodes at once.

Episodes run side by side, each in its own env seeded with :func:`gaac.streams.eval_seed`
(disjoint from every training seed), on this process's share of the cores
(:class:`gaac.vector.EnvBatch`); only the running ones take a step.  The policy acts on the
whole batch of states in one forward pass per step (the same actions, noise included, as a
vector env's batch).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from gaac import streams
from gaac.config import RunConfig
from gaac.envs import EnvSpec
from gaac.nets import check_device
from gaac.progress import Reporter
from gaac.vector import EnvBatch


class Actor(Protocol):
    def act(
        self, states: torch.Tensor, deterministic: bool, generator: torch.Generator | None = None
    ) -> torch.Tensor: ...


class SigmaScaled:
    """A Gaussian policy acting with sigma multiplied by ``factor`` (the 'shrunk' mode)."""

    def __init__(self, policy, factor: float) -> None:
        self.policy, self.factor = policy, factor

    @torch.no_grad()
    def act(
        self, states: torch.Tensor, deterministic: bool, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        mu, sigma = self.policy(states)
        if deterministic:
            a = mu
        else:
            a = mu + self.factor * sigma * torch.randn(mu.shape, generator=generator).to(mu.device)
        return torch.maximum(torch.minimum(a, self.policy.act_high), self.policy.act_low)


@dataclass(frozen=True)
class EvalResult:
    mode: str
    returns: np.ndarray
    lengths: np.ndarray
    successes: np.ndarray
    has_success: bool
    trajectories: list[np.ndarray] | None = None
    """Per episode [T, S] states, when recorded."""
    positions: list[np.ndarray] | None = None
    """Per episode [T, 2] (x, y) body position where the env reports it (MuJoCo), when recorded."""

    @property
    def failures(self) -> int | None:
        """Episodes that did not succeed (MountainCar: goal not reached); None where undefined."""
        return int((~self.successes).sum()) if self.has_success else None

    def summary(self) -> dict[str, float | int | None]:
        r = self.returns
        return {
            "episodes": int(len(r)),
            "mean": float(r.mean()),
            "std": float(r.std()),
            "min": float(r.min()),
            "max": float(r.max()),
            "failures": self.failures,
            "mean_length": float(self.lengths.mean()),
        }


def evaluate(
    policy: Actor,
    spec: EnvSpec,
    episodes: int,
    seed: int,
    deterministic: bool,
    device: str = "cpu",
    batch: int = 100,
    record: bool = False,
    on_episodes: Callable[[int], None] | None = None,
) -> EvalResult:
    """Run ``episodes`` fresh seeded episodes, ``batch`` at a time in one vector env."""
    dev = torch.device(device)
    gen = streams.EVAL_ACTIONS.torch(seed, deterministic=int(deterministic))
    returns, lengths, successes, trajs, positions = [], [], [], [], []
    for start in range(0, episodes, batch):
        k = min(batch, episodes - start)
        seeds = [streams.eval_seed(seed, start + i) for i in range(k)]
        res = _run_batch(policy, spec, seeds, deterministic, dev, gen, record)
        returns.append(res[0])
        lengths.append(res[1])
        successes.append(res[2])
        if record:
            trajs.extend(res[3])
            positions.extend(res[4])
        if on_episodes is not None:
            on_episodes(start + k)
    return EvalResult(
        mode="deterministic" if deterministic else "stochastic",
        returns=np.concatenate(returns),
        lengths=np.concatenate(lengths),
        successes=np.concatenate(successes),
        has_success=spec.has_success,
        trajectories=trajs if record else None,
        positions=positions if record and positions and positions[0] is not None else None,
    )


def returns_on_seeds(
    policy: Actor,
    spec: EnvSpec,
    seeds: list[int],
    deterministic: bool,
    generator: torch.Generator,
    device: str = "cpu",
) -> tuple[np.ndarray, np.ndarray]:
    """Returns and lengths of one episode per seed in ``seeds`` (a training-side check: the
    caller's seeds, never the evaluation episodes')."""
    ret, length, *_ = _run_batch(
        policy, spec, seeds, deterministic, torch.device(device), generator, False
    )
    return ret, length


def _run_batch(
    policy: Actor,
    spec: EnvSpec,
    seeds: list[int],
    deterministic: bool,
    dev: torch.device,
    gen: torch.Generator,
    record: bool,
):
    k = len(seeds)
    ret, length, success = [0.0] * k, [0] * k, [False] * k  # plain floats: a cheap step
    live = list(range(k))  # the episodes still running
    states: list[np.ndarray] = []
    xy: list[np.ndarray] = []
    here, seen = np.zeros((k, 2), np.float32), False  # each episode's last (x, y), if given
    with EnvBatch(spec, seeds, record) as envs:
        obs, shape = envs.obs, envs.action_shape
        while live:
            if record:
                states.append(obs.astype(np.float32))
            with torch.no_grad():  # the whole batch acts (the action noise drawn for all k rows)
                a = policy.act(
                    torch.as_tensor(obs, dtype=torch.float32, device=dev), deterministic, gen
                )
            a = a.cpu().numpy().reshape(k, *shape)
            steps = envs.step(live, a[live])  # only the episodes still running take a step
            obs[live] = steps.obs
            still = []
            for n, i in enumerate(live):
                ret[i] += steps.reward[n]
                length[i] += 1
                if steps.term[n] or steps.trunc[n]:
                    success[i] = steps.term[n]
                else:
                    still.append(i)
                if record and steps.xy[n] is not None:
                    here[i], seen = steps.xy[n], True
            live = still
            if record:
                xy.append(here.copy())
    ret, length, success = np.array(ret), np.array(length, np.int64), np.array(success)
    trajs: list = []
    pos: list = [None] * k
    if record:
        stack = np.stack(states)  # [T, k, S]
        trajs = [stack[: length[i], i] for i in range(k)]
        if seen:
            xys = np.stack(xy)  # [T, k, 2] after each step
            pos = [xys[: length[i], i] for i in range(k)]
    return ret, length, success, trajs, pos


def evaluate_policy(
    policy: Actor, spec: EnvSpec, cfg: RunConfig, reporter: Reporter | None = None
) -> dict[str, EvalResult]:
    """Evaluate ``policy`` in every acting mode of ``cfg.evaluation`` on fresh seeded episodes."""
    check_device(cfg.device)
    reporter = reporter or Reporter(False)
    out = {}
    for mode in cfg.evaluation.modes:
        actor = SigmaScaled(policy, cfg.evaluation.shrink) if mode == "shrunk" else policy
        episodes = cfg.evaluation.episodes
        with reporter.stage(f"evaluation: {mode}", episodes, "evaluation") as update:
            result = evaluate(
                actor,
                spec,
                episodes,
                cfg.seed,
                deterministic=(mode == "deterministic"),
                device=cfg.device,
                on_episodes=update,
            )
        out[mode] = dataclasses.replace(result, mode=mode)
    return out


class RandomActor:
    """Uniform random actions in the action box, drawn from its own stream."""

    def __init__(self, spec: EnvSpec, seed: int) -> None:
        self.low = torch.as_tensor(spec.act_low, dtype=torch.float32)
        self.high = torch.as_tensor(spec.act_high, dtype=torch.float32)
        self.gen = streams.RANDOM_POLICY.torch(seed)

    def act(
        self, states: torch.Tensor, deterministic: bool, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        u = torch.rand((states.shape[0], len(self.low)), generator=self.gen)
        return (self.low + u * (self.high - self.low)).to(states.device)


def evaluate_random(spec: EnvSpec, cfg: RunConfig, reporter: Reporter | None = None) -> EvalResult:
    """A uniform random policy on the run's own evaluation episodes (same seeds, same starts)."""
    reporter = reporter or Reporter(False)
    episodes = cfg.evaluation.episodes
    with reporter.stage("evaluation: random policy", episodes, "evaluation") as update:
        result = evaluate(
            RandomActor(spec, cfg.seed), spec, episodes, cfg.seed, False, on_episodes=update
        )
    return dataclasses.replace(result, mode="random")


def versus_random(policy: EvalResult, random: EvalResult) -> dict[str, Any]:
    """The policy's return minus the random policy's, paired by evaluation episode (the same
    seeds, so the same start states): the mean difference, its standard error, and whether
    the policy learned (difference above two standard errors)."""
    n = min(len(policy.returns), len(random.returns))
    diff = np.asarray(policy.returns[:n], float) - np.asarray(random.returns[:n], float)
    se = float(diff.std(ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
    mean = float(diff.mean())
    return {
        "mode": policy.mode,
        "random_mean": float(np.mean(random.returns)),
        "difference": mean,
        "difference_se": se,
        "learned": bool(mean > 0 and (n > 1 and mean > 2 * se)),
    }


def evaluate_collector(
    actor: Actor, spec: EnvSpec, cfg: RunConfig, reporter=None
) -> dict[str, Any]:
    """Summary of an SB3 collector's own policy on the same evaluation episodes as GAAC's."""
    modes = tuple(m for m in cfg.evaluation.modes if m != "shrunk") or ("stochastic",)
    cfg = dataclasses.replace(cfg, evaluation=dataclasses.replace(cfg.evaluation, modes=modes))
    return {m: e.summary() for m, e in evaluate_policy(actor, spec, cfg, reporter).items()}
