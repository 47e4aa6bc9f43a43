"""Engagement metrics: how much authority a schedule gave the trainee against what safety allowed.

The *clairvoyant per-window bound* is the most authority window k could have had without its RMSE
exceeding ε, had the trainee's samples of that window been known in advance:

.. math::

    b_k = \\min\\bigl(\\zeta,\\; \\max\\{\\omega \\in [0, 1] : a_k + 2 b'_k \\omega + c_k \\omega^2
          \\le \\varepsilon^2\\}\\bigr)
    \\;=\\; \\min(\\zeta, \\varepsilon / d_k) \\text{ against the expert,}

with :math:`a_k + 2b'_k\\omega + c_k\\omega^2 = \\Delta_k(\\omega)^2` the window's deviation at a
constant ω (:func:`~safety.filter.deviation_coefficients`) and :math:`d_k = \\mathrm{RMSE}_k(X_T - X_E)`;
a window that no ω keeps within ε has bound 0.  :math:`b_k` is the best *decision* for window k: the
largest authority held constant through it (the granularity at which the agent decides), known only
in hindsight.  The **engagement efficiency** of a run is

.. math:: \\eta = \\frac{\\sum_k \\bar\\omega_k}{\\sum_k b_k},

:math:`\\bar\\omega_k` the window's mean applied authority.  η ≤ 1 for every schedule that is constant
within each window and keeps it within ε; one that varies within a window (more ω where ‖D‖ is small)
could exceed it, which the layers, whose ramps only cut authority when the budget runs short, do not
aim at.  The other figures of a run: its mean
authority, windows over ε, the guard's cut samples, the filter's interventions, and the decision
variability, the sd of consecutive differences of the decisions (a policy that swings between 0.66
and 0 window by window scores high).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from shared_control.settings import DEFAULT_SETTINGS

from .filter import deviation_coefficients, feasible_interval

__all__ = ["window_bounds", "EngagementMetrics", "engagement_metrics", "METRIC_KEYS"]


def window_bounds(expert: np.ndarray, trainee: np.ndarray, desired: np.ndarray | None, rmse_limit: float,
                  max_authority: float = 1.0,
                  window_samples: int = DEFAULT_SETTINGS.window_samples) -> np.ndarray:
    """The clairvoyant bound b_k of every whole window of the consoles (K,), see the module's text.

    Parameters
    ----------
    expert, trainee : (N, 3) arrays
        X_E and X_T (m).
    desired : (N, 3) array or None
        X_D, the reference when given; else the expert is.
    rmse_limit : float
        ε (m).
    max_authority : float
        ζ.
    window_samples : int
        M, samples per window; a last partial window is left out.
    """
    M = int(window_samples)
    XE, XT = np.asarray(expert, dtype=float), np.asarray(trainee, dtype=float)
    K = XE.shape[0] // M
    if K < 1:
        return np.zeros(0)
    ref = None if desired is None else np.asarray(desired, dtype=float)[: K * M]
    coefs = deviation_coefficients(XE[: K * M], XT[: K * M], ref, K, 0.0)  # Δ_k(ω)² = a + 2bω + cω²
    _, _, boxes = feasible_interval(coefs, rmse_limit, max_authority, math.inf, 0.0)
    return np.array([hi if lo <= hi else 0.0 for lo, hi in boxes])  # b_k = min(ζ, ω_safe,k); 0 if none


METRIC_KEYS = ("efficiency", "mean_authority", "bound_mean", "violations", "guard_samples", "interventions",
               "decision_variability", "windows", "filter_samples", "omega_variation")
"""The fields of :class:`EngagementMetrics`, in the order the tables print them."""


@dataclass(frozen=True)
class EngagementMetrics:
    """One run's engagement figures (see the module's text)."""

    efficiency: float
    """η = Σ ω̄_k / Σ b_k over the windows run (NaN where the bound is unknown or 0 throughout)."""
    mean_authority: float
    """The mean of the windows' mean applied ω."""
    bound_mean: float
    """The mean clairvoyant bound of the same windows."""
    violations: int
    """Windows whose RMSE exceeded ε."""
    guard_samples: int
    """Samples the budget guard cut (its ramp-downs)."""
    interventions: int
    """Windows whose proposal the predictive filter changed."""
    decision_variability: float
    """The sd of consecutive differences of the decisions (0 for a constant schedule)."""
    windows: int
    """Windows run."""
    filter_samples: int = 0
    """Samples at which the predictive filter held ω below the proposal (at a window's start or inside it)."""
    omega_variation: float = 0.0
    """The mean over the windows of Σ|Δω| inside each (how much the applied authority moves: swings, chattering)."""

    def as_dict(self) -> dict:
        """The figures as a plain dict (``METRIC_KEYS``)."""
        return asdict(self)


def engagement_metrics(applied, bounds, decisions=None, *, violations: int = 0, guard_samples: int = 0,
                       interventions: int = 0, filter_samples: int = 0, omega_variation: float = 0.0
                       ) -> EngagementMetrics:
    """The engagement figures of one run.

    Parameters
    ----------
    applied : sequence of float
        ω̄_k, the mean applied authority of each window run.
    bounds : sequence of float or None
        b_k of the same windows (at least as many; extra ones are ignored), or None where unknown.
    decisions : sequence of float, optional
        The decisions (proposals) per window; the applied authorities when not given.
    violations, guard_samples, interventions, filter_samples : int
        Counted by the session.
    omega_variation : float
        The mean Σ|Δω| inside a window.
    """
    w = np.asarray(applied, dtype=float)
    n = w.size
    dec = w if decisions is None else np.asarray(decisions, dtype=float)
    if bounds is None or np.asarray(bounds).size < n:
        b = np.full(n, math.nan)
    else:
        b = np.asarray(bounds, dtype=float)[:n]
    total = float(b.sum()) if n else 0.0
    eff = float(w.sum()) / total if n and math.isfinite(total) and total > 0 else math.nan
    var = float(np.std(np.diff(dec))) if dec.size > 2 else 0.0
    return EngagementMetrics(efficiency=eff, mean_authority=float(w.mean()) if n else math.nan,
                             bound_mean=float(b.mean()) if n else math.nan, violations=int(violations),
                             guard_samples=int(guard_samples), interventions=int(interventions),
                             decision_variability=var, windows=int(n), filter_samples=int(filter_samples),
                             omega_variation=float(omega_variation))
