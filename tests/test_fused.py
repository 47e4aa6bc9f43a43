"""The compiled learning step (rl.fused) equals torch's closed-form and autograd steps to float rounding, gives the
same bits on any number of threads, and follows its networks through copies, pickles and moved storage."""

import copy
import pickle

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rl.batched import BatchedDDPG
from rl.ddpg import DDPG, DDPGConfig
from rl.fused import FusedStep


def _feed(agents, obs_dim: int, n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(n):
        t = (rng.uniform(-1, 1, obs_dim).astype(np.float32), rng.uniform(0, 1, 1).astype(np.float32),
             float(rng.normal()), rng.uniform(-1, 1, obs_dim).astype(np.float32), bool(rng.random() < 0.1))
        for a in agents:
            a.remember(*t)


def _compare(got: DDPG, want: DDPG, atol: float, rtol: float) -> int:
    g, w = got.state_tensors(), want.state_tensors()
    assert set(g) == set(w)
    for k in w:
        assert torch.allclose(g[k], w[k], atol=atol, rtol=rtol), (k, float((g[k] - w[k]).abs().max()))
    return len(w)


@pytest.mark.parametrize("obs_dim,hidden,batch", [(3, 400, 256), (5, 13, 7), (1, 1, 1), (2, 9, 3)])
def test_the_fused_step_equals_torchs_closed_form_and_autograd_steps(obs_dim, hidden, batch):
    base = {"hidden": (hidden,), "batch_size": batch, "learning_starts": batch, "target_update_every": 2, "seed": 4}
    fused = DDPG(obs_dim, 1, DDPGConfig(**base))
    closed = DDPG(obs_dim, 1, DDPGConfig(**base, fused_step=False))
    auto = DDPG(obs_dim, 1, DDPGConfig(**base, manual_backward=False))
    assert fused._fusable and not closed._fusable and not auto._fusable
    _feed([fused, closed, auto], obs_dim, batch + 12, seed=obs_dim)
    losses = [[a.update() for _ in range(12)] for a in (fused, closed, auto)]
    assert all(x is not None for run in losses for x in run) and fused.learn_steps == 12
    for lf, lc in zip(losses[0], losses[1]):
        assert lf["critic_loss"] == pytest.approx(lc["critic_loss"], rel=1e-4, abs=1e-7)
        assert lf["actor_loss"] == pytest.approx(lc["actor_loss"], rel=1e-4, abs=1e-7)
    compared = _compare(fused, closed, 2e-6, 1e-4) + _compare(fused, auto, 2e-6, 1e-4)
    assert compared == 2 * 4 * 4  # four networks of two layers (weight and bias), against each reference
    # the step did move every network (a kernel that wrote nothing would pass the comparisons above only if torch's
    # step did not move them either); with a single hidden unit, dead from the start, the actor gets no gradient
    fresh, now = DDPG(obs_dim, 1, DDPGConfig(**base)).state_tensors(), fused.state_tensors()
    for net in ("actor", "critic", "actor_target", "critic_target") if hidden > 1 else ("critic", "critic_target"):
        assert not torch.equal(fresh[f"{net}.net.2.bias"], now[f"{net}.net.2.bias"]), net
        assert hidden == 1 or not torch.equal(fresh[f"{net}.net.0.weight"], now[f"{net}.net.0.weight"]), net


@settings(max_examples=25, deadline=None)
@given(obs_dim=st.integers(1, 6), hidden=st.integers(1, 19), batch=st.integers(1, 8),
       gamma=st.floats(0.0, 0.99), tau=st.floats(1e-3, 1.0), lr=st.floats(1e-4, 1e-2), uf=st.integers(1, 3))
def test_the_fused_step_equals_torchs_for_any_small_network(obs_dim, hidden, batch, gamma, tau, lr, uf):
    base = {"hidden": (hidden,), "batch_size": batch, "learning_starts": batch, "target_update_every": uf,
            "gamma": gamma, "tau": tau, "actor_lr": lr, "critic_lr": lr}
    fused, closed = DDPG(obs_dim, 1, DDPGConfig(**base)), DDPG(obs_dim, 1, DDPGConfig(**base, fused_step=False))
    _feed([fused, closed], obs_dim, batch + 3, seed=hidden)
    for _ in range(3):
        fused.update()
        closed.update()
    assert _compare(fused, closed, 1e-5, 1e-4) == 16
    for k, v in fused.state_tensors().items():
        assert torch.isfinite(v).all(), k


def test_seeds_get_the_same_bits_on_one_thread_on_two_and_alone():
    cfg = DDPGConfig(hidden=(24,), batch_size=16, learning_starts=16)
    one = BatchedDDPG(range(5), config=cfg, threads=1)
    two = BatchedDDPG(range(5), config=cfg, threads=2)
    alone = [DDPG(3, 1, DDPGConfig(**{**cfg.__dict__, "seed": s})) for s in range(5)]
    assert one.kernel == two.kernel == "fused" and all(a._fusable for a in alone)
    for i in range(5):
        _feed([one.agents[i], two.agents[i], alone[i]], 3, 40, seed=10 + i)
    for _ in range(20):
        assert one.update() and two.update()
        for a in alone:
            a.update()
    for i in range(5):
        a, b, c = one.agents[i].state_tensors(), two.agents[i].state_tensors(), alone[i].state_tensors()
        for k in a:
            assert torch.equal(a[k], b[k]) and torch.equal(a[k], c[k]), (i, k)
    assert not torch.equal(one.agents[0].state_tensors()["actor.net.0.weight"],
                           one.agents[1].state_tensors()["actor.net.0.weight"])
    one.close()
    two.close()
    two.close()  # idempotent


def test_copies_pickles_and_moved_storage_learn_on_their_own_weights():
    cfg = DDPGConfig(hidden=(16,), batch_size=8, learning_starts=8, target_update_every=1)
    agent = DDPG(3, 1, cfg)
    _feed([agent], 3, 30, seed=1)
    agent.update()  # the compiled step is built
    before = {k: v.clone() for k, v in agent.state_tensors().items()}
    twin = copy.deepcopy(agent)
    unpickled = pickle.loads(pickle.dumps(agent))
    twin.update()
    unpickled.update()
    for k, v in agent.state_tensors().items():  # the original did not move
        assert torch.equal(v, before[k]), k
    for k, v in twin.state_tensors().items():  # the copies did, the same way (their buffers' generators are equal)
        assert not torch.equal(v, before[k]) and torch.equal(v, unpickled.state_tensors()[k]), k
    moved = copy.deepcopy(agent)
    for m in (moved.actor, moved.critic, moved.actor_target, moved.critic_target):
        m.share_memory()  # the storage moves; the step must follow it
    agent.update()
    moved.update()
    for k, v in agent.state_tensors().items():
        assert torch.equal(v, moved.state_tensors()[k]), k


def test_the_fused_step_refuses_what_it_cannot_take():
    with pytest.raises(ValueError, match="one hidden layer"):
        BatchedDDPG([0, 1], config=DDPGConfig(hidden=(8, 8)), kernel="fused")
    with pytest.raises(ValueError, match="kernel must be"):
        BatchedDDPG([0], kernel="numpy")
    assert BatchedDDPG([0], config=DDPGConfig(hidden=(8, 8))).kernel == "torch"
    cfg = DDPGConfig(hidden=(8,), batch_size=4)
    nets = {k: torch.zeros(1, 8 * 3 + 17 if k.startswith("actor") else 8 * 4 + 17)
            for k in ("actor", "critic", "actor_target", "critic_target")}
    moments = {k: torch.zeros(1, 41 if k.startswith("actor") else 49)
               for k in ("actor_m", "actor_v", "critic_m", "critic_v")}
    step = FusedStep(cfg, 3, nets, moments)
    with pytest.raises(ValueError, match="one minibatch per seed"):
        step([], 1, False)
    bad = [(np.zeros((4, 2), np.float32),) + tuple(np.zeros((4, 1), np.float32) for _ in range(2))
           + (np.zeros((4, 3), np.float32), np.zeros((4, 1), np.float32))]
    with pytest.raises(ValueError, match=r"s, s' \(4, 3\)"):
        step(bad, 1, False)
    with pytest.raises(ValueError, match="must be \\(1, 41\\)"):
        FusedStep(cfg, 3, {**nets, "actor": torch.zeros(1, 40)}, moments)
    with pytest.raises(ValueError, match="obs_dim must be in"):
        FusedStep(cfg, 0, nets, moments)
    good = [tuple(np.zeros(s, np.float32) for s in ((4, 3), (4, 1), (4, 1), (4, 3), (4, 1)))]
    with pytest.raises(ValueError, match="step count must start at 1"):
        step(good, 0, False)
    step(good, 1, True)
    assert all(torch.isfinite(t).all() for t in nets.values())
