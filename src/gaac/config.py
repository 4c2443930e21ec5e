"""Frozen, typed configuration of a GAAC run (the paper's Table III presets: ``gaac.presets``).

One dataclass per stage of the paper (Section III), nested in :class:`RunConfig`.  Field
docstrings are the command line's ``--help``.  Every value is checked where it enters
(``__post_init__``), so a bad value is refused before any work starts.
"""

from __future__ import annotations

import dataclasses
import math
import re
import reprlib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from gaac import limits
from gaac.errors import ConfigError

DEFAULT_ENV = "MountainCarContinuous-v0"
"""The environment of a run that names none (the paper's first task)."""

# Every accepted-values list is written once, as a Literal; checks, messages and the CLI's
# choices read it with typing.get_args.
SB3Algo = Literal["sac", "td3", "ppo", "trpo"]
"""Learners from stable-baselines3 / sb3-contrib (collectors and baselines)."""
Collector = Literal["ac", SB3Algo, "ars"]
"""Who collects D_o: the paper's one-step actor-critic, an SB3 learner, or sb3-contrib's ARS."""
ARSPolicyKind = Literal["linear", "mlp"]
ARSTheta = Literal["acting", "centre", "best"]
ARSRaceBy = Literal["episode", "check"]
SB3Theta = Literal["acting", "final"]
"""theta of an SB3 collector's D_o: the acting policy's, or the round's final policy's."""
HpSet = Literal["default", "zoo", "zoo-norm99"]
"""Hyper-parameters of an SB3 learner: the library's defaults or the RL Baselines3 Zoo's."""
SelectMode = Literal["per-round", "successful", "top-k", "top-k-successful", "all"]
FitnessTarget = Literal["td", "return", "success"]
FitnessData = Literal["selected", "all"]
GABox = Literal["global", "local", "support"]
GAMutation = Literal["box", "literal"]
GAObjective = Literal["fitness", "energy"]
GAGenes = Literal["theta", "mu"]
ActingMode = Literal["stochastic", "deterministic", "shrunk"]
ModelRoute = Literal["off", "policy", "state"]
SearchGenes = Literal["head", "all"]
ModelLoss = Literal["mse", "huber", "auto"]
StateBox = Literal["env", "data"]


def _literals(obj: object) -> None:
    """Refuse a value outside its field's Literal (or a tuple of them), naming the accepted ones."""
    for name, hint in typing.get_type_hints(type(obj)).items():
        value = getattr(obj, name)
        if (
            typing.get_origin(hint) is tuple
            and typing.get_origin(typing.get_args(hint)[0]) is Literal
        ):
            accepted, values = typing.get_args(typing.get_args(hint)[0]), value
            if not value:
                values = (None,)
        elif typing.get_origin(hint) is Literal:
            accepted, values = typing.get_args(hint), (value,)
        else:
            continue
        if any(v not in accepted for v in values):
            raise ConfigError(
                f"{type(obj).__name__}.{name}={_show(value)} is invalid; accepted: "
                f"{', '.join(accepted)}"
            )


_REPR = reprlib.Repr()
_REPR.maxstring, _REPR.maxother, _REPR.maxlong = 80, 80, 40
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = 8
_REPR.maxlevel = 3


def _show(value: Any) -> str:
    """``repr(value)``, cut short: a message names a value, never prints a whole file of it."""
    return _REPR.repr(value)


def _bounded(obj: object) -> None:
    """Every float field finite; every integer field within what the machine can hold
    (:func:`gaac.limits.int_bound`); every tuple of sizes within MAX_LAYERS x MAX_WIDTH."""
    cls = type(obj).__name__
    for f in dataclasses.fields(obj):
        name, value = f.name, getattr(obj, f.name)
        if value is None or isinstance(value, bool):
            continue
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{cls}.{name}={value!r} is invalid: it must be a finite number")
        if isinstance(value, int):
            low, high = limits.int_bound(name)
            if value > high:
                raise ConfigError(
                    f"{cls}.{name}={_show(value)} is invalid: it must be at most {high}"
                )
            if value < low:
                raise ConfigError(
                    f"{cls}.{name}={_show(value)} is invalid: it must be at least {low}"
                )
        if isinstance(value, tuple) and all(isinstance(v, int) for v in value):
            if len(value) > limits.MAX_LAYERS:
                raise ConfigError(
                    f"{cls}.{name} has {len(value)} layers; the limit is {limits.MAX_LAYERS}"
                )
            if any(v > limits.MAX_WIDTH for v in value):
                raise ConfigError(
                    f"{cls}.{name}={_show(value)} is invalid: a hidden layer is at most "
                    f"{limits.MAX_WIDTH} wide"
                )


