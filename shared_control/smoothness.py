"""Smoothness measures skill-assessment users expect beside the paper's: SPARC and LDLJ.

Both follow Balasubramanian, Melendez-Calderon, Roby-Brami & Burdet, "On the
analysis of movement smoothness", J. NeuroEng. Rehabil. 12:112 (2015), and
Hogan & Sternad, "Sensitivity of smoothness measures to movement duration,
amplitude, and arrests", J. Motor Behavior 41(6) (2009).  Both are
dimensionless and more negative for less smooth movement.
"""

from __future__ import annotations

import math

import numpy as np

from estimation import Kinematics, KinematicsConfig, estimate_kinematics

__all__ = ["sparc", "ldlj"]


def sparc(
    speed: np.ndarray,
    fs: float,
    *,
    pad_level: int = 4,
    cutoff_hz: float = 10.0,
    amplitude_threshold: float = 0.05,
) -> float:
    """Spectral arc length of a speed profile.

    .. math::

        \\mathrm{SPARC} = -\\int_0^{\\omega_c} \\sqrt{\\left(\\frac{1}{\\omega_c}\\right)^2
        + \\left(\\frac{d\\hat V(\\omega)}{d\\omega}\\right)^2} d\\omega,
        \\qquad \\hat V = |V(\\omega)| / |V(0)|

    where the band ends at the last frequency below ``cutoff_hz`` whose
    normalized magnitude is at least ``amplitude_threshold``.

    Parameters
    ----------
    speed : ndarray (N,)
        Speed profile ‖v‖ (any unit), N ≥ 2.
    fs : float
        Sample rate (Hz).
    pad_level : int
        Zero padding: the FFT length is 2^(⌈log2 N⌉ + pad_level).
    cutoff_hz : float
        Upper limit of the band (Hz).
    amplitude_threshold : float
        Adaptive band limit on the normalized magnitude.

    Returns
    -------
    float (≤ −1 in practice; −√2-ish for a single smooth stroke).
    """
    v = np.asarray(speed, dtype=float).ravel()
    if v.size < 2 or not np.isfinite(v).all():
        raise ValueError("sparc: speed must be a finite 1-D profile with at least 2 samples")
    if not (fs > 0 and math.isfinite(fs)):
        raise ValueError(f"sparc: fs must be a positive finite rate (Hz), got {fs!r}")
    nfft = int(2 ** (math.ceil(math.log2(v.size)) + pad_level))
    mag = np.abs(np.fft.rfft(v, nfft))
    if mag.max() == 0:
        raise ValueError("sparc: the speed profile is identically zero")
    freq = np.arange(mag.size) * fs / nfft
    mag = mag / mag.max()
    band = freq <= cutoff_hz
    f_sel, m_sel = freq[band], mag[band]
    above = np.flatnonzero(m_sel >= amplitude_threshold)
    lo, hi = above[0], above[-1] + 1
    f_sel, m_sel = f_sel[lo:hi], m_sel[lo:hi]
    if f_sel.size < 2:
        return 0.0
    df = np.diff(f_sel) / (f_sel[-1] - f_sel[0])
    return float(-np.sum(np.sqrt(df**2 + np.diff(m_sel) ** 2)))


def ldlj(
    x: np.ndarray | Kinematics, dt: float | None = None, config: KinematicsConfig | None = None
) -> float:
    """Log dimensionless jerk.

    .. math::

        \\mathrm{LDLJ} = -\\ln\\left( \\frac{(t_2 - t_1)^3}{v_{peak}^2}
        \\int_{t_1}^{t_2} \\lVert \\dddot x(t) \\rVert^2 dt \\right)

    Parameters
    ----------
    x : ndarray (N, D) positions (m), or :class:`estimation.Kinematics`
    dt : float
        Sample interval (s), needed for positions.
    config : KinematicsConfig, optional

    Returns
    -------
    float; −ln(204.8) ≈ −5.32 for a minimum-jerk point-to-point movement.
    """
    if isinstance(x, Kinematics):
        kin = x
    else:
        if dt is None:
            raise ValueError("ldlj: dt is required when positions are given")
        kin = estimate_kinematics(x, dt, config=config)
    n = kin.vel.shape[0]
    duration = n * kin.dt
    v_peak = float(np.max(np.linalg.norm(kin.vel, axis=1)))
    if v_peak == 0.0:
        raise ValueError("ldlj: the movement has zero speed throughout")
    jerk_sq = float(np.sum(kin.jerk**2) * kin.dt)
    if jerk_sq == 0.0:
        return math.inf
    return -math.log(duration**3 / v_peak**2 * jerk_sq)
