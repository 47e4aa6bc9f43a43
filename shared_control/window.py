"""One decision window as it runs: the decision that opened it, the sums its samples add, and its result.

A :class:`WindowAccumulator` is opened by each decision of the session loop
(:meth:`~shared_control.session.TrainingSession.decide`), takes every block of
samples (:meth:`~WindowAccumulator.add_block`) or single sample
(:meth:`~WindowAccumulator.add_one`) of its window, and is closed into a
:class:`~shared_control.contracts.WindowResult` at the window's end or when the
session stops.  The deviation of Eq. (9) is the root of its mean squared error:

.. math:: \\Delta = \\sqrt{\\tfrac{1}{M}\\textstyle\\sum_{k=1}^{M} \\lVert X_{out,k} - X_{ref,k} \\rVert^2}

A window cut short (the session stopped in it) is *partial*: its Δ is over the
samples it had, and it is a violation only when they overspent the whole
window's budget M ε², which is what the safety guarantee bounds.
"""

from __future__ import annotations

import math

import numpy as np

from .contracts import WindowResult

__all__ = ["WindowAccumulator", "decision_feedback", "quadratic_interval"]


def quadratic_interval(a: float, b: float, c: float, eps2: float) -> tuple[float, float]:
    """{ω : a + 2bω + cω² ≤ ε²} as (lo, hi); (inf, -inf) if empty. c ≥ 0 (convex): a window's mean squared
    error a + 2bω + cω² (a = ‖E‖², b = E·D, c = ‖D‖² over it) within ε², as the filter and the forecast
    observation solve it."""
    if c <= 1e-300:
        if abs(b) <= 1e-300:
            return (-math.inf, math.inf) if a <= eps2 else (math.inf, -math.inf)
        root = (eps2 - a) / (2 * b)
        return (-math.inf, root) if b > 0 else (root, math.inf)
    disc = b * b - c * (a - eps2)
    if disc < 0:
        return (math.inf, -math.inf)
    s = math.sqrt(disc)
    return ((-b - s) / c, (-b + s) / c)


class WindowAccumulator:
    """The running sums of one decision window (a typed record; the session owns one at a time).

    Parameters
    ----------
    index : int
        The window's number in the session (0-based).
    observation : ndarray (3,)
        The observation the decision was taken on.
    action, proposed, target : float
        The policy's ω̂, the proposal ζ·ω̂ (Eq. 6) and the target the safety layers allowed.
    info : dict
        The layers' record of the decision (``intervened``, ``fallback``, solver details).
    omega_before : float, optional
        ω at the sample before the window's first (its ``variation`` counts the first step from it).
    """

    __slots__ = ("index", "observation", "action", "proposed", "target", "info", "samples", "sumsq", "omega_sum",
                 "guard", "faults", "filtered", "cut", "variation", "_last")

    def __init__(self, index: int, observation: np.ndarray, action: float, proposed: float, target: float,
                 info: dict, omega_before: float = math.nan) -> None:
        self.index, self.observation, self.info = index, observation, info
        self.action, self.proposed, self.target = float(action), float(proposed), float(target)
        self.samples = 0  # samples taken so far: the next sample's index in the window
        self.sumsq = 0.0  # Σ‖X_out − X_ref‖² so far (m²)
        self.omega_sum = 0.0  # Σ ω applied so far
        self.guard = 0  # samples at which the budget guard lowered ω
        self.faults = 0  # trainee samples bridged (screened or unusable)
        self.filtered = 0  # samples at which the filter held the target below the proposal
        self.cut = 0  # samples at which either did (each counted once)
        self.variation = 0.0  # Σ|Δω| over the window's samples (from the ω before its first)
        self._last = float(omega_before)  # ω at the last sample added (before the first: the ω it starts from)

    def add_block(self, omega: np.ndarray, sq: np.ndarray, steps: np.ndarray | None = None) -> None:
        """Take a block's applied authority (n,) and squared errors ‖X_out − X_ref‖² (n,); ``steps``, optional:
        |Δω| between its samples (n − 1,), as ``np.abs(np.diff(omega))`` (computed when not given)."""
        self.sumsq += float(sq.sum())
        self.omega_sum += float(omega.sum())
        self.samples += int(omega.shape[0])
        if omega.shape[0]:
            if steps is None:
                steps = np.abs(np.diff(omega))
            self.variation += float(steps.sum()) + (abs(float(omega[0]) - self._last) if self._last == self._last
                                                    else 0.0)
            self._last = float(omega[-1])

    def add_one(self, omega: float, sq: float) -> None:
        """:meth:`add_block` for one sample."""
        self.sumsq += sq
        self.omega_sum += omega
        self.samples += 1
        if self._last == self._last:
            self.variation += abs(omega - self._last)
        self._last = omega

    def close(self, window_samples: int, rmse_limit: float, skill: float, omega_last: float,
              stopped: bool) -> WindowResult:
        """The window's result (Eq. 9), judged against its budget M ε² (see the module's text)."""
        n = max(self.samples, 1)
        delta = math.sqrt(self.sumsq / n)  # Eq. (9), RMSE over the window's samples
        over = math.sqrt(self.sumsq / window_samples) > rmse_limit * (1 + 1e-9)  # Σ‖e‖² > M ε²
        return WindowResult(
            index=self.index, observation=self.observation, action=self.action, proposed=self.proposed,
            omega_target=self.target, omega_mean=self.omega_sum / n, omega_last=omega_last, delta=delta,
            cost=max(0.0, delta - rmse_limit), violation=over, skill=skill, intervened=self.info["intervened"],
            fallback=self.info["fallback"], guard_samples=self.guard, trainee_faults=self.faults,
            filter_samples=self.filtered, omega_variation=self.variation, cut_samples=self.cut,
            samples=self.samples, stopped=stopped, filter_info=self.info, partial=self.samples < window_samples,
        )


