"""The compiled learning step (rl.fused) equals torch's closed-form and autograd steps to float rounding, gives the
same bits on any number of threads, and follows its networks through copies, pickles and moved storage."""

import copy
import pickle
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rl.batched import BatchedDDPG
from rl.ddpg import DDPG, DDPGConfig
from rl.fused import FusedStep

KERNELS = Path(__file__).resolve().parent.parent / "kernels"


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_the_learning_step_compiles_as_strict_c99(tmp_path):
    flags = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off"]
    out = subprocess.run(["gcc", *flags, "-I", str(KERNELS), "-c", str(KERNELS / "dualtrain_learn.c"), "-o",
                          str(tmp_path / "learn.o")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "learn.o").stat().st_size > 0


def test_a_build_older_than_its_sources_is_refused(tmp_path):
    from rl.fused import ffi, lib
    from rtcore import check_build

    names = ("dualtrain_learn.h", "dualtrain_learn.c", "dualtrain_learn_lanes.inc")
    built = ffi.string(lib.dt_learn_source_hash()).decode()
    copies = [tmp_path / n for n in names]
    for n, c in zip(names, copies):
        c.write_bytes((KERNELS / n).read_bytes())
    check_build(copies, built, "learning step", "kernels/")  # the sources it was built from: accepted
    copies[1].write_bytes(copies[1].read_bytes() + b"\n")
    with pytest.raises(ImportError, match=r"learning step is older than kernels/.*pip install -e \."):
        check_build(copies, built, "learning step", "kernels/")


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


def _close_moments(got: DDPG, want: DDPG) -> int:
    """Adam's first moments are linear in the gradients (the steps themselves are not: Adam divides a constant
    factor out), so they hold the losses' scales (2/B, -1/B) to the reference's."""
    for name in ("actor_opt", "critic_opt"):
        g, w = getattr(got, name).m, getattr(want, name).m
        assert float((g - w).abs().max()) <= 1e-4 * float(w.abs().max()) + 1e-12, name
    return 2


@pytest.mark.parametrize("obs_dim,hidden,batch", [(3, 400, 256), (5, 13, 7), (1, 1, 1), (2, 9, 3), (64, 16, 5)])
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
    compared = _compare(fused, closed, 2e-6, 1e-4) + _compare(fused, auto, 2e-6, 1e-4) + _close_moments(fused, closed)
    assert compared == 2 * 4 * 4 + 2  # four networks of two layers (weight and bias) against each reference, moments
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
    assert _compare(fused, closed, 1e-5, 1e-4) + _close_moments(fused, closed) == 18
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


def test_four_and_eight_lanes_give_the_same_bits():
    """The eight-lane copy (AVX) and the four-lane copy of the passes do the same arithmetic lane by lane."""
    cfg = DDPGConfig(hidden=(45,), batch_size=32, learning_starts=32, target_update_every=2)
    runs = {}
    for lanes in (4, 8):
        agent = DDPG(3, 1, cfg)
        _feed([agent], 3, 80, seed=2)
        nets = {"actor": agent.actor_opt.flat, "critic": agent.critic_opt.flat, **agent._target_flats}
        moments = {"actor_m": agent.actor_opt.m, "actor_v": agent.actor_opt.v, "critic_m": agent.critic_opt.m,
                   "critic_v": agent.critic_opt.v}
        try:
            agent._fused = FusedStep(cfg, 3, {k: t.view(1, -1) for k, t in nets.items()},
                                     {k: t.view(1, -1) for k, t in moments.items()}, lanes=lanes)
        except ValueError as exc:
            assert lanes == 8 and "cannot run eight lanes" in str(exc)
            pytest.skip("this CPU has no AVX: only the four-lane copy runs here")
        assert agent._fused.lanes == lanes
        runs[lanes] = [agent.update() for _ in range(15)], agent.state_tensors()
    assert runs[4][0] == runs[8][0]  # the losses, bit for bit
    for k, v in runs[4][1].items():
        assert torch.equal(v, runs[8][1][k]), k
    assert len(runs[4][1]) == 16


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
    moved.update()
    agent.update()  # the twins' compiled steps are built and have stepped
    built = moved._fused
    for m in (moved.actor, moved.critic, moved.actor_target, moved.critic_target):
        m.share_memory()  # the storage moves under the built step; it must follow it
    for opt in (moved.actor_opt, moved.critic_opt):
        opt.m.share_memory_()
        opt.v.share_memory_()
    agent.update()
    moved.update()
    assert moved._fused is built
    for k, v in agent.state_tensors().items():
        assert torch.equal(v, moved.state_tensors()[k]), k


def test_a_pickled_agent_without_the_fused_step_learns_as_the_original():
    """Its gradient views are attached again (a pickle copies each view on its own)."""
    for cfg in (DDPGConfig(hidden=(16,), batch_size=8, learning_starts=8, fused_step=False),
                DDPGConfig(hidden=(8, 8), batch_size=8, learning_starts=8)):
        agent = DDPG(3, 1, cfg)
        _feed([agent], 3, 30, seed=3)
        agent.update()
        twin = pickle.loads(pickle.dumps(agent))
        for _ in range(4):
            agent.update()
            twin.update()
        for k, v in agent.state_tensors().items():
            assert torch.equal(v, twin.state_tensors()[k]), (cfg.hidden, k)


@pytest.mark.parametrize("kernel", ["fused", "torch"])
def test_a_batched_agent_copies_pickles_and_saves_what_it_learnt(kernel, tmp_path):
    cfg = DDPGConfig(hidden=(8,), batch_size=4, learning_starts=4)
    batched = BatchedDDPG([0, 1], config=cfg, kernel=kernel, threads=1)
    for a in batched.agents:
        _feed([a], 3, 12, seed=5)
    for _ in range(5):
        batched.update()
    member = batched.agents[1]
    trained = {k: v.clone() for k, v in member.state_tensors().items()}
    assert member.learn_steps == 5 and member.actor_opt.t == 5
    for copied in (copy.deepcopy(member), pickle.loads(pickle.dumps(member))):
        for k, v in copied.state_tensors().items():
            assert torch.equal(v, trained[k]), (kernel, k)
        copied.update()  # it learns on alone, from its own weights
        assert not torch.equal(copied.state_tensors()["critic.net.2.bias"], trained["critic.net.2.bias"])
    member.save(tmp_path / "member.safetensors")
    loaded = DDPG.load(tmp_path / "member.safetensors")
    for k, v in loaded.state_tensors().items():
        assert torch.equal(v, trained[k]), (kernel, k)
    assert loaded.learn_steps == 5
    batched.close()


def test_the_batched_fused_step_equals_the_batched_products_on_one_hidden_layer():
    cfg = DDPGConfig(hidden=(20,), batch_size=8, learning_starts=8, target_update_every=2)
    fused, products = (BatchedDDPG([0, 1, 2], config=cfg, kernel=k) for k in ("fused", "torch"))
    assert (fused.kernel, products.kernel) == ("fused", "torch")
    for i in range(3):
        _feed([fused.agents[i], products.agents[i]], 3, 30, seed=20 + i)
    for _ in range(10):
        assert fused.update() and products.update()
    compared = sum(_compare(f, p, 2e-6, 1e-4) for f, p in zip(fused.agents, products.agents))
    assert compared == 3 * 16
    fused.close()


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
    with pytest.raises(ValueError, match="lanes must be 0, 4 or 8"):
        FusedStep(cfg, 3, nets, moments, lanes=2)
    good = [tuple(np.zeros(s, np.float32) for s in ((4, 3), (4, 1), (4, 1), (4, 3), (4, 1)))]
    with pytest.raises(ValueError, match="step count must start at 1"):
        step(good, 0, False)
    step(good, 1, True)
    assert all(torch.isfinite(t).all() for t in nets.values())
