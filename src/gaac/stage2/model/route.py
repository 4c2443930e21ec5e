"""Stage 2 judged in a learned model (route 'policy'): W_1 -> policy -> model -> GA -> W_2.

The starting policy is stage 3 trained on W_1 (what the run deploys without the GA), so the
route's gain is paired by construction; route 'collector' starts instead from the collector's
own last actor, copied (a SAC-family learner's, saved with stage 1).  The dynamics ensemble
(:mod:`gaac.stage2.model.dynamics`) is fitted on D_o, the GA searches the policy's weights in
it (:mod:`gaac.stage2.model.search`), the guards may send the search back to its start (the
model's own verdict on the task's goal, a few real episodes), and the kept policy relabels
D_1's states: that is W_2.  The paper's fitness model is not fitted on this route: nothing
here reads it.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaac import streams
from gaac.dataset import Transitions
from gaac.envs import EnvSpec, StateScaler
from gaac.errors import ConfigError
from gaac.evaluate import returns_on_seeds
from gaac.io import artifacts
from gaac.nets import GaussianPolicy
from gaac.progress import Reporter
from gaac.stage2.model.dynamics import (
    DynamicsModel,
    DynamicsResult,
    fit_dynamics,
    open_loop_errors,
)
from gaac.stage2.model.search import SearchResult, goal_episodes, labelled, obs_box, search
from gaac.stage2.model.value import GAMMA, HORIZONS, Tail, choose_horizon, fit_value
from gaac.stage3.distill import distill, new_policy

FILES = ("stage2_w2.safetensors", "search_policy.safetensors", "dynamics.safetensors")
METRICS = "model_metrics.json"
"""The route's files in a run folder: W_2, the kept policy (stage 3's start), the ensemble,
and the model's errors with the search's returns."""
CHECK_SE = 2.0
"""The real check keeps the search's policy only where its mean gain exceeds this many standard
errors of the paired gains (a gain inside the check's noise is refused: any-env's tuning seeds)."""


@dataclass(frozen=True)
class ModelStage2:
    """What the model route produced: W_2, the kept policy, the ensemble and its metrics."""

    w2: Transitions
    """D_1 relabelled with the kept policy's theta (every row)."""
    policy: GaussianPolicy
    """The kept policy (the starting one where no candidate was kept), where stage 3 starts."""
    dynamics: DynamicsModel
    metrics: dict[str, Any]
    """The model's held-out errors and epochs, the search's returns per GA run, the guards."""
    timings: dict[str, float] = field(default_factory=dict)
    """Seconds of each part (the starting policy, the model fit, the search, the real check)."""

    def improved_rows(self, d1: Transitions) -> np.ndarray:
        """[len(D_1)] True where the kept policy's theta differs from D_1's."""
        return (self.w2.theta != d1.theta).any(1)

    def summary(self, d1: Transitions) -> dict[str, Any]:
        """The run summary's stage-2 fields: the model's errors, start -> kept model return,
        the GA runs kept, the guards and the real check."""
        m = self.metrics
        return {
            "stage2_route": "model",
            "model": m,
            "model_one_step_error": {
                "state": float(np.mean(m["one_step_error"]["state"])),
                "reward": float(m["one_step_error"]["reward"][0]),
            },
            "model_horizon_error": m["horizon_error"],
            "search_start_return": m["start_validation"],
            "search_kept_return": m["final_validation"],
            "search_runs_kept": sum(bool(r["kept"]) for r in m["iterations"]),
            "search_runs": len(m["iterations"]),
            "relabelled_rows": int(self.improved_rows(d1).sum()),
        }

    def save(self, path: Path) -> tuple[str, ...]:
        """Write the route's files into the run folder ``path``; their names."""
        self.w2.save(path / FILES[0])
        artifacts.save_module(path / FILES[1], self.policy)
        artifacts.save_module(path / FILES[2], self.dynamics)
        artifacts.write_json(path / METRICS, self.metrics)
        return (*FILES, METRICS)

    @staticmethod
    def load(path: Path, policy: GaussianPolicy, spec: EnvSpec, cfg, device: str) -> ModelStage2:
        """The route's result from run folder ``path`` (``policy``: an empty shell of the
        run's policy shape for the kept weights)."""
        w2, _ = Transitions.load(path / FILES[0])
        artifacts.load_module(path / FILES[1], policy)
        e = cfg.model.ensemble
        model = DynamicsModel(spec.obs_dim, spec.act_dim, e.hidden, e.members)
        # the observation box: +-inf where unbounded (MuJoCo), and so in files saved so
        artifacts.load_module(path / FILES[2], model, ("obs_low", "obs_high"))
        metrics = artifacts.read_json(path / METRICS)
        return ModelStage2(w2, policy.to(device).eval(), model.to(device).eval(), metrics)


