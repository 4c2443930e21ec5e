"""The paper's Table III as presets, the improved variants on top, and a tiny ``smoke`` preset.

A preset is a function of the environment id returning a frozen :class:`RunConfig`;
``make_preset`` builds one by name and refuses unknown names with the accepted list.
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import Any

from gaac.budget import budget_steps, check_reserve
from gaac.config import (
    DEFAULT_ENV,
    ARSConfig,
    CollectConfig,
    DistillConfig,
    EnsembleConfig,
    EvalConfig,
    FitnessConfig,
    GAConfig,
    GuardsConfig,
    ModelConfig,
    RunConfig,
    SearchConfig,
    SelectConfig,
)
from gaac.envs import check_env_id
from gaac.errors import ConfigError


def _mcc_paper(env_id: str) -> RunConfig:
    """Paper Table III, MountainCarContinuous-v0 column."""
    return RunConfig(env_id=env_id, preset="mcc-paper")


def _swimmer_paper(env_id: str) -> RunConfig:
    """Paper Table III, Swimmer column (Swimmer-v5 in Gymnasium)."""
    return RunConfig(
        env_id=env_id,
        preset="swimmer-paper",
        collect=CollectConfig(
            rounds=10,
            episodes_per_round=6,
            actor_hidden=(400, 400),
            actor_lr=1e-3,
            critic_hidden=(400, 400),
            critic_lr=1e-4,
            gamma=0.99,
        ),
        fitness=FitnessConfig(hidden=(64, 64, 64)),
        ga=GAConfig(eta=0.15, stop_tol=0.01),
        distill=DistillConfig(hidden=(400, 400, 400, 400)),
    )


def _generic(env_id: str) -> RunConfig:
    """Default for environments the paper does not cover: mid-sized networks, M=10, N=5."""
    return RunConfig(
        env_id=env_id,
        preset="generic",
        collect=CollectConfig(
            rounds=10,
            episodes_per_round=5,
            actor_hidden=(64, 64),
            actor_lr=1e-4,
            critic_hidden=(256, 256),
            critic_lr=5e-4,
        ),
        fitness=FitnessConfig(hidden=(64, 64, 64)),
        ga=GAConfig(eta=0.15, stop_tol=0.01),
        distill=DistillConfig(hidden=(256, 256)),
    )


def _smoke(env_id: str) -> RunConfig:
    """A tiny budget for tests: seconds, not minutes. Not for results."""
    return RunConfig(
        env_id=env_id,
        preset="smoke",
        collect=CollectConfig(
            rounds=2,
            episodes_per_round=2,
            actor_hidden=(8,),
            critic_hidden=(16,),
            actor_lr=1e-3,
            scaler_steps=100,
            max_episode_steps=60,
        ),
        fitness=FitnessConfig(hidden=(8,), folds=2, max_epochs=4, batch_size=64),
        ga=GAConfig(eta=0.5, population=10, parents=4, generations=3),
        distill=DistillConfig(hidden=(8,), epochs=3, batch_size=64),
        evaluation=EvalConfig(episodes=4),
    )


def _plus(
    base: RunConfig, name: str, top_k: int, primary: str = "deterministic", **collect: Any
) -> RunConfig:
    """The improved variant on top of a paper preset (each change its own option: the top-k
    episodes, a return-to-go PFM on all of D_o, the local tempered GA, a = mu)."""
    return dataclasses.replace(
        base,
        preset=name,
        collect=dataclasses.replace(base.collect, **collect),
        select=SelectConfig(mode="top-k", top_k=top_k),
        fitness=dataclasses.replace(
            base.fitness, target="return", data="all", standardise_target=True
        ),
        ga=dataclasses.replace(base.ga, box="local", local_radius=0.1, temperature=1.0),
        evaluation=EvalConfig(modes=("stochastic", "shrunk", "deterministic"), primary=primary),
    )


def _mcc_plus(env_id: str) -> RunConfig:
    """mcc-paper + the 5 highest-return episodes, return-to-go PFM, local tempered GA, a = mu."""
    return _plus(_mcc_paper(env_id), "mcc-plus", top_k=5)


def _swimmer_plus(env_id: str) -> RunConfig:
    """swimmer-paper + actor lr 1e-4 (the paper's 1e-3 diverges with per-step updates), the 10
    highest-return episodes, return-to-go PFM, local tempered GA; stochastic acting."""
    return _plus(
        _swimmer_paper(env_id), "swimmer-plus", top_k=10, primary="stochastic", actor_lr=1e-4
    )


REPORTED = EvalConfig(modes=("deterministic",), primary="deterministic")
"""The evaluation of the presets that report a = mu and nothing else (mcc-model, swimmer-ars):
the other modes' episodes cost as much and change no reported number (--evaluation.modes adds
them)."""


def _mcc_model(env_id: str) -> RunConfig:
    """mcc-plus's stage 1 in 30 rounds of 1 episode, its 5 best episodes that reached the goal,
    then stage 2 in a learned model (route 'policy'): four GA runs over the W_1-trained
    policy's output layer, its mean's scale and amplitude, judged by pessimistic model returns
    with balance probes and a spectral-radius floor, each kept only where held-out starts
    agree; the start deployed where the model rates the search's policy as failing; evaluated
    with a = mu only."""
    base = _mcc_plus(env_id)
    model = ModelConfig(
        route="policy",
        ensemble=EnsembleConfig(loss="auto"),
        search=SearchConfig(
            kappa=2.0,
            action_noise=0.15,
            iterations=4,
            balance_probes=True,
            scale_gene=0.5,
            balance_rho=1.012,
            amplitude_gene=0.5,
        ),
        guards=GuardsConfig(success=5),
    )
    select = SelectConfig(mode="top-k-successful", top_k=5)
    collect = dataclasses.replace(base.collect, rounds=30, episodes_per_round=1)
    return dataclasses.replace(
        base, preset="mcc-model", collect=collect, select=select, model=model, evaluation=REPORTED
    )


SWIMMER_ARS_ROLLOUT = 250
"""swimmer-ars's training episodes, in steps (four times the iterations of 1000-step ones)."""
SWIMMER_ARS = ARSConfig(
    learning_rate=0.1,
    delta_std=0.3,
    n_delta=2,
    n_top=1,
    rollout_steps=SWIMMER_ARS_ROLLOUT,
    learners=3,
    trial_episodes=40,
    checks=5,
    race_by="check",
    pool_checks=True,
)
"""The ARS settings of swimmer-ars (each chosen on tuning seeds: docs/studies/improved.md)."""


