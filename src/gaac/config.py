"""Frozen, typed configuration of a GAAC run (the paper's Table III presets: ``gaac.presets``).

One dataclass per stage of the paper (Section III), nested in :class:`RunConfig`.  Field
docstrings are the command line's ``--help``.  Every value is checked where it enters
(``__post_init__``), so a bad value is refused before any work starts.
"""

from __future__ import annotations

import dataclasses
import json
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from gaac import limits
from gaac.errors import ConfigError
from gaac.schema import (
    Count,
    Count0,
    EnvSteps,
    Factor,
    Folds,
    NonNegative,
    OpenUnit,
    Positive,
    Rate,
    Seed,
    Sizes,
    Steps,
    Steps0,
    Unit,
    check_literals,
    check_ranges,
    field_ranges,  # noqa: F401 (re-exported: the schema walk of the tests)
    show,
)

DEFAULT_ENV = "MountainCarContinuous-v0"
"""The environment of a run that names none (the paper's first task)."""

# Every accepted-values list is written once, as a Literal; checks, messages and the CLI's
# choices read it with typing.get_args.
SB3Algo = Literal["sac", "td3", "ppo", "trpo", "crossq", "tqc"]
"""Learners from stable-baselines3 / sb3-contrib (collectors and baselines)."""
OFF_POLICY = ("sac", "td3", "crossq", "tqc")
"""The SB3 learners with critics of their own (the ones 'default-256' resizes)."""
ACTOR_WIDTH: dict[str, tuple[int, ...]] = {
    "sac": (256, 256),
    "td3": (400, 300),
    "crossq": (256, 256),
    "tqc": (256, 256),
}
"""The off-policy learners' default actor layers (the hyper-parameter sets 'default' and
'default-256' keep them)."""
SQUASHED = ("sac", "crossq", "tqc")
"""The learners whose actor is a tanh-squashed Gaussian (SAC's, and its descendants'): model.route
'collector' starts from it."""
Collector = Literal["ac", SB3Algo, "ars"]
"""Who collects D_o: the paper's one-step actor-critic, an SB3 learner, or sb3-contrib's ARS."""
ARSRaceBy = Literal["episode", "check"]
Theta = Literal["acting", "final"]
"""theta of a learner's D_o: the acting policy's, or the collector's final policy's."""
HpSet = Literal["default", "zoo", "zoo-norm99", "default-256"]
"""Hyper-parameters of an SB3 learner: the library's defaults, the RL Baselines3 Zoo's, or the
library's defaults with 256x256 critics (off-policy learners; CrossQ's own are 1024x1024)."""
SelectMode = Literal["per-round", "successful", "top-k", "top-k-successful", "all"]
FitnessTarget = Literal["td", "return"]
FitnessData = Literal["selected", "all"]
GABox = Literal["global", "local"]
ActingMode = Literal["stochastic", "deterministic", "shrunk"]
ModelRoute = Literal["off", "policy", "collector"]
SearchGenes = Literal["head", "all"]
ModelLoss = Literal["mse", "huber", "auto"]


