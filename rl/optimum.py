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
from scipy.optimize import brentq, minimize_scalar

from safety import deviation_coefficients, feasible_interval
from shared_control.settings import DEFAULT_SETTINGS

from .reward import RewardConfig

__all__ = ["Optimum", "optimal_constant_authority", "optimal_engagement", "reward_optimum", "reward_optimal_engagement"]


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
    """ω* for recorded or synthetic console signals (positions in metres, (N, 3)).

    A window holding a missing sample (a NaN row, as a recording keeps a gap) has no RMSE to bound: it is left out,
    as a window the expert alone takes over ε is; with no complete window ω* is NaN.
    """
    XE = np.asarray(expert, dtype=float)
    XT = np.asarray(trainee, dtype=float)
    M = int(window_samples)
    K = XE.shape[0] // M
    if K < 1:
        raise ValueError("the signals are shorter than one window")
    XE, XT = XE[: K * M], XT[: K * M]
    ref = None if desired is None else np.asarray(desired, dtype=float)[: K * M]
    coefs = _complete_windows(deviation_coefficients(XE, XT, ref, K, 0.0))  # per window: Δ_k² = a + 2bω + cω²
    if not len(coefs):
        return Optimum(omega=math.nan, omega_safe=math.nan, reward=math.nan, infeasible_windows=0)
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


def _complete_windows(coefs: np.ndarray) -> np.ndarray:
    """The rows of ``deviation_coefficients`` of the windows without a missing (non-finite) sample."""
    return coefs[np.isfinite(coefs).all(axis=1)]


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


def reward_optimum(expert: np.ndarray, trainee: np.ndarray, desired: np.ndarray | None, rmse_limit: float,
                   reward=None, max_authority: float = 1.0,
                   window_samples: int = DEFAULT_SETTINGS.window_samples) -> float:
    r"""The constant authority the training reward itself pays most for, on the session without layers.

    ω* is the largest ω whose *every* window stays within ε. The reward an agent learns from charges a
    violation by how far it goes, window by window (:class:`rl.reward.RewardConfig`), so a trainee whose window
    RMSEs spread rewards a constant above ω*: a few windows over ε cost less than the engagement every other
    window gains. This is that constant, the target an agent trained on the reward is pulled to:

    .. math::

        \bar r(\omega) = \frac{1}{K} \sum_k \Big[\omega - \frac{\Delta_k(\omega)}{u}
            - p_v \min\!\big(\max(0, \Delta_k(\omega)/\varepsilon - 1), 1\big)\Big],
        \qquad \omega \in [0, \zeta]

    with Δ_k(ω) = RMSE_k((X_E − X_ref) + ω (X_T − X_E)) (the filter, the cuts and the swing terms are zero
    for a constant ω without layers).  With the excess priced against the session
    (``reward.violation_excess == "session"``) the penalty is :math:`p_v \min(\max(0, \omega - \omega^*),
    \omega/2)` for every window, ω* from :func:`optimal_constant_authority`: linear between 0, ω*, 2ω* and ζ,
    where the rest of r̄ is concave, so each of those segments holds one maximum (a bounded search).

    Why it is exact: Δ_k is the norm of an affine function of ω, so it is convex, and between two consecutive
    points where some Δ_k crosses ε or 2ε the set of penalised windows is fixed, so r̄ is concave there. Its
    maximum is at one of those points, at an end, or where r̄' = 0 inside a segment, found by root finding
    (r̄' falls through the segment).

    With the excess priced in authority (``reward.violation_excess == "authority"``) a penalised window costs
    :math:`p_v\,\omega (1 - \varepsilon/\Delta_k(\omega))` (:math:`p_v\,\omega/2` past 2ε). Against the
    expert that is :math:`p_v(\omega - b_k)`, linear, and the argument above holds as it stands. Against a
    desired trajectory :math:`\omega/\Delta_k(\omega)` need not be concave, so each segment is also searched
    on a grid of 64 steps and its best point refined by a bounded search: exact to the search's tolerance
    wherever a segment holds one maximum per grid step.

    Parameters
    ----------
    expert, trainee : ndarray (N, 3)
        The consoles (m).
    desired : ndarray (N, 3) or None
        The desired trajectory, or None for the expert reference.
    rmse_limit : float
        ε (m).
    reward : RewardConfig, optional
        The reward's settings (default: ``RewardConfig()``, the per-case training's).
    max_authority : float
        ζ.
    window_samples : int
        Samples per window.

    Returns
    -------
    float
    """
    cfg = reward if reward is not None else RewardConfig()
    XE, XT = np.asarray(expert, dtype=float), np.asarray(trainee, dtype=float)
    M = int(window_samples)
    K = XE.shape[0] // M
    if K < 1:
        raise ValueError("the signals are shorter than one window")
    ref = None if desired is None else np.asarray(desired, dtype=float)[: K * M]
    coefs = _complete_windows(deviation_coefficients(XE[: K * M], XT[: K * M], ref, K, 0.0))  # Δ_k² = a + 2bω + cω²
    if not len(coefs):
        return math.nan
    a, b, c = coefs[:, 0], coefs[:, 1], coefs[:, 2]
    eps, u, pv, top = float(rmse_limit), cfg.length_unit, cfg.violation_penalty, float(max_authority)

    def delta(w: float) -> np.ndarray:
        return np.sqrt(np.maximum(a + 2.0 * b * w + c * w * w, 0.0))

    if cfg.violation_excess == "session":
        star = optimal_constant_authority(XE, XT, desired, eps, top, M, u).omega
        if math.isfinite(star):
            return _session_optimum(delta, u, pv, top, star)
    authority = cfg.violation_excess != "relative"  # "session" without a known ω*: RewardConfig.excess's fallback

    def excess(w: float, d: np.ndarray) -> np.ndarray:  # RewardConfig.excess, every window at once
        if not authority:
            return np.clip(d / eps - 1.0, 0.0, 1.0)
        over = np.divide(eps, d, out=np.ones_like(d), where=d > eps)
        return w * np.clip(1.0 - over, 0.0, 0.5)

    def mean_reward(w: float) -> float:
        d = delta(w)
        return float(np.mean(w - d / u - pv * excess(w, d)))  # Eq. (8) and its penalty

    def slope(w: float, penalised: np.ndarray, capped: np.ndarray) -> float:  # r̄'(ω), the segment's windows
        d = delta(w)
        dd = np.divide(b + c * w, d, out=np.zeros_like(d), where=d > 0)
        if not authority:
            return float(1.0 - np.mean(dd / u + pv * penalised * dd / eps))
        safe = np.where(d > 0, d, 1.0)
        inside = 1.0 - eps / safe + w * eps * dd / (safe * safe)  # d/dω [ω (1 − ε/Δ)]
        return float(1.0 - np.mean(dd / u + pv * (penalised * inside + capped * 0.5)))

    points = [0.0, top]
    for level in (eps, 2.0 * eps):  # where a window's Δ_k(ω) crosses ε or 2ε: c ω² + 2b ω + (a − level²) = 0
        disc = b * b - c * (a - level * level)
        ok = (c > 0) & (disc >= 0)
        r, cc = np.sqrt(np.where(ok, disc, 0.0)), np.where(ok, c, 1.0)
        for root in ((-b - r) / cc, (-b + r) / cc):
            points.extend(float(x) for x in root[ok] if 0.0 < x < top)
    points = sorted(set(points))
    candidates = list(points)
    for lo, hi in zip(points[:-1], points[1:]):
        d_mid = delta(0.5 * (lo + hi))
        penalised = ((d_mid > eps) & (d_mid < 2.0 * eps)).astype(float)
        capped = (d_mid >= 2.0 * eps).astype(float)
        s_lo, s_hi = slope(lo, penalised, capped), slope(hi, penalised, capped)
        if s_lo > 0.0 > s_hi:  # an interior maximum of the concave segment
            candidates.append(brentq(slope, lo, hi, args=(penalised, capped), xtol=1e-12))
        if authority and ref is not None and penalised.any():  # ω/Δ_k(ω) need not be concave: search the segment
            grid = np.linspace(lo, hi, 65)
            j = int(np.argmax([mean_reward(w) for w in grid]))
            best = minimize_scalar(lambda w: -mean_reward(w), bounds=(grid[max(j - 1, 0)], grid[min(j + 1, 64)]),
                                   method="bounded", options={"xatol": 1e-12})
            candidates += [float(grid[j]), float(best.x)]
    return float(max(candidates, key=mean_reward))