def _swimmer_ars(env_id: str) -> RunConfig:
    """Stage 1 by sb3-contrib's ARS: one round of the paper's 60,000 env steps in 250-step
    episodes, three learners racing 40 episodes each, the winner's centres checked on
    full-length episodes; D_o's mu relabelled by the collector's policy (the best-checked
    centre); then swimmer-plus's top-10 selection, return-to-go PFM (its epochs by 2-fold CV,
    at most 20) and local tempered GA; stage 3 a 64x64 network for 300 epochs; evaluated with
    a = mu only."""
    base = _swimmer_plus(env_id)
    # the paper's 60 episodes of 1000 steps (Swimmer's limit), in 250-step episodes
    collect = dataclasses.replace(
        base.collect,
        collector="ars",
        rounds=1,
        episodes_per_round=base.collect.episodes * 1000 // SWIMMER_ARS_ROLLOUT,
        ars=SWIMMER_ARS,
        theta="final",
    )
    distill = DistillConfig(hidden=(64, 64), epochs=300)
    # the PFM's epochs by 2-fold CV of at most 20: a sixth of the 5-fold, 60-epoch fit's work
    fitness = dataclasses.replace(base.fitness, folds=2, max_epochs=20)
    return dataclasses.replace(
        base,
        preset="swimmer-ars",
        collect=collect,
        fitness=fitness,
        evaluation=REPORTED,
        distill=distill,
    )