@dataclass(frozen=True)
class ARSConfig:
    """The ARS collector (sb3-contrib ``ARS``, Mania et al. 2018), used when collector='ars'.

    One iteration evaluates 2 * n_delta perturbed deterministic policies ``w +- delta_std * d``
    (one episode each), then moves the centre ``w`` along the n_top best directions.  The
    policy is sb3-contrib's linear one without a bias, ``a = clip(M s)`` on raw observations,
    starting at zero weights (ARS-V1)."""

    n_delta: Count = 1
    """Random directions per iteration (2 * n_delta episodes)."""
    n_top: Count | None = None
    """Best directions used in the update (None: all n_delta)."""
    learning_rate: Rate = 0.1
    """Step size alpha (divided by n_top * the std of the iteration's returns)."""
    delta_std: Positive = 0.3
    """nu: std of the parameter perturbation."""
    rollout_steps: Steps | None = None
    """ARS's episodes end (truncated, as by a time limit) after this many steps; None: the env's time limit.  Evaluation and the scaler rollout keep the env's limit.  The same env steps in shorter episodes are more ARS iterations (with it, episodes_per_round counts these shorter episodes)."""
    learners: Count = 1
    """Independent ARS learners a round starts.  With more than one, each trains for
    trial_episodes episodes, then the one whose trial holds the highest-return episode goes on
    alone for the round's remaining episodes (a cheap restart against the runs that stall in
    a poor gait; every learner's episodes are the round's)."""
    trial_episodes: Count | None = None
    """Episodes of each learner's trial (learners > 1): a whole number of iterations
    (2 * n_delta episodes each), learners * trial_episodes at most the round's episodes."""
    race_by: ARSRaceBy = "episode"
    """How a race (learners > 1) is decided: 'episode', the learner whose trial holds the
    highest-return training episode; 'check', the learner whose centre at the end of its trial
    scores highest over one deterministic episode of the env's own time limit (each check in
    place of ceil(limit / rollout_steps) of the winner's training episodes; the checks are
    episodes of D_o)."""
    checks: Count0 = 0
    """Full-length check episodes that end the round: the winner's last ``checks`` centres
    (its final one, then those of its last iterations) each act for one deterministic
    episode of the env's own time limit, and the round's policy is the centre whose episode
    scored highest.  ARS's centre moves a lot from one iteration to the next, and training
    episodes shorter than the limit cannot see a gait that drifts off course later on.  Each
    check takes the place of ceil(limit / rollout_steps) of the winner's training episodes,
    so the round's env steps stay within its N training episodes'; the checks are episodes
    of D_o like the others."""
    pool_checks: bool = False
    """The round's policy is the centre with the best check of all the round's full-length
    checks -- every learner's race check (race_by 'check') as well as the winner's last
    ``checks`` -- rather than of the winner's alone: a winner that stalls after the race gives
    way to a centre that checked better, at no extra env step."""

    def __post_init__(self) -> None:
        check_ranges(self)
        check_literals(self)
        if self.race_by == "check" and self.learners == 1:
            raise ConfigError(
                "ARSConfig.race_by='check' is invalid with one learner: there is no race to "
                "decide (set collect.ars.learners > 1, or race_by 'episode')"
            )
        if self.pool_checks and (self.race_by != "check" or not self.checks):
            raise ConfigError(
                "ARSConfig.pool_checks=True is invalid with "
                f"race_by={self.race_by!r} and checks={self.checks}: it pools the race's "
                "checks with the winner's, so it needs race_by 'check' and checks >= 1"
            )
        self._check_trial()
        if self.n_top is not None and not 1 <= self.n_top <= self.n_delta:
            raise ConfigError(
                f"ARSConfig.n_top={self.n_top!r} is invalid: it must be in [1, n_delta={self.n_delta}]"
            )

    def _check_trial(self) -> None:
        if self.learners == 1:
            if self.trial_episodes is not None:
                raise ConfigError(
                    f"ARSConfig.trial_episodes={self.trial_episodes!r} is invalid with one "
                    "learner: set collect.ars.learners > 1 or leave it unset"
                )
            return
        per = 2 * self.n_delta
        K = self.trial_episodes
        if K is None or K <= 0 or K % per:
            raise ConfigError(
                f"ARSConfig.trial_episodes={K!r} is invalid with learners={self.learners}: it "
                f"must be a positive multiple of {per} (2 * n_delta, one iteration's episodes)"
            )


