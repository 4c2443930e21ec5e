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
    EvalConfig,
    FitnessConfig,
    GAConfig,
    ModelConfig,
    RunConfig,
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
    """The improved variant on top of a paper preset: each change is its own option, measured
    in benchmarks/results/improve-*.md (README "Options beyond the paper")."""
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
    highest-return episodes, return-to-go PFM, local tempered GA; stochastic acting (measured
    better than a = mu here: benchmarks/results/improve-swimmer-base-swimmer-plus.md)."""
    return _plus(
        _swimmer_paper(env_id), "swimmer-plus", top_k=10, primary="stochastic", actor_lr=1e-4
    )


def _mcc_model(env_id: str) -> RunConfig:
    """mcc-plus's stage 1 in 30 rounds of 1 episode (30 independent tries at the goal, where
    10 rounds of 3 give 10: within a round the actor, at lr 1e-5, barely changes, so a round's
    episodes succeed or fail together), its 5 best episodes that reached the goal (select.mode
    top-k-successful: fewer where fewer did), then stage 2 in a learned model: four GA runs over the
    W_1-trained policy's output layer, judged by pessimistic model returns, each kept only when
    held-out start states agree (gaac.policy_search), each candidate also probed from beside its
    own balance points in each member (gaac.balance), the GA also scaling the output layer's
    mean part by a factor in [0.5, 1.5] (model.scale_gene), and a candidate whose closed loop
    escapes its balance point slower than a spectral radius of 1.012 in the model penalised
    (model.balance_rho); the model refitted under a Huber loss where its squared-error fit
    stopped at once (model.loss 'auto'); the starting policy deployed where D_1 holds 5
    episodes that reached the goal and the model rates the search's policy as failing
    (model.success_guard); and the mean clamped to an amplitude the GA also searches, a factor
    in [0.5, 1.5] a run from the action half-range (model.amplitude_gene): small actions where
    the mean saturates, its slope kept where it changes sign."""
    base = _mcc_plus(env_id)
    # kappa 2 and action noise 0.15: chosen on tuning seeds 100-104 over kappa 1 / noise 0.05
    # (97.68 vs 97.13 a = mu, 1 vs 2 failed episodes; model-stage2-mcc-tuning.md); 4 GA runs
    # over 2: 97.99 vs 97.68, 0 vs 1 failed, better on 3 seeds, equal on 2 (same file);
    # balance probes at 1e-4 box widths: on 1,000 episodes a seed 1 failed of 5,000 vs 11,
    # mean 97.83 vs 97.78 (same file, 2026-12-17); the scale gene: tuning seeds 100-109
    # (AVX2) 98.01 vs 97.52, 0 failed each, 97.95 vs 97.49 over the start range
    # (model-stage2-avx2/model-stage2-mcc-seeds100-109.md, 2026-12-18); the radius floor
    # 1.012 with it: same seeds 97.98 vs 98.01 (0 failed each), 97.98 vs 97.95 over the start
    # range with the failing share of the start range 0.14 % vs 0.58 % (start-grid-scale.md,
    # start-grid-scale-rho012.md, same folder, 2026-12-18); the 5 best *successful* episodes:
    # on the tuning seeds whose top 5 hold failures (118, 130, 131 of 100-139) 97.84, 97.30,
    # -1.17 against 98.00, 96.52, -3.00 (100 failed episodes each, all on 131: one episode of
    # 30 reached the goal); without the GA 91.99, 95.18, -27.56 against -0.02, -0.04, -0.01
    # (model-stage2-avx2/model-stage2-mcc-seeds118,130,131.md, 2026-12-19); elsewhere D_1 is
    # top-5's, so the run is the same.  The model refitted under Huber where its squared-error
    # fit stops at once (model.loss 'auto', 2026-12-20, AVX512): it fires on 2 of 400 tuning
    # seeds, 143 and 422, 97.71 and 97.62 against 97.86 and 95.76, 0 failed each; elsewhere
    # the run is the same to the bit (476: 97.64 both); fresh seed 15, a check: 96.72 against
    # -21.74, every episode failed (model-stage2-avx512/model-stage2-mcc-seeds143.md,
    # -seeds422.md, -seeds476.md, -seeds15.md; model-fit-scan.md).  Stage 1 in 30 rounds of 1
    # (2026-12-22, AVX2, the rule written before the runs in docs/experiments.md): over tuning
    # seeds, stratified by whether 10 x 3 selects at most 2 successful episodes (13 of 400
    # seeds), expected 97.59 a seed against 95.61 and 0.34 failed episodes against 2.33 (the
    # weak stratum, 14 seeds: 90.52 against 26.77; the others, 18: 97.83 against 97.93)
    # (model-stage2-avx2/versus-s30-auto-loss-stratified.md).  The success guard (2026-12-22,
    # the rule written before its check in docs/experiments.md): over the 73 stored runs with
    # model folders it fires on tuning seed 248 alone, where the search's policy failed every
    # episode and the starting one scored 94.99 (model-guard-success-stored.md), and on none of
    # fresh seeds 20-29 (model-guard-fresh-seeds20-29.md); 140 stored no-GA runs whose D_1 held 5
    # successful episodes scored 84.36 at the least (mean 95.00).  The amplitude gene
    # (2026-12-22, AVX2, the rule written before its runs in docs/experiments.md): on tuning
    # seeds 150-173, 98.26 against 97.57 (100 episodes a = mu), 0 failed episodes against 2,
    # better on 18 of 24 (worst -0.40); over the start grid 98.25 against 97.62, the failing
    # share summed 0.19 % against 0.37 % (model-stage2-mcc-amplitude-seeds150-173.md,
    # start-grid-amplitude-seeds150-173.md)
    model = ModelConfig(
        route="policy",
        kappa=2.0,
        action_noise=0.15,
        iterations=4,
        balance_probes=True,
        balance_offset=1e-4,
        scale_gene=0.5,
        balance_rho=1.012,
        loss="auto",
        success_guard=5,
        amplitude_gene=0.5,
    )
    select = SelectConfig(mode="top-k-successful", top_k=5)
    collect = dataclasses.replace(base.collect, rounds=30, episodes_per_round=1)
    return dataclasses.replace(
        base, preset="mcc-model", collect=collect, select=select, model=model
    )


MCC_MODEL_V1 = {
    "model": {
        "scale_gene": 0.0,
        "balance_rho": 0.0,
        "loss": "mse",
        "success_guard": 0,
        "amplitude_gene": 0.0,
    },
    "select": {"mode": "top-k"},
    "collect": {"rounds": 10, "episodes_per_round": 3},
}
"""Overrides of mcc-model that give it as it was before 2026-12-18 (no scale gene, no radius
floor, top-5 selection, failed episodes and all, as until 2026-12-19, the squared-error
model fit, as until 2026-12-20, stage 1 in 10 rounds of 3 episodes and no success guard, as
until 2026-12-22, and no amplitude gene, as until late 2026-12-22):
the variants of benchmarks/model_stage2.py are measured from it, so they keep their meaning."""


SWIMMER_ARS_ROLLOUT = 250
SWIMMER_ARS_LEARNERS, SWIMMER_ARS_TRIAL = 3, 40
SWIMMER_ARS_CHECKS = 5
SWIMMER_ARS = ARSConfig(
    policy="linear",
    learning_rate=0.1,
    delta_std=0.3,
    n_delta=2,
    n_top=1,
    theta="centre",
    rollout_steps=SWIMMER_ARS_ROLLOUT,
    learners=SWIMMER_ARS_LEARNERS,
    trial_episodes=SWIMMER_ARS_TRIAL,
    checks=SWIMMER_ARS_CHECKS,
    race_by="check",
    pool_checks=True,
)
"""The ARS settings of swimmer-ars (benchmarks/results/ars-sweep.md: alpha 0.1, nu 0.3,
linear, no normalisation -- the best of every setting over tuning seeds 100-114), two
directions a step of which the better one moves the centre (n_delta 2, n_top 1: ars-sweep.md,
tuning seeds 100-129, 284.1 against one direction's 268.8), training episodes of 250 steps
(four times the iterations of 1000-step ones in the same env steps), and three learners that
race for 40 episodes each, the one with the best episode going on for the other 120
(ars-halving.md, tuning seeds 100-114: 311.2, one seed below 200, against two independent
learners of 120 episodes 278.2, two below 200; one learner of 240 episodes 242.9, five below
200); the race decided by one 1000-step check of each learner's centre at the end of its
trial rather than by its best training episode (ars-checkpoint-racecheck.md, tuning seeds
100-159: 322.9, 2 of 60 below 200, against 319.2 and 4, +3.6 paired).  Its theta: mu
relabelled with the collector's policy, the winner's final centre (ars-tune-r2-t250-centre.md, tuning seeds 100-109: stage 3 within 7 points of that policy on 9
of 10 seeds; the best episode's policy, which a 250-step episode can flatter,
ars-tune-r2-t250-best.md, seeds 100-104: -42 to +34).  The winner's last 5 centres then act
for one full-length (1000-step) episode each, in place of 20 of its training episodes, and the
best of them is the collector's policy (ars-checkpoint-checks5.md, tuning seeds 100-159), or
the centre of a race check that beat them all (pool_checks: ars-checkpoint-pooled.md, tuning
seeds 100-159, 325.6 against 323.2, better on the 5 of 60 seeds where it acts)."""


def _swimmer_ars(env_id: str) -> RunConfig:
    """Issue 17: stage 1 by sb3-contrib's ARS (a linear policy; one round of 60,000 env
    steps in 250-step training episodes: three learners race for 40 episodes each, the one
    whose centre then scores best over one 1000-step episode goes on for 88 more, then its
    last 5 centres act for one 1000-step episode each and the best of them, or a race check's
    centre that beat them, is the collector's policy; D_o's mu relabelled with that centre), then swimmer-plus's top-10 selection, return-to-go PFM and local tempered GA;
    stage 3 a 64x64 network for 300 epochs (it fits the linear centre policy:
    benchmarks/results/ars-stage3.md); evaluated with a = mu on the env's 1000-step episodes."""
    base = _swimmer_plus(env_id)
    # the paper's 60 episodes of 1000 steps (Swimmer's limit), in 250-step episodes
    collect = dataclasses.replace(
        base.collect,
        collector="ars",
        rounds=1,
        episodes_per_round=base.collect.episodes * 1000 // SWIMMER_ARS_ROLLOUT,
        ars=SWIMMER_ARS,
    )
    evaluation = dataclasses.replace(base.evaluation, primary="deterministic")
    distill = DistillConfig(hidden=(64, 64), epochs=300)
    return dataclasses.replace(
        base, preset="swimmer-ars", collect=collect, evaluation=evaluation, distill=distill
    )