def real_check(start, final, spec, cfg, device: str = "cpu") -> dict:
    """The starting and the final policy on the same ``cfg.model.guards.real_check`` real
    episodes (training seeds of their own stream, at most ``real_check_steps`` long), acting as
    the run is evaluated (a = mu where the primary mode is 'deterministic'); the final one is
    kept only if its mean return is higher by more than :data:`CHECK_SE` standard errors of
    its gain, paired episode by episode.  Every step taken is reported (the run counts them)."""
    guards, seed = cfg.model.guards, cfg.seed
    n = guards.real_check
    seeds = [streams.REAL_CHECK.seed(seed, episode=i) for i in range(n)]
    cap = min(spec.max_episode_steps, guards.real_check_steps)
    spec = dataclasses.replace(spec, max_episode_steps=cap)
    det = cfg.evaluation.primary == "deterministic"
    out = {}
    steps = 0
    for name, policy in (("start", start), ("final", final)):
        gen = streams.REAL_CHECK_ACTIONS.torch(seed)
        ret, length = returns_on_seeds(policy, spec, seeds, det, gen, device)
        out[name] = float(np.mean(ret))
        out[f"{name}_returns"] = [float(r) for r in ret]
        steps += int(length.sum())
    gains = np.subtract(out["final_returns"], out["start_returns"])
    se = float(gains.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0
    kept = out["final"] - out["start"] > CHECK_SE * se
    return {**out, "episodes": n, "steps": steps, "gain_se": se, "kept": bool(kept)}


def fit_search_model(d_o: Transitions, spec, cfg, seed: int, device, reporter) -> DynamicsResult:
    """The dynamics ensemble of the model route, fitted on D_o (its progress bar on ``reporter``)."""
    e = cfg.model.ensemble
    with reporter.stage("stage 2: dynamics model", e.max_epochs, "stage2") as bar:
        box = obs_box(spec)
        return fit_dynamics(d_o, e, seed, box, (spec.act_low, spec.act_high), device, bar)


def optimise_in_model(
    d_o: Transitions,
    d1: Transitions,
    spec,
    scaler,
    cfg,
    device: str = "cpu",
    reporter=None,
    collector_actor: dict[str, np.ndarray] | None = None,
) -> ModelStage2:
    """Stage 2, route 'policy': W_1 -> policy -> model -> GA over policies -> W_2 (route
    'collector': stage 1's ``collector_actor`` -> model -> GA -> W_2)."""
    reporter = reporter or Reporter(False)
    mcfg, seed = cfg.model, cfg.seed
    clock = Clock()
    if mcfg.route == "collector":
        start = collector_start(collector_actor or {}, spec, cfg).to(device)
    else:
        start = distill(d1, spec, scaler, cfg.distill, seed, device).policy
    clock.lap("start policy")
    dyn = fit_search_model(d_o, spec, cfg, seed, device, reporter)
    clock.lap("model fit")
    horizon, tail, h_step = spec.max_episode_steps, None, {}
    if mcfg.search.horizon_error > 0:
        horizon, tail, h_step = h_step_form(d_o, dyn, spec, mcfg.search.horizon_error, seed, device)
        clock.lap("value fit")
    gens = mcfg.search.iterations * mcfg.search.ga.generations
    scaled_d1 = scaler(d1.obs)
    with reporter.stage("stage 2: GA over policies", gens) as bar:
        wins = goal_episodes(d1) if spec.has_success else 0
        res = search(
            start, dyn.model, d_o, d1, scaled_d1, horizon, mcfg, seed, bar, wins, spec.goal_return,
            tail,
        )  # fmt: skip
    clock.lap("search")
    out = finish_search(start, res, dyn, d1, scaled_d1, spec, cfg, device)
    if h_step:
        out = dataclasses.replace(out, metrics={**out.metrics, "h_step": h_step})
    clock.lap("real check")
    return dataclasses.replace(out, timings=clock.laps)


def h_step_form(d_o: Transitions, dyn: DynamicsResult, spec, threshold: float, seed, device):
    """``(H, tail, metrics)`` of the H-step fitness: H from the model's held-out open-loop
    errors (:func:`gaac.stage2.model.value.choose_horizon`), the value fitted on D_o."""
    act = np.clip(d_o.action, spec.act_low, spec.act_high)
    errors = open_loop_errors(dyn.model, d_o, act, dyn.held, HORIZONS, device)
    horizon = choose_horizon(errors, threshold, spec.max_episode_steps)
    value, loss = fit_value(d_o, seed, device)
    metrics = {"horizon": horizon, "errors": {str(h): e for h, e in errors.items()}}
    return horizon, Tail(value), {**metrics, "value_unexplained": loss, "gamma": GAMMA}


def collector_start(state: dict[str, np.ndarray], spec, cfg) -> GaussianPolicy:
    """The collector's last actor saved with stage 1 (``state``: a squashed policy's, on the
    run's scaler), refused in one line where stage 1 holds none or its size is not
    distill.hidden's."""
    if "net.weights.0" not in state or "act_low" not in state:
        raise ConfigError(
            "model.route='collector' needs stage 1's collector actor (a sac, crossq or tqc "
            "collector's, saved with stage 1); this stage 1 has none: use --model.route policy"
        )
    artifacts.check_finite(state, "stage 1's collector actor (stage1_actor.safetensors)")
    layers = _layers(state)
    if layers != tuple(cfg.distill.hidden):
        raise ConfigError(
            f"model.route='collector': distill.hidden={cfg.distill.hidden!r} must be the "
            f"collector actor's layers {layers!r} (--distill.hidden "
            f"{' '.join(map(str, layers))})"
        )
    policy = new_policy(spec, cfg.distill.hidden, StateScaler.identity(spec.obs_dim), squashed=True)
    policy.load_state_dict({k: torch.as_tensor(v) for k, v in state.items()})
    return policy.eval()


def _layers(state: dict[str, np.ndarray]) -> tuple[int, ...]:
    """The hidden sizes of a saved policy state."""
    out, i = [], 0
    while f"net.weights.{i + 1}" in state:
        out.append(int(state[f"net.weights.{i}"].shape[-1]))
        i += 1
    return tuple(out)


class Clock:
    """Seconds of the consecutive parts of a stage, keyed ``stage2.PART``."""

    def __init__(self) -> None:
        self.laps: dict[str, float] = {}
        self.last = time.perf_counter()

    def lap(self, part: str) -> None:
        now = time.perf_counter()
        self.laps[f"stage2.{part}"], self.last = now - self.last, now


def finish_search(start, res: SearchResult, dyn, d1, scaled_d1, spec, cfg, device) -> ModelStage2:
    """The search -> :class:`ModelStage2`: the real check (where asked and the model changed
    the policy; a refused policy gives way to the starting one), the model's metrics, W_2 = D_1
    relabelled by the kept policy."""
    check = None
    if cfg.model.guards.real_check > 0 and any(res.kept):  # the model changed it: ask the env
        check = real_check(start, res.policy, spec, cfg, device)
        if not check["kept"]:
            res = dataclasses.replace(res, policy=start, w2=labelled(start, d1, scaled_d1))
    metrics = {
        "one_step_error": dyn.one_step_error,
        "horizon_error": dyn.horizon_error,
        "epochs": dyn.epochs.tolist(),
        "loss": dyn.loss,
        **({"refitted": True} if dyn.refitted else {}),
        "holdout_episodes": dyn.holdout_episodes,
        "bonus": float(dyn.model.bonus[0]),
        "start_validation": res.start_validation,
        "final_validation": res.final_validation,
        "iterations": res.iterations,
        "ga_history": res.history,
        "search_work": res.work,
        **({"success_guard": res.success} if res.success is not None else {}),
        **({"real_check": check} if check is not None else {}),
    }
    return ModelStage2(res.w2, res.policy, dyn.model, metrics)
