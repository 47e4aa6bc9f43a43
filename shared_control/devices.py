"""Consoles and simple policies for the session loop.

* :class:`ArrayDevice` replays pre-computed samples (a synthetic operator or a recorded session);
* :class:`LearningTraineeDevice` is a synthetic trainee whose skill grows with the authority given;
* :class:`LiveConsole` stands for a console whose samples are pushed in (live use, :meth:`TrainingSession.tick`);
* :class:`ConstantPolicy` always answers the same action.
"""

from __future__ import annotations

import math

import numpy as np

from .settings import DEFAULT_SETTINGS

__all__ = ["ArrayDevice", "LearningTraineeDevice", "LiveConsole", "ConstantPolicy"]


class ConstantPolicy:
    """A policy that always answers the same action ω̂."""

    def __init__(self, action: float) -> None:
        if not (0.0 <= action <= 1.0):
            raise ValueError(f"ConstantPolicy action must lie in [0, 1], got {action!r}")
        self.action = float(action)

    def __call__(self, observation: np.ndarray) -> float:
        return self.action


class ArrayDevice:
    """Replays pre-computed samples (a synthetic operator or a recorded session) as a console."""

    def __init__(self, x: np.ndarray, dt: float = DEFAULT_SETTINGS.dt, t: np.ndarray | None = None) -> None:
        self.x = np.asarray(x, dtype=float)
        if self.x.ndim != 2 or self.x.shape[1] != 3:
            raise ValueError(f"ArrayDevice needs positions of shape (N, 3), got {self.x.shape}")
        self.dt = float(dt)
        self._t = None if t is None else np.asarray(t, dtype=float)
        self.reset()

    @property
    def t(self) -> np.ndarray:
        """Sample times (s): as given, or ``k·dt`` (built when first needed: a replay that skips never does)."""
        if self._t is None:
            self._t = np.arange(self.x.shape[0]) * self.dt
        return self._t

    def __len__(self) -> int:
        return self.x.shape[0]

    def reset(self) -> None:
        """Rewind to the first sample."""
        self.i = 0

    @property
    def remaining(self) -> int:
        """Samples left to read."""
        return self.x.shape[0] - self.i

    def skip(self, n: int) -> int:
        """Advance by up to ``n`` samples without reading them; returns how many were skipped."""
        j = min(self.i + n, self.x.shape[0])
        k, self.i = j - self.i, j
        return k

    def read(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next ``n`` samples ``(t, x)``, fewer at the recording's end (none when it is over)."""
        j = min(self.i + n, self.x.shape[0])
        t, x = self.t[self.i : j], self.x[self.i : j]  # the times are built at the first read
        self.i = j
        return t, x


class LearningTraineeDevice:
    """A trainee console whose latent skill grows with the authority they are given.

    Driven by :class:`shared_control.operators.LearningModel` (a model, stated
    as such there): the session reports each block's applied ω through
    :meth:`observe`, and the next samples are generated with the updated skill,

    ``X_T = X_E + d_0 g · unit(cos(θ_0 g) D_s + sin(θ_0 g) D_r)``, ``g = (1 − σ)/(1 − σ_0)``.

    Parameters
    ----------
    expert : ndarray (N, 3)
        The expert's noise-free positions.
    D_s, D_r : ndarray (N, 3)
        Unit-RMS smooth and rough deviation shapes (:func:`~shared_control.operators.trainee_deviations`).
    scale, theta : float
        The calibrated stationary trainee's deviation scale d_0 and mix angle θ_0.
    model : LearningModel
    noise : ndarray (N, 3), optional
        Sensor noise added to the output.
    dt : float
    """

    def __init__(self, expert, D_s, D_r, scale: float, theta: float, model, noise=None,
                 dt: float = DEFAULT_SETTINGS.dt) -> None:
        self.expert = np.asarray(expert, dtype=float)
        self.D_s = np.asarray(D_s, dtype=float)
        self.D_r = np.asarray(D_r, dtype=float)
        # mean squares and cross term of the shapes: the RMS of any mix without touching the samples
        self._ss = float(np.mean(np.sum(self.D_s * self.D_s, axis=1)))
        self._rr = float(np.mean(np.sum(self.D_r * self.D_r, axis=1)))
        self._cross = float(np.mean(np.sum(self.D_s * self.D_r, axis=1)))
        self.scale, self.theta, self.model, self.dt = float(scale), float(theta), model, float(dt)
        self.noise = np.zeros_like(self.expert) if noise is None else np.asarray(noise, dtype=float)
        self.reset()

    def reset(self) -> None:
        """Rewind, and restart the trainee's skill at its initial level."""
        self.i = 0
        self.sigma = float(self.model.initial_skill)

    def read(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The next ``n`` samples of the learning trainee (its skill follows the authority observed so far)."""
        j = min(self.i + n, self.expert.shape[0])
        g = float(self.model.gap(self.sigma))
        th = self.theta * g
        c, s = math.cos(th), math.sin(th)
        rms = math.sqrt(max(c * c * self._ss + s * s * self._rr + 2 * c * s * self._cross, 1e-300))
        sl = slice(self.i, j)
        x = self.expert[sl] + (self.scale * g / rms) * (c * self.D_s[sl] + s * self.D_r[sl]) + self.noise[sl]
        t = np.arange(self.i, j) * self.dt
        self.i = j
        return t, x

    def observe(self, omega: np.ndarray) -> None:
        """The authority applied to the last samples: practice under authority raises the skill."""
        if len(omega):
            self.sigma = float(self.model.advance(self.sigma, np.asarray(omega), self.dt)[-1])


class LiveConsole:
    """A console whose samples arrive from outside (a network, a device SDK) one at a time.

    The live loop pushes each sample with :meth:`TrainingSession.tick`; there is
    nothing to read.  :meth:`read` says so instead of inventing samples.
    """

    def __init__(self, name: str = "console") -> None:
        self.name = name

    def reset(self) -> None:
        """Nothing to rewind: a live console's samples are pushed in as they come."""

    def read(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Refused (RuntimeError): a live console's samples are pushed in with :meth:`TrainingSession.tick`."""
        raise RuntimeError(f"{self.name} is a live console: push its samples with TrainingSession.tick()")
