"""Vectorised linear recursions ``y_n = M y_{n-1} + B u_n`` in modal coordinates.

A 4×4 recursion run over 10⁵–10⁶ samples in a Python loop costs seconds.  In
the eigenbasis of ``M`` it splits into independent first-order recursions; a
complex-conjugate pair of modes is run as one real second-order IIR filter, so
``scipy.signal.lfilter`` does all the sequential work in C on real data.  The
closed-loop matrices of the constant-jerk filter and smoother have distinct
eigenvalues strictly inside the unit circle (a Butterworth-like pattern), so
the eigenbasis is well conditioned and the result equals the sequential
recursion to rounding (tested to 1e-9 relative).

Arrays are channel-first: states ``(S, N, D)``, inputs ``(m, N, D)``; D
independent columns (the axes) share one recursion.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["modal_recursion"]


@lru_cache(maxsize=128)
def _eig(key: bytes, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    M = np.frombuffer(key, dtype=float).reshape(n, n)
    lam, V = np.linalg.eig(M)
    if np.linalg.cond(V) > 1e8:
        raise np.linalg.LinAlgError("recursion matrix is too close to defective for the modal form")
    if np.any(np.abs(lam) >= 1.0):
        raise np.linalg.LinAlgError("recursion matrix is not stable (an eigenvalue on or outside the unit circle)")
    return lam, V, np.linalg.inv(V)


def modal_recursion(
    M: np.ndarray,
    B: np.ndarray,
    U: np.ndarray,
    y0: np.ndarray | None = None,
    *,
    reverse: bool = False,
) -> np.ndarray:
    """Run ``y_n = M y_{n-1} + B u_n`` for n = 0 … N−1.

    Parameters
    ----------
    M : ndarray (S, S)
        Stable recursion matrix with distinct eigenvalues.
    B : ndarray (S, m)
        Input matrix.
    U : ndarray (m, N, D)
        Real inputs; the D columns are independent signals.
    y0 : ndarray (S, D), optional
        The state before the first sample (``y_{-1}``); zero by default.
    reverse : bool
        Run backwards in time: ``y_n = M y_{n+1} + B u_n`` from n = N−1 down
        to 0, ``y0`` being ``y_N`` (what an RTS smoother needs).

    Returns
    -------
    ndarray (S, N, D), real.
    """
    from scipy.signal import lfilter

    M = np.ascontiguousarray(M, dtype=float)
    S = M.shape[0]
    m, N, D = U.shape
    lam, V, Vinv = _eig(M.tobytes(), S)
    tol = 1e-14 * max(1.0, float(np.abs(lam).max()))
    modes = [i for i in range(S) if lam[i].imag > tol]  # one of each conjugate pair
    reals = [i for i in range(S) if abs(lam[i].imag) <= tol]
    VB = Vinv @ np.asarray(B, dtype=float).reshape(S, m)
    # modal input rows: (Re, Im) for each pair, Re for each real mode
    rows = np.concatenate([np.stack([VB[i].real, VB[i].imag]) for i in modes] + [VB[reals].real])
    if reverse:
        U = U[:, ::-1]
    if m == 1 and y0 is None and not reals:
        return _scalar_input(lam, V, VB[:, 0], U[0], modes, reverse)
    Uf = np.ascontiguousarray(U).reshape(m, N * D)
    S0 = (rows @ Uf).reshape(len(rows), N, D)
    if y0 is not None:  # y_{-1} = y0 is the same as an extra input M y0 at the first sample
        c0 = (Vinv @ np.asarray(y0, dtype=float).reshape(S, D)) * lam[:, None]
        init = np.concatenate([np.stack([c0[i].real, c0[i].imag]) for i in modes] + [c0[reals].real])
        S0[:, 0] += init
    P = np.empty_like(S0)
    now = np.zeros((S, len(rows)))
    prev = np.zeros((S, len(rows)))
    for j, i in enumerate(modes):
        li, g = lam[i], V[:, i]
        # one of a conjugate pair stands for both: y += 2 Re(g w), w = s / (1 − λ q⁻¹)
        #   p = s / (1 − 2Re λ q⁻¹ + |λ|² q⁻²)  and  g w_n = g p_n − g λ̄ p_{n−1}
        den = [1.0, -2.0 * li.real, abs(li) ** 2]
        P[2 * j : 2 * j + 2] = lfilter([1.0], den, S0[2 * j : 2 * j + 2], axis=1)
        h = g * np.conj(li)
        now[:, 2 * j], now[:, 2 * j + 1] = 2.0 * g.real, -2.0 * g.imag
        prev[:, 2 * j], prev[:, 2 * j + 1] = -2.0 * h.real, 2.0 * h.imag
    for j, i in enumerate(reals):
        r = 2 * len(modes) + j
        P[r] = lfilter([1.0], [1.0, -lam[i].real], S0[r], axis=0)  # w_n = λ w_{n-1} + s_n
        now[:, r] = V[:, i].real
    k = len(rows)
    Y = (now @ P.reshape(k, N * D)).reshape(S, N, D)
    if np.any(prev):
        Y[:, 1:] += (prev @ P[:, :-1].reshape(k, (N - 1) * D)).reshape(S, N - 1, D)
    return Y[:, ::-1] if reverse else Y


def _scalar_input(lam, V, c, z, modes, reverse):
    """Fast path for a scalar input per column: a pair needs one real filter, since s = c z."""
    from scipy.signal import lfilter

    N, D = z.shape
    S = V.shape[0]
    z = np.ascontiguousarray(z)
    P = np.empty((len(modes), N, D))
    now = np.zeros((S, len(modes)))
    prev = np.zeros((S, len(modes)))
    for j, i in enumerate(modes):
        li = lam[i]
        P[j] = lfilter([1.0], [1.0, -2.0 * li.real, abs(li) ** 2], z, axis=0)  # p = z / D_j
        gc = V[:, i] * c[i]  # g w_n = g c (p_n − λ̄ p_{n−1})
        hc = gc * np.conj(li)
        now[:, j] = 2.0 * gc.real
        prev[:, j] = -2.0 * hc.real
    k = len(modes)
    Y = (now @ P.reshape(k, N * D)).reshape(S, N, D)
    Y[:, 1:] += (prev @ P[:, :-1].reshape(k, (N - 1) * D)).reshape(S, N - 1, D)
    return Y[:, ::-1] if reverse else Y
