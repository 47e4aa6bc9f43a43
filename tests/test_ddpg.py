import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from rl.checkpoint import tensors_digest
from rl.ddpg import DDPG, CheckpointError, DDPGConfig


class MatchEnv(gym.Env):
    """One-step task with a known optimum: observe s ~ U(0, 1), reward −(a − s)²; a* = s."""

    def __init__(self):
        self.observation_space = spaces.Box(0.0, 1.0, (1,), np.float32)
        self.action_space = spaces.Box(0.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = self.np_random.uniform(0.1, 0.9, 1).astype(np.float32)
        return self.s, {}

    def step(self, a):
        r = -float((a[0] - self.s[0]) ** 2)
        return self.s, r, True, False, {}


def _fit(agent, steps, seed=0):
    env = MatchEnv()
    for i in range(steps):
        s, _ = env.reset(seed=seed + i)
        a = agent.act(s, explore=True)
        s2, r, done, _, _ = env.step(a)
        agent.remember(s, a, r, s2, done)
        agent.update()
    return agent


FAST = DDPGConfig(actor_lr=1e-3, critic_lr=1e-3, batch_size=64, learning_starts=64, ou_sigma=0.15, ou_theta=1.0,
                  hidden=(128,), seed=3, target_update_every=1, tau=0.05)


def test_learns_an_identity_task_in_a_few_hundred_steps():
    agent = _fit(DDPG(1, 1, FAST), 500)
    s = np.linspace(0.15, 0.85, 8)
    a = np.array([agent.act([x])[0] for x in s])
    assert np.max(np.abs(a - s)) < 0.06


def test_actor_output_spans_the_action_interval_through_a_sigmoid():
    agent = DDPG(3, 1)
    with torch.no_grad():
        big = agent.actor.net[-1]
        big.bias.fill_(50.0)
        assert agent.act(np.zeros(3))[0] == pytest.approx(1.0)
        big.bias.fill_(-50.0)
        assert agent.act(np.zeros(3))[0] == pytest.approx(0.0)
    assert DDPGConfig().hidden == (400,) and DDPGConfig().batch_size == 256 and DDPGConfig().tau == 0.001
    assert DDPGConfig().target_update_every == 3 and DDPGConfig().actor_lr == DDPGConfig().critic_lr == 1e-4


def test_runs_are_repeatable_bit_for_bit():
    a = _fit(DDPG(1, 1, FAST), 200)
    b = _fit(DDPG(1, 1, FAST), 200)
    for (ka, va), (kb, vb) in zip(a.state_tensors().items(), b.state_tensors().items()):
        assert ka == kb and torch.equal(va, vb)


def test_target_networks_move_only_every_uf_steps():
    cfg = DDPGConfig(batch_size=8, learning_starts=8, hidden=(16,), target_update_every=3)
    agent = DDPG(1, 1, cfg)
    env = MatchEnv()
    for i in range(8):
        s, _ = env.reset(seed=i)
        agent.remember(s, agent.act(s), -1.0, s, True)
    snap = [p.clone() for p in agent.actor_target.parameters()]
    agent.update()
    agent.update()
    assert all(torch.equal(p, q) for p, q in zip(snap, agent.actor_target.parameters()))
    agent.update()
    assert not all(torch.equal(p, q) for p, q in zip(snap, agent.actor_target.parameters()))


def test_save_load_round_trip(tmp_path):
    agent = _fit(DDPG(1, 1, FAST), 100)
    p = agent.save(tmp_path / "a.safetensors", {"case": "I-1"})
    back = DDPG.load(p)
    assert back.config == agent.config and back.metadata["case"] == "I-1"
    for x in (0.2, 0.5, 0.8):
        assert back.act([x])[0] == agent.act([x])[0]
    with pytest.raises(FileExistsError):
        agent.save(p)


def test_corrupt_and_mismatched_checkpoints_are_refused(tmp_path):
    from safetensors.torch import save_file

    agent = DDPG(3, 1, DDPGConfig(hidden=(8,)))
    good = agent.save(tmp_path / "good.safetensors")
    data = good.read_bytes()
    (tmp_path / "trunc.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="not a readable safetensors"):
        DDPG.load(tmp_path / "trunc.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(CheckpointError):
        DDPG.load(tmp_path / "junk.safetensors")
    save_file({"x": torch.zeros(2)}, str(tmp_path / "other.safetensors"), metadata={"format": "something"})
    with pytest.raises(CheckpointError, match="not a dualtrain DDPG checkpoint"):
        DDPG.load(tmp_path / "other.safetensors")
    tensors = agent.state_tensors()
    meta = {"format": "dualtrain-ddpg", "format_version": "2", "obs_dim": "3", "act_dim": "1",
            "config": DDPGConfig(hidden=(16,)).to_json(), "tensors_sha256": "0" * 64}  # the layout is checked first
    save_file(tensors, str(tmp_path / "shape.safetensors"), metadata=meta)
    with pytest.raises(CheckpointError, match="shape"):
        DDPG.load(tmp_path / "shape.safetensors")
    bad = dict(tensors)
    bad["actor.net.0.weight"] = torch.full_like(bad["actor.net.0.weight"], float("nan"))
    meta["config"] = agent.config.to_json()
    meta["tensors_sha256"] = tensors_digest(bad)  # authentic NaNs: refused for what they are
    save_file(bad, str(tmp_path / "nan.safetensors"), metadata=meta)
    with pytest.raises(CheckpointError, match="non-finite"):
        DDPG.load(tmp_path / "nan.safetensors")
    meta2 = dict(meta, config=json.dumps({**json.loads(meta["config"]), "evil": 1}))
    save_file(tensors, str(tmp_path / "field.safetensors"), metadata=meta2)
    with pytest.raises(CheckpointError, match="unknown fields"):
        DDPG.load(tmp_path / "field.safetensors")


def test_config_validation_and_cuda_request():
    with pytest.raises(ValueError, match="gamma"):
        DDPGConfig(gamma=1.0)
    with pytest.raises(ValueError, match="batch_size"):
        DDPGConfig(batch_size=0)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA"):
            DDPG(3, 1, DDPGConfig(device="cuda"))


def test_bf16_autocast_learns_what_float32_learns_to_bfloat16_rounding():
    """The same seed, data and 25 learning steps under bfloat16 autocast and in float32: the actors agree to
    bfloat16's precision (8 bits of mantissa), and both moved from the untrained actor by far more than that."""
    from dataclasses import replace

    cfg = DDPGConfig(batch_size=16, learning_starts=16, hidden=(16,), actor_lr=3e-3, critic_lr=3e-3, seed=5)
    s = np.linspace(0.1, 0.9, 9)
    before = np.array([DDPG(1, 1, cfg).act([x])[0] for x in s])
    wide, half = _fit(DDPG(1, 1, cfg), 40), _fit(DDPG(1, 1, replace(cfg, bf16=True)), 40)
    assert wide.learn_steps == half.learn_steps == 25  # from the 16th stored transition on
    a32, a16 = (np.array([ag.act([x])[0] for x in s]) for ag in (wide, half))
    assert np.abs(a16 - a32).max() < 0.02 < np.abs(a32 - before).max()


def test_numpy_actor_equals_the_torch_actor():
    from rl.ddpg import NumpyActor

    agent = DDPG(config=DDPGConfig(seed=4))
    pol = agent.numpy_policy()
    assert isinstance(pol, NumpyActor)
    rng = np.random.default_rng(0)
    obs = rng.uniform([0, 0, 0], [1, 1, 2], size=(50, 3)).astype(np.float32)
    with torch.no_grad():  # the torch network itself, not the numpy views agent(obs) would go through
        ref = agent.actor(torch.tensor(obs)).numpy()[:, 0]
    got = np.array([pol(o) for o in obs])
    assert got.shape == (50,) and np.abs(got - ref).max() < 1e-6 and np.ptp(ref) > 1e-3  # 50 distinct values


def test_the_numpy_actor_saturates_without_a_warning():
    """A pre-activation far below 0 (e^−h overflows) gives ω̂ = 0, far above gives 1, and neither prints a
    RuntimeWarning (a user saw one in the middle of a sweep's output)."""
    import warnings

    from rl.ddpg import NumpyActor

    agent = DDPG(config=DDPGConfig(seed=4))
    obs = np.array([0.8, 0.5, 0.9], np.float32)
    got = []
    for bias in (-1e4, 1e4):
        pol = agent.numpy_policy()
        pol.biases[-1][:] = bias
        assert isinstance(pol, NumpyActor)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            got.append(pol(obs))
    assert got == [0.0, 1.0]


def _act_in_worker(agent):
    return agent(np.array([0.8, 0.5, 0.9], np.float32))


def test_an_agent_sent_to_a_process_pool_acts_with_its_own_weights_on_both_sides():
    """torch moves a tensor's storage into shared memory when it is pickled for another process: the agent's numpy
    views of its actor (its CPU fast path) must follow, in the worker and in the parent afterwards."""
    from concurrent.futures import ProcessPoolExecutor

    agents = [DDPG(3, 1, DDPGConfig(seed=s)) for s in range(3)]
    obs = np.array([0.8, 0.5, 0.9], np.float32)
    with torch.no_grad():
        want = [float(a.actor(torch.as_tensor(obs[None]))[0, 0]) for a in agents]
    before = [a.actor.net[0].weight.data_ptr() for a in agents]
    with ProcessPoolExecutor(1) as pool:
        got = list(pool.map(_act_in_worker, agents))
    assert [a.actor.net[0].weight.data_ptr() for a in agents] != before  # the storages moved: the case is run
    assert got == pytest.approx(want, abs=1e-6)
    assert [a(obs) for a in agents] == pytest.approx(want, abs=1e-6)
