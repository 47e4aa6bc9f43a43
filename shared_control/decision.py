"""The decision at each window's start: the policy's action, the proposal of Eq. (6), the layers' bound.

At the start of window k the session asks the policy for ω̂ on the observation
(Φ_Δ, ω, Δ/ε) (:func:`~shared_control.contracts.clip_observation`), turns it into
the proposal

.. math:: \\hat\\omega_R = \\zeta\\,\\hat\\omega \\qquad \\text{(Eq. 6)}

and lets each safety layer bound it in turn (``decide(proposed, previous, ctx)``:
the predictive filter), on a :class:`~shared_control.contracts.DecisionContext`
holding the session's ε, ζ, dt, window and rate limit, both consoles' Kalman
states and the last window's samples (:class:`LookBack`).  The result is the
window's target; the authority moves towards it within the continuity contract.
"""

from __future__ import annotations

import math

import numpy as np

from .contracts import DecisionContext, SessionConfig
from .window import WindowAccumulator

__all__ = ["LookBack", "DecisionStage"]


class LookBack:
    """The last window's samples as the next decision sees them: X_E, the trainee as fused, the reference,
    ‖D‖² and the applied ω per sample, each written in place as the window runs (M rows)."""

    __slots__ = ("expert", "trainee", "reference", "deviation_sq", "omega")

    def __init__(self, window_samples: int) -> None:
        self.expert, self.trainee, self.reference = (np.zeros((window_samples, 3)) for _ in range(3))
        self.deviation_sq = np.zeros(window_samples)
        self.omega = np.zeros(window_samples)

    def put_one(self, i: int, xe: np.ndarray, xt: np.ndarray, x_ref: np.ndarray, dd: float, omega: float) -> None:
        """Sample ``i`` of the window: positions (3,), ‖D‖² and ω."""
        self.expert[i], self.trainee[i], self.reference[i], self.deviation_sq[i] = xe, xt, x_ref, dd
        self.omega[i] = omega

    def put_block(self, i0: int, XE: np.ndarray, XT: np.ndarray, X_ref: np.ndarray, dd: np.ndarray,
                  omega: np.ndarray) -> None:
        """Samples ``i0 …`` of the window: positions (n, 3), ‖D‖² (n,) and ω (n,)."""
        k = slice(i0, i0 + XE.shape[0])
        self.expert[k], self.trainee[k], self.reference[k], self.deviation_sq[k] = XE, XT, X_ref, dd
        self.omega[k] = omega


class DecisionStage:
    """Takes each window's decision (see the module's text).

    Parameters
    ----------
    config : SessionConfig
        The session's settings: the one source of ε, ζ, dt, the window and the rate limit.
    safety : list of SafetyLayer
        Their ``decide`` bounds the proposal, in order.
    """

    def __init__(self, config: SessionConfig, safety: list) -> None:
        self.config = config
        self.safety = safety
        self.last_context: DecisionContext | None = None
        """The context the layers bounded the last decision on (None before the first)."""

    def take(self, index: int, observation: np.ndarray, action: float, authority, look_back: LookBack,
             expert_state, trainee_state, reference_state) -> WindowAccumulator:
        """Window ``index``'s decision on ``action`` (ω̂): the window's accumulator, opened with its target.

        ``authority`` (:class:`~shared_control.fusion.Authority`) gives the current ω the layers bound a change
        from; the proposal is ζ·ω̂ (Eq. 6), the target what the layers allow of it.
        """
        a = float(action)
        if not (math.isfinite(a) and 0.0 <= a <= 1.0):
            raise ValueError(f"authority action ω̂ must lie in [0, 1], got {action!r}")
        proposed = self.config.max_authority * a  # Eq. (6): ζ·ω̂
        omega, info = proposed, {"intervened": False, "fallback": False}
        if self.safety:
            cfg = self.config
            ctx = DecisionContext(
                dt=cfg.dt, window_samples=cfg.window_samples, rmse_limit=cfg.rmse_limit,
                max_authority=cfg.max_authority, rate_limit=cfg.rate_limit, expert_state=expert_state,
                trainee_state=trainee_state, reference_state=reference_state, last_expert=look_back.expert,
                last_trainee=look_back.trainee, last_reference=look_back.reference, reference=cfg.reference,
                last_deviation_sq=look_back.deviation_sq, continuity=cfg.continuity,
            )
            self.last_context = ctx
            for layer in self.safety:
                omega, rec = layer.decide(omega, authority.omega, ctx)
                info["intervened"] |= bool(rec.get("intervened", False))
                info["fallback"] |= bool(rec.get("fallback", False))
                info.update({k: v for k, v in rec.items() if k not in ("intervened", "fallback")})
        return WindowAccumulator(index, observation, action, proposed, omega, info)
