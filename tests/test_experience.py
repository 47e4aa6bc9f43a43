"""rl.experience: the replay buffer's ring and sampling, and the OU process's statistics (analytical)."""

import numpy as np
import pytest

from rl.experience import OUNoise, ReplayBuffer


def test_the_ring_buffer_keeps_the_newest_capacity_transitions_in_their_slots():
    buf = ReplayBuffer(capacity=5, obs_dim=2, act_dim=1, rng=np.random.default_rng(0))
    for k in range(8):
        buf.add([k, -k], [k / 10], float(k), [k + 1, -k - 1], k % 2 == 1)
    assert len(buf) == 5 and buf.i == 3
    assert sorted(buf.r[:, 0].tolist()) == [3.0, 4.0, 5.0, 6.0, 7.0]  # 0, 1, 2 overwritten by 5, 6, 7
    k = int(np.flatnonzero(buf.r[:, 0] == 6.0)[0])
    assert buf.s[k].tolist() == [6, -6] and buf.s2[k].tolist() == [7, -7] and buf.d[k, 0] == 0.0


def test_sampling_is_uniform_over_what_is_stored_and_seeded():
    buf = ReplayBuffer(capacity=100, obs_dim=1, act_dim=1, rng=np.random.default_rng(1))
    for k in range(10):
        buf.add([k], [0.0], float(k), [k], False)
    s, a, r, s2, d = buf.sample(20_000)
    counts = np.bincount(r[:, 0].astype(int), minlength=10)
    assert r.shape == (20_000, 1) and counts.size == 10 and np.all(np.abs(counts / 20_000 - 0.1) < 0.01)
    again = ReplayBuffer(capacity=100, obs_dim=1, act_dim=1, rng=np.random.default_rng(1))
    for k in range(10):
        again.add([k], [0.0], float(k), [k], False)
    assert np.array_equal(again.sample(20_000)[2], r)


def test_the_ou_process_has_its_stationary_variance_and_restarts_at_its_mean():
    theta, sigma = 0.15, 0.2
    ou = OUNoise(1, theta, sigma, np.random.default_rng(2), mu=0.3)
    x = np.array([ou()[0] for _ in range(200_000)])
    # x ← x + θ(μ − x) + σ ε: stationary mean μ, variance σ² / (1 − (1 − θ)²)
    assert x[1000:].mean() == pytest.approx(0.3, abs=0.02)
    assert x[1000:].var() == pytest.approx(sigma**2 / (1 - (1 - theta) ** 2), rel=0.05)
    ou.reset()
    assert ou.x.tolist() == [0.3]
