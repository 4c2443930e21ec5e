"""Named random streams: each stage draws from its own, and no two can ever coincide."""

import pytest

from gaac import streams


def test_the_streams_of_a_run():
    """The list a reader checks: every random stream of a run, by name and key template."""
    assert {n: s.keys for n, s in streams.REGISTRY.items()} == {
        "scaler_actions": (11,),
        "scaler_reset": (12,),
        "scaler_space": (13,),
        "ac_actor": (1, "round", 0),
        "ac_critic": (1, "round", 1),
        "ac_noise": (1, "round", 2),
        "episode_reset": (1, "round", 3, "episode"),
        "sb3_model": (1, "round", 4),
        "td0_value": (1, "round", 5),
        "ars_learner": (1, "round", 4, "learner"),
        "ars_check": (1, "round", 6, "check"),
        "ars_race_check": (1, "round", 7, "learner"),
        "pfm_folds": (2, 0),
        "pfm_init": (2, 1, "member"),
        "pfm_order": (2, 2),
        "ga_subset": (2, 10),
        "ga_search": (2, 11),
        "policy_init": (3, 0),
        "policy_order": (3, 1),
        "model_split": (5, 0),
        "model_init": (5, 1, "member"),
        "model_boot": (5, 2),
        "model_order": (5, 3),
        "search_starts": (5, 4),
        "search_noise": (5, 5),
        "search_ga": (5, 6),
        "eval_actions": (4, "deterministic"),
        "random_policy": (6, 0),
        "real_check": (5, 7, "episode"),
        "real_check_actions": (5, 8),
        "search_balance": (5, 14),
        "value_init": (5, 17),
        "value_order": (5, 18),
        "search_data_starts": (5, 19),
    }


def test_a_stream_that_could_collide_is_refused():
    with pytest.raises(ValueError, match="can collide with 'ac_noise'"):
        streams._register("mine", (1, 7, 2), "round 7's noise, by another name")
    with pytest.raises(ValueError, match="can collide"):
        streams._register("mine", (2, "k"), "a slot where pfm_folds has 0")
    assert "mine" not in streams.REGISTRY


def test_distinct_streams_give_distinct_seeds():
    seeds = {s.seed(0, **dict.fromkeys(s.slots, 0)) for s in streams.REGISTRY.values()}
    assert len(seeds) == len(streams.REGISTRY)


def test_slots_must_be_named():
    with pytest.raises(TypeError, match="takes slots"):
        streams.AC_NOISE.seed(0)
