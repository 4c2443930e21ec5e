"""An SB3 learner's stage 1 keeps exact checkpoints as it goes: a run interrupted mid-round
resumes to the very stage 1 of an uninterrupted one, and the bar counts the round's steps."""

import dataclasses

import numpy as np
import pytest

from gaac.dataset import Transitions
from gaac.pipeline import run
from gaac.stage1 import sink
from gaac.stage1.sb3_collect import collect_sb3

EVERY = 50  # env steps between checkpoints (the runs here take 60-step episodes)


class Interrupted(Exception):
    """What a Ctrl-C or a killed worker is to the round: it stops between two steps."""


def _collect(spec, cfg, scaler, folder=None, stop_at=None, ticks=None):
    def report(done):
        if ticks is not None:
            ticks.append(done)
        if stop_at is not None and done >= stop_at:
            raise Interrupted

    return collect_sb3(spec, cfg, scaler, 7, report, checkpoints=folder, checkpoint_every=EVERY)


def _same_stage1(a, b):
    for field in Transitions.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(a.stage1.data, field), getattr(b.stage1.data, field))
    assert a.stage1.env_steps == b.stage1.env_steps
    for k, v in a.stage1.actor_state.items():
        np.testing.assert_array_equal(v, b.stage1.actor_state[k])
    pa, pb = a.final_actor.model.policy.state_dict(), b.final_actor.model.policy.state_dict()
    for k, v in pa.items():
        assert (v == pb[k]).all(), k


@pytest.mark.parametrize(
    "collector,mode", [("sac", "steps"), ("crossq", "steps"), ("sac", "episodes")]
)
def test_a_round_interrupted_mid_episode_resumes_bit_for_bit(
    smoke, mcc_spec, mcc_scaler, tmp_path, monkeypatch, collector, mode
):
    monkeypatch.setattr(sink, "TICK_STEPS", 10)
    by_steps = mode == "steps"
    cfg = dataclasses.replace(
        smoke.collect,
        collector=collector,
        collector_hp="default-256" if collector == "crossq" else "default",
        rounds=2,
        episodes_per_round=3,
        steps=170 if by_steps else None,
    )
    reference = _collect(mcc_spec, cfg, mcc_scaler)
    # round 1, after its checkpoints at 50 and 100 steps, inside its 2nd 60-step episode
    stop = 170 + 110 if by_steps else 3 + 2
    ticks = []
    with pytest.raises(Interrupted):
        _collect(mcc_spec, cfg, mcc_scaler, tmp_path, stop_at=stop, ticks=ticks)
    assert ticks[-1] < (340 if by_steps else 6)  # stopped inside round 1
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "round0.safetensors",
        "round1.safetensors",
    ]
    resumed = _collect(mcc_spec, cfg, mcc_scaler, tmp_path, ticks=ticks)
    _same_stage1(reference, resumed)
    total = 2 * 170 if by_steps else 6
    assert ticks[-1] == total and all(0 <= t <= total for t in ticks)
    if by_steps:  # the bar moves within a round, not only at its end
        assert any(0 < t < 170 for t in ticks)


def test_a_checkpoint_of_other_settings_is_moved_aside_not_used(
    smoke, mcc_spec, mcc_scaler, tmp_path, monkeypatch
):
    cfg = dataclasses.replace(smoke.collect, collector="sac", rounds=1, steps=120)
    monkeypatch.setattr(sink, "TICK_STEPS", 10)
    with pytest.raises(Interrupted):
        _collect(mcc_spec, cfg, mcc_scaler, tmp_path, stop_at=70)
    other = dataclasses.replace(cfg, gamma=0.9)  # not read by SAC's round, yet a setting
    with pytest.warns(UserWarning, match="stale"):
        resumed = _collect(mcc_spec, other, mcc_scaler, tmp_path)
    _same_stage1(_collect(mcc_spec, other, mcc_scaler), resumed)


def test_a_run_folder_drops_its_checkpoints_once_stage1_is_saved(smoke, tmp_path):
    collect = dataclasses.replace(
        smoke.collect, collector="sac", rounds=1, steps=150, scaler_steps=0
    )
    result = run(dataclasses.replace(smoke, collect=collect), tmp_path / "run", progress=False)
    assert not (tmp_path / "run" / "checkpoints").exists()
    assert result.timings["stage1"] > 0


def test_a_checkpoint_whose_steps_do_not_add_up_is_named_not_used(
    smoke, mcc_spec, mcc_scaler, tmp_path, monkeypatch
):
    from gaac.errors import ArtifactError
    from gaac.stage1 import sb3_state

    monkeypatch.setattr(sink, "TICK_STEPS", 10)
    cfg = dataclasses.replace(smoke.collect, collector="sac", rounds=1, steps=120)
    with pytest.raises(Interrupted):
        _collect(mcc_spec, cfg, mcc_scaler, tmp_path, stop_at=70)
    path = tmp_path / "round0.safetensors"
    st = sb3_state.load(path)
    st.meta["extra"]["sink_steps"] += 1  # one step more than its recorded rows
    sb3_state.save(path, st)
    with pytest.raises(ArtifactError, match="holds 50 recorded steps of its 51"):
        _collect(mcc_spec, cfg, mcc_scaler, tmp_path)