@dataclass(frozen=True)
class CollectConfig:
    """Stage 1 (paper Sec. III-A): M rounds of N episodes of one-step actor-critic (or
    another collector)."""

    rounds: Count = 10
    """M: independent rounds; actor, critic and optimisers are re-initialised every round."""
    episodes_per_round: Count = 3
    """N: episodes per round; the best of them is kept (BEO)."""
    actor_hidden: Sizes = (40, 40)
    """Hidden layer sizes of the actor (ELU, Xavier-normal init)."""
    actor_lr: Rate = 1e-5
    """Adam learning rate of the actor."""
    critic_hidden: Sizes = (400, 400)
    """Hidden layer sizes of the critic V(s)."""
    critic_lr: Rate = 5.6e-4
    """Adam learning rate of the critic."""
    gamma: Unit = 0.99
    """Discount factor of the one-step TD target r + gamma V(s')."""
    scaler_steps: Steps0 = 1000
    """Environment steps of the seeded random-action rollout that fits the state scaler
    (every network standardises its input with it; counted in the run's env steps); 0: no
    rollout, the scaler is fitted on stage 1's own states (a learner collector: its networks
    do not read it; 'ac''s do, from its first step)."""
    max_episode_steps: Steps | None = None
    """Episode time limit; None keeps the environment's own limit."""
    collector: Collector = "ac"
    """Who collects D_o: 'ac' (the paper's one-step actor-critic), stable-baselines3 'ppo', 'sac', 'td3' / sb3-contrib 'trpo', 'crossq', 'tqc', or sb3-contrib 'ars' (gaac.stage1.sb3_collect, gaac.stage1.ars)."""
    collector_hp: HpSet = "default"
    """Hyper-parameters of an SB3 collector: 'default' (the library's), 'zoo' (RL Baselines3 Zoo, MountainCar and Swimmer) or 'zoo-norm99' (the zoo's, with VecNormalize's reward statistics at its default gamma 0.99) or 'default-256' (the library's, with 256x256 critics: CrossQ's default 1024x1024 critics train about 5x slower on a CPU)."""
    ars: ARSConfig = field(default_factory=ARSConfig)
    """Settings of the 'ars' collector (collector_hp does not apply to it)."""
    steps: EnvSteps | None = None
    """Env steps of each round instead of N episodes (SB3 collectors): the episodes that end within them are the round's; None: N episodes a round."""
    theta: Theta = "acting"
    """theta of a learner's D_o (an SB3 collector or 'ars'): 'acting' (the policy that chose each action) or 'final' (relabelled at every state by the collector's policy: an SB3 round's final policy, mu and sigma; ARS's final centre, the best-checked one where it checks, its mu with the acting sigma; with several rounds, the round with stage 1's highest-return episode)."""

    def episode_steps(self, limit: int, env_id: str) -> int:
        """The most steps a stage-1 episode takes in an env whose episodes last ``limit``:
        ``limit``, or ``ars.rollout_steps`` where the ARS collector trains on shorter ones (a
        longer one is refused: it would lift the env's own time limit)."""
        T = self.ars.rollout_steps if self.collector == "ars" else None
        if T is None:
            return int(limit)
        if T > limit:
            raise ConfigError(
                f"collect.ars.rollout_steps={T} is invalid: it must be at most the episode "
                f"limit of {env_id} ({limit} steps)"
            )
        return int(T)

    def ars_training_episodes(self, limit: int, env_id: str) -> int:
        """An ARS round's training episodes: N less those its ``ars.checks`` full-length
        check episodes take the place of (ceil(limit / rollout_steps) each).  Checks that
        leave the winner fewer than its trial, or than an iteration for each checked centre
        before its final one, are refused."""
        ars, N = self.ars, self.episodes_per_round
        n_checks = ars.checks + (ars.learners if ars.race_by == "check" else 0)
        if not n_checks:
            return N
        cost = -(-int(limit) // self.episode_steps(limit, env_id))
        per = 2 * ars.n_delta
        trial = ars.trial_episodes or 0
        winner = N - n_checks * cost - (ars.learners - 1) * trial
        need = max(per * (ars.checks - 1), trial, 1)
        if winner < need:
            raise ConfigError(
                f"collect.ars.checks={ars.checks} (with race_by={ars.race_by!r}: "
                f"{n_checks} checks) is invalid here: each check of {limit} "
                f"steps takes {cost} training episodes, which leaves the winning learner "
                f"{winner} of the round's {N}; it needs at least {need} (its trial, and {per} "
                "episodes, an iteration, for each checked centre before its final one): "
                "lower collect.ars.checks or raise collect.episodes_per_round"
            )
        return N - n_checks * cost

    def __post_init__(self) -> None:
        check_ranges(self)
        check_literals(self)
        sb3 = self.collector in typing.get_args(SB3Algo)
        if self.steps is not None:
            if not sb3:
                raise ConfigError(
                    f"CollectConfig.steps={self.steps!r} needs an SB3 collector "
                    f"({', '.join(typing.get_args(SB3Algo))}); collector is {self.collector!r}"
                )
        if self.scaler_steps == 0 and self.collector == "ac":
            raise ConfigError(
                "collect.scaler_steps=0 (the scaler fitted on stage 1's states) needs a learner "
                "collector; the paper's 'ac' standardises its states from its first step: give "
                "collect.scaler_steps >= 1"
            )
        if self.collector_hp == "default-256" and self.collector not in OFF_POLICY:
            raise ConfigError(
                f"collect.collector_hp='default-256' (256x256 critics) is for the off-policy "
                f"collectors ({', '.join(OFF_POLICY)}); collector is {self.collector!r}"
            )
        if self.theta != "acting" and self.collector == "ac":
            raise ConfigError(
                f"CollectConfig.theta={self.theta!r} needs a learner that collects (an SB3 "
                f"collector {', '.join(typing.get_args(SB3Algo))} or 'ars'); the paper's 'ac' "
                "records the acting policy's theta"
            )
        ars = self.ars
        if (
            self.collector == "ars"
            and ars.learners * (ars.trial_episodes or 0) > self.episodes_per_round
        ):
            raise ConfigError(
                f"collect.ars.learners={ars.learners} x trial_episodes={ars.trial_episodes} "
                f"is invalid: more than collect.episodes_per_round={self.episodes_per_round} "
                "(the trials are part of a round's episodes)"
            )
        if self.collector == "ars" and self.collector_hp != "default":
            raise ConfigError(
                "CollectConfig.collector_hp applies to the SB3 learners only; the 'ars' "
                "collector is set by collect.ars.*"
            )

    @property
    def episodes(self) -> int:
        """E = M * N, the episode budget of stage 1 (with ``steps``: N is not fixed)."""
        return self.rounds * self.episodes_per_round


@dataclass(frozen=True)
class SelectConfig:
    """Which stage-1 episodes become D_1 (paper Sec. III-A: BEO, the best of each round)."""

    mode: SelectMode = "per-round"
    """'per-round': BEO, the best episode of every round (paper); 'successful': every episode
    that reached the task's goal, from any round, and only those (BEO where none did);
    'top-k': the k highest-return episodes across rounds; 'top-k-successful': the k
    highest-return episodes that reached the goal (fewer where fewer did; 'top-k' where none
    did), so a failed episode never joins D_1 beside a successful one; 'all': no selection
    (AC+GA ablation)."""
    top_k: Count = 10
    """k of modes 'top-k' and 'top-k-successful'."""

    def __post_init__(self) -> None:
        check_ranges(self)
        check_literals(self)


@dataclass(frozen=True)
class FitnessConfig:
    """Stage 2 parameter-fitness model rho(s, theta) -> delta (paper Sec. III-B)."""

    hidden: Sizes = (40, 40)
    """Hidden layer sizes of the PFM (ELU, Glorot-normal init)."""
    lr: Rate = 1e-3
    """Adam learning rate of the PFM."""
    folds: Folds = 5
    """k of the episode-grouped k-fold cross-validation that picks the number of epochs."""
    max_epochs: Count = 60
    """Largest number of epochs the cross-validation considers."""
    batch_size: Count = 256
    """Minibatch size of PFM training."""
    target: FitnessTarget = "td"
    """What rho predicts: 'td' the one-step TD error delta (paper); 'return' the undiscounted
    Monte-Carlo return-to-go of the step's episode (credit over the episode)."""
    data: FitnessData = "selected"
    """PFM training data: 'selected' D_1 (paper) or 'all' of D_o (failures too, so the model
    sees where success stops)."""
    standardise_target: bool = False
    """Fit on z-scored targets (predictions are mapped back to target units)."""

    def __post_init__(self) -> None:
        check_ranges(self)
        check_literals(self)


@dataclass(frozen=True)
class GAConfig:
    """Stage 2 genetic algorithm over policy parameters (paper Sec. IV)."""

    eta: OpenUnit = 0.25
    """Fraction of D_1 whose policy parameters the GA optimises, in (0, 1]."""
    population: Count = 50
    """J: candidates per sample (even: half from the grid, half Gaussian)."""
    parents: Count = 25
    """L: parents per generation (the L fittest), L <= J."""
    generations: Count = 20
    """Generation limit per sample."""
    mutation_rate: Unit = 0.01
    """alpha_m: a gene mutates with probability alpha_m (1 - p_i - p_j), to a uniform draw in B."""
    stop_tol: NonNegative = 0.1
    """alpha_s: stop a sample when |sum delta(u+1) - sum delta(u)| <= alpha_s."""
    grid_step: Positive = 0.05
    """Target grid spacing epsilon of the grid half of the initial population."""
    gauss_std: Positive = 0.1
    """Standard deviation of the Gaussian half of the initial population."""
    enabled: bool = True
    """Run the GA; False gives the AC+BEO ablation (stage 3 trained on W_1)."""
    box: GABox = "global"
    """Neighbourhood B: 'global' [theta_min, theta_max] of W_1 (paper); 'local' theta +- local_radius
    per sample, inside the global box."""
    local_radius: Positive = 0.25
    """Half-width of the 'local' box, in units of theta."""
    temperature: Positive | None = None
    """None: softmax over raw fitness (paper); T: softmax over per-sample z-scored fitness / T."""

    def __post_init__(self) -> None:
        check_ranges(self)
        check_literals(self)
        _operators(self)


def _operators(obj: Any) -> None:
    """The checks every GA's operator settings share (GAConfig, SearchGAConfig)."""
    cls = type(obj).__name__
    if obj.population % 2:
        raise ConfigError(
            f"{cls}.population={obj.population!r} is invalid: J must be even "
            "(half grid, half Gaussian candidates)"
        )
    if obj.parents < 2 or obj.parents > obj.population:
        raise ConfigError(
            f"{cls}.parents={obj.parents!r} is invalid: L must be in [2, J={obj.population}]"
        )


@dataclass(frozen=True)
class DistillConfig:
    """Stage 3 optimal policy network trained by MSE on W_2 (paper Sec. III-C)."""

    hidden: Sizes = (40, 40)
    """Hidden layer sizes of the optimal policy network."""
    lr: Rate = 1e-3
    """Adam learning rate."""
    epochs: Count = 100
    """Training epochs over W_2."""
    batch_size: Count = 256
    """Minibatch size."""

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class EnsembleConfig:
    """The learned dynamics model of stage 2's model route: an ensemble of MLPs
    ``(s, a) -> (s' - s, r, terminated)`` fitted on D_o (:mod:`gaac.stage2.model.dynamics`)."""

    members: Count = 5
    """Ensemble members, each trained on its own bootstrap resample of the training episodes."""
    hidden: Sizes = (64, 64)
    """Hidden layer sizes of each member (ELU)."""
    lr: Rate = 1e-3
    """Adam learning rate of the model."""
    max_epochs: Count = 300
    """Epoch limit of model training (early stopping on held-out episodes decides)."""
    patience: Count = 20
    """Stop a member after this many epochs without a better held-out loss."""
    loss: ModelLoss = "mse"
    """The state-change and reward terms of the loss, in standardised units: 'mse' squared error (the held-out loss that stops training leaves the reward out); 'huber' squared within one standard deviation and linear beyond, in training and in the held-out loss (which then counts the reward), so a few steps the smooth dynamics do not explain (MountainCar's car stopped dead at the left wall) pull the fit no harder than a step one standard deviation off; 'auto' fits 'mse' and refits with 'huber' only where that fit stopped at once (most members kept an epoch before ``patience``), so elsewhere the model is mse's to the bit."""
    batch_size: Count = 256
    """Minibatch size of model training."""

    def __post_init__(self) -> None:
        check_ranges(self)
        check_literals(self)


@dataclass(frozen=True)
class SearchGAConfig:
    """The paper's GA operators (:func:`gaac.stage2.ga.evolve`) as the model search runs them over
    weight vectors: one sample, the policy's genes."""

    population: Count = 32
    """J: candidate policies per generation (even: half grid, half Gaussian)."""
    parents: Count = 16
    """L: parents per generation, L <= J."""
    generations: Count = 15
    """Generations of one GA run."""
    mutation_rate: Unit = 0.2
    """alpha_m: a gene mutates with probability alpha_m (1 - p_i - p_j)."""
    stop_tol: NonNegative = 0.0
    """alpha_s: a run stops when its population's fitness sum changes by at most this."""
    grid_step: Positive = 0.02
    """Grid spacing of the grid half of the initial population."""
    gauss_std: Positive = 0.05
    """Standard deviation of the Gaussian half of the initial population."""
    temperature: Positive | None = 1.0
    """None: softmax over raw fitness; T: softmax over z-scored fitness / T."""

    def __post_init__(self) -> None:
        check_ranges(self)
        _operators(self)


@dataclass(frozen=True)
class SearchConfig:
    """The GA over whole policies in the learned model (:mod:`gaac.stage2.model.search`; the scores: :mod:`gaac.stage2.model.scoring`).

    Candidates are weights of the policy trained on W_1; a candidate's fitness is its
    pessimistic model return from start states drawn like D_o's (or its H-step form,
    ``horizon_error``), under action noise; a GA run's best is kept only if it also beats the
    current policy on held-out start states."""

    starts: Count = 32
    """Start states of the rollouts that score a candidate."""
    validation_starts: Count = 32
    """Other start states (other action noise) on which a candidate must beat the current policy."""
    kappa: NonNegative = 1.0
    """Pessimism: fitness = mean - kappa * std of the model return over the members."""
    action_noise: NonNegative = 0.05
    """Std of Gaussian noise on the policy's action in the rollouts, in units of the action half-range."""
    genes: SearchGenes = "head"
    """Weights the GA changes: 'head' the output layer's mean part, 'all' every weight."""
    radius: Positive = 0.2
    """Half-width of the box B around the starting weights."""
    iterations: Count = 2
    """GA runs, each starting from the policy the previous one kept."""
    scale_gene: Factor = 0.0
    """Where > 0: the GA also changes one factor in [1 - s, 1 + s] on the output layer's mean part (its weights and bias), folded into those weights when a run ends: a policy whose actions saturate the bound loses nothing in the model when one head weight shrinks, so the box around each weight cannot find the smaller amplitude; 0: off."""
    amplitude_gene: Factor = 0.0
    """Where > 0: the deployed mean is clamped to an amplitude around the action box's centre (:class:`gaac.nets.GaussianPolicy`'s ``amplitude``, at first the half-range, where it clamps nothing the env would not clip), and the GA also changes one factor in [1 - s, 1 + s] on it, folded in when a run ends (never above the half-range): with ``scale_gene`` the mean can be steep where it changes sign and small where it saturates; 0: off."""
    balance_probes: bool = False
    """Also roll each candidate out, in each member alone and with no action noise, from just beside its own closed-loop balance points in D_o's first-state box (:mod:`gaac.stage2.model.balance`): a policy that escapes such a point too slowly fails from a narrow band of start states that random noisy starts miss."""
    balance_rho: NonNegative = 0.0
    """Where > 0: the least spectral radius a candidate's closed loop must have at its balance point in the model (:func:`gaac.stage2.model.balance.closed_loop_rho`); a candidate short of it loses :data:`BALANCE_WEIGHT` of its score per unit short; 0: off."""
    horizon_error: NonNegative = 0.0
    """Where > 0, the H-step fitness (:mod:`gaac.stage2.model.value`): rollouts of H steps from D_o's states, H the longest horizon (at most 100 steps) whose held-out open-loop state error is at most this many state stds, scored by their discounted return plus the discounted value of the last state (a value fitted on D_o); 0: rollouts over the task's time limit from first states."""
    ga: SearchGAConfig = field(default_factory=SearchGAConfig)
    """The GA's operators over weight vectors."""

    def __post_init__(self) -> None:
        check_ranges(self)
        check_literals(self)


BALANCE_OFFSET = 1e-4
"""Distance of the balance probes' start states from the balance point, in box widths per
dimension (``search.balance_probes``; the option ``search.balance_offset`` until the H-step
fitness took its place: mcc-model, the one preset that probes, set it to this)."""
BALANCE_WEIGHT = 1000.0
"""Score a candidate loses per unit of spectral radius below ``search.balance_rho``."""


@dataclass(frozen=True)
class GuardsConfig:
    """What may overrule the model search's policy: the data's successes, real episodes."""

    success: Count0 = 0
    """Where > 0, on an env with a success test: if D_1 holds at least this many episodes that reached the goal and the model rates the search's policy as failing (its pessimistic return alone on the held-out starts below the task's goal return), the starting policy is deployed; 0: off."""
    real_check: Count0 = 0
    """Real episodes (training seeds; their steps count in the run's env steps) on which the search's final policy must beat the starting one, else the starting policy is kept; 0: the model alone decides."""
    real_check_steps: Steps = 200
    """Length cap of the real check's episodes (the env's own limit where shorter)."""

    def __post_init__(self) -> None:
        check_ranges(self)


@dataclass(frozen=True)
class ModelConfig:
    """Stage 2 judged in a learned dynamics model (beyond the paper; off in the paper presets).

    Route 'policy': the ensemble is fitted on all of D_o; the GA searches the weights of the
    policy trained on W_1, each candidate judged by its pessimistic model return; the kept
    policy relabels D_1's states: that is W_2 (:mod:`gaac.stage2.model.route`)."""

    route: ModelRoute = "off"
    """'off': the paper's per-state GA under the PFM; 'policy': the GA over whole policies in the learned model, from stage 3's fit of W_1; 'collector': the same GA from the collector's own last actor (sac, crossq, tqc), copied exactly, not fitted; the deployed policy then has its form (ReLU, tanh-squashed mean) and distill.hidden must be its size."""
    ensemble: EnsembleConfig = field(default_factory=EnsembleConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    guards: GuardsConfig = field(default_factory=GuardsConfig)

    def __post_init__(self) -> None:
        check_literals(self)
        if self.search.amplitude_gene > 0 and self.route != "policy":
            raise ConfigError(
                f"SearchConfig.amplitude_gene={self.search.amplitude_gene!r} needs model.route "
                f"'policy' (got {self.route!r}): only that route's GA searches the deployed "
                "policy's amplitude"
            )


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation of the frozen policy on fresh seeded episodes (paper Sec. V)."""

    episodes: Count = 100
    """Fresh evaluation episodes per acting mode (seeds never used in training)."""
    modes: tuple[ActingMode, ...] = (
        "stochastic",
        "deterministic",
    )
    """Acting modes: 'stochastic' a ~ N(mu, sigma); 'deterministic' a = mu; 'shrunk' a ~ N(mu, shrink * sigma)."""
    shrink: Positive = 0.25
    """Factor on sigma of the 'shrunk' acting mode."""
    primary: ActingMode = "stochastic"
    """The acting mode this preset reports as its result (the paper's: stochastic)."""
    random: bool = True
    """Also evaluate a uniform random policy on the same episodes: the summary's line saying whether the policy beats it."""

    def __post_init__(self) -> None:
        check_ranges(self)
        check_literals(self)
        if self.primary not in self.modes:
            raise ConfigError(
                f"EvalConfig.primary={self.primary!r} is invalid: it must be one of the modes "
                f"{self.modes!r}"
            )


@dataclass(frozen=True)
class RunConfig:
    """A whole GAAC run: the environment, the seed and every stage's settings."""

    env_id: Annotated[str, tyro.conf.arg(name="env")] = DEFAULT_ENV
    """Gymnasium environment with a continuous Box action space: a registered id, or 'module.path:EnvId-vN' (the module is imported first; it registers the id), or 'module.path:factory' (a function or class that returns the env)."""
    env_kwargs: str = "{}"
    """Keyword arguments of gym.make, as a JSON object, e.g. '{"ctrl_cost_weight": 0.1}' (saved in the run folder; eval, play, export and --resume use them again)."""
    seed: Seed = 0
    """The one seed every stage's random generator is derived from."""
    device: str = "cpu"
    """Torch device for the networks and the GA: cpu, cuda, cuda:N, mps."""
    preset: str = "mcc-paper"
    """The preset this config starts from (recorded in the run folder); gaac run's default: the best measured GAAC for the env (mcc-model, swimmer-ars), else auto."""
    collect: CollectConfig = field(default_factory=CollectConfig)
    select: SelectConfig = field(default_factory=SelectConfig)
    fitness: FitnessConfig = field(default_factory=FitnessConfig)
    ga: GAConfig = field(default_factory=GAConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)
    evaluation: EvalConfig = field(default_factory=EvalConfig)
    model: ModelConfig = field(default_factory=ModelConfig)

    @property
    def reads_td_errors(self) -> bool:
        """Whether a stage reads D_o's TD errors delta: only a PFM fitted on them (an SB3 or
        ARS collector's stage 1 leaves them NaN where nothing reads them)."""
        return self.model.route == "off" and self.fitness.target == "td"

    def __post_init__(self) -> None:
        check_ranges(self)
        for name in ("env_id", "preset", "device"):
            text = getattr(self, name)
            if not isinstance(text, str) or not 0 < len(text) <= MAX_NAME:
                raise ConfigError(
                    f"RunConfig.{name}={show(text)} is invalid: it must be a name of 1 to "
                    f"{MAX_NAME} characters"
                )
        check_device_name(self.device, "RunConfig.device")
        object.__setattr__(self, "env_kwargs", canonical_env_kwargs(self.env_kwargs))
        if self.model.route == "collector":
            _check_collector_start(self.collect, self.distill)


def _check_collector_start(collect: CollectConfig, distill: DistillConfig) -> None:
    """model.route 'collector' needs a squashed collector whose actor has distill.hidden's size
    (known for the library's own hyper-parameters; a zoo set's is checked after stage 1)."""
    if collect.collector not in SQUASHED:
        raise ConfigError(
            f"model.route='collector' starts from the collector's actor: collect.collector "
            f"must be one of {', '.join(SQUASHED)} (got {collect.collector!r})"
        )
    width = ACTOR_WIDTH[collect.collector]
    if not collect.collector_hp.startswith("zoo") and distill.hidden != width:
        raise ConfigError(
            f"model.route='collector': distill.hidden={distill.hidden!r} must be the "
            f"{collect.collector} actor's layers {width!r} (--distill.hidden "
            f"{' '.join(map(str, width))})"
        )


MAX_NAME = 200
"""Longest environment id, preset or device name."""
_DEVICE = re.compile(r"cpu|mps|cuda(:[0-9]{1,3})?")


MAX_ENV_KWARGS = 10_000
"""Longest --env-kwargs JSON text, in characters."""
RESERVED_ENV_KWARGS = {
    "max_episode_steps": "set collect.max_episode_steps",
    "render_mode": "gaac sets it (play draws frames)",
    "disable_env_checker": "gaac sets it",
}


def canonical_env_kwargs(text: Any, where: str = "RunConfig.env_kwargs") -> str:
    """``text`` checked as a JSON object of gym.make keyword arguments, written canonically
    (sorted keys): a dict is accepted too (a YAML mapping, or the Python API)."""
    if isinstance(text, dict):
        try:
            text = json.dumps(text, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}={show(text)} is invalid: not JSON data ({exc})") from exc
    if not isinstance(text, str) or len(text) > MAX_ENV_KWARGS:
        raise ConfigError(
            f"{where}={show(text)} is invalid: expected a JSON object of at most "
            f"{MAX_ENV_KWARGS} characters, e.g. '{{\"ctrl_cost_weight\": 0.1}}'"
        )

    def refuse(constant: str) -> None:
        raise ValueError(f"{constant} is not a JSON number")

    try:
        data = json.loads(text, parse_constant=refuse)
    except (ValueError, RecursionError) as exc:
        raise ConfigError(
            f"{where}={show(text)} is not a JSON object: {str(exc)[:120]} (write it as "
            "'{\"name\": value}', with double quotes)"
        ) from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{where}={show(text)} is invalid: expected a JSON object {{...}}")
    for key in data:
        if key in RESERVED_ENV_KWARGS or not key.isidentifier():
            why = RESERVED_ENV_KWARGS.get(key, "not a Python keyword-argument name")
            raise ConfigError(f"{where}: key {show(key)} is not accepted: {why}")
    return json.dumps(data, sort_keys=True)


def check_device_name(device: str, where: str = "--device") -> None:
    """Refuse a device string torch would not parse: cpu, cuda, cuda:N, mps."""
    if not isinstance(device, str) or _DEVICE.fullmatch(device) is None:
        raise ConfigError(
            f"{where}={show(device)} is invalid: accepted 'cpu', 'cuda', 'cuda:N', 'mps'"
        )


# ----------------------------------------------------------------------------- overrides


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Check/convert one YAML/JSON value against a field annotation."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(value, inner[0], where)
    if origin is Literal:
        if value not in args:
            raise ConfigError(
                f"{where}={show(value)} is invalid: accepted {', '.join(map(repr, args))}"
            )
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}={show(value)} is invalid: expected a list")
        return tuple(_coerce(v, args[0], where) for v in value)
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}={show(value)} is invalid: expected true or false")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}={show(value)} is invalid: expected an integer")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}={show(value)} is invalid: expected a number")
        try:
            return float(value)
        except OverflowError as exc:  # an integer beyond any float
            raise ConfigError(f"{where}={show(value)} is invalid: too large a number") from exc
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}={show(value)} is invalid: expected a string")
        return value
    raise ConfigError(f"{where}: unsupported field type {annotation!r}")