_ARS_ONE_DIRECTION = {"n_delta": 1, "n_top": None, "learners": 1, "trial_episodes": None}
_ARS_ONE_DIRECTION.update(checks=0, race_by="episode", pool_checks=False)  # no race, no checks
SWIMMER_ARS_V2 = {
    "collect": {
        "rounds": 1,
        "episodes_per_round": 60,
        "ars": {"rollout_steps": None, "theta": "best", **_ARS_ONE_DIRECTION},
    }
}
"""Overrides of swimmer-ars that give it as it was before 2026-12-17 (one learner, 60
episodes of 1000 steps, best-episode labels): the benchmarks that measured it (ars_stage3.py,
ars_best_episode.py) keep their meaning."""

SWIMMER_ARS_V3 = {
    "collect": {"rounds": 2, "episodes_per_round": 120, "ars": dict(_ARS_ONE_DIRECTION)}
}
"""Overrides of swimmer-ars that give it as it was on 2026-12-17 before the race (two
independent learners, rounds, of 120 episodes of 250 steps, one direction a step;
benchmarks/results/ars-swimmer-ars-v3.md)."""

SWIMMER_ARS_V4 = {"collect": {"ars": {"checks": 0, "race_by": "episode", "pool_checks": False}}}
"""Overrides of swimmer-ars that give it as it was on 2026-12-17 before the checks (the race
decided by the best training episode, its winner trains for all its 120 episodes, its final
centre is the collector's policy; benchmarks/results/ars-swimmer-ars-v4.md, ars-checkpoint.md)."""

