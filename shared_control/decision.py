"""The one window decision: observation → Eq. (6) → the layers' bounds → the decision's feedback.

Every decision of the loop, in a simulated session, in the environment (which steps one) and in the
live server's decider, is taken by :class:`DecisionStage`, in three steps:

1. when a window closes, :meth:`DecisionStage.seen` says what the next observation reports of it:
   the applied ω and Δ, or, where a safety layer lowered the window's authority below its decision
   (:func:`layers_cut`), the decision's own (:func:`~shared_control.window.decision_feedback`);
2. :meth:`DecisionStage.observation` makes the policy's input (Φ_Δ, ω, Δ/ε), with the forecast
   observation's five more where ``SessionConfig.observation`` is "forecast" (:mod:`shared_control.observation`);
3. :meth:`DecisionStage.take` turns the policy's action ω̂ into the proposal

   .. math:: \\hat\\omega_R = \\zeta\\,\\hat\\omega \\qquad \\text{(Eq. 6)}

   and lets each decision bound (the predictive filter) bound it in turn (``decide(proposed, previous,
   ctx)``) on a :class:`~shared_control.contracts.DecisionContext` holding the session's settings (ε, ζ, dt,
   the window, the rate limit, the continuity contract), both consoles' Kalman states and the last window's
   samples (:class:`LookBack`).  The result is the window's target; the core moves ω towards it.
"""

from __future__ import annotations

import math

import numpy as np

from .contracts import DecisionContext, SessionConfig, WindowResult
from .observation import ForecastHistory, make_observation
from .window import WindowAccumulator, decision_feedback

__all__ = ["LookBack", "DecisionStage", "layers_cut"]


class LookBack:
    """The last window's samples as the next decision sees them: X_E, the trainee as fused, the reference,
    ‖D‖² and the applied ω per sample, each written in place as the window runs (M rows). A session with no
    safety layer at all and no forecast history skips a whole-window block without a bridged sample: nothing reads
    that window's rows (they keep the last window that was written)."""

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


def layers_cut(window: WindowResult) -> bool:
    """Whether a safety layer lowered a window's authority below its decision ζ·ω̂: the filter's target below
    the proposal (at the window's start, or in a re-projection inside it), a guard cut, a bridged trainee sample
    (its authority decays), or no decision in time (the station's time-out: the expert alone)."""
    return bool(window.guard_samples or window.trainee_faults or window.timed_out or window.filter_samples
                or window.omega_target < window.proposed)


class DecisionStage:
    """Takes each window's decision (see the module's text).

    Parameters
    ----------
    config : SessionConfig
        The session's settings: the one source of ε, ζ, dt, the window, the rate limit and the contract, and
        the reference kind and the feedback mode.
    safety : list of DecisionBound
        Their ``decide`` bounds the proposal, in order.
    """

    def __init__(self, config: SessionConfig, safety: list) -> None:
        self.config = config
        self.safety = safety
        self.last_context: DecisionContext | None = None
        """The context the layers bounded the last decision on (None before the first)."""
        self.history = ForecastHistory() if config.observation != "paper" else None
        """What the forecast (and worst) observation keeps of the closed windows (None for the paper's)."""

    def reset(self) -> None:
        """A new session: no window has closed."""
        self.last_context = None
        if self.history is not None:
            self.history.reset()

    def seen(self, window: WindowResult, omega_last: float, look_back: LookBack) -> tuple[float, float]:
        """``(ω, Δ)`` the next observation reports of a window that closed with ω = ``omega_last``: the applied
        ones, or the decision's own where :func:`layers_cut` (unless ``SessionConfig.feedback`` is "applied").
        The forecast observation's history takes the window here."""
        n, lb = window.samples, look_back
        if self.history is not None:
            self.history.close(lb.expert[:n], lb.trainee[:n], lb.reference[:n], window.cut_samples)
        if self.config.feedback != "decision" or not layers_cut(window):
            return float(omega_last), window.delta
        offset = None if self.config.reference == "expert" else lb.expert[:n] - lb.reference[:n]
        return decision_feedback(window.delta, window.proposed, omega_last, lb.omega[:n],
                                 lb.trainee[:n] - lb.expert[:n], offset)

    def observation(self, phi: float, seen: tuple[float, float], rmse_limit: float | None = None) -> np.ndarray:
        """The policy's input ``[Φ_Δ, ω, Δ/ε]`` from the skill and what :meth:`seen` reported (ε: the session's,
        or a tighter one an instructor set), then the forecast observation's five where it is configured."""
        omega, delta = seen
        eps = self.config.rmse_limit if rmse_limit is None else rmse_limit
        return make_observation(self.config.observation, phi, omega, delta / eps, self.history, eps)

    def context(self, look_back: LookBack, expert_state, trainee_state, reference_state,
                rmse_limit: float | None = None) -> DecisionContext:
        """What the decision bounds see: the session's settings, both consoles' Kalman states, the last window."""
        cfg = self.config
        return DecisionContext(
            dt=cfg.dt, window_samples=cfg.window_samples, rmse_limit=cfg.rmse_limit if rmse_limit is None else
            rmse_limit, max_authority=cfg.max_authority, rate_limit=cfg.rate_limit, expert_state=expert_state,
            trainee_state=trainee_state, reference_state=reference_state, last_expert=look_back.expert,
            last_trainee=look_back.trainee, last_reference=look_back.reference, reference=cfg.reference,
            last_deviation_sq=look_back.deviation_sq, continuity=cfg.continuity,
        )

    def take(self, index: int, observation: np.ndarray, action: float, omega_now: float, look_back: LookBack,
             expert_state, trainee_state, reference_state, rmse_limit: float | None = None) -> WindowAccumulator:
        """Window ``index``'s decision on ``action`` (ω̂): the window's accumulator, opened with its target.

        The proposal is ζ·ω̂ (Eq. 6); each decision bound bounds it in turn, a change from ``omega_now`` (the
        applied ω); the target is what they allow, in [0, proposal].
        """
        a = float(action)
        if not (math.isfinite(a) and 0.0 <= a <= 1.0):
            raise ValueError(f"authority action ω̂ must lie in [0, 1], got {action!r}")
        proposed = self.config.max_authority * a  # Eq. (6): ζ·ω̂
        omega, info = proposed, {"intervened": False, "fallback": False}
        if self.safety:
            ctx = self.context(look_back, expert_state, trainee_state, reference_state, rmse_limit)
            self.last_context = ctx
            for layer in self.safety:
                omega, rec = layer.decide(omega, omega_now, ctx)
                info["intervened"] |= bool(rec.get("intervened", False))
                info["fallback"] |= bool(rec.get("fallback", False))
                info.update({k: v for k, v in rec.items() if k not in ("intervened", "fallback")})
            omega = min(max(float(omega), 0.0), proposed) if math.isfinite(omega) else 0.0
        return WindowAccumulator(index, observation, action, proposed, omega, info, omega_now)
