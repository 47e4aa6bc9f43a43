"""The analytic optimum of the engagement MDP for a stationary trainee (docs/equations.md, "Analytic optimum").

The best constant authority maximises the expected reward of Eq. (8),
``R(ω) = mean_k [ω − Δ_k(ω)]``, over ω ∈ [0, min(ζ, ω_safe)], where ω_safe is
the largest ω whose window RMSE stays ≤ ε in every window k:

* expert reference: Δ_k(ω) = ω d_k with d_k = RMSE_k(X_T − X_E), so
  ω_safe = ε / max_k d_k and, R being increasing while d_k < 1 (in the reward's
  unit), ω* = min(ζ, ε / max_k d_k);
* desired reference: Δ_k(ω)² = mean_k ‖(X_E − X_D) + ω (X_T − X_E)‖², a
  quadratic in ω; ω_safe is the smallest upper root over the windows, and R is
  concave, so ω* is found by a bounded 1-D search.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from safety import deviation_coefficients, feasible_interval
from shared_control.settings import DEFAULT_SETTINGS

__all__ = ["Optimum", "optimal_constant_authority", "optimal_engagement"]


@dataclass(frozen=True)
class Optimum:
    """The analytic optimum and what bounds it."""

    omega: float
    """ω*, the best constant authority."""
    omega_safe: float
    """The largest ω with every window RMSE ≤ ε (before the cap ζ)."""
    reward: float
    """Expected reward per window at ω* (Eq. 8, Δ in the reward's unit)."""
    infeasible_windows: int
    """Windows where no ω in [0, 1] keeps Δ ≤ ε (expert alone beyond ε); excluded from ω_safe."""


def optimal_constant_authority(expert: np.ndarray, trainee: np.ndarray, desired: np.ndarray | None,
                               rmse_limit: float, max_authority: float = 1.0,
                               window_samples: int = DEFAULT_SETTINGS.window_samples,
                               unit: float = 0.01) -> Optimum:
    """ω* for recorded or synthetic console signals (positions in metres, (N, 3))."""
    XE = np.asarray(expert, dtype=float)
    XT = np.asarray(trainee, dtype=float)
    M = int(window_samples)
    K = XE.shape[0] // M
    if K < 1:
        raise ValueError("the signals are shorter than one window")
    XE, XT = XE[: K * M], XT[: K * M]
    ref = None if desired is None else np.asarray(desired, dtype=float)[: K * M]
    coefs = deviation_coefficients(XE, XT, ref, K, 0.0)  # per window: Δ_k² = a + 2bω + cω²
    if ref is None:
        d = np.sqrt(coefs[:, 2])
        w_safe = rmse_limit / d.max() if d.max() > 0 else math.inf
        w = min(max_authority, w_safe)
        reward = float(np.mean(w - w * d / unit))
        if np.mean(d) / unit >= 1.0:  # the reward itself would prefer less authority
            w = 0.0
            reward = 0.0
        return Optimum(omega=float(w), omega_safe=float(w_safe), reward=reward, infeasible_windows=0)
    _, _, boxes = feasible_interval(coefs, rmse_limit, 1.0, math.inf, 0.0)
    feasible = [b for b in boxes if b[0] <= b[1]]
    infeasible = len(boxes) - len(feasible)
    w_safe = min((b[1] for b in feasible), default=0.0)
    lo = max((b[0] for b in feasible), default=0.0)
    top = min(max_authority, w_safe)
    a, b, c = coefs[:, 0], coefs[:, 1], coefs[:, 2]

    def neg_reward(w: float) -> float:
        delta = np.sqrt(np.maximum(a + 2 * b * w + c * w * w, 0.0))
        return -float(np.mean(w - delta / unit))

    if top <= lo:
        w = top
    else:
        res = minimize_scalar(neg_reward, bounds=(lo, top), method="bounded", options={"xatol": 1e-9})
        w = min((res.x, lo, top), key=neg_reward)
    return Optimum(omega=float(w), omega_safe=float(w_safe), reward=-neg_reward(w), infeasible_windows=infeasible)


def optimal_engagement(source, *, unit: float = 0.01) -> float:
    """ω* for a built-in :class:`~shared_control.Scenario` (its stationary trainee) or an :class:`EngagementEnv`.

    Parameters
    ----------
    source : Scenario, scenario name, or EngagementEnv (after ``reset``)
    unit : float
        Length unit of Δ in the reward (m); the paper's cm.

    Returns
    -------
    float
    """
    from shared_control import Scenario, get_scenario

    if isinstance(source, str):
        source = get_scenario(source)
    if isinstance(source, Scenario):
        tr = source.generate()
        return optimal_constant_authority(tr.expert, tr.trainee, tr.desired, source.rmse_limit,
                                          source.max_authority, source.window_samples, unit).omega
    omega = getattr(source, "omega_star", None)
    if omega is None or (isinstance(omega, float) and math.isnan(omega)):
        raise ValueError("optimal_engagement needs a Scenario, or an EngagementEnv reset on a stationary trainee")
    return float(omega)
