"""DDPG's experience: the replay buffer of transitions and the Ornstein–Uhlenbeck exploration noise (Algorithm 1)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ReplayBuffer", "OUNoise"]


class OUNoise:
    """Ornstein–Uhlenbeck exploration noise, ``x ← x + θ(μ − x) + σ N(0, 1)``, reset per episode."""

    def __init__(self, dim: int, theta: float, sigma: float, rng: np.random.Generator, mu: float = 0.0) -> None:
        self.dim, self.theta, self.sigma, self.mu, self.rng = dim, theta, sigma, mu, rng
        self.reset()

    def reset(self) -> None:
        """Restart the process at its mean (the start of an episode)."""
        self.x = np.full(self.dim, self.mu)

    def __call__(self) -> np.ndarray:
        self.x = self.x + self.theta * (self.mu - self.x) + self.sigma * self.rng.standard_normal(self.dim)
        return self.x


@dataclass
class ReplayBuffer:
    """Preallocated ring buffer of transitions (s, a, r, s', done)."""

    capacity: int
    obs_dim: int
    act_dim: int
    rng: np.random.Generator = field(default_factory=np.random.default_rng)

    def __post_init__(self) -> None:
        c = self.capacity
        self.s = np.zeros((c, self.obs_dim), np.float32)
        self.a = np.zeros((c, self.act_dim), np.float32)
        self.r = np.zeros((c, 1), np.float32)
        self.s2 = np.zeros((c, self.obs_dim), np.float32)
        self.d = np.zeros((c, 1), np.float32)
        self.n = 0
        self.i = 0

    def __len__(self) -> int:
        return self.n

    def add(self, s, a, r, s2, done) -> None:
        """Store one transition (s, a, r, s', done); the oldest is overwritten when full."""
        i = self.i
        self.s[i], self.a[i], self.r[i, 0], self.s2[i], self.d[i, 0] = s, a, r, s2, float(done)
        self.i = (i + 1) % self.capacity
        self.n = min(self.n + 1, self.capacity)

    def sample(self, batch: int) -> tuple[np.ndarray, ...]:
        """A uniformly drawn minibatch of stored transitions (seeded by the buffer's generator)."""
        idx = self.rng.integers(0, self.n, size=batch)
        return tuple(x.take(idx, axis=0) for x in (self.s, self.a, self.r, self.s2, self.d))  # x[idx], faster