def _positive(obj: object, name: str, *, allow_zero: bool = False) -> None:
    value = getattr(obj, name)
    ok = value >= 0 if allow_zero else value > 0
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(
            f"{type(obj).__name__}.{name}={_show(value)} is invalid: it must be {bound}"
        )


def _sizes(obj: object, name: str) -> None:
    value = getattr(obj, name)
    if len(value) == 0 or any(int(v) <= 0 for v in value):
        raise ConfigError(
            f"{type(obj).__name__}.{name}={_show(value)} is invalid: hidden sizes must be a "
            "non-empty list of positive integers"
        )


@dataclass(frozen=True)
class ARSConfig:
    """The ARS collector (sb3-contrib ``ARS``, Mania et al. 2018), used when collector='ars'.

    One iteration evaluates 2 * n_delta perturbed deterministic policies ``w +- delta_std * d``
    (one episode each), then moves the centre ``w`` along the n_top best directions."""

    policy: ARSPolicyKind = "linear"
    """'linear': a = clip(M s) (sb3-contrib LinearPolicy); 'mlp': ReLU MLP with tanh output."""
    hidden: tuple[int, ...] = (16,)
    """Hidden layer sizes of the 'mlp' policy."""
    n_delta: int = 1
    """Random directions per iteration (2 * n_delta episodes)."""
    n_top: int | None = None
    """Best directions used in the update (None: all n_delta)."""
    learning_rate: float = 0.1
    """Step size alpha (divided by n_top * the std of the iteration's returns)."""
    delta_std: float = 0.3
    """nu: std of the parameter perturbation."""
    normalize: bool = False
    """Normalise observations with running statistics (VecNormalize, ARS-V2); no reward scaling."""
    zero_init: bool = True
    """Start the centre policy at all-zero weights."""
    init_scale: float = 1.0
    """Without zero_init: the factor on SB3's random initial weights (uniform in
    +-1/sqrt(inputs) a weight, times this); 1 is SB3's own initialisation."""
    random_init_learners: int = 0
    """With zero_init and learners > 1: this many of the race's learners (the last ones)
    start from SB3's random initial weights (times init_scale) instead of zero."""
    with_bias: bool = False
    """Linear policy with a bias (a = clip(M s + b))."""
    alive_bonus_offset: float = 0.0
    """Added to every reward in ARS's own return (cancels alive bonuses; recorded rewards are raw)."""
    n_eval_episodes: int = 1
    """Episodes per perturbed candidate."""
    rollout_steps: int | None = None
    """ARS's episodes end (truncated, as by a time limit) after this many steps; None: the env's time limit.  Evaluation and the scaler rollout keep the env's limit.  The same env steps in shorter episodes are more ARS iterations (with it, episodes_per_round counts these shorter episodes)."""
    learners: int = 1
    """Independent ARS learners a round starts.  With more than one, each trains for
    trial_episodes episodes, then the one whose trial holds the highest-return episode goes on
    alone for the round's remaining episodes (a cheap restart against the runs that stall in
    a poor gait; every learner's episodes are the round's)."""
    trial_episodes: int | None = None
    """Episodes of each learner's trial (learners > 1): a whole number of iterations
    (2 * n_delta * n_eval_episodes episodes each), learners * trial_episodes at most the round's episodes."""
    race_by: ARSRaceBy = "episode"
    """How a race (learners > 1) is decided: 'episode', the learner whose trial holds the
    highest-return training episode; 'check', the learner whose centre at the end of its trial
    scores highest over one deterministic episode of the env's own time limit (each check in
    place of ceil(limit / rollout_steps) of the winner's training episodes; the checks are
    episodes of D_o)."""
    checks: int = 0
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
    theta: ARSTheta = "acting"
    """mu of the recorded theta: 'acting' the perturbed policy that acted (what chose a);
    'centre' relabelled with the final centre policy's action at s (what ARS learned; with
    several rounds, the centre of the round with stage 1's highest-return episode, the
    collector's policy);
    'best' relabelled with the policy that acted in stage 1's highest-return episode, over
    every round (the best controller ARS tried, at every state stage 1 visited; with
    normalize, its inputs are normalised with its round's final statistics, not those it
    acted with)."""

    def __post_init__(self) -> None:
        _literals(self)
        for name in ("n_delta", "learning_rate", "delta_std", "init_scale", "n_eval_episodes"):
            _positive(self, name)
        if self.rollout_steps is not None:
            _positive(self, "rollout_steps")
        _positive(self, "learners")
        _positive(self, "checks", allow_zero=True)
        k = self.random_init_learners
        if k and not (self.zero_init and 0 < k < self.learners):
            raise ConfigError(
                f"ARSConfig.random_init_learners={k!r} is invalid with learners="
                f"{self.learners} and zero_init={self.zero_init}: it is the number of a race's "
                "learners that start from random weights rather than zero, so it needs "
                "zero_init and 0 <= it < learners (zero_init False starts every learner so)"
            )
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
        _sizes(self, "hidden")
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
        per = 2 * self.n_delta * self.n_eval_episodes
        K = self.trial_episodes
        if K is None or K <= 0 or K % per:
            raise ConfigError(
                f"ARSConfig.trial_episodes={K!r} is invalid with learners={self.learners}: it "
                f"must be a positive multiple of {per} (2 * n_delta * n_eval_episodes, one "
                "iteration's episodes)"
            )