def decision_feedback(delta: float, proposed: float, omega_last: float, omega: np.ndarray, deviation: np.ndarray,
                      offset: np.ndarray | None = None) -> tuple[float, float]:
    r"""The (ω, Δ) of the next observation as the window's decision made them, the layers' cuts taken out.

    Where a safety layer lowered the authority below the decision :math:`p = \zeta\hat\omega` (the filter's
    target, the guard's ramp-down, a bridged trainee sample's decay), the applied ω and Δ say what the
    layers did, not what the decision did.  The agent learned without the layers, so fed those it reads
    a cut as its own choice and its decisions drift by the cut (measured: 0.025 of ω on case II-1).
    Per sample the decision would have applied :math:`u_i = \max(\omega_i, p)`; with
    :math:`D_i = X_{T,i} - X_{E,i}` (the trainee as fused) and :math:`E_i = X_{E,i} - X_{ref,i}`, the
    fused deviation is :math:`\lVert E_i + \omega D_i \rVert^2 = \lVert E_i\rVert^2 + 2\omega D_i\cdot E_i
    + \omega^2 \lVert D_i\rVert^2`, so

    .. math::

        \Delta_u^2 = \Delta^2 + \frac{1}{n}\sum_i (u_i - \omega_i)\left[(u_i + \omega_i)\lVert D_i\rVert^2
        + 2\,D_i\cdot E_i\right], \qquad \omega_u = \max(\omega_{last}, p)

    which keeps the part of Δ the fusion does not explain (the slave's tracking) and equals Δ where no
    sample was cut.  It changes only what the agent observes: the layers bound whatever it then proposes,
    so the safety guarantee does not depend on it.

    Parameters
    ----------
    delta : float
        The window's Δ as applied (Eq. 9, m).
    proposed : float
        The decision ζ·ω̂ (Eq. 6).
    omega_last : float
        ω at the window's end.
    omega : ndarray (n,)
        ω applied per sample.
    deviation : ndarray (n, 3)
        D per sample, the trainee as fused minus X_E (m).
    offset : ndarray (n, 3), optional
        E = X_E − X_ref per sample (m); None for the expert reference (E = 0).

    Returns
    -------
    (ω_u, Δ_u)
    """
    w = np.asarray(omega, dtype=float)
    D = np.asarray(deviation, dtype=float)
    if w.size == 0:
        return max(float(omega_last), float(proposed)), float(delta)
    cut = np.maximum(proposed - w, 0.0)  # u_i − ω_i
    inner = (2.0 * w + cut) * np.einsum("ij,ij->i", D, D)  # (u_i + ω_i)‖D_i‖²
    if offset is not None:
        inner += 2.0 * np.einsum("ij,ij->i", D, np.asarray(offset, dtype=float))  # 2 D_i·E_i
    extra = float(np.dot(cut, inner)) / w.size
    return max(float(omega_last), float(proposed)), math.sqrt(max(delta * delta + extra, 0.0))