SWIMMER_ARS_V5 = {"collect": {"ars": {"race_by": "episode", "pool_checks": False}}}
"""Overrides of swimmer-ars that give it as it was on the afternoon of 2026-12-17: the winner's
5 checks, but the race decided by the best training episode (benchmarks/results/
ars-swimmer-ars-v5.md, ars-checkpoint-checks5.md)."""

SWIMMER_ARS_V6 = {"collect": {"ars": {"pool_checks": False}}}
"""Overrides of swimmer-ars that give it as it was on the evening of 2026-12-17: the race by
check and the winner's 5 checks, its policy always the winner's best check (benchmarks/results/
ars-swimmer-ars-v6.md, ars-checkpoint-racecheck.md)."""


def _generic_plus(env_id: str) -> RunConfig:
    """generic + the improved variant's options (top-10 episodes, return PFM, local GA)."""
    return _plus(_generic(env_id), "plus", top_k=10)


AUTO_SCALER_STEPS = 1000
AUTO_CHECK_EPISODES, AUTO_CHECK_STEPS = 5, 200
"""auto's real check of stage 2 (model.real_check, real_check_steps): chosen on tuning seeds
100-101 over 2 episodes and over none (benchmarks/results/any-env-check-seeds100-101.md)."""


def auto_stage1_steps(spec: Any, budget: int | None = None) -> int:
    """Stage 1's steps of an ``auto`` run with ``budget`` env steps in all (default: the
    budget rule's): less the scaler rollout and the real check's reserve."""
    if budget is None:
        budget = budget_steps(spec.obs_dim, spec.act_dim, spec.max_episode_steps)
    reserve = check_reserve(spec.max_episode_steps, AUTO_CHECK_EPISODES, AUTO_CHECK_STEPS)
    return budget - AUTO_SCALER_STEPS - reserve