def _generic_plus(env_id: str) -> RunConfig:
    """generic + the improved variant's options (top-10 episodes, return PFM, local GA)."""
    return _plus(_generic(env_id), "plus", top_k=10)


AUTO_CHECK_EPISODES, AUTO_CHECK_STEPS = 5, 200
"""auto's real check of stage 2 (model.guards.real_check, real_check_steps)."""


def auto_stage1_steps(spec: Any, budget: int | None = None) -> int:
    """Stage 1's steps of an ``auto`` run with ``budget`` env steps in all (default: the
    budget rule's): less the real check's reserve (no scaler rollout: the learner's networks
    never read the scaler, which is fitted on stage 1's own states)."""
    if budget is None:
        budget = budget_steps(spec.obs_dim, spec.act_dim, spec.max_episode_steps)
    reserve = check_reserve(spec.max_episode_steps, AUTO_CHECK_EPISODES, AUTO_CHECK_STEPS)
    return budget - reserve


def _auto(env_id: str, max_episode_steps: int | None = None, env_kwargs: str = "{}") -> RunConfig:
    """The default for a task without a preset: stage 1 by sb3-contrib's CrossQ (library
    defaults, 256x256 critics) over the budget rule's steps (gaac.budget) less the real
    check's reserve, D_o's theta relabelled with its final policy, every episode kept; stage 2
    the GA over the output layer of CrossQ's own last actor (copied: route 'collector') in a
    learned model, scored by H-step returns plus a value fitted on D_o (H where the model's
    held-out error stays within half a state std), kept only if it beats that actor on 5 real
    episodes of at most 200 steps by more than two standard errors of the paired gain; stage 3
    deploys that policy (the actor's 256x256 form), a = mu."""
    spec = check_env_id(env_id, max_episode_steps, env_kwargs)
    model = ModelConfig(
        route="collector",
        search=SearchConfig(kappa=2.0, action_noise=0.15, horizon_error=0.5),
        guards=GuardsConfig(real_check=AUTO_CHECK_EPISODES, real_check_steps=AUTO_CHECK_STEPS),
    )
    return RunConfig(
        env_id=env_id,
        env_kwargs=env_kwargs,
        preset="auto",
        collect=CollectConfig(
            max_episode_steps=max_episode_steps,
            rounds=1,
            episodes_per_round=1,
            collector="crossq",
            collector_hp="default-256",
            steps=auto_stage1_steps(spec),
            theta="final",
            scaler_steps=0,
        ),
        select=SelectConfig(mode="all"),
        fitness=FitnessConfig(
            hidden=(64, 64), target="return", data="all", standardise_target=True
        ),
        ga=GAConfig(enabled=False),
        distill=DistillConfig(hidden=(256, 256), epochs=100),
        model=model,
        evaluation=EvalConfig(modes=("stochastic", "deterministic"), primary="deterministic"),
    )


PRESETS = {
    "mcc-paper": _mcc_paper,
    "swimmer-paper": _swimmer_paper,
    "generic": _generic,
    "mcc-plus": _mcc_plus,
    "mcc-model": _mcc_model,
    "swimmer-plus": _swimmer_plus,
    "swimmer-ars": _swimmer_ars,
    "plus": _generic_plus,
    "auto": _auto,
    "smoke": _smoke,
}
"""Preset name -> builder taking the env id."""

PAPER_PRESET_FOR_ENV = {
    "MountainCarContinuous": "mcc-paper",
    "Swimmer": "swimmer-paper",
}
"""Environment family (id without version) -> its paper preset (the grids' default)."""
BEST_PRESET_FOR_ENV = {
    "MountainCarContinuous": "mcc-model",
    "Swimmer": "swimmer-ars",
}
"""Environment family -> the best measured GAAC for it (``gaac run``'s default there)."""


