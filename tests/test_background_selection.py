"""The selection's evaluations in a worker process (rl.background_selection) choose as the foreground ones."""

import copy
import time
from types import SimpleNamespace

import numpy as np
import pytest

from rl import EngagementEnv, train
from rl.background_selection import BackgroundSelector
from rl.ddpg import DDPG, DDPGConfig
from rl.selection import PolicySelector, SelectionConfig


def _validation(seeds=(1, 2)):
    return [EngagementEnv(trainee="distribution", safety=False, episode_windows=30, seed=s) for s in seeds]


def _behind_layers(seeds=(3, 4)):  # the engagement criterion's: the default layers, the forecast observation
    return [EngagementEnv(trainee="distribution", episode_windows=20, seed=s, observation="forecast") for s in seeds]


@pytest.mark.parametrize("criterion", ["omega", "engagement"])
def test_the_background_selection_records_and_keeps_what_the_foreground_one_does(criterion):
    """One training, both selectors as its callback: the same evaluations in the same order, the same snapshot
    kept and loaded; the worker evaluated frozen numpy copies of the actor, the foreground the agent itself
    (the paper's criterion without layers, and engagement behind the layers with the forecast observation)."""
    cfg = SelectionConfig(start=2, every=2, steps=8, tail=3, criterion=criterion)
    build = _validation if criterion == "omega" else _behind_layers
    fg, bg = PolicySelector(build(), cfg), BackgroundSelector(build, cfg)

    def both(rec, agent):
        fg(rec, agent)
        bg(rec, agent)

    env = EngagementEnv(trainee="distribution", safety=False, episode_windows=20, seed=0,
                        observation="paper" if criterion == "omega" else "forecast")
    fast = DDPGConfig(hidden=(16,), seed=0, learning_starts=32, batch_size=32, actor_lr=1e-2, critic_lr=1e-2)
    res = train(env, fast, episodes=9, progress=False, callback=both)
    twin = copy.deepcopy(res.agent)
    a, b = fg.finish(res.agent, 9), bg.finish(twin, 9)
    assert bg.finish(twin, 9) is b and len(bg.history) == 5  # finishing again changes nothing
    assert [e.episode for e in fg.history] == [e.episode for e in bg.history] == [2, 4, 6, 8, 9]
    assert [(e.errors, e.violations) for e in fg.history] == [(e.errors, e.violations) for e in bg.history]
    assert len({e.errors for e in fg.history}) > 1  # the policy moved between snapshots: the comparison bites
    assert a.episode == b.episode
    for k, v in res.agent.state_tensors().items():
        assert np.array_equal(v.numpy(), twin.state_tensors()[k].numpy()), k


def test_a_failure_in_the_worker_is_raised_at_the_next_episode_and_by_finish():
    agent = DDPG(3, 1, DDPGConfig(hidden=(8,), seed=0))
    sel = BackgroundSelector(list, SelectionConfig(start=10_000, every=1, steps=2, tail=1))  # no validation trainee
    deadline = time.monotonic() + 120  # the worker's start (a spawned process importing torch) on a loaded machine
    with pytest.raises(RuntimeError, match="at least one validation environment"):
        for ep in range(1, 10_000):  # long before the first evaluation is due
            sel(SimpleNamespace(episode=ep), agent)
            time.sleep(0.05)
            assert time.monotonic() < deadline, "the worker's failure was not raised within 120 s"
    assert ep < 10_000
    sel.close()  # idempotent
    sel = BackgroundSelector(list, SelectionConfig(start=1, every=1, steps=2, tail=1))
    with pytest.raises(RuntimeError, match="at least one validation environment"):
        sel.finish(agent, 1)
    with pytest.raises(ValueError, match="on the CPU"):
        BackgroundSelector(list).consider(SimpleNamespace(device=SimpleNamespace(type="cuda")), 1)


def test_the_generalists_selection_runs_beside_training_only_when_there_is_training_to_run_beside():
    """A training that evaluates snapshots before its last runs them in the worker; one too short for any (only its
    last is evaluated) evaluates here, without starting an interpreter for the one evaluation."""
    from rl.reproduce import _selector

    short = _selector(0, "forecast", "engagement", 10, DDPGConfig())  # the first evaluation is at episode 10: its last
    assert type(short) is PolicySelector and len(short.envs) == 14  # every validation trainee, as the recipe sees it:
    assert all(e.observation_space.shape == (8,) and e.config.safety for e in short.envs)  # forecast, behind layers
    long = _selector(0, "paper", "omega", 40, DDPGConfig())
    try:
        assert isinstance(long, BackgroundSelector) and long.config.start == 13
    finally:
        long.close()
