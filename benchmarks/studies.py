"""The benchmark studies, as data: which envs, arms, seeds and budgets each one runs.

An arm is a GAAC preset with a small overrides dict, or an SB3/sb3-contrib baseline with a
hyper-parameter set trained on the env steps of the study's first GAAC arm, seed by seed.
Field names of the config appear only here, in ``overrides``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

Kind = Literal["arms", "ablations", "episode-mix", "eta-sweep", "collectors"]
MCC, SWIMMER = "MountainCarContinuous-v0", "Swimmer-v5"
NO_GA = {"ga": {"enabled": False}}


@dataclass(frozen=True)
class Arm:
    """One column of a study: a GAAC preset (with overrides) or an SB3 baseline."""

    name: str
    """Label of the arm in the rows and the table."""
    preset: str | None = None
    """GAAC preset; None for a baseline."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """Config overrides on top of the preset (nested dicts, as ``--set``)."""
    algo: str | None = None
    """SB3/sb3-contrib algorithm of a baseline: sac, td3, ppo, trpo, crossq, tqc, ars."""
    hp: str = "default"
    """Baseline hyper-parameter set: default, zoo, zoo-norm99, default-256."""
    envs: tuple[str, ...] = ()
    """Envs this arm runs on (default: all of the study's)."""
    seeds: str | None = None
    """Seeds this arm runs, within the study's (default: all of them): a costly baseline's."""
    protocols: tuple[str, ...] | None = None
    """Protocols this arm runs, within the study's (default: all of them)."""
    stored: str | None = None
    """A commit: the arm's rows are kept from the study's JSON and never rerun (the code that
    made them is there, ``git show COMMIT``): a variant the page still quotes."""
    stage1_of: str | None = None
    """Another GAAC arm of the study whose job's stage 1 this one adopts, seed by seed, on the
    envs where that arm runs (elsewhere it collects its own): a variant of stages 2-3 paired on
    the same data (and spared its collection)."""

    def __hash__(self) -> int:
        return hash(self.name)


@dataclass(frozen=True)
class Study:
    """A named study: envs x arms x seeds, run through the grid, one row per job."""

    name: str
    title: str
    about: str
    """One paragraph above the table: what is compared, and how."""
    envs: tuple[str, ...]
    arms: tuple[Arm, ...] = ()
    seeds: str = "0-4"
    kind: Kind = "arms"
    eval_episodes: int = 100
    extra: tuple[str, ...] = ()
    """Columns beyond the common ones, from the rows' fields of the same names."""
    etas: tuple[float, ...] = (0.05, 0.1, 0.15, 0.25, 0.5, 1.0)
    """The eta sweep's GA fractions (kind 'eta-sweep')."""
    collectors: tuple[str, ...] = ("ppo", "trpo", "sac")
    """SB3 collectors of stage 1 (kind 'collectors'), with the arms' hp."""
    floors: bool = False
    """Measure each GAAC run's speed floors after it (benchmarks/floors.py)."""
    protocols: tuple[str, ...] = ("budget",)
    """Kind 'arms': 'budget' (train on GAAC's env steps, freeze, fresh episodes) and/or 'paper'
    (a learning curve of ``curve_episodes``; its episodes after GAAC's budget are the evaluation,
    mode 'online', while the baselines keep learning)."""
    curve_episodes: int = 100
    """Episodes of the paper protocol's learning curve."""
    reference: str | None = None
    """A file of published learning curves under benchmarks/reference/: its rows at the env
    steps of the study's first GAAC arm, labelled, in the table but never a baseline."""


def gaac(name: str, preset: str, envs: tuple[str, ...] = (), **overrides: Any) -> Arm:
    return Arm(name, preset=preset, overrides=overrides, envs=envs)


def variant(name: str, of: str, preset: str, **overrides: Any) -> Arm:
    """A GAAC arm on the stage 1 of arm ``of`` (the same preset with ``overrides``)."""
    return Arm(name, preset=preset, overrides=overrides, stage1_of=of)


def stored(name: str, commit: str, envs: tuple[str, ...] = ()) -> Arm:
    return Arm(name, envs=envs, stored=commit)


def sb3(
    algo: str,
    hp: str,
    envs: tuple[str, ...] = (),
    seeds: str | None = None,
    protocols: tuple[str, ...] | None = None,
) -> Arm:
    return Arm(f"{algo}-{hp}", algo=algo, hp=hp, envs=envs, seeds=seeds, protocols=protocols)


BASELINES = tuple(
    sb3(a, h) for a in ("sac", "td3", "ppo", "trpo", "ars") for h in ("default", "zoo")
)
BOTH = (MCC, SWIMMER)
ANY_ENV_FIRST = (
    "Pendulum-v1",
    "InvertedPendulum-v5",
    "InvertedDoublePendulum-v5",
    "Reacher-v5",
    "Hopper-v5",
    "HalfCheetah-v5",
    MCC,
)
"""any-env's tasks where auto-whole (the whole-episode fitness) collects for auto, paired."""

STUDIES: dict[str, Study] = {
    s.name: s
    for s in (
        Study(
            "headline",
            "Headline: the best and the faithful GAAC against the baselines",
            "Each seed's mean return on fresh episodes, a = mu; every baseline trained on the env "
            "steps of the best GAAC arm of its env and seed, then frozen. Failed: episodes that "
            "never reach the goal (MountainCar).",
            BOTH,
            (
                gaac("mcc-model", "mcc-model", (MCC,)),
                gaac("swimmer-ars", "swimmer-ars", (SWIMMER,)),
                gaac("mcc-paper", "mcc-paper", (MCC,)),
                gaac("swimmer-paper", "swimmer-paper", (SWIMMER,)),
                gaac("mcc-plus", "mcc-plus", (MCC,)),
                gaac("swimmer-plus", "swimmer-plus", (SWIMMER,)),
                *BASELINES,
                sb3("ppo", "zoo-norm99"),
                sb3("trpo", "zoo-norm99"),
                sb3("crossq", "default-256", seeds="0-2", protocols=("budget",)),
            ),
            "0-9",
            extra=("group",),
            protocols=("budget", "paper"),
        ),
        Study(
            "ablations",
            "The paper's ablations: AC, AC+GA, AC+BEO and GAAC",
            "The faithful presets; AC+BEO shares GAAC's stage-1 data. AC's return is its online "
            "episodes after the budget (stochastic); the others' 80 fresh episodes, "
            "stochastic (deterministic beside it).",
            BOTH,
            (gaac("paper", "mcc-paper", (MCC,)), gaac("paper", "swimmer-paper", (SWIMMER,))),
            kind="ablations",
            eval_episodes=80,
            extra=("deterministic",),
        ),
        Study(
            "eta-sweep",
            "The eta sweep (paper Fig. 9)",
            "One stage-1 dataset per seed, stages 2-3 rerun per GA fraction eta; 40 fresh "
            "episodes, stochastic (deterministic beside it).",
            (SWIMMER,),
            (gaac("swimmer-paper", "swimmer-paper"),),
            kind="eta-sweep",
            eval_episodes=40,
            extra=("eta", "deterministic"),
        ),
        Study(
            "episode-mix",
            "Episode mix of the best episodes (paper Table I)",
            "The faithful GAAC runs of the ablations grouped by how many of their best episodes "
            "reached the goal (good : bad); D_1 and D' sizes per run.",
            (MCC,),
            (gaac("mcc-paper", "mcc-paper"),),
            kind="episode-mix",
            eval_episodes=80,
            extra=("mix", "d_1", "d_prime"),
        ),
        Study(
            "collectors",
            "SB3 algorithms as GAAC's stage-1 collectors",
            "(a) the collector's own policy at the end of the budget, (b) stage 3 on its best "
            "episodes without the GA, (c) with the GA; the same fresh episodes for all three. "
            "Return: (c).",
            BOTH,
            (  # the collectors with the zoo's hyper-parameters, as the stored rows were run
                Arm("mcc-plus", preset="mcc-plus", hp="zoo", envs=(MCC,)),
                Arm("swimmer-plus", preset="swimmer-plus", hp="zoo", envs=(SWIMMER,)),
            ),
            kind="collectors",
            extra=("own", "no_ga"),
        ),
        Study(
            "any-env",
            "The auto preset on tasks nobody tuned",
            "auto (CrossQ with 256x256 critics collects for the budget rule's steps, stage 2 in "
            "a learned model by H-step returns plus a learned value, kept where real episodes "
            "agree; auto-whole: by whole-episode returns, on the same stage 1, on the first "
            "seven tasks) against SAC, PPO and CrossQ (library defaults on the pendulums, seeds "
            "0-2, and with 256x256 critics) at the same env steps; stored rows of earlier auto "
            "presets (SAC collecting; the first also without stage 2's GA and without the real "
            "check). Normalised: random 0, the best baseline 1. The published CrossQ rows are "
            "Gym v4 runs of other authors, for reference only.",
            (*ANY_ENV_FIRST, SWIMMER, "Ant-v5"),
            (
                variant("auto", "auto-whole", "auto"),
                gaac("auto-whole", "auto", ANY_ENV_FIRST, model={"search": {"horizon_error": 0.0}}),
                stored("auto-sac", "8ecf065"),  # SAC collects, its actor copied (route collector)
                stored("auto-policy", "e1bf702"),  # SAC collects, a network fitted to its actions
                stored("nomodel", "9b4735e"),  # auto-policy's without stage 2's GA
                stored("nocheck", "9b4735e"),  # and without the real check
                sb3("sac", "default"),
                sb3("ppo", "default"),
                sb3("crossq", "default-256"),
                sb3("crossq", "default", ("Pendulum-v1", "InvertedPendulum-v5"), "0-2"),
            ),
            extra=("random", "normalised"),
            reference="crossq-simbav2.json",
        ),
        Study(
            "model-accuracy",
            "The learned dynamics model's held-out errors (mcc-model)",
            "Per seed: the ensemble's one-step RMSE of the reward, and its open-loop state RMSE "
            "after 10, 50 and 100 steps, in units of the state's std, on held-out episodes.",
            (MCC,),
            (gaac("mcc-model", "mcc-model"),),
            "0-9",
            extra=("reward_rmse", "h10", "h50", "h100"),
        ),
        Study(
            "speed",
            "Speed: wall-clock per stage, and the baselines' steps per second",
            "One run per preset (seed 0, alone on the machine), seconds per stage and part; the "
            "baselines train on the env steps of the improved preset of their env. Floors: the "
            "model search's rollouts at this machine's matmul rate, the evaluation's env steps "
            "at the raw simulation's rate (benchmarks/floors.py).",
            BOTH,
            (
                gaac("mcc-model", "mcc-model", (MCC,)),
                gaac("mcc-paper", "mcc-paper", (MCC,)),
                gaac("swimmer-ars", "swimmer-ars", (SWIMMER,)),
                gaac("swimmer-paper", "swimmer-paper", (SWIMMER,)),
                sb3("sac", "default", (MCC,)),
                sb3("ppo", "default", (MCC,)),
                sb3("trpo", "zoo", (MCC,)),
                sb3("ppo", "zoo", (SWIMMER,)),
            ),
            "0",
            extra=(
                "stage1_s",
                "stage2_s",
                "model_fit_s",
                "fit_epochs",
                "search_s",
                "generations",
                "candidates",
                "search_msteps_per_s",
                "rollout_floor_s",
                "stage3_s",
                "evaluation_s",
                "evaluation_floor_s",
                "steps_per_s",
            ),  # fmt: skip
            floors=True,
        ),
        Study(
            "improved",
            "The paired ablations behind the improved presets",
            "Each improved preset against itself without one adopted change, on the same seeds "
            "and fresh episodes, a = mu: mcc-model without the GA and without the amplitude "
            "gene; swimmer-ars without the GA (its collector is the gain).",
            BOTH,
            (
                gaac("mcc-model", "mcc-model", (MCC,)),
                gaac("mcc-model no GA", "mcc-model", (MCC,), **NO_GA),
                gaac(
                    "mcc-model no amplitude",
                    "mcc-model",
                    (MCC,),
                    model={"search": {"amplitude_gene": 0.0}},
                ),
                gaac("swimmer-ars", "swimmer-ars", (SWIMMER,)),
                gaac("swimmer-ars no GA", "swimmer-ars", (SWIMMER,), **NO_GA),
            ),
            "0-9",
            extra=("group",),
        ),
        Study(
            "smoke",
            "Smoke: the runner end to end on tiny budgets",
            "The smoke preset with and without the GA against SB3 PPO on its env steps.",
            (MCC,),
            (gaac("smoke", "smoke"), gaac("smoke no GA", "smoke", **NO_GA), sb3("ppo", "default")),
            "0-1",
            eval_episodes=2,
            protocols=("budget", "paper"),
            curve_episodes=6,
        ),
    )
}
"""Every study by name (at most 10)."""