DESCRIPTIONS = {
    "mcc-paper": "faithful GAAC (the paper's method): Table III, MountainCar column",
    "swimmer-paper": "faithful GAAC (the paper's method): Table III, Swimmer column",
    "generic": "the paper's method with generic sizes (M=10, N=5) for tasks it does not cover",
    "mcc-plus": "improved GAAC: the 5 best episodes, return-to-go PFM, local tempered GA, a = mu",
    "mcc-model": "improved GAAC: stage 1 in 30 one-episode rounds, the 5 best episodes that "
    "reached the goal, then the GA over whole policies and the mean's amplitude, judged in a "
    "learned dynamics model (the start kept where the model says the GA's fails), a = mu",
    "swimmer-plus": "improved GAAC: actor lr 1e-4, the 10 best episodes, return-to-go PFM, "
    "local tempered GA",
    "swimmer-ars": "improved GAAC: ARS collects (a race of three learners, full-length checks), "
    "D_o relabelled by the best-checked centre, the 10 best episodes, a 64x64 stage 3, a = mu",
    "plus": "generic + the 10 best episodes, return-to-go PFM, local tempered GA",
    "auto": "improved GAAC for any task: CrossQ (256x256 critics) collects for the budget rule's "
    "steps, all of D_o relabelled by its final policy, the GA over CrossQ's own actor in a "
    "learned model, kept where 5 real episodes agree beyond their noise, a = mu",
    "smoke": "a tiny budget for tests, not for results",
}
"""One line per preset: what it is (the run's summary prints it)."""


def describe(name: str) -> str:
    """The summary's line naming the preset and what it is."""
    return f"{name}: {DESCRIPTIONS.get(name, 'a preset without a description')}"


def _family(env_id: str) -> str:
    return env_id.split(":")[-1].split("/")[-1].split("-v")[0]


def preset_for_env(env_id: str) -> str:
    """``gaac run``'s preset for an environment: the best measured GAAC for it where there is
    one, else 'auto' (the default that learns on a task nobody tuned)."""
    return BEST_PRESET_FOR_ENV.get(_family(env_id), "auto")


def paper_preset_for_env(env_id: str) -> str:
    """The paper preset of an environment where there is one, else 'auto' (the default of the
    paper's grids: ablations, eta sweep, the baseline comparison)."""
    return PAPER_PRESET_FOR_ENV.get(_family(env_id), "auto")


def why_preset(name: str, env_id: str, named: bool) -> str:
    """One line saying which preset a run uses and why."""
    if named:
        return f"preset {name}: named by --preset"
    if name == "auto":
        return f"preset auto: the default for a task without a measured preset ({env_id})"
    paper = PAPER_PRESET_FOR_ENV[_family(env_id)]
    return (
        f"preset {name}: the best measured GAAC for {env_id}, the default there "
        f"(the paper's exact method: --preset {paper})"
    )


def make_preset(
    name: str,
    env_id: str | None = None,
    *,
    max_episode_steps: int | None = None,
    env_kwargs: str = "{}",
) -> RunConfig:
    """Build preset ``name``; ``env_id`` None means the preset's own environment.  ``auto``
    sizes its budget from the env: its time limit (``max_episode_steps``, for an env that has
    none) and its ``env_kwargs`` are then the preset's too."""
    if name not in PRESETS:
        close = difflib.get_close_matches(name, PRESETS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"unknown preset {name!r}{hint}; accepted: {', '.join(sorted(PRESETS))}")
    if env_id is None:
        env_id = "Swimmer-v5" if name.startswith("swimmer") else DEFAULT_ENV
    if name == "auto":
        return _auto(env_id, max_episode_steps, env_kwargs)
    return PRESETS[name](env_id)
