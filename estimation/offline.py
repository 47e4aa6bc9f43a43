"""Offline estimation of a whole recording: forward filter plus RTS smoother."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kalman import KinematicKF
from .linear import modal_recursion
from .model import ORDER, KinematicsConfig, constant_jerk_model

__all__ = ["Kinematics", "estimate_kinematics", "METHODS"]

METHODS = ("steady", "exact", "filterpy")


@dataclass(frozen=True)
class Kinematics:
    """Smoothed kinematics of a sampled trajectory; each array has shape (N, D)."""

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    jerk: np.ndarray
    dt: float
    method: str

    @property
    def speed(self) -> np.ndarray:
        """‖velocity‖ per sample, shape (N,)."""
        return np.linalg.norm(self.vel, axis=1)


def _as_positions(positions: np.ndarray) -> np.ndarray:
    X = np.asarray(positions, dtype=float)
    if X.ndim == 1:
        X = X[:, None]
    if X.ndim != 2 or X.shape[0] < 2:
        raise ValueError(f"positions must have shape (N, D) with N >= 2, got {np.shape(positions)}")
    return X


def _pack(S: np.ndarray, model, dt: float, method: str) -> Kinematics:
    """Scaled channel-first states (4, N, D) -> physical ``Kinematics``."""
    S = S / model.scale[:, None, None]
    return Kinematics(pos=S[0], vel=S[1], acc=S[2], jerk=S[3], dt=dt, method=method)


def _steady(X: np.ndarray, model, smooth: bool) -> np.ndarray:
    """Steady-state filter and smoother as two vectorised linear recursions (scaled units)."""
    offset = X[0].copy()  # a constant position is a fixed point: filter X − X₀ from rest
    Z = (X - offset)[None]
    Xf = modal_recursion(model.A, model.K[:, None], Z)  # x⁺_n = A x⁺_{n-1} + K z_n
    if smooth:
        C = model.smoother_gain
        G = np.eye(ORDER) - C @ model.F
        # x^s_n = (I − C F) x⁺_n + C x^s_{n+1}, run backwards from x^s_{N-1} = x⁺_{N-1}
        Xs = np.empty_like(Xf)
        Xs[:, -1] = Xf[:, -1]
        Xs[:, :-1] = modal_recursion(C, G, Xf[:, :-1], y0=Xf[:, -1], reverse=True)
        Xf = Xs
    Xf[0] += offset
    return Xf


def _exact(X: np.ndarray, model, config: KinematicsConfig, smooth: bool) -> np.ndarray:
    """Time-varying filter (missing samples predict only) and RTS smoother, scaled units."""
    n, d = X.shape
    kf = KinematicKF(model.dt, d, config)
    xs = np.empty((n, ORDER, d))  # sample-major here; returned channel-first
    Ps = np.empty((n, ORDER, ORDER))
    xp = np.empty((n, ORDER, d))
    Pp = np.empty((n, ORDER, ORDER))
    for i in range(n):
        xprev = kf._x.copy()
        Pprev = kf._P.copy()
        kf.update(X[i])
        xs[i], Ps[i] = kf._x, kf._P
        if kf.initialized and i > 0:
            xp[i] = model.F @ xprev
            Pp[i] = model.F @ Pprev @ model.F.T + model.Q
        else:
            xp[i], Pp[i] = xs[i], Ps[i]
    if not kf.initialized:
        raise ValueError("positions contain no finite sample")
    first = int(np.flatnonzero(np.isfinite(X).all(axis=1))[0])
    if smooth:
        for i in range(n - 2, first - 1, -1):
            C = Ps[i] @ model.F.T @ np.linalg.inv(Pp[i + 1])
            xs[i] = xs[i] + C @ (xs[i + 1] - xp[i + 1])
    xs[:first] = xs[first]  # before the first finite sample: hold the first estimate
    return xs.transpose(1, 0, 2)


def _filterpy(X: np.ndarray, model, smooth: bool) -> np.ndarray:
    """Reference: filterpy's ``KalmanFilter`` and ``rts_smoother``, one axis at a time, physical units."""
    from filterpy.kalman import KalmanFilter

    n, d = X.shape
    F, Q, P0 = model.physical("F"), model.physical("Q"), model.physical("P0")
    out = np.empty((n, ORDER, d))
    for axis in range(d):
        kf = KalmanFilter(dim_x=ORDER, dim_z=1)
        kf.F, kf.H, kf.Q, kf.R = F.copy(), model.H.copy(), Q.copy(), np.array([[model.R]])
        x0 = np.array([[X[0, axis]], [0.0], [0.0], [0.0]])
        kf.x, kf.P = x0.copy(), P0.copy()
        mu, cov, _, _ = kf.batch_filter(X[1:, axis].reshape(-1, 1, 1))
        means = np.concatenate([x0[None], mu])
        covs = np.concatenate([P0[None], cov])
        if smooth:
            means, _, _, _ = kf.rts_smoother(means, covs)
        out[:, :, axis] = means[:, :, 0]
    return out.transpose(1, 0, 2)


def estimate_kinematics(
    positions: np.ndarray,
    dt: float,
    method: str = "steady",
    config: KinematicsConfig | None = None,
    *,
    smooth: bool = True,
) -> Kinematics:
    """Estimate position, velocity, acceleration and jerk of a recording.

    A forward constant-jerk Kalman filter followed by a Rauch–Tung–Striebel
    smoother (the smoother's backward pass removes the filter's lag and most of
    its jerk noise):

    .. math::

        x^s_n = x^+_n + C_n (x^s_{n+1} - F x^+_n), \\qquad
        C_n = P^+_n F^T (P^-_{n+1})^{-1}.

    Parameters
    ----------
    positions : array_like of shape (N, D)
        Sampled positions (m), uniformly spaced by ``dt``.
    dt : float
        Sample interval (s).
    method : {"steady", "exact", "filterpy"}
        ``"steady"`` (default): steady-state gains (python-control ``dlqe``)
        applied as vectorised linear recursions; the fast path, requires
        finite samples.  ``"exact"``: the time-varying filter and smoother,
        a sequential loop in which a missing or non-finite sample is
        predict-only.  ``"filterpy"``: filterpy's ``KalmanFilter`` and
        ``rts_smoother``, the reference implementation.  The three agree
        after the filter's burn-in (a few hundred samples at 1 kHz).
    config : KinematicsConfig, optional
        Physical tuning (position noise, motion bandwidth).
    smooth : bool
        Run the RTS smoother (default); ``False`` returns the causal filter.

    Returns
    -------
    Kinematics
        ``.pos .vel .acc .jerk``, each (N, D).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    X = _as_positions(positions)
    config = config or KinematicsConfig()
    model = constant_jerk_model(float(dt), config)
    if method != "exact":
        bad = ~np.isfinite(X).all(axis=1)
        if bad.any():
            first = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"positions contain {int(bad.sum())} non-finite samples (first at index {first}); "
                "method='exact' treats them as missing (predict-only)"
            )
    if method == "steady":
        S = _steady(X, model, smooth)
    elif method == "exact":
        S = _exact(X, model, config, smooth)
    else:
        S = _filterpy(X, model, smooth)
        S = S * model.scale[:, None, None]
    return _pack(S, model, float(dt), method)