def apply_overrides(cfg: Any, overrides: dict[str, Any], where: str = "") -> Any:
    """Return ``cfg`` with nested ``overrides`` applied, e.g. ``{"ga": {"eta": 0.15}}``.

    Unknown keys and wrongly typed values raise :class:`ConfigError` naming the key.
    """
    if not isinstance(overrides, dict):
        raise ConfigError(f"{where or 'config'}: expected a mapping, got {show(overrides)}")
    hints = typing.get_type_hints(type(cfg))
    names = {f.name for f in dataclasses.fields(cfg)}
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        name = key if isinstance(key, str) and len(key) <= 80 else show(key)
        path = f"{where}.{name}" if where else name
        if key not in names:
            raise ConfigError(f"unknown config key {path!r}; accepted: {', '.join(sorted(names))}")
        current = getattr(cfg, key)
        if key == "env_kwargs" and isinstance(value, dict):
            changes[key] = canonical_env_kwargs(value, path)
        elif dataclasses.is_dataclass(current):
            changes[key] = apply_overrides(current, value, path)
        else:
            changes[key] = _coerce(value, hints[key], path)
    try:
        return dataclasses.replace(cfg, **changes)
    except TypeError as exc:  # pragma: no cover - guarded by the checks above
        raise ConfigError(f"{where or 'config'}: {exc}") from exc


