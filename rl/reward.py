r"""The environment's reward: Eq. (8), r = ω − Δ, with the penalties that teach the limit and the layers' cuts.

.. math::

    r_k = \bar\omega_k - \frac{\Delta_k}{u}
          - p_v \min\!\big(\max(0, \Delta_k/\varepsilon - 1), 1\big)
          - p_i\,\lvert \hat\omega_k - \omega^{\mathrm{target}}_k \rvert
          - p_c\,c_k - p_s\,\lvert \hat\omega_k - \hat\omega_{k-1} \rvert

with ω̄ the window's mean applied authority, Δ its RMSE, u the length unit Δ is counted in (the paper's cm),
p_v the violation penalty on the relative excess over ε (capped at one ε), p_i the intervention penalty
on how far the safety filter moved the proposal ω̂, p_c the cut cost on the share c_k of the window's samples
the layers cut (guard-cut or filter-held) and p_s the swing cost on the proposal's change from the last
window's.  p_c = p_s = 0 (the defaults) is the paper's Eq. (8) with its two penalties: the two costs pay an
agent for using the budget evenly, where proposing the maximum leans on the layers to cut it back.

The violation penalty prices the excess relative to ε (``violation_excess="relative"``, the paper's), or in
authority (``"authority"``):

.. math::

    p_v\,\bar\omega_k \min\!\big(\max(0, 1 - \varepsilon/\Delta_k), 1/2\big)

the authority above the window's bound: against the expert, where Δ_k = ω̄_k d_k and the bound is
b_k = ε/d_k, it is exactly :math:`p_v(\bar\omega_k - b_k)`, capped where Δ_k = 2ε as the relative one is.
The relative excess of a proposal δω above b_k is δω/b_k, so its price per unit of authority is p_v/b_k:
stiffer for a trainee with a low bound than for a skilled one. Priced in authority, every trainee's windows
trade engagement against excess at the same rate (docs/results.md measures what that does to the agents).

Priced against the session (``"session"``), the excess is the authority above the session's ω*, the largest
constant authority whose every window stays within ε:

.. math::

    p_v \min\!\big(\max(0, \bar\omega_k - \omega^*), \bar\omega_k/2\big)

Each window's own bound b_k ≥ ω* spreads above ω* (a stationary trainee's by 1–4 %), and a per-window price
pays most for a quantile of the b_k, above ω*. Against ω* the mean reward of a constant ω rises up to ω* with
slope g (the engagement term's, g = 1 − mean d/u ≤ 1), falls past it with slope g − p_v, and past 2ω* (the cap)
with slope g − p_v/2: for p_v ≥ 2 ≥ 2g its optimum is ω* itself. ω* is known where
a trainee is simulated (a drawn trainee, a built-in case: privileged to the reward, never observed); where it is
not (a trainee whose samples depend on ω), the window's own bound stands in (the ``"authority"`` price).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared_control.contracts import VIOLATION_EXCESS

__all__ = ["RewardConfig", "VIOLATION_EXCESS"]



@dataclass(frozen=True)
class RewardConfig:
    """The reward's settings (the paper's Eq. (8) and two penalties)."""

    violation_penalty: float = 20.0
    """Penalty per unit of relative excess max(0, Δ/ε − 1), the excess capped at 1 (one ε)."""
    intervention_penalty: float = 1.0
    """Penalty per unit of |proposal − filtered ω|."""
    length_unit: float = 0.01
    """Length unit of Δ in Eq. (8) (m); the paper's cm."""
    cut_cost: float = 0.0
    """Cost per unit of the share of a window's samples the layers cut (0: the paper's reward)."""
    swing_cost: float = 0.0
    """Cost per unit of |ω̂_k − ω̂_{k−1}|, the proposal ζ·ω̂'s change from the last window's (0: the paper's reward)."""
    violation_excess: str = "relative"
    """How the violation penalty measures a window's excess: "relative" to ε (the paper's), in "authority" or against
    the "session"'s ω* (the ``optimum`` :meth:`reward` is given)."""

    def __post_init__(self) -> None:
        for name, lo in (("violation_penalty", 0.0), ("intervention_penalty", 0.0), ("cut_cost", 0.0),
                         ("swing_cost", 0.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= lo):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.violation_excess not in VIOLATION_EXCESS:
            raise ValueError(f"RewardConfig.violation_excess must be one of {', '.join(VIOLATION_EXCESS)}, got "
                             f"{self.violation_excess!r}")
        u = self.length_unit
        if isinstance(u, bool) or not isinstance(u, (int, float)) or not (math.isfinite(u) and u > 0):
            raise ValueError(f"RewardConfig.length_unit (reward_length_unit) must be a finite length > 0 (m), "
                             f"got {u!r}")

    def reward(self, applied: float, deviation: float, rmse_limit: float, proposed: float, target: float,
               cut_share: float = 0.0, swing: float = 0.0, optimum: float = math.nan) -> float:
        r"""One window's reward from its mean applied ω, its RMSE Δ (m), ε (m), the proposal and the filter's
        target, the share of its samples the layers cut, the proposal's change from the last window's and the
        session's ω* (``optimum``; read by the ``"session"`` excess only, NaN where unknown).

        .. math:: r = \bar\omega - \Delta/u - p_v \min(\max(0, \Delta/\varepsilon - 1), 1)
                  - p_i |\hat\omega - \omega^{target}| - p_c c - p_s |\hat\omega_k - \hat\omega_{k-1}|
        """
        r = applied - deviation / self.length_unit  # Eq. (8): r = ω − Δ
        r -= self.violation_penalty * self.excess(applied, deviation, rmse_limit, optimum)
        r -= self.intervention_penalty * abs(proposed - target)
        r -= self.cut_cost * cut_share + self.swing_cost * abs(swing)  # the budget used evenly
        return r

    def excess(self, applied: float, deviation: float, rmse_limit: float, optimum: float = math.nan) -> float:
        r"""The window's excess the violation penalty multiplies: :math:`\min(\max(0, \Delta/\varepsilon - 1), 1)`
        ("relative"), :math:`\bar\omega \min(\max(0, 1 - \varepsilon/\Delta), 1/2)` ("authority"; 0 at Δ = 0),
        or :math:`\min(\max(0, \bar\omega - \omega^*), \bar\omega/2)` ("session", ω* the ``optimum``; the
        "authority" excess where it is NaN)."""
        if self.violation_excess == "relative":
            return min(max(0.0, deviation / rmse_limit - 1.0), 1.0)
        if self.violation_excess == "session" and math.isfinite(optimum):
            return min(max(0.0, applied - optimum), 0.5 * applied)
        if deviation <= rmse_limit:
            return 0.0
        return applied * min(1.0 - rmse_limit / deviation, 0.5)  # the authority above the bound, ω̄ − b