@dataclass(frozen=True)
class CollectConfig:
    """Stage 1 (paper Sec. III-A): M rounds of N episodes of one-step actor-critic."""

    rounds: int = 10
    """M: independent rounds; actor, critic and optimisers are re-initialised every round."""
    episodes_per_round: int = 3
    """N: episodes per round; the best of them is kept (BEO)."""
    actor_hidden: tuple[int, ...] = (40, 40)
    """Hidden layer sizes of the actor (ELU, Xavier-normal init)."""
    actor_lr: float = 1e-5
    """Adam learning rate of the actor."""
    critic_hidden: tuple[int, ...] = (400, 400)
    """Hidden layer sizes of the critic V(s)."""
    critic_lr: float = 5.6e-4
    """Adam learning rate of the critic."""
    gamma: float = 0.99
    """Discount factor of the one-step TD target r + gamma V(s')."""
    scaler: bool = True
    """Standardise states with a scaler fitted on a random-action rollout."""
    scaler_steps: int = 1000
    """Environment steps of the seeded random-action rollout that fits the scaler (counted)."""
    max_episode_steps: int | None = None
    """Episode time limit; None keeps the environment's own limit."""
    collector: Collector = "ac"
    """Who collects D_o: 'ac' (the paper's one-step actor-critic), stable-baselines3 'ppo', 'sac', 'td3' / sb3-contrib 'trpo', or sb3-contrib 'ars' (gaac.sb3_collect)."""
    collector_hp: HpSet = "default"
    """Hyper-parameters of an SB3 collector: 'default' (the library's), 'zoo' (RL Baselines3 Zoo, MountainCar and Swimmer) or 'zoo-norm99' (the zoo's, with VecNormalize's reward statistics at its default gamma 0.99)."""
    ars: ARSConfig = field(default_factory=ARSConfig)
    """Settings of the 'ars' collector (collector_hp does not apply to it)."""
    steps: int | None = None
    """Env steps of each round instead of N episodes (SB3 collectors): the episodes that end within them are the round's; None: N episodes a round."""
    theta: SB3Theta = "acting"
    """theta of an SB3 collector's D_o: 'acting' (the policy that chose each action) or 'final' (mu, sigma of the round's final policy at every state)."""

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
        per = 2 * ars.n_delta * ars.n_eval_episodes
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
        _bounded(self)
        _literals(self)
        for name in ("rounds", "episodes_per_round", "actor_lr", "critic_lr", "scaler_steps"):
            _positive(self, name)
        _sizes(self, "actor_hidden")
        _sizes(self, "critic_hidden")
        if not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(
                f"CollectConfig.gamma={self.gamma!r} is invalid: it must be in [0, 1]"
            )
        if self.max_episode_steps is not None:
            _positive(self, "max_episode_steps")
        sb3 = self.collector in typing.get_args(SB3Algo)
        if self.steps is not None:
            _positive(self, "steps")
            if not sb3:
                raise ConfigError(
                    f"CollectConfig.steps={self.steps!r} needs an SB3 collector "
                    f"({', '.join(typing.get_args(SB3Algo))}); collector is {self.collector!r}"
                )
        if self.theta != "acting" and not sb3:
            raise ConfigError(
                f"CollectConfig.theta={self.theta!r} needs an SB3 collector "
                f"({', '.join(typing.get_args(SB3Algo))}); the 'ars' collector has collect.ars.theta"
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
    top_k: int = 10
    """k of modes 'top-k' and 'top-k-successful'."""

    def __post_init__(self) -> None:
        _bounded(self)
        _literals(self)
        _positive(self, "top_k")


@dataclass(frozen=True)
class FitnessConfig:
    """Stage 2 parameter-fitness model rho(s, theta) -> delta (paper Sec. III-B)."""

    hidden: tuple[int, ...] = (40, 40)
    """Hidden layer sizes of the PFM (ELU, Glorot-normal init)."""
    lr: float = 1e-3
    """Adam learning rate of the PFM."""
    folds: int = 5
    """k of the episode-grouped k-fold cross-validation that picks the number of epochs."""
    max_epochs: int = 60
    """Largest number of epochs the cross-validation considers."""
    batch_size: int = 256
    """Minibatch size of PFM training."""
    target: FitnessTarget = "td"
    """What rho predicts: 'td' the one-step TD error delta (paper); 'return' the Monte-Carlo
    return-to-go of the step's episode, discounted by target_gamma (credit over the episode);
    'success' whether the step's episode reached the goal (0/1: a success model)."""
    target_gamma: float = 1.0
    """Discount of the 'return' target (1.0: the undiscounted remaining score)."""
    data: FitnessData = "selected"
    """PFM training data: 'selected' D_1 (paper) or 'all' of D_o (failures too, so the model
    sees where success stops)."""
    standardise_target: bool = False
    """Fit on z-scored targets (predictions are mapped back to target units)."""
    pessimism: float = 0.0
    """0: rho is the refit model (paper).  kappa > 0: rho = mean - kappa * std over the CV ensemble (k fold models + refit), a fitness that distrusts what the members disagree on."""

    def __post_init__(self) -> None:
        _bounded(self)
        _positive(self, "pessimism", allow_zero=True)
        for name in ("lr", "max_epochs", "batch_size"):
            _positive(self, name)
        _sizes(self, "hidden")
        _literals(self)
        if not 0.0 < self.target_gamma <= 1.0:
            raise ConfigError(
                f"FitnessConfig.target_gamma={self.target_gamma!r} is invalid: it must be in (0, 1]"
            )
        if self.folds < 2:
            raise ConfigError(f"FitnessConfig.folds={self.folds!r} is invalid: it must be >= 2")


@dataclass(frozen=True)
class GAConfig:
    """Stage 2 genetic algorithm over policy parameters (paper Sec. IV)."""

    eta: float = 0.25
    """Fraction of D_1 whose policy parameters the GA optimises, in (0, 1]."""
    population: int = 50
    """J: candidates per sample (even: half from the grid, half Gaussian)."""
    parents: int = 25
    """L: parents per generation (the L fittest), L <= J."""
    generations: int = 20
    """Generation limit per sample."""
    mutation_rate: float = 0.01
    """alpha_m: a gene mutates with probability alpha_m (1 - p_i - p_j)."""
    stop_tol: float = 0.1
    """alpha_s: stop a sample when |sum delta(u+1) - sum delta(u)| <= alpha_s."""
    grid_step: float = 0.05
    """Target grid spacing epsilon of the grid half of the initial population."""
    gauss_std: float = 0.1
    """Standard deviation of the Gaussian half of the initial population."""
    mutation: GAMutation = "box"
    """Mutation draw: 'box' uniform inside B per element (SPEC); 'literal' uniform in [0, 1]."""
    enabled: bool = True
    """Run the GA; False gives the AC+BEO ablation (stage 3 trained on W_1)."""
    box: GABox = "global"
    """Neighbourhood B: 'global' [theta_min, theta_max] of W_1 (paper); 'local' theta +- local_radius
    per sample, inside the global box; 'support' the range of theta at the support_k nearest states
    of successful D_o episodes (D_1 where none succeeded), and the sample's own theta."""
    support_k: int = 20
    """Neighbours whose theta span the 'support' box."""
    local_radius: float = 0.25
    """Half-width of the 'local' box, in units of theta."""
    temperature: float | None = None
    """None: softmax over raw fitness (paper); T: softmax over per-sample z-scored fitness / T."""
    objective: GAObjective = "fitness"
    """'fitness': maximise rho (paper); 'energy': minimise the action energy of a = mu while rho
    stays within `margin` of rho at the data's own theta (a cheaper controller that rho says
    is as good)."""
    margin: float = 0.05
    """Allowed drop of rho below its value at the original theta (objective 'energy')."""
    penalty: float = 100.0
    """Weight of the constraint violation in the 'energy' objective."""
    genes: GAGenes = "theta"
    """Genes the GA may change: all of theta (paper) or only mu (sigma kept as collected)."""

    def __post_init__(self) -> None:
        _bounded(self)
        _literals(self)
        _positive(self, "margin", allow_zero=True)
        _positive(self, "penalty", allow_zero=True)
        _positive(self, "support_k")
        _positive(self, "local_radius")
        if self.temperature is not None:
            _positive(self, "temperature")
        if not 0.0 < self.eta <= 1.0:
            raise ConfigError(f"GAConfig.eta={self.eta!r} is invalid: it must be in (0, 1]")
        for name in ("population", "parents", "generations", "grid_step", "gauss_std"):
            _positive(self, name)
        _positive(self, "stop_tol", allow_zero=True)
        if self.population % 2:
            raise ConfigError(
                f"GAConfig.population={self.population!r} is invalid: J must be even "
                "(half grid, half Gaussian candidates)"
            )
        if self.parents < 2 or self.parents > self.population:
            raise ConfigError(
                f"GAConfig.parents={self.parents!r} is invalid: L must be in [2, J={self.population}]"
            )
        if not 0.0 <= self.mutation_rate <= 1.0:
            raise ConfigError(
                f"GAConfig.mutation_rate={self.mutation_rate!r} is invalid: it must be in [0, 1]"
            )


@dataclass(frozen=True)
class DistillConfig:
    """Stage 3 optimal policy network trained by MSE on W_2 (paper Sec. III-C)."""

    hidden: tuple[int, ...] = (40, 40)
    """Hidden layer sizes of the optimal policy network."""
    lr: float = 1e-3
    """Adam learning rate."""
    epochs: int = 100
    """Training epochs over W_2."""
    batch_size: int = 256
    """Minibatch size."""
    squash: bool = False
    """mu = the box's centre + half its width * tanh(output) (inside the action box, like a SAC
    actor's) instead of the paper's linear mean output; needs a bounded action box."""
    linear_skip: bool = False
    """mu = the network's mean + a linear map of the (scaled) state, the map and the mean
    output's bias set by least squares on W_2's mu and the network's mean weights by zero
    before training: stage 3 starts at, and can keep, the best linear fit (a linear collector's
    policy exactly); not with squash."""

    def __post_init__(self) -> None:
        _bounded(self)
        for name in ("lr", "epochs", "batch_size"):
            _positive(self, name)
        _sizes(self, "hidden")
        if self.squash and self.linear_skip:
            raise ConfigError(
                "DistillConfig.linear_skip=True with squash=True is invalid: the skip adds a "
                "linear map to the linear mean; choose one of them"
            )


@dataclass(frozen=True)
class ModelConfig:
    """Stage 2 judged in a learned dynamics model (beyond the paper; off in the paper presets).

    Route 'policy': an ensemble of MLPs ``(s, a) -> (s' - s, r, terminated)`` is fitted on all
    of D_o; the GA (the paper's operators, settings in ``ga``) searches the weights of the
    policy trained on W_1, each candidate judged by its pessimistic model return from start
    states drawn like D_o's; a candidate is kept only if it also beats the current policy on
    held-out start states.  The kept policy relabels D_1's states: that is W_2.
    """

    route: ModelRoute = "off"
    """'off': the paper's per-state GA under the PFM; 'policy': the GA over whole policies in the model; 'state': the per-state GA judged in the model, its distilled policy kept only if the model's return improves (gaac.state_search)."""
    members: int = 5
    """Ensemble members, each trained on its own bootstrap resample of the training episodes."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of each member (ELU)."""
    lr: float = 1e-3
    """Adam learning rate of the model."""
    max_epochs: int = 300
    """Epoch limit of model training (early stopping on held-out episodes decides)."""
    patience: int = 20
    """Stop a member after this many epochs without a better held-out loss."""
    loss: ModelLoss = "mse"
    """The state-change and reward terms of the model's loss, in standardised units: 'mse' squared error (the held-out loss that stops training then leaves the reward out, as it did before 'huber' was added); 'huber' squared within ``huber_delta`` and linear beyond, in training and in the held-out loss (which also counts the held-out rows' reward): a few steps the smooth dynamics do not explain (MountainCar's car stopped dead at the left wall, 20 standard deviations of velocity change) then pull the fit no harder than a step ``huber_delta`` off, where under squared error they bend the fit around them, the held-out loss rises from the first epochs and training stops before it has learned the rest; 'auto' fits 'mse' and refits with 'huber' only where that fit stopped at once (most members kept an epoch before ``patience``: the held-out loss was lowest within its first epochs), so elsewhere the model is mse's to the bit."""
    huber_delta: float = 1.0
    """Where ``loss`` is 'huber': the error, in standard deviations of the target, beyond which it counts linearly."""
    batch_size: int = 256
    """Minibatch size of model training."""
    holdout: float = 0.2
    """Share of D_o's episodes held out for early stopping and the reported errors."""
    starts: int = 32
    """Start states of the rollouts that score a candidate."""
    validation_starts: int = 32
    """Other start states (other action noise) on which a candidate must beat the current policy."""
    balance_probes: bool = False
    """Also roll each candidate out, in each member alone and with no action noise, from just beside its own closed-loop balance points in D_o's first-state box (states the model's step under mu leaves in place, found by gradient descent: gaac.balance): a policy that escapes such a point too slowly fails from a narrow band of start states that random noisy starts miss."""
    balance_offset: float = 1e-3
    """Distance of those start states from the balance point, in box widths per dimension."""
    balance_horizon: float = 1.0
    """Share of the time limit those probe rollouts get: below 1, a policy must escape its balance point with time to spare (the model's escape can be faster than the env's), else the probe earns what it earned by then."""
    balance_rho: float = 0.0
    """Where > 0: the least spectral radius a candidate's closed loop must have at its balance point in the model (gaac.balance.closed_loop_rho: each member's Jacobian of ``s -> step(s, mu(s))`` at its own balance point, the members' mean, then its largest eigenvalue's modulus); a candidate short of it loses ``balance_weight`` of its score per unit short.  A policy that balances gravity at rest escapes that point only as fast as this radius exceeds 1, and the members' Jacobian is nearer the env's there than their escape time is (MountainCar: docs/experiments.md); 0: off."""
    balance_weight: float = 1000.0
    """Return a candidate's score loses per unit of spectral radius below ``balance_rho``."""
    clean_starts: int = 0
    """Start states rolled out with no action noise, added to both the training and the held-out ones (a stratified draw over D_o's first-state box, each set its own): the deployed a = mu is judged as it acts, where a noisy rollout can escape an equilibrium the noise-free policy stays in."""
    kappa: float = 1.0
    """Pessimism: fitness = mean - kappa * std of the model return over the members."""
    tail: float = 1.0
    """Share of the worst start states whose mean return scores a member (1.0: all; 0.25: a CVaR)."""
    action_noise: float = 0.05
    """Std of Gaussian noise on the policy's action in the rollouts, in units of the action half-range."""
    genes: SearchGenes = "head"
    """Weights the GA changes: 'head' the output layer's mean part, 'all' every weight."""
    radius: float = 0.2
    """Half-width of the box B around the starting weights."""
    scale_gene: float = 0.0
    """Where > 0: the GA also changes one factor in [1 - s, 1 + s] on the output layer's mean part (its weights and bias; the factor of the policy's own mu where the mean is neither squashed nor skipped), folded into those weights when a run ends.  A policy whose actions saturate the action bound loses nothing in the model when one head weight shrinks, so the box around each weight cannot find the smaller amplitude that costs less; 0: off."""
    amplitude_gene: float = 0.0
    """Where > 0 (route 'policy', a mean neither squashed nor skipped): the deployed policy's mean is clamped to an amplitude around the action box's centre (:class:`gaac.nets.GaussianPolicy`'s ``amplitude``, starting at the box's half-range, where it clamps nothing the env would not clip), and the GA also changes one factor in [1 - s, 1 + s] on it, folded in when a run ends (never above the half-range).  With ``scale_gene`` the search can then make the mean steep where it changes sign and small where it saturates: on MountainCar the closed loop escapes its balance point fast and spends little energy, which one factor on the whole mean cannot have together (docs/experiments.md); 0: off."""
    margin: float = 0.0
    """A candidate is kept only if its validation return beats the current one's by more than this."""
    iterations: int = 2
    """GA runs, each starting from the policy the previous one kept (at most this many: see stop_after)."""
    stop_after: int = 0
    """Stop the GA runs after this many rejected runs in a row (0: always run all ``iterations``): a search still being kept goes on, one the held-out start states have refused that many times in a row stops before it is given more chances to fit the model's errors."""
    resample: bool = False
    """Each GA run after the first scores its candidates on training start states and action noise drawn afresh (a stream of its own per run; the held-out ones stay, so every acceptance is judged on the same starts): a run that follows a rejected one is not fitted to the same draws again, and the runs together see ``iterations`` times the starts.  False: every run trains on the same ones."""
    final_starts: int = 0
    """Where > 0: after the last GA run, the starting policy and every kept one are scored on this many fresh start states (and noise) of their own, and the best of them is deployed; 0: the last kept policy (the validation starts judged each acceptance, so they are not fresh at the end)."""
    return_guard: bool = False
    """After the search (and ``final_starts``' choice), deploy the starting policy where the search's policy has a lower pessimistic model return than it on the held-out start states, the return alone (no balance probes, no ``balance_rho`` penalty): the search accepts by a score that those terms shape, and a gain that is the radius penalty lifted, with the return itself lower, does not reach the env (MountainCar: docs/experiments.md).  False: the search's policy whatever its return."""
    success_guard: int = 0
    """Where > 0, on an env with a success test: if D_1 holds at least this many episodes that reached the goal and the model's pessimistic return alone for the search's policy on the held-out starts (:attr:`return_guard`'s measure) is below 0, the return under which no MountainCarContinuous episode reached the goal, the starting policy is deployed: the model then says its own result fails where the data say the start's episodes did not.  0: off."""
    state_box: StateBox = "env"
    """Where the model's predicted states are clipped: 'env' the env's observation box (often unbounded); 'data' also D_o's observed range widened by 10 % each side (a rollout cannot leave what the model was fitted on)."""
    real_check: int = 0
    """Real episodes (training seeds; their steps count in the run's env steps) on which the search's final policy must beat the starting one, else the starting policy is kept; 0: the model alone decides."""
    real_check_steps: int = 200
    """Length cap of the real check's episodes (the env's own limit where shorter): a policy that keeps a task alive does not spend a whole episode proving it."""
    state_radius: float = 0.05
    """Route 'state': half-width of each state's box around the current mu (halved after a rejected iteration)."""
    state_samples: int = 256
    """Route 'state': states per iteration whose mu the GA improves (from D_1's and the policy's model-visited states)."""
    state_generations: int = 5
    """Route 'state': GA generations per state (the other operators from ``ga``)."""
    ga: GAConfig = field(
        default_factory=lambda: GAConfig(
            population=32, parents=16, generations=15, grid_step=0.02, gauss_std=0.05,
            mutation_rate=0.2, stop_tol=0.0, temperature=1.0,
        )
    )  # fmt: skip
    """The GA's operators over weight vectors (its eta, box and objective are not used)."""

    def __post_init__(self) -> None:
        _literals(self)
        for name in ("members", "lr", "max_epochs", "patience", "batch_size", "starts"):
            _positive(self, name)
        _positive(self, "huber_delta")
        for name in ("validation_starts", "iterations", "radius", "state_radius"):
            _positive(self, name)
        for name in ("state_samples", "state_generations"):
            _positive(self, name)
        for name in (
            "kappa",
            "action_noise",
            "margin",
            "final_starts",
            "clean_starts",
            "stop_after",
            "success_guard",
        ):
            _positive(self, name, allow_zero=True)
        for name in ("balance_offset", "balance_rho", "balance_weight"):
            _positive(self, name, allow_zero=True)
        for name in ("scale_gene", "amplitude_gene"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ConfigError(
                    f"ModelConfig.{name}={value!r} is invalid: it must be in [0, 1) "
                    "(the factor's box is [1 - s, 1 + s])"
                )
        if self.amplitude_gene > 0 and self.route != "policy":
            raise ConfigError(
                f"ModelConfig.amplitude_gene={self.amplitude_gene!r} needs model.route 'policy' "
                f"(got {self.route!r}): only that route's GA searches the deployed policy's "
                "amplitude"
            )
        if not 0.0 < self.balance_horizon <= 1.0:
            raise ConfigError(
                f"ModelConfig.balance_horizon={self.balance_horizon!r} is invalid: it must be in "
                "(0, 1]"
            )
        _sizes(self, "hidden")
        if not 0.0 < self.tail <= 1.0:
            raise ConfigError(f"ModelConfig.tail={self.tail!r} is invalid: it must be in (0, 1]")
        if not 0.0 < self.holdout < 1.0:
            raise ConfigError(
                f"ModelConfig.holdout={self.holdout!r} is invalid: it must be in (0, 1)"
            )


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation of the frozen policy on fresh seeded episodes (paper Sec. V)."""

    episodes: int = 100
    """Fresh evaluation episodes per acting mode (seeds never used in training)."""
    modes: tuple[ActingMode, ...] = (
        "stochastic",
        "deterministic",
    )
    """Acting modes: 'stochastic' a ~ N(mu, sigma); 'deterministic' a = mu; 'shrunk' a ~ N(mu, shrink * sigma)."""
    shrink: float = 0.25
    """Factor on sigma of the 'shrunk' acting mode."""
    primary: ActingMode = "stochastic"
    """The acting mode this preset reports as its result (the paper's: stochastic)."""
    random: bool = True
    """Also evaluate a uniform random policy on the same episodes: the summary's line saying whether the policy beats it."""

    def __post_init__(self) -> None:
        _bounded(self)
        _positive(self, "episodes")
        _positive(self, "shrink")
        _literals(self)
        if self.primary not in self.modes:
            raise ConfigError(
                f"EvalConfig.primary={self.primary!r} is invalid: it must be one of the modes "
                f"{self.modes!r}"
            )


@dataclass(frozen=True)
class RunConfig:
    """A whole GAAC run: the environment, the seed and every stage's settings."""

    env_id: Annotated[str, tyro.conf.arg(name="env")] = DEFAULT_ENV
    """Gymnasium environment id with a continuous Box action space."""
    seed: int = 0
    """The one seed every stage's random generator is derived from."""
    device: str = "cpu"
    """Torch device for the networks and the GA: cpu, cuda, cuda:N, mps."""
    preset: str = "mcc-paper"
    """The preset this config starts from (recorded in the run folder); default: the env's paper preset, else generic."""
    collect: CollectConfig = field(default_factory=CollectConfig)
    select: SelectConfig = field(default_factory=SelectConfig)
    fitness: FitnessConfig = field(default_factory=FitnessConfig)
    ga: GAConfig = field(default_factory=GAConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)
    evaluation: EvalConfig = field(default_factory=EvalConfig)
    model: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self) -> None:
        _bounded(self)
        _bounded(self.model)  # ModelConfig's own check covers its rules, this the ranges
        for name in ("env_id", "preset", "device"):
            text = getattr(self, name)
            if not isinstance(text, str) or not 0 < len(text) <= MAX_NAME:
                raise ConfigError(
                    f"RunConfig.{name}={_show(text)} is invalid: it must be a name of 1 to "
                    f"{MAX_NAME} characters"
                )
        check_device_name(self.device, "RunConfig.device")
        if self.model.amplitude_gene > 0 and (self.distill.squash or self.distill.linear_skip):
            raise ConfigError(
                f"ModelConfig.amplitude_gene={self.model.amplitude_gene!r} bounds the plain "
                "linear mean: it cannot be combined with distill.squash or distill.linear_skip"
            )


MAX_NAME = 200
"""Longest environment id, preset or device name."""
_DEVICE = re.compile(r"cpu|mps|cuda(:[0-9]{1,3})?")


def check_device_name(device: str, where: str = "--device") -> None:
    """Refuse a device string torch would not parse: cpu, cuda, cuda:N, mps."""
    if not isinstance(device, str) or _DEVICE.fullmatch(device) is None:
        raise ConfigError(
            f"{where}={_show(device)} is invalid: accepted 'cpu', 'cuda', 'cuda:N', 'mps'"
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
                f"{where}={_show(value)} is invalid: accepted {', '.join(map(repr, args))}"
            )
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}={_show(value)} is invalid: expected a list")
        return tuple(_coerce(v, args[0], where) for v in value)
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}={_show(value)} is invalid: expected true or false")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}={_show(value)} is invalid: expected an integer")
        return value
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}={_show(value)} is invalid: expected a number")
        try:
            return float(value)
        except OverflowError as exc:  # an integer beyond any float
            raise ConfigError(f"{where}={_show(value)} is invalid: too large a number") from exc
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}={_show(value)} is invalid: expected a string")
        return value
    raise ConfigError(f"{where}: unsupported field type {annotation!r}")


def apply_overrides(cfg: Any, overrides: dict[str, Any], where: str = "") -> Any:
    """Return ``cfg`` with nested ``overrides`` applied, e.g. ``{"ga": {"eta": 0.15}}``.

    Unknown keys and wrongly typed values raise :class:`ConfigError` naming the key.
    """
    if not isinstance(overrides, dict):
        raise ConfigError(f"{where or 'config'}: expected a mapping, got {_show(overrides)}")
    hints = typing.get_type_hints(type(cfg))
    names = {f.name for f in dataclasses.fields(cfg)}
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        name = key if isinstance(key, str) and len(key) <= 80 else _show(key)
        path = f"{where}.{name}" if where else name
        if key not in names:
            raise ConfigError(f"unknown config key {path!r}; accepted: {', '.join(sorted(names))}")
        current = getattr(cfg, key)
        if dataclasses.is_dataclass(current):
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
    """Rebuild a RunConfig from :func:`to_dict` output (validated like any override)."""
    base = RunConfig()
    return apply_overrides(base, data)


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
