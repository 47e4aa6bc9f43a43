"""Seeds trained in one batched step equal the same seeds trained one by one."""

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
