"""The constant-jerk kinematic model and its tuning in physical terms.

Each axis of a console trajectory is modelled as a chain of four integrators,

.. math::

    s = [p, \\dot p, \\ddot p, \\dddot p]^T, \\qquad \\dot s = A s + G w,
    \\qquad z_n = p(t_n) + v_n,

where the *snap* :math:`w = d^4p/dt^4` is white noise with spectral density
:math:`q` and :math:`v_n \\sim \\mathcal N(0, \\sigma^2)` is the console's
position noise.  For this model the steady-state Kalman filter behaves like a
4th-order Butterworth low-pass filter whose corner frequency is

.. math::

    \\omega_c = \\left(\\frac{q}{\\sigma^2 \\, \\Delta t}\\right)^{1/8},

so the user tunes two physical quantities: ``position_noise_std`` (σ, the
console's resolution) and ``bandwidth_hz`` (f_c = ω_c/2π, the bandwidth of the
human motion to keep), and :math:`q = (2\\pi f_c)^8 \\sigma^2 \\Delta t` follows.
With q tied to σ this way the steady-state gains depend on f_c alone (σ
cancels in q/σ²; it still sets the prior and the covariances' scale).  To
describe the motion and the console apart, ``bandwidth_noise_std`` = σ₀ fixes
q at :math:`(2\\pi f_c)^8 \\sigma_0^2 \\Delta t` (the motion's snap density);
a console of noise σ is then filtered at the corner
:math:`f_c (\\sigma_0/\\sigma)^{1/4}` (:attr:`KinematicsConfig.corner_hz`): a
noisier console is smoothed more.

Internally the state is scaled to *per-sample* derivatives,
:math:`s' = T s` with :math:`T = \\mathrm{diag}(1, \\Delta t, \\Delta t^2,
\\Delta t^3)`, which keeps all covariance entries of the order of σ² and the
Riccati equation well conditioned at 1 kHz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["KinematicsConfig", "ConstantJerkModel", "constant_jerk_model"]

ORDER = 4  # position, velocity, acceleration, jerk


@dataclass(frozen=True)
class KinematicsConfig:
    """Tuning of the constant-jerk Kalman filter, in physical units.

    Defaults are for Force Dimension Omega.3-class consoles sampled at 1 kHz.
    """

    position_noise_std: float = 1.0e-5
    """Standard deviation σ of the console's position noise (m); Omega.3 resolution < 0.01 mm."""
    bandwidth_hz: float = 8.0
    """Bandwidth f_c of the human motion kept (Hz); voluntary motion lies below, 8–12 Hz tremor is damped."""
    initial_velocity_std: float = 0.5
    """Prior standard deviation of the velocity at the first sample (m/s)."""
    initial_acceleration_std: float = 5.0
    """Prior standard deviation of the acceleration at the first sample (m/s²)."""
    initial_jerk_std: float = 100.0
    """Prior standard deviation of the jerk at the first sample (m/s³)."""
    bandwidth_noise_std: float | None = None
    """σ₀ (m) at which ``bandwidth_hz`` is the filter's corner: q = (2π f_c)⁸ σ₀² Δt, the motion's model apart
    from the console's noise; None: σ itself (the corner is ``bandwidth_hz`` whatever σ)."""

    @property
    def corner_hz(self) -> float:
        r"""The steady-state filter's corner frequency (Hz): :math:`f_c (\sigma_0/\sigma)^{1/4}`."""
        s0 = self.bandwidth_noise_std or self.position_noise_std
        return self.bandwidth_hz * math.sqrt(math.sqrt(s0 / self.position_noise_std))

    def __post_init__(self) -> None:
        for name in (
            "position_noise_std",
            "bandwidth_hz",
            "initial_velocity_std",
            "initial_acceleration_std",
            "initial_jerk_std",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"KinematicsConfig.{name} must be a finite number > 0, got {value!r}")
        s0 = self.bandwidth_noise_std
        if s0 is not None and not (isinstance(s0, (int, float)) and math.isfinite(s0) and s0 > 0):
            raise ValueError(f"KinematicsConfig.bandwidth_noise_std must be None or a finite number > 0 (m), "
                             f"got {s0!r}")


