"""Every random stream of a run, by name: one seed in, one independent generator per use.

A stream is a key template: fixed integers (the stage, the purpose) and named slots (a
round, an ensemble member, an episode) filled in when the stream is drawn from.  The seed of
a draw is ``SeedSequence([run seed, *keys])`` (:func:`derive_seed`).  Two streams can never
give the same key list: :func:`_register` refuses a template that could match another one's
(same length, and at every position equal integers or a slot), so no two stages share a
stream by accident.  ``test_streams.py`` lists them.

The key values are the ones every committed result was made with; changing one changes
every number a run produces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

EVAL_SEED_BASE = 2**31
"""Evaluation episodes are seeded at or above this; training seeds stay below it."""


def derive_seed(*keys: int) -> int:
    """A training seed in [0, 2**31) derived from integer keys (run seed, stage, round, ...)."""
    return int(np.random.SeedSequence(list(keys)).generate_state(1)[0] & 0x7FFFFFFF)


@dataclass(frozen=True)
class Stream:
    """A named random stream: ``keys`` are integers or slot names (strings)."""

    name: str
    keys: tuple[int | str, ...]
    doc: str

    @property
    def slots(self) -> tuple[str, ...]:
        return tuple(k for k in self.keys if isinstance(k, str))

    def seed(self, run_seed: int, **slots: int) -> int:
        """The seed of this stream for ``run_seed`` and the slots' values."""
        if set(slots) != set(self.slots):
            raise TypeError(f"stream {self.name!r} takes slots {self.slots}, got {sorted(slots)}")
        keys = [int(slots[k]) if isinstance(k, str) else k for k in self.keys]
        return derive_seed(run_seed, *keys)

    def torch(self, run_seed: int, **slots: int) -> torch.Generator:
        """A fresh CPU torch generator seeded from this stream."""
        return torch.Generator().manual_seed(self.seed(run_seed, **slots))

    def numpy(self, run_seed: int, **slots: int) -> np.random.Generator:
        """A fresh numpy generator seeded from this stream."""
        return np.random.default_rng(self.seed(run_seed, **slots))


REGISTRY: dict[str, Stream] = {}


def _overlap(a: tuple[int | str, ...], b: tuple[int | str, ...]) -> bool:
    if len(a) != len(b):
        return False
    return all(
        x == y or isinstance(x, str) or isinstance(y, str) for x, y in zip(a, b, strict=True)
    )


def _register(name: str, keys: tuple[int | str, ...], doc: str) -> Stream:
    for other in REGISTRY.values():
        if _overlap(other.keys, keys):
            raise ValueError(f"stream {name!r} {keys} can collide with {other.name!r} {other.keys}")
    REGISTRY[name] = stream = Stream(name, keys, doc)
    return stream


# the state scaler's random-action rollout (SPEC "Stage 1")
SCALER_ACTIONS = _register("scaler_actions", (11,), "uniform random actions of the scaler rollout")
SCALER_RESET = _register("scaler_reset", (12,), "first reset of the scaler rollout")
SCALER_SPACE = _register("scaler_space", (13,), "the scaler env's action_space.seed")

# stage 1, per round (paper Sec. III-A)
AC_ACTOR = _register("ac_actor", (1, "round", 0), "actor init of one AC round")
AC_CRITIC = _register("ac_critic", (1, "round", 1), "critic init of one AC round")
AC_NOISE = _register("ac_noise", (1, "round", 2), "the round's Gaussian action noise")
EPISODE_RESET = _register("episode_reset", (1, "round", 3, "episode"), "reset of a round's episode")
SB3_MODEL = _register("sb3_model", (1, "round", 4), "seed of an SB3 collector's model and envs")
TD0_VALUE = _register("td0_value", (1, "round", 5), "the TD(0) value fit of an SB3 round")
ARS_LEARNER = _register(
    "ars_learner", (1, "round", 4, "learner"), "learner j >= 1 of an ARS round (0: sb3_model's)"
)
ARS_CHECK = _register(
    "ars_check", (1, "round", 6, "check"), "reset of an ARS round's full-length check episode"
)
ARS_RACE_CHECK = _register(
    "ars_race_check", (1, "round", 7, "learner"), "reset of an ARS learner's race-deciding check"
)

# stage 2 (paper Sec. III-B)
PFM_FOLDS = _register("pfm_folds", (2, 0), "episodes -> cross-validation folds")
PFM_INIT = _register("pfm_init", (2, 1, "member"), "init of one PFM ensemble member")
PFM_ORDER = _register("pfm_order", (2, 2), "minibatch order of PFM training")
GA_SUBSET = _register("ga_subset", (2, 10), "D': the eta fraction of D_1 the GA optimises")
GA_SEARCH = _register("ga_search", (2, 11), "every draw of the GA (population, pairing, mutation)")

# stage 3 (paper Sec. III-C)
POLICY_INIT = _register("policy_init", (3, 0), "init of the optimal policy network")
POLICY_ORDER = _register("policy_order", (3, 1), "minibatch order of stage-3 training")

# stage 2 in a learned model (beyond the paper: gaac.stage2.model)
MODEL_SPLIT = _register("model_split", (5, 0), "D_o's episodes held out from the model")
MODEL_INIT = _register("model_init", (5, 1, "member"), "init of one dynamics-ensemble member")
MODEL_BOOT = _register("model_boot", (5, 2), "the members' bootstrap resamples of episodes")
MODEL_ORDER = _register("model_order", (5, 3), "minibatch order of model training")
SEARCH_STARTS = _register("search_starts", (5, 4), "start states of the model rollouts")
SEARCH_NOISE = _register("search_noise", (5, 5), "action noise of the model rollouts")
SEARCH_GA = _register("search_ga", (5, 6), "every draw of the GA over policies")
REAL_CHECK = _register(
    "real_check", (5, 7, "episode"), "reset of a real episode checking the search's policy"
)
REAL_CHECK_ACTIONS = _register("real_check_actions", (5, 8), "action noise of those episodes")
SEARCH_BALANCE = _register(
    "search_balance", (5, 14), "where the search for a policy's balance points starts"
)
VALUE_INIT = _register("value_init", (5, 17), "init of the H-step fitness's state value")
VALUE_ORDER = _register("value_order", (5, 18), "minibatch draws of the state value's fit")
SEARCH_DATA_STARTS = _register(
    "search_data_starts", (5, 19), "D_o's states where the H-step model rollouts start"
)
# keys (5, 9) to (5, 13), (5, 15) and (5, 16) belonged to variants that lost (9b4735e):
# retired: a variant restored from there draws as it did, and no new stream takes them

# evaluation (SPEC "Evaluation")
EVAL_ACTIONS = _register("eval_actions", (4, "deterministic"), "action noise of evaluation")
RANDOM_POLICY = _register(
    "random_policy", (6, 0), "the uniform random policy evaluated beside the run's (its reference)"
)


def eval_seed(seed: int, episode: int) -> int:
    """Seed of evaluation episode ``episode``: disjoint from every training seed."""
    return EVAL_SEED_BASE + seed * 100_003 + episode
