"""Fusion of the two consoles' commands, Eq. (1), and the trainee's authority, Eq. (6)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

import rtcore as _rt
from rtcore import ffi as _ffi
from rtcore import lib as _lib

from .continuity import ContinuityConfig, c_contract

__all__ = ["fuse", "fuse_deviation", "fuse_pose", "slerp", "AuthorityConfig", "Authority"]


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


def fuse_deviation(expert: np.ndarray, deviation: np.ndarray, omega) -> np.ndarray:
    r"""Eq. (1) in the form the loop and the real-time core compute it, from the deviation used.

    .. math:: X_R = X_E + \omega\,D, \qquad D = X_T - X_E

    equal to :func:`fuse` in exact arithmetic; ``deviation`` is the one the authority stage used (a bridged
    trainee sample's held D), ``omega`` a scalar or one value per row.
    """
    w = np.asarray(omega, dtype=float)
    return expert + (w[:, None] if w.ndim == 1 else w) * deviation  # Eq. (1)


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
    continuity: ContinuityConfig = field(default_factory=ContinuityConfig)
    """The command-continuity contract every change of ω keeps (:mod:`shared_control.continuity`)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_authority) and 0.0 <= self.max_authority <= 1.0):
            raise ValueError(f"AuthorityConfig.max_authority (ζ) must lie in [0, 1], got {self.max_authority!r}")
        if not (math.isfinite(self.rate_limit) and self.rate_limit > 0.0):
            raise ValueError(f"AuthorityConfig.rate_limit must be a finite number > 0 (1/s), got {self.rate_limit!r}")


class Authority:
    r"""The trainee's authority: ω = ζ·ω̂ (Eq. 6), moved towards its target within the continuity contract.

    .. math:: \omega_{target} = \zeta \hat\omega, \qquad
              \omega_k = \omega_{k-1} + \Delta\omega_k, \quad
              |\Delta\omega_k| \le \min\Big(r\,\Delta t \;[\text{rising}],
              \frac{(v_{max} - s)\Delta t}{\lVert X_T - X_E \rVert}, \frac{a_{max}\Delta t}{2 s}\Big)

    Increases are rate-limited (Eq. 6's rate limit) and every change, up or down, keeps the
    command-continuity contract (:func:`~shared_control.continuity.step_authority`): a decrease
    (an expert takeover, a safety layer, a fault) is a fast ramp, never a jump of the command.

    Attributes
    ----------
    omega : float
        The authority applied at the last sample.
    speed : float
        Its change at the last sample, Δω.
    target : float
        ζ·ω̂ of the last decision (or 0 during a takeover or a fault).
    """

    def __init__(self, config: AuthorityConfig | None = None, omega: float = 0.0, state=None) -> None:
        self.config = config or AuthorityConfig()
        # the state lives in the core's struct, shared with the C path: its own, or a core's (``state``, a
        # ``dt_rt_authority *`` inside a session's ``dt_rt_core``)
        self._c = _ffi.new("dt_rt_authority *") if state is None else state
        self._c.max_authority = self.config.max_authority
        self._c.rate_limit = self.config.rate_limit
        self.reset(omega)

    omega = property(lambda self: self._c.omega, lambda self, v: setattr(self._c, "omega", v),
                     doc="The applied authority ω.")
    speed = property(lambda self: self._c.speed, lambda self, v: setattr(self._c, "speed", v),
                     doc="The last step of ω (Δω per sample).")
    target = property(lambda self: self._c.target, lambda self, v: setattr(self._c, "target", v),
                      doc="The authority ω moves towards (the decision's, or 0 during a fault).")

    def reset(self, omega: float = 0.0) -> None:
        """Start from ``omega`` (clipped to [0, ζ]), at rest."""
        w = float(omega)
        if not math.isfinite(w):
            raise ValueError(f"initial authority must be a finite number in [0, 1], got {omega!r}")
        self.omega = float(min(max(w, 0.0), self.config.max_authority))
        self.target = self.omega
        self.speed = 0.0

    @property
    def at_rest(self) -> bool:
        """ω is 0 and not moving: the command is the expert's alone."""
        return self.omega == 0.0 and self.speed == 0.0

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
        """Expert takeover: ω ramps to 0 as fast as the continuity contract allows, and stays there."""
        self.target = 0.0

    def step(self, dt: float, d: float = 0.0) -> float:
        """One sample towards the target at deviation ``d = ‖X_T − X_E‖`` (m); returns ω (the core's rule, C)."""
        return _lib.dt_rt_authority_step(self._c, dt, d, c_contract(self.config.continuity))

    def ramp(self, n: int, dt: float, d: np.ndarray | None = None) -> np.ndarray:
        """The authority for the next ``n`` samples (the deviation norms ``d`` (n,), m; default 0).

        Equal to :meth:`step` on each sample (the same C loop); constant once the target is reached.

        Returns
        -------
        ndarray (n,); the state advances to its last value.
        """
        w = np.empty(n)
        dd = _ffi.NULL if d is None else _rt.as_doubles(np.ascontiguousarray(d, dtype=np.float64))
        _lib.dt_rt_authority_ramp(self._c, n, dt, dd, c_contract(self.config.continuity), _rt.as_doubles(w))
        return w

    def adopt(self, omega: float, speed: float) -> None:
        """A safety layer set the applied authority (within the contract); continue from there."""
        self.omega = float(omega)
        self.speed = float(speed)