def _session_optimum(delta, u: float, pv: float, top: float, star: float) -> float:
    """:func:`reward_optimum` for the excess priced against the session's ω* (``star``); ``delta(ω)`` the windows'
    RMSEs at a constant ω (reward_optimum's)."""

    def mean_reward(w: float) -> float:
        return float(np.mean(w - delta(w) / u)) - pv * min(max(0.0, w - star), 0.5 * w)  # Eq. (8) and its penalty

    points = sorted({0.0, top, *(x for x in (star, 2.0 * star) if 0.0 < x < top)})
    candidates = list(points)
    for lo, hi in zip(points[:-1], points[1:]):  # concave on each segment: one maximum
        best = minimize_scalar(lambda w: -mean_reward(w), bounds=(lo, hi), method="bounded",
                               options={"xatol": 1e-12})
        candidates.append(float(best.x))
    return float(max(candidates, key=mean_reward))


def reward_optimal_engagement(source, reward=None) -> float:
    """:func:`reward_optimum` for a built-in :class:`~shared_control.Scenario` (or its name): the constant its
    training reward pays most for, beside ω* (:func:`optimal_engagement`)."""
    from shared_control import Scenario, get_scenario

    sc = get_scenario(source) if isinstance(source, str) else source
    if not isinstance(sc, Scenario):
        raise TypeError(f"reward_optimal_engagement needs a Scenario or a scenario name, got {type(source).__name__}")
    tr = sc.generate()
    return reward_optimum(tr.expert, tr.trainee, tr.desired, sc.rmse_limit, reward, sc.max_authority,
                          sc.window_samples)