@dataclass(frozen=True)
class ConstantJerkModel:
    """Discrete constant-jerk model for one axis, in per-sample scaled coordinates.

    Attributes are 4×4 (``F``, ``Q``, ``P0``, steady-state covariances), 1×4
    (``H``) or 4-vectors (``K``).  ``scale`` maps scaled states back to
    physical derivatives: ``physical = scaled / scale``.
    """

    dt: float
    F: np.ndarray
    Q: np.ndarray
    H: np.ndarray
    R: float
    P0: np.ndarray
    K: np.ndarray
    P_prior: np.ndarray
    P_post: np.ndarray
    smoother_gain: np.ndarray
    scale: np.ndarray

    @property
    def A(self) -> np.ndarray:
        """Closed-loop matrix of the steady-state filter, ``x⁺ = A x⁺_prev + K z``."""
        return (np.eye(ORDER) - np.outer(self.K, self.H[0])) @ self.F

    def physical(self, name: str) -> np.ndarray:
        """Return ``F``, ``Q`` or ``P0`` expressed in physical units (m, m/s, m/s², m/s³)."""
        M = getattr(self, name)
        Tinv = np.diag(1.0 / self.scale)
        if name == "F":
            return Tinv @ M @ np.diag(self.scale)
        return Tinv @ M @ Tinv


def _unit_matrices() -> tuple[np.ndarray, np.ndarray]:
    F = np.zeros((ORDER, ORDER))
    Qu = np.zeros((ORDER, ORDER))
    for i in range(ORDER):
        for j in range(i, ORDER):
            F[i, j] = 1.0 / math.factorial(j - i)
    for k in range(ORDER):
        for m in range(ORDER):
            # Q_km = q dt^7 / ((3-k)! (3-m)! (7-k-m)): white snap integrated over one sample
            Qu[k, m] = 1.0 / (math.factorial(3 - k) * math.factorial(3 - m) * (7 - k - m))
    return F, Qu


@lru_cache(maxsize=64)
def constant_jerk_model(dt: float, config: KinematicsConfig = KinematicsConfig()) -> ConstantJerkModel:
    """Build the discrete model and its steady-state filter and smoother gains.

    The steady-state prior covariance solves the filter's discrete algebraic Riccati equation
    (``scipy.linalg.solve_discrete_are``, the solver python-control's ``dlqe`` calls without slycot, bit for
    bit the same: tested);
    the filter (measurement-update) gain is :math:`K = P^- H^T (H P^- H^T + R)^{-1}`
    and the RTS smoother gain is :math:`C = P^+ F^T (P^-)^{-1}`.

    Parameters
    ----------
    dt : float
        Sample interval (s), > 0.
    config : KinematicsConfig
        Physical tuning.

    Returns
    -------
    ConstantJerkModel
    """
    from scipy.linalg import solve_discrete_are  # imported here so that importing estimation stays light

    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite number > 0 (s), got {dt!r}")
    F, Qu = _unit_matrices()
    sigma = config.position_noise_std
    sigma_q = config.bandwidth_noise_std or sigma  # σ₀: the noise at which bandwidth_hz is the corner
    q_dt7 = (2.0 * math.pi * config.bandwidth_hz * dt) ** 8 * sigma_q**2  # q dt^7 with q = ω_c^8 σ₀² dt
    Q = q_dt7 * Qu
    H = np.array([[1.0, 0.0, 0.0, 0.0]])
    R = sigma**2
    scale = dt ** np.arange(ORDER, dtype=float)
    P0 = np.diag(
        [
            sigma**2,
            (config.initial_velocity_std * dt) ** 2,
            (config.initial_acceleration_std * dt**2) ** 2,
            (config.initial_jerk_std * dt**3) ** 2,
        ]
    )
    # Work in units of σ for the Riccati solve (R' = 1), then scale back.
    # P⁻ = F P⁻ Fᵀ − F P⁻ Hᵀ (H P⁻ Hᵀ + 1)⁻¹ H P⁻ Fᵀ + Q/R: the prior's steady state (the estimator's DARE)
    P_prior_n = solve_discrete_are(F.T, H.T, Q / R, np.eye(1))
    P_prior = np.asarray(P_prior_n) * R
    P_prior = 0.5 * (P_prior + P_prior.T)
    K = P_prior[:, 0] / (P_prior[0, 0] + R)
    P_post = P_prior - np.outer(K, P_prior[0, :])
    P_post = 0.5 * (P_post + P_post.T)
    C = P_post @ F.T @ np.linalg.inv(P_prior)
    return ConstantJerkModel(
        dt=float(dt), F=F, Q=Q, H=H, R=R, P0=P0, K=K, P_prior=P_prior, P_post=P_post,
        smoother_gain=C, scale=scale,
    )
