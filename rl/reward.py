r"""The environment's reward: Eq. (8), r = ω − Δ, with the penalties that teach the limit and the layers' cuts.

.. math::

    r_k = \bar\omega_k - \frac{\Delta_k}{u}
          - p_v \min\!\big(\max(0, \Delta_k/\varepsilon - 1), 1\big)
          - p_i\,\lvert \hat\omega_k - \omega^{\mathrm{target}}_k \rvert

with ω̄ the window's mean applied authority, Δ its RMSE, u the length unit Δ is counted in (the paper's cm),
p_v the violation penalty on the relative excess over ε (capped at one ε) and p_i the intervention penalty
on how far the safety filter moved the proposal ω̂.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["RewardConfig"]


@dataclass(frozen=True)
class RewardConfig:
    """The reward's settings (the paper's Eq. (8) and two penalties)."""

    violation_penalty: float = 20.0
    """Penalty per unit of relative excess max(0, Δ/ε − 1), the excess capped at 1 (one ε)."""
    intervention_penalty: float = 1.0
    """Penalty per unit of |proposal − filtered ω|."""
    length_unit: float = 0.01
    """Length unit of Δ in Eq. (8) (m); the paper's cm."""

    def __post_init__(self) -> None:
        for name, lo in (("violation_penalty", 0.0), ("intervention_penalty", 0.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= lo):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        u = self.length_unit
        if isinstance(u, bool) or not isinstance(u, (int, float)) or not (math.isfinite(u) and u > 0):
            raise ValueError(f"RewardConfig.length_unit (reward_length_unit) must be a finite length > 0 (m), "
                             f"got {u!r}")

    def reward(self, applied: float, deviation: float, rmse_limit: float, proposed: float, target: float) -> float:
        r"""One window's reward from its mean applied ω, its RMSE Δ (m), ε (m), the proposal and the filter's
        target.

        .. math:: r = \bar\omega - \Delta/u - p_v \min(\max(0, \Delta/\varepsilon - 1), 1)
                  - p_i |\hat\omega - \omega^{target}|
        """
        r = applied - deviation / self.length_unit  # Eq. (8): r = ω − Δ
        r -= self.violation_penalty * min(max(0.0, deviation / rmse_limit - 1.0), 1.0)
        r -= self.intervention_penalty * abs(proposed - target)
        return r