def _auto(env_id: str) -> RunConfig:
    """The default for a task without a preset (issue 21): stage 1 by stable-baselines3's SAC
    with the library's defaults, one learner over the budget rule's steps (gaac.budget) less
    the scaler rollout and the real check's reserve, D_o's theta relabelled with its final
    policy; every episode kept (the 10 or 30 best lost to all of D_o on tuning seeds 100-101);
    stage 2 the GA over the policy's output layer in a learned model (mcc-model's kappa 2,
    action noise 0.15), its result kept only if it beats the starting policy on 5 real
    episodes of at most 200 steps; stage 3 a 256x256 network (SAC's own actor size), a = mu.
    Tuning seeds 100-101 (any-env-seeds100-101.md, any-env-check-seeds100-101.md): the check
    keeps the model's gains (InvertedPendulum 1000 where SAC's policy holds ~100) and refuses
    its losses (Reacher -5 where the unchecked search gave -13 to -20)."""
    spec = check_env_id(env_id)
    model = ModelConfig(
        route="policy",
        kappa=2.0,
        action_noise=0.15,
        real_check=AUTO_CHECK_EPISODES,
        real_check_steps=AUTO_CHECK_STEPS,
    )
    return RunConfig(
        env_id=env_id,
        preset="auto",
        collect=CollectConfig(
            rounds=1,
            episodes_per_round=1,
            collector="sac",
            steps=auto_stage1_steps(spec),
            theta="final",
            scaler_steps=AUTO_SCALER_STEPS,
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
"""Environment family (id without version) -> its paper preset."""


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
    "swimmer-ars": "improved GAAC: ARS collects, the 10 best episodes relabelled by the policy "
    "of its best episode, a 64x64 stage 3, a = mu",
    "plus": "generic + the 10 best episodes, return-to-go PFM, local tempered GA",
    "auto": "improved GAAC for any task: SAC collects for the budget rule's steps, all of D_o "
    "relabelled by its final policy, the GA over the policy in a learned model, kept where 5 "
    "real episodes agree, a = mu",
    "smoke": "a tiny budget for tests, not for results",
}
"""One line per preset: what it is (the run's summary prints it)."""


def describe(name: str) -> str:
    """The summary's line naming the preset and what it is."""
    return f"{name}: {DESCRIPTIONS.get(name, 'a preset without a description')}"


def preset_for_env(env_id: str) -> str:
    """The paper preset of an environment where there is one, else 'auto' (the default that
    learns on a task nobody tuned: issue 21)."""
    family = env_id.split("/")[-1].split("-v")[0]
    return PAPER_PRESET_FOR_ENV.get(family, "auto")


def make_preset(name: str, env_id: str | None = None) -> RunConfig:
    """Build preset ``name``; ``env_id`` None means the preset's own environment."""
    if name not in PRESETS:
        close = difflib.get_close_matches(name, PRESETS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"unknown preset {name!r}{hint}; accepted: {', '.join(sorted(PRESETS))}")
    if env_id is None:
        env_id = "Swimmer-v5" if name.startswith("swimmer") else DEFAULT_ENV
    return PRESETS[name](env_id)
