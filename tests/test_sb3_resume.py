"""Issue 4: an off-policy baseline run (SAC, TD3, CrossQ, TQC) killed mid-way and resumed equals one uninterrupted run.

The paper protocol's SAC/TD3 runs are ~100k steps (half an hour each here) and the table is
filled over several sittings; these tests protect the promise that a resumed run is not
merely "a run" but the very same run: weights, replay buffer, episode returns, step counts.
"""

import numpy as np
import pytest
import torch

from gaac.envs import check_env_id
from gaac.experiments.baselines import train
from gaac.stage1 import sb3_resume

STEPS, EVERY = 260, 80  # saves at 80, 160, 240; killed after the save at 160


class _Killed(Exception):
    pass


def _interrupted(monkeypatch, path, kill_after):
    real, count = sb3_resume.save, {"n": 0}

    def save_then_die(p, st):
        real(p, st)
        count["n"] += 1
        if count["n"] == kill_after:
            raise _Killed

    monkeypatch.setattr(sb3_resume, "save", save_then_die)
    return count


def _same_run(a, b, steps=STEPS):
    (ma, _, la, _), (mb, _, lb, _) = a, b
    assert ma.num_timesteps == mb.num_timesteps >= steps  # zoo SAC collects in chunks of 32
    assert la.returns == lb.returns and la.lengths == lb.lengths
    sa, sb = ma.policy.state_dict(), mb.policy.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    ra, rb = ma.replay_buffer, mb.replay_buffer
    assert ra.pos == rb.pos
    np.testing.assert_array_equal(ra.observations[: ra.pos], rb.observations[: rb.pos])
    np.testing.assert_array_equal(ra.actions[: ra.pos], rb.actions[: rb.pos])
    assert ma._n_updates == mb._n_updates


@pytest.mark.parametrize(
    "env_id,algo,hp",
    [
        ("MountainCarContinuous-v0", "sac", "default"),  # Gaussian policy, entropy coefficient
        ("MountainCarContinuous-v0", "sac", "zoo"),  # gSDE, train_freq 32, 32 gradient steps
        ("MountainCarContinuous-v0", "td3", "zoo"),  # Ornstein-Uhlenbeck noise, policy delay
        ("Swimmer-v5", "td3", "default"),  # MuJoCo physics state, killed mid-episode
        ("MountainCarContinuous-v0", "crossq", "default-256"),  # batch renorm's statistics
        ("MountainCarContinuous-v0", "tqc", "default"),  # quantile critics, dropped atoms
    ],
)
def test_killed_and_resumed_run_is_the_uninterrupted_run(tmp_path, monkeypatch, env_id, algo, hp):
    spec = check_env_id(env_id, 100)  # episodes end at 100 and 200: one after the resume
    whole = train(spec, algo, hp, 3, STEPS)
    ck = tmp_path / "ck.safetensors"
    count = _interrupted(monkeypatch, ck, kill_after=2)
    with pytest.raises(_Killed):
        train(spec, algo, hp, 3, STEPS, checkpoint=ck, checkpoint_every=EVERY)
    assert ck.is_file() and count["n"] == 2
    resumed = train(spec, algo, hp, 3, STEPS, checkpoint=ck, checkpoint_every=EVERY)
    _same_run(whole, resumed)
    assert not ck.exists()  # removed once the run is complete
    assert resumed[3] > 0


def test_checkpoint_of_other_arguments_is_moved_aside_not_used(tmp_path, monkeypatch):
    spec = check_env_id("MountainCarContinuous-v0", 100)
    ck = tmp_path / "ck.safetensors"
    _interrupted(monkeypatch, ck, kill_after=1)
    with pytest.raises(_Killed):
        train(spec, "td3", "zoo", 3, STEPS, checkpoint=ck, checkpoint_every=EVERY)
    monkeypatch.undo()
    with pytest.warns(UserWarning, match="stale"):
        other_seed = train(spec, "td3", "zoo", 4, STEPS, checkpoint=ck, checkpoint_every=EVERY)
    assert (tmp_path / "ck.stale.safetensors").is_file()  # kept, not deleted
    _same_run(train(spec, "td3", "zoo", 4, STEPS), other_seed)


def test_corrupt_checkpoint_is_named_and_the_run_starts_over(tmp_path):
    spec = check_env_id("MountainCarContinuous-v0", 100)
    ck = tmp_path / "ck.safetensors"
    ck.write_bytes(b"\x00" * 64)
    with pytest.warns(UserWarning, match="unreadable"):
        model, _, _, _ = train(spec, "td3", "zoo", 0, 120, checkpoint=ck, checkpoint_every=50)
    assert model.num_timesteps == 120
    assert (tmp_path / "ck.unreadable.safetensors").read_bytes() == b"\x00" * 64


@pytest.mark.parametrize(
    "algo,hp",
    [
        ("sac", "zoo"),  # collects in chunks of 32: the budget run ends on a chunk boundary
        ("td3", "zoo"),  # Ornstein-Uhlenbeck noise carried across the hand-off
    ],
)
def test_longer_run_continuing_a_shorter_one_is_the_longer_run(tmp_path, monkeypatch, algo, hp):
    """The paper protocol's run starts from the budget protocol's end: the same run as from 0."""
    spec = check_env_id("MountainCarContinuous-v0", 100)
    real, adopted = sb3_resume.adopt, []
    monkeypatch.setattr(sb3_resume, "adopt", lambda *a: adopted.append(real(*a)) or adopted[-1])
    whole = train(spec, algo, hp, 3, 400, stop_after_episodes=4)
    handoff = tmp_path / "handoff.safetensors"
    short = train(spec, algo, hp, 3, 150, checkpoint=tmp_path / "b.safetensors", handoff=handoff)
    _same_run(train(spec, algo, hp, 3, 150), short, steps=150)  # saving it changes nothing
    assert handoff.is_file()
    from gaac.stage1 import sb3_state

    handed = float(sb3_state.load(handoff).meta["extra"]["seconds"])  # at the hand-off
    longer = train(
        spec, algo, hp, 3, 400, 4, checkpoint=tmp_path / "p.safetensors", warm_start=handoff
    )
    assert adopted == [True]  # it did continue, not start over
    _same_run(whole, longer)
    # its seconds include the shorter run's up to the hand-off (not the shorter run's total,
    # which also counts the steps after it: which is larger depends on the machine's load)
    assert 0 < handed < longer[3]


def test_hand_off_that_does_not_fit_is_ignored(tmp_path, monkeypatch):
    """Another seed's state, or one past where the longer run would stop, is not continued."""
    spec = check_env_id("MountainCarContinuous-v0", 100)
    handoff = tmp_path / "handoff.safetensors"
    train(spec, "td3", "zoo", 3, 210, checkpoint=tmp_path / "b.safetensors", handoff=handoff)
    kw = {"checkpoint": tmp_path / "p.safetensors", "warm_start": handoff}
    # 210 steps hold 2 whole episodes: a run stopping after 2 would have ended inside them
    real, adopted = sb3_resume.adopt, []
    monkeypatch.setattr(sb3_resume, "adopt", lambda *a: adopted.append(real(*a)) or adopted[-1])
    stop2 = train(spec, "td3", "zoo", 3, 400, 2, **kw)
    _same_run(train(spec, "td3", "zoo", 3, 400, 2), stop2, steps=200)
    _same_run(train(spec, "td3", "zoo", 4, 400, 4), train(spec, "td3", "zoo", 4, 400, 4, **kw))
    assert adopted == [False, False] and handoff.is_file()  # not continued, not consumed
