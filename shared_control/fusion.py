"""Fusion of the two consoles' commands, Eq. (1), and the trainee's authority, Eq. (6)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["fuse", "fuse_pose", "slerp", "AuthorityConfig", "Authority"]


def _check_omega(omega: np.ndarray | float) -> np.ndarray:
    w = np.asarray(omega, dtype=float)
    if not np.all(np.isfinite(w)) or np.any(w < 0.0) or np.any(w > 1.0):
        bad = w[~(np.isfinite(w) & (w >= 0) & (w <= 1))].ravel()[:3]
        raise ValueError(f"omega must lie in [0, 1], got {bad.tolist()}")
    return w


def fuse(x_expert: np.ndarray, x_trainee: np.ndarray, omega: np.ndarray | float) -> np.ndarray:
    """Fuse the expert's and the trainee's commands, Eq. (1).

    .. math:: X_R(t) = (1 - \\omega(t)) X_E(t) + \\omega(t) X_T(t)

    Parameters
    ----------
    x_expert, x_trainee : ndarray (..., 3)
        Positions (m); broadcast against each other.
    omega : float or ndarray (...,)
        Trainee authority in [0, 1], one per sample (broadcast over the last axis).

    Returns
    -------
    ndarray, the fused command.
    """
    w = _check_omega(omega)
    xe = np.asarray(x_expert, dtype=float)
    xt = np.asarray(x_trainee, dtype=float)
    if w.ndim:
        w = w[..., None]
    return (1.0 - w) * xe + w * xt  # Eq. (1)


def slerp(q0: np.ndarray, q1: np.ndarray, omega: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (x, y, z, w), shortest arc.

    Parameters
    ----------
    q0, q1 : ndarray (..., 4)
    omega : float or ndarray (...,) in [0, 1]

    Returns
    -------
    ndarray (..., 4), unit quaternions; ``omega = 0`` gives ``q0``, 1 gives ±``q1``.
    """
    w = _check_omega(omega)
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    q0 = q0 / np.linalg.norm(q0, axis=-1, keepdims=True)
    q1 = q1 / np.linalg.norm(q1, axis=-1, keepdims=True)
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # shortest arc
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    s = np.sin(theta)
    ww = w[..., None] if w.ndim else w
    small = s < 1e-9
    safe = np.where(small, 1.0, s)
    a = np.where(small, 1.0 - ww, np.sin((1.0 - ww) * theta) / safe)
    b = np.where(small, ww, np.sin(ww * theta) / safe)
    q = a * q0 + b * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def fuse_pose(
    pos_expert: np.ndarray,
    quat_expert: np.ndarray,
    pos_trainee: np.ndarray,
    quat_trainee: np.ndarray,
    omega: np.ndarray | float,
) -> tuple[np.ndarray, np.ndarray]:
    """Fuse 6-DoF commands (Omega.6/7, Sigma.7): positions by Eq. (1), orientations by slerp.

    Returns
    -------
    (position, quaternion): ``fuse(pos_e, pos_t, ω)`` and ``slerp(q_e, q_t, ω)``.
    """
    return fuse(pos_expert, pos_trainee, omega), slerp(quat_expert, quat_trainee, omega)


@dataclass(frozen=True)
class AuthorityConfig:
    """How the agent's action becomes the trainee's authority."""

    max_authority: float = 1.0
    """ζ, the largest authority the instructor allows (Eq. 6), in [0, 1]."""
    rate_limit: float = 1.0
    """Largest increase of ω per second; abrupt handovers to the trainee are a hazard (1/s)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_authority) and 0.0 <= self.max_authority <= 1.0):
            raise ValueError(f"AuthorityConfig.max_authority (ζ) must lie in [0, 1], got {self.max_authority!r}")
        if not (math.isfinite(self.rate_limit) and self.rate_limit > 0.0):
            raise ValueError(f"AuthorityConfig.rate_limit must be a finite number > 0 (1/s), got {self.rate_limit!r}")


class Authority:
    """The trainee's authority: ω = ζ·ω̂ (Eq. 6), rate-limited upwards, free downwards.

    .. math:: \\omega_{target} = \\zeta \\hat\\omega, \\qquad
              \\omega_k = \\min(\\omega_{target}, \\omega_{k-1} + r \\Delta t)

    Decreases take effect at once (an expert takeover, a safety layer).

    Attributes
    ----------
    omega : float
        The authority applied at the last sample.
    target : float
        ζ·ω̂ of the last decision.
    """

    def __init__(self, config: AuthorityConfig | None = None, omega: float = 0.0) -> None:
        self.config = config or AuthorityConfig()
        self.reset(omega)

    def reset(self, omega: float = 0.0) -> None:
        """Start from ``omega`` (clipped to [0, ζ])."""
        self.omega = float(min(max(omega, 0.0), self.config.max_authority))
        self.target = self.omega

    def set_action(self, action: float) -> float:
        """Take the agent's action ω̂ ∈ [0, 1]; return the target ζ·ω̂ (Eq. 6)."""
        a = float(action)
        if not (math.isfinite(a) and 0.0 <= a <= 1.0):
            raise ValueError(f"authority action ω̂ must lie in [0, 1], got {action!r}")
        self.target = self.config.max_authority * a  # Eq. (6)
        return self.target

    def set_target(self, omega: float) -> None:
        """Set the target authority directly (already in [0, ζ])."""
        self.target = float(min(max(omega, 0.0), self.config.max_authority))

    def takeover(self) -> None:
        """Expert takeover: ω drops to 0 at once and stays there until the next action."""
        self.omega = 0.0
        self.target = 0.0

    def ramp(self, n: int, dt: float) -> np.ndarray:
        """The authority for the next ``n`` samples, rate-limited towards the target.

        Returns
        -------
        ndarray (n,); the state advances to its last value.
        """
        step = self.config.rate_limit * dt
        if self.target <= self.omega:
            w = np.full(n, self.target)
        else:
            w = np.minimum(self.target, self.omega + step * np.arange(1, n + 1))
        if n:
            self.omega = float(w[-1])
        return w

    def ramp_closed_form(self, n: int, dt: float) -> tuple[float, float, int]:
        """:meth:`ramp` as a formula, without the samples: ``(ω_0, s, J)``.

        The next ``n`` samples are ``ω_j = ω_0 + s (j + 1)`` for ``j < J`` and the
        target for ``j ≥ J`` (J = 0 when the target is not above ω), exactly as
        :meth:`ramp` decides them; the state advances the same way.
        """
        w0, target = self.omega, self.target
        step = self.config.rate_limit * dt
        if target <= w0 or n < 1:
            if n:
                self.omega = target
            return w0, step, 0
        u = max(1, math.ceil((target - w0) / step))  # first u with ω_0 + s u ≥ target, as np.minimum finds it
        while u > 1 and w0 + step * (u - 1) >= target:
            u -= 1
        while u <= n and w0 + step * u < target:
            u += 1
        J = min(u - 1, n)
        self.omega = target if J < n else w0 + step * n
        return w0, step, J

    def step(self, dt: float) -> float:
        """:meth:`ramp` for one sample, in scalar arithmetic (the live path); returns ω."""
        target = self.target
        if target <= self.omega:
            self.omega = target
        else:
            self.omega = min(target, self.omega + self.config.rate_limit * dt)
        return self.omega

    def lower_to(self, omega: float) -> None:
        """A safety layer lowered the applied authority; continue the ramp from there."""
        self.omega = float(min(self.omega, max(omega, 0.0)))
