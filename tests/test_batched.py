"""Seeds trained in one batched step equal the same seeds trained one by one."""

import threading

import numpy as np
import pytest
import torch

from rl.batched import BatchedDDPG, train_batched
from rl.ddpg import DDPG, DDPGConfig
from rl.env import EngagementEnv

CFG = DDPGConfig(hidden=(32, 16), batch_size=16, learning_starts=16, target_update_every=2)


def _transitions(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return [(rng.uniform(0, 1, 3).astype(np.float32), rng.uniform(0, 1, 1).astype(np.float32), float(rng.normal()),
             rng.uniform(0, 1, 3).astype(np.float32), bool(rng.random() < 0.1)) for _ in range(n)]


def test_a_batched_step_equals_each_seeds_own_update():
    seeds = [0, 1, 2]
    batched = BatchedDDPG(seeds, config=CFG)
    single = [DDPG(3, 1, DDPGConfig(**{**CFG.__dict__, "seed": s})) for s in seeds]
    for i in range(len(seeds)):  # the same networks at the start
        for k, v in single[i].state_tensors().items():
            assert torch.equal(v, batched.agents[i].state_tensors()[k])
    data = [_transitions(60, 100 + s) for s in seeds]
    updates = 0
    for t in range(60):
        for i in range(3):
            batched.agents[i].remember(*data[i][t])
            single[i].remember(*data[i][t])
        done = batched.update()
        for agent in single:
            agent.update()
        updates += done
    assert updates == 60 - 15  # learning starts once each buffer holds a batch
    obs = np.array([0.3, 0.6, 0.9], np.float32)
    for i in range(3):
        got, want = batched.agents[i].state_tensors(), single[i].state_tensors()
        assert set(got) == set(want) and len(got) == 4 * 2 * 3  # four networks of three layers
        for k in want:
            assert torch.allclose(got[k], want[k], atol=1e-5, rtol=1e-4), k
        assert batched.agents[i](obs) == pytest.approx(single[i](obs), abs=1e-5)  # the numpy views follow
    assert not torch.allclose(batched.agents[0].state_tensors()["actor.net.0.weight"],
                              batched.agents[1].state_tensors()["actor.net.0.weight"])


def test_train_batched_runs_every_seed_on_its_own_environment():
    envs = [EngagementEnv(scenario="II-2", safety=False, episode_windows=6) for _ in range(2)]
    seen = []
    batched, times = train_batched(envs, CFG, seeds=[3, 4], episodes=3,
                                   callback=lambda ep, b: seen.append((ep, b.learn_steps)))
    assert [e for e, _ in seen] == [1, 2, 3] and seen[-1][1] == 18 - 15
    assert len(batched.agents[0].buffer) == len(batched.agents[1].buffer) == 18
    assert times["env_seconds"] > 0 and times["learn_seconds"] > 0
    with pytest.raises(ValueError, match="one environment per seed"):
        train_batched(envs, CFG, seeds=[1], episodes=1)


class _Counting(BatchedDDPG):
    """A BatchedDDPG that counts the seeds' updates started beside the environments' steps."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.overlapped = 0

    def learn_seed(self, i: int) -> None:
        self.overlapped += 1
        super().learn_seed(i)


class _BusyWorker(_Counting):
    """Holds the fused step's worker busy through each overlapped step, so that the stepping thread takes every
    queued update back at the step's end (end_step)."""

    def begin_step(self) -> bool:
        began = super().begin_step()
        if began:
            self._release = threading.Event()
            self._blocker = self._fused._pool.submit(self._release.wait, 10.0)
        return began

    def end_step(self, stepped: bool = True) -> bool:
        try:
            return super().end_step(stepped)
        finally:
            if getattr(self, "_release", None) is not None:
                self._release.set()
                self._blocker.result()
                self._release = None


def test_overlapped_steps_learn_the_same_weights_as_the_batched_update():
    """Each seed's update started as soon as it stepped, on the fused step's worker thread, gives the weights of
    the batched update after the step, to the bit; a seed whose episode ended (5 windows of 8) learns on."""
    from rl.training import algorithm1

    cfg = DDPGConfig(hidden=(32,), batch_size=16, learning_starts=16, target_update_every=2)
    results = []
    for overlap in (False, True):
        envs = [EngagementEnv(scenario="II-2", safety=False, episode_windows=n) for n in (8, 5, 8)]
        b = _Counting([3, 4, 5], config=cfg, threads=2)
        assert b.kernel == "fused" and b._fused.has_worker
        try:
            algorithm1(envs, b.agents, b.update, episodes=5, steps=None, seeds=b.seeds,
                       overlap=b if overlap else None)
        finally:
            b.close()
        results.append(b)
    plain, overlapped = results
    assert plain.overlapped == 0
    # seed 4 stores 5 transitions an episode, so every buffer holds a batch (16) from episode 4's first step on:
    # the 8 steps of episodes 4 and 5 learn; the 7 after it and episode 5's 8 are sure to before they run, and
    # overlap (episode 4's steps 6-8 with seed 4's episode over: its update starts at the step's end)
    assert overlapped.overlapped == 3 * (7 + 8)
    assert plain.learn_steps == overlapped.learn_steps == 8 + 8 and plain.t == overlapped.t
    compared = 0
    for p, o in zip(plain.agents, overlapped.agents):
        got, want = o.state_tensors(), p.state_tensors()
        assert set(got) == set(want)
        for k in want:
            assert torch.equal(got[k], want[k]), k
            compared += 1
        assert o.learn_steps == p.learn_steps and o.actor_opt.t == p.actor_opt.t
    assert compared == 3 * 4 * 2 * 2  # three seeds, four networks of two layers, weights and biases
    assert not torch.equal(plain.agents[0].actor.net[0].weight, overlapped.agents[1].actor.net[0].weight)


def test_updates_the_worker_has_not_started_are_run_by_the_stepping_thread_with_the_same_weights():
    """At a step's end the stepping thread runs the queued updates itself, from the last seed back: with the worker
    held busy it runs all of them, and the weights are the batched update's to the bit."""
    from rl.training import algorithm1

    cfg = DDPGConfig(hidden=(32,), batch_size=16, learning_starts=16, target_update_every=2)
    results = []
    for kind in (_Counting, _BusyWorker):
        envs = [EngagementEnv(scenario="II-2", safety=False, episode_windows=8) for _ in range(3)]
        b = kind([3, 4, 5], config=cfg, threads=2)
        try:
            algorithm1(envs, b.agents, b.update, episodes=4, steps=None, seeds=b.seeds,
                       overlap=b if kind is _BusyWorker else None)
        finally:
            b.close()
        results.append(b)
    plain, busy = results
    assert busy.overlapped > 0 and busy.taken_back == busy.overlapped  # every update ran on the stepping thread
    assert plain.learn_steps == busy.learn_steps > 0
    compared = 0
    for p, o in zip(plain.agents, busy.agents):
        got, want = o.state_tensors(), p.state_tensors()
        for k in want:
            assert torch.equal(got[k], want[k]), k
            compared += 1
    assert compared == 3 * 4 * 2 * 2
