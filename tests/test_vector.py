"""Episodes split over worker processes (gaac.vector): the same bits as one process, whatever
the split; a fault in a worker is raised here as the env's own; no worker outlives its batch;
the split follows this process's share of the cores and the cost of a step."""

from __future__ import annotations

import multiprocessing
import os

import gymnasium as gym
import numpy as np
import pytest
import torch

from gaac import cores, streams, vector
from gaac.envs import check_env_id as env_spec
from gaac.errors import EnvironmentFault
from gaac.evaluate import evaluate
from gaac.vector import EnvBatch


class _Pump:
    """MountainCar's energy pump with action noise: episodes end at different steps."""

    def act(self, states, deterministic, generator=None):
        a = torch.where(states[:, 1:2] >= 0, 1.0, -1.0)
        return a if deterministic else a + 0.3 * torch.randn(a.shape, generator=generator)


class _Wave:
    """A fixed open-loop-ish feedback for any action size."""

    def __init__(self, S: int, A: int) -> None:
        self.w = torch.linspace(-1.0, 1.0, S * A).reshape(S, A)

    def act(self, states, deterministic, generator=None):
        return torch.tanh(states @ self.w)


def _split(monkeypatch, workers: int) -> None:
    monkeypatch.setattr(vector, "workers_for", lambda spec, k: workers)


def _same(a, b) -> None:
    assert a.returns.tolist() == b.returns.tolist() and a.lengths.tolist() == b.lengths.tolist()
    assert a.successes.tolist() == b.successes.tolist()
    for x, y in zip(a.trajectories, b.trajectories, strict=True):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(a.positions or [], b.positions or [], strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("workers", [2, 3])
def test_episodes_split_over_workers_give_one_processs_bits(monkeypatch, workers):
    spec = env_spec("MountainCarContinuous-v0", 200)
    _split(monkeypatch, 1)
    alone = evaluate(_Pump(), spec, 7, seed=3, deterministic=False, record=True)
    _split(monkeypatch, workers)
    split = evaluate(_Pump(), spec, 7, seed=3, deterministic=False, record=True)
    assert len(set(alone.lengths.tolist())) > 1  # some episodes end early: rows drop out
    _same(alone, split)
    assert multiprocessing.active_children() == []  # every worker joined


def test_a_mujoco_batch_split_over_workers_records_the_same_positions(monkeypatch):
    pytest.importorskip("mujoco")
    spec = env_spec("Swimmer-v5", 15)
    policy = _Wave(spec.obs_dim, spec.act_dim)
    _split(monkeypatch, 1)
    alone = evaluate(policy, spec, 5, seed=0, deterministic=True, record=True)
    _split(monkeypatch, 2)
    split = evaluate(policy, spec, 5, seed=0, deterministic=True, record=True)
    assert alone.positions is not None
    _same(alone, split)


def test_the_reset_states_are_each_seeds_own():
    spec = env_spec("MountainCarContinuous-v0", 20)
    seeds = [streams.eval_seed(0, i) for i in range(5)]
    with EnvBatch(spec, seeds, workers=2) as batch:
        for i, s in enumerate(seeds):
            np.testing.assert_array_equal(batch.obs[i], spec.make().reset(seed=s)[0])


class _DiesOrFaults(gym.Env):
    """Steps quietly in the first process that made it; in any other (a worker) it raises at
    step 2, or ends the process there where ``die``; where ``interrupt``, the first process's
    own step 2 is a Ctrl-C."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)
    home = os.getpid()

    def __init__(self, die: bool = False, interrupt: bool = False):
        self.die, self.interrupt, self.t = die, interrupt, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        if self.t == 2 and self.interrupt and os.getpid() == self.home:
            raise KeyboardInterrupt
        if self.t == 2 and os.getpid() != self.home and not self.interrupt:
            if self.die:
                os._exit(7)
            raise ValueError("joint 7 out of range")
        return np.zeros(2, np.float32), 0.0, False, False, {}


gym.register("GaacVector/Faults-v0", entry_point=_DiesOrFaults, max_episode_steps=5)
gym.register("GaacVector/Dies-v0", entry_point=_DiesOrFaults, kwargs={"die": True})
gym.register("GaacVector/CtrlC-v0", entry_point=_DiesOrFaults, kwargs={"interrupt": True})


@pytest.mark.parametrize(
    "env_id,workers,raised,said",
    [
        ("GaacVector/Faults-v0", 2, EnvironmentFault, r"GaacVector/Faults-v0.*joint 7.*at step 2"),
        ("GaacVector/Dies-v0", 2, EnvironmentFault, r"worker process ended \(exit code 7\)"),
        ("GaacVector/CtrlC-v0", 3, KeyboardInterrupt, ""),
    ],
    ids=["a worker's fault is the env's own", "a dead worker is a fault, not a hang", "ctrl-c"],
)
def test_a_batch_that_stops_midway_says_why_and_ends_every_worker(
    monkeypatch, env_id, workers, raised, said
):
    spec = env_spec(env_id, 5)
    _split(monkeypatch, workers)
    with pytest.raises(raised, match=said):
        evaluate(_Wave(2, 1), spec, 2 * workers, seed=0, deterministic=True)
    assert multiprocessing.active_children() == []


def test_the_split_follows_the_share_of_cores_and_the_cost_of_a_step(monkeypatch):
    spec = env_spec("MountainCarContinuous-v0")
    monkeypatch.setattr(cores, "share", lambda: 2)
    monkeypatch.setattr(vector, "step_seconds", lambda s: 1e-4)  # 100 episodes: 10 ms a step
    assert vector.workers_for(spec, 100) == 2
    assert vector.workers_for(spec, 10) == 1  # 1 ms a step: not worth a worker
    monkeypatch.setattr(vector, "step_seconds", lambda s: 1e-6)  # a cheap env stays here
    assert vector.workers_for(spec, 100) == 1
    monkeypatch.setattr(cores, "share", lambda: 1)  # beside another run: one core, no worker
    monkeypatch.setattr(vector, "step_seconds", lambda s: 1e-3)
    assert vector.workers_for(spec, 100) == 1


def _workers_in_a_daemon(queue) -> None:
    queue.put(vector.workers_for(env_spec("MountainCarContinuous-v0"), 100))


def test_a_daemon_process_steps_its_batch_itself(monkeypatch):
    """A daemonic process (a multiprocessing.Pool worker) may not start children."""
    monkeypatch.setattr(cores, "share", lambda: 2)
    monkeypatch.setattr(vector, "step_seconds", lambda s: 1e-3)
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_workers_in_a_daemon, args=(queue,), daemon=True)
    child.start()
    assert queue.get(timeout=30) == 1
    child.join()
    assert vector.workers_for(env_spec("MountainCarContinuous-v0"), 100) == 2  # here: two