def to_dict(cfg: Any) -> dict[str, Any]:
    """JSON-ready nested dict of a config."""
    return dataclasses.asdict(cfg)


def from_dict(data: dict[str, Any]) -> RunConfig:
    """Rebuild a RunConfig from :func:`to_dict` output (validated like any override), also
    from a run folder of an earlier version (:func:`retired`)."""
    base = RunConfig()
    return apply_overrides(base, retired(data))


def retired(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` without the options that became constants: ``model.search.balance_offset``
    (:data:`BALANCE_OFFSET`), refused where the run probed at another offset (its result was
    not the constant's)."""
    model = data.get("model") if isinstance(data, dict) else None
    search = model.get("search") if isinstance(model, dict) else None
    if not isinstance(search, dict) or "balance_offset" not in search:
        return data
    search = dict(search)
    offset = search.pop("balance_offset")
    if search.get("balance_probes") and offset != BALANCE_OFFSET:
        raise ConfigError(
            f"model.search.balance_offset={offset!r} is retired: the balance probes start "
            f"{BALANCE_OFFSET!r} box widths from the balance point (gaac before the H-step "
            "fitness reads this run)"
        )
    return {**data, "model": {**data["model"], "search": search}}


def load_yaml(path: Path) -> dict[str, Any]:
    """Read a YAML override file with PyYAML's safe loader (no Python objects, ever).

    The file is size-checked before it is read (``limits.MAX_YAML_BYTES``) and its node graph
    before it is built: at most ``limits.MAX_YAML_NODES`` nodes with every alias expanded
    (nested aliases cannot blow up) and ``limits.MAX_YAML_DEPTH`` levels.
    """
    import yaml

    try:
        raw = limits.read_bounded(Path(path), limits.MAX_YAML_BYTES, "config file")
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {str(path)!r} is not UTF-8 text") from exc
    loader = None
    try:
        loader = yaml.SafeLoader(text)
        node = loader.get_single_node()
        if node is not None:
            _check_yaml_graph(node, str(path))
        data = loader.construct_document(node) if node is not None else None
    except (yaml.YAMLError, RecursionError) as exc:
        why = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)[:300]
        raise ConfigError(f"config file {str(path)!r} is not valid safe YAML: {why}") from exc
    finally:
        if loader is not None:
            loader.dispose()
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"config file {str(path)!r} must hold a mapping nested by stage, e.g. 'ga: {{eta: 0.15}}'"
        )
    return data


def _check_yaml_graph(root: Any, where: str) -> None:
    """Refuse a YAML node graph that is recursive, deeper than MAX_YAML_DEPTH, or larger than
    MAX_YAML_NODES once its aliases are expanded (counted without expanding them)."""
    import yaml

    sizes: dict[int, int] = {}
    open_: set[int] = set()
    stack: list[tuple[Any, int, bool]] = [(root, 1, False)]
    while stack:
        node, depth, done = stack.pop()
        key = id(node)
        if depth > limits.MAX_YAML_DEPTH:
            raise ConfigError(
                f"config file {where!r} nests deeper than {limits.MAX_YAML_DEPTH} levels"
            )
        if isinstance(node, yaml.ScalarNode):
            sizes[key] = 1
            continue
        children = (
            [c for pair in node.value for c in pair]
            if isinstance(node, yaml.MappingNode)
            else list(node.value)
        )
        if done:
            open_.discard(key)
            sizes[key] = 1 + sum(sizes[id(c)] for c in children)
            if sizes[key] > limits.MAX_YAML_NODES:
                raise ConfigError(
                    f"config file {where!r} expands to more than {limits.MAX_YAML_NODES} nodes "
                    "(nested aliases?); a config file needs a few dozen"
                )
            continue
        if key in sizes:
            continue
        if key in open_:
            raise ConfigError(f"config file {where!r} holds a recursive alias")
        open_.add(key)
        stack.append((node, depth, True))
        for child in children:
            if id(child) in open_:
                raise ConfigError(f"config file {where!r} holds a recursive alias")
            if id(child) not in sizes:
                stack.append((child, depth + 1, False))
