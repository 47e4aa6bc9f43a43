"""Online constant-jerk Kalman filter, one sample at a time or a block at once."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .linear import modal_recursion
from .model import ORDER, KinematicsConfig, constant_jerk_model

__all__ = ["KinematicState", "KinematicKF", "filter_blocks"]


@dataclass(frozen=True)
class KinematicState:
    """Position, velocity, acceleration and jerk estimates, each of shape (D,) or (N, D)."""

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    jerk: np.ndarray


class KinematicKF:
    """Constant-jerk Kalman filter for D-dimensional positions.

    Follows filterpy's conventions: ``x`` (state), ``P`` (covariance), ``F``,
    ``H``, ``Q``, ``R``, and the snapshots ``x_prior``/``P_prior`` (after the
    prediction) and ``x_post``/``P_post`` (after the update).  The axes share
    one model, so they share one 4×4 covariance: ``x`` has shape (4, D), one
    column per axis, ``P`` has shape (4, 4).  All of these are reported in
    physical units (m, m/s, m/s², m/s³); internally the filter works in
    per-sample scaled coordinates (see :mod:`estimation.model`).

    Each :meth:`update` runs

    .. math::

        x^- = F x, \\quad P^- = F P F^T + Q, \\quad
        K = P^- H^T (H P^- H^T + R)^{-1}, \\quad
        x^+ = x^- + K (z - H x^-), \\quad P^+ = (I - K H) P^-.

    A missing (``None``) or non-finite sample skips the update (predict only),
    so the estimate never becomes NaN.

    Parameters
    ----------
    dt : float
        Sample interval (s).
    dims : int
        Number of position axes D (3 for an Omega.3).
    config : KinematicsConfig, optional
        Physical tuning; defaults suit 1 kHz Omega-class data.
    steady : bool
        Use the precomputed steady-state gain instead of propagating ``P``.
        Cheaper, and the same recursion :func:`estimation.estimate_kinematics`
        vectorises, so a block filtered at once equals the same samples fed one
        by one.  The time-varying filter (``steady=False``) converges to it
        within a few hundred samples at 1 kHz.
    """

    def __init__(
        self,
        dt: float,
        dims: int = 3,
        config: KinematicsConfig | None = None,
        *,
        steady: bool = False,
    ) -> None:
        if int(dims) != dims or dims < 1:
            raise ValueError(f"dims must be a positive integer, got {dims!r}")
        self.config = config or KinematicsConfig()
        self.model = constant_jerk_model(float(dt), self.config)
        self.dt = float(dt)
        self.dims = int(dims)
        self.steady = bool(steady)
        self._F = self.model.F
        self._FT = self.model.F.T.copy()
        self._Q = self.model.Q
        self._R = self.model.R
        self._A = self.model.A
        self._K = self.model.K.reshape(ORDER, 1)
        self._AK = np.hstack([self._A, self._K])
        self._inv_scale = (1.0 / self.model.scale).reshape(ORDER, 1)
        self.reset()

    # -- filterpy-style attributes, in physical units -------------------------------
    @property
    def F(self) -> np.ndarray:
        """State transition matrix (4, 4), physical units."""
        return self.model.physical("F")

    @property
    def Q(self) -> np.ndarray:
        """Process noise covariance (4, 4), physical units."""
        return self.model.physical("Q")

    @property
    def H(self) -> np.ndarray:
        """Measurement matrix (1, 4)."""
        return self.model.H.copy()

    @property
    def R(self) -> np.ndarray:
        """Measurement noise covariance (1, 1), m²."""
        return np.array([[self._R]])

    @property
    def x(self) -> np.ndarray:
        """Current state (4, D): rows position, velocity, acceleration, jerk."""
        return self._x * self._inv_scale

    @property
    def P(self) -> np.ndarray:
        """Current state covariance (4, 4), shared by every axis."""
        return self._P * (self._inv_scale @ self._inv_scale.T)

    @property
    def initialized(self) -> bool:
        """Whether a first finite sample has been seen."""
        return self._initialized

    @property
    def scaled_x(self) -> np.ndarray:
        """The state (4, D) in the filter's internal units (row k times ``model.scale[k]``); the live array,
        read-only by contract: the one-sample path reads it without a copy."""
        return self._x

    @property
    def inv_scale(self) -> np.ndarray:
        """(4, 1): multiplies :attr:`scaled_x` into SI units (m, m/s, m/s², m/s³)."""
        return self._inv_scale

    def set_state(self, scaled_x: np.ndarray) -> None:
        """Continue from a state recorded earlier (:attr:`scaled_x`'s units), as if its samples had been seen."""
        x = np.array(scaled_x, dtype=float)
        if x.shape != (ORDER, self.dims) or not np.isfinite(x).all():
            raise ValueError(f"KinematicKF.set_state needs a finite ({ORDER}, {self.dims}) state, got {x.shape}")
        self._x = x
        self._initialized = True

    def reset(self) -> None:
        """Forget all samples; the next finite sample initialises the position."""
        self._x = np.zeros((ORDER, self.dims))
        self._xz = np.zeros((ORDER + 1, self.dims))  # [x; z], the live path's one product
        self._P = (self.model.P_post if self.steady else self.model.P0).copy()
        self._initialized = False
        self.x_prior = self.x_post = self.x
        self.P_prior = self.P_post = self.P
        self.missed = 0

    # -- filtering -------------------------------------------------------------------
    def predict(self) -> None:
        """Propagate the state one sample ahead (no measurement)."""
        self._x = self._F @ self._x
        if not self.steady:
            self._P = self._F @ self._P @ self._FT + self._Q

    def update(self, z: np.ndarray | None) -> KinematicState:
        """Process one sample and return the current (posterior) estimate.

        Parameters
        ----------
        z : array_like of shape (D,), or None
            Measured position (m).  ``None`` or any non-finite entry means the
            sample is missing: the filter predicts only.

        Returns
        -------
        KinematicState
            ``.pos .vel .acc .jerk``, each of shape (D,).
        """
        zz = None if z is None else np.asarray(z, dtype=float).reshape(-1)
        if zz is not None and zz.shape[0] != self.dims:
            raise ValueError(f"sample has {zz.shape[0]} coordinates, the filter has dims={self.dims}")
        finite = zz is not None and bool(np.isfinite(zz).all())
        if not self._initialized:
            if not finite:
                self.missed += 1
                return self.state()
            self._x[:] = 0.0
            self._x[0] = zz
            self._initialized = True
            return self.state()
        if not finite:
            self.predict()
            self.missed += 1
            return self.state()
        if self.steady:
            self._x = self._A @ self._x + self._K * zz  # x⁺ = (I − K H) F x + K z
            return self.state()
        x = self._F @ self._x  # x⁻ = F x
        P = self._F @ self._P @ self._FT + self._Q  # P⁻ = F P Fᵀ + Q
        k = P[:, :1] / (P[0, 0] + self._R)  # K = P⁻Hᵀ (H P⁻ Hᵀ + R)⁻¹
        x += k * (zz - x[0])  # x⁺ = x⁻ + K (z − H x⁻)
        P -= k @ P[:1, :]  # P⁺ = (I − K H) P⁻
        self._x = x
        self._P = 0.5 * (P + P.T)
        return self.state()

    def update_inplace(self, z: np.ndarray) -> None:
        """:meth:`update` without building the returned estimate: the 1 kHz live path.

        A steady, initialised filter given a finite sample updates its state in
        place with two preallocated products, ``x⁺ = (I − K H) F x + K z``;
        anything else goes through :meth:`update`.  Read the estimate with
        :meth:`state` or :attr:`x` when needed.

        Parameters
        ----------
        z : ndarray of shape (D,)
            Measured position (m).
        """
        # (a NaN or an overflowing sum falls to the checked path)
        if self.steady and self._initialized and len(z) == self.dims and math.isfinite(sum(z.tolist())):
            xz = self._xz
            xz[:ORDER] = self._x
            xz[ORDER] = z
            np.dot(self._AK, xz, out=self._x)  # x⁺ = [A  K] [x; z] = (I − K H) F x + K z
        else:
            self.update(z)

    def state(self) -> KinematicState:
        """The current estimate, physical units, each field of shape (D,)."""
        x = self._x * self._inv_scale
        return KinematicState(pos=x[0], vel=x[1], acc=x[2], jerk=x[3])

    def filter_block(self, Z: np.ndarray) -> KinematicState:
        """Filter a block of samples; equivalent to calling :meth:`update` on each row.

        In steady mode with all samples finite (and the filter initialised),
        the block is filtered with one vectorised linear recursion.

        Parameters
        ----------
        Z : array_like of shape (N, D)

        Returns
        -------
        KinematicState
            Fields of shape (N, D): the posterior estimate after each sample.
        """
        Z = np.asarray(Z, dtype=float)
        if Z.ndim != 2 or Z.shape[1] != self.dims:
            raise ValueError(f"block must have shape (N, {self.dims}), got {Z.shape}")
        n = Z.shape[0]
        out = np.empty((n, ORDER, self.dims))
        start = 0
        if not self._initialized:
            while start < n and not self._initialized:
                self.update(Z[start])
                out[start] = self._x
                start += 1
        rest = Z[start:]
        if self.steady and rest.size and np.isfinite(rest).all():
            X = _steady_recursion(self, self._x, rest)
            out[start:] = X.transpose(1, 0, 2)
            self._x = X[:, -1].copy()
        else:
            for i in range(start, n):
                self.update(Z[i])
                out[i] = self._x
        out *= self._inv_scale[None]
        return KinematicState(pos=out[:, 0], vel=out[:, 1], acc=out[:, 2], jerk=out[:, 3])


def filter_blocks(filters: list[KinematicKF], blocks: list[np.ndarray]) -> list[KinematicState]:
    """Filter one block per filter, jointly where possible; same result as each ``filter_block``.

    When every filter is steady, initialised, shares one model and every block
    is finite, the columns of all blocks run through one vectorised recursion
    (one call instead of one per console, which matters for short blocks).
    """
    blocks = [np.asarray(b, dtype=float) for b in blocks]
    joint = (
        len(filters) > 1
        and all(f.steady and f.initialized and f.model is filters[0].model for f in filters)
        and len({b.shape[0] for b in blocks}) == 1
        and all(b.ndim == 2 and b.shape[1] == f.dims for f, b in zip(filters, blocks))
        and all(np.isfinite(b).all() for b in blocks)
    )
    if not joint:
        return [f.filter_block(b) for f, b in zip(filters, blocks)]
    f0 = filters[0]
    X = _steady_recursion(f0, np.concatenate([f._x for f in filters], axis=1), np.concatenate(blocks, axis=1))
    out = []
    c = 0
    for f in filters:
        part = X[:, :, c : c + f.dims]
        c += f.dims
        f._x = part[:, -1].copy()
        phys = part * f0._inv_scale[:, :, None]
        out.append(KinematicState(pos=phys[0], vel=phys[1], acc=phys[2], jerk=phys[3]))
    return out


def _steady_recursion(kf: KinematicKF, x: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """``x_n = A x_{n-1} + K z_n`` over a finite block, from the state ``x`` (4, D); scaled states (4, N, D).

    Offset by the current position so the recursion starts near zero (a constant position is a fixed
    point of the filter), which keeps rounding small far from the origin.
    """
    offset = x[0].copy()
    x0 = x.copy()
    x0[0] -= offset
    X = modal_recursion(kf._A, kf._K, (Z - offset)[None], y0=x0)
    X[0] += offset
    return X
