"""The server's side of a station session: skill from telemetry, and one decision per window.

A :class:`WindowDecider` is fed the station's telemetry samples (in any batches, with gaps: a lost
datagram's samples are predicted by the Kalman filters and held in the window's buffers) and, when a
window has closed, returns the decision for the next one.  The decision is the session's own
(:class:`~shared_control.decision.DecisionStage`, on the station's settings block from its HELLO): what
the next observation reports of the window (the decision's feedback where a layer cut it), the
observation (Φ_Δ, ω, Δ/ε), the policy's action ω̂, the proposal ζ·ω̂ (Eq. 6) and the predictive
filter's bound on it.  The window's samples are rebuilt from telemetry as the station's core had them:
the trainee's deviation as fused (held while a sample was bridged), ω per sample, the core's flags
(guard cuts, bridged samples, time-outs).  The per-sample safety (screening, ramps, the budget guard,
fusion) stays at the station; what is decided here only sets the station's target for a window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from rtcore import lib as _rt
from shared_control.contracts import FEEDBACK_MODES, REFERENCES, SessionConfig
from shared_control.decision import DecisionStage, LookBack
from shared_control.observation import observation_of
from shared_control.skill import OnlineSkillAssessor
from shared_control.window import WindowAccumulator

from . import protocol

__all__ = ["WindowDecider", "WindowDecision"]


@dataclass(frozen=True)
class WindowDecision:
    """A decision for ``window``, what it was made from, and what the station applied in the window before it.

    ``observation`` is what the policy saw (Φ_Δ, ω, Δ/ε, and the forecast observation's five for an agent trained
    on it): where a layer cut the last window's decision, its ω and
    Δ are the decision's own (the decision's feedback), not what was applied.  What was applied in window
    ``window − 1``, as the station's core had it (rebuilt from its telemetry), is in the ``applied_*`` fields.
    """

    window: int
    observation: tuple[float, ...]
    action: float
    proposed: float
    target: float
    intervened: bool
    skill: float
    last_delta: float
    """The RMSE of window ``window − 1`` as applied (Eq. 9, m)."""
    applied_omega: float = math.nan
    """The mean ω the station applied in window ``window − 1``."""
    applied_rmse_over_eps: float = math.nan
    """That window's RMSE over the session's ε (the HELLO's): above 1 is a window over ε."""
    guard_samples: int = 0
    """That window's samples where the station's budget guard cut ω."""
    filter_samples: int = 0
    """That window's samples where the station's filter held ω below the decision's proposal."""
    samples_lost: int = 0
    """That window's samples that did not arrive (held at the last one received)."""


POSITION_BOUND = 1e3
"""A telemetry position beyond this (m), or not finite, is no console's: the sample is taken as lost."""


def _plausible(s: protocol.Sample, zeta: float) -> bool:
    """Whether a sample's positions are finite and within :data:`POSITION_BOUND` and its ω within [0, ζ]."""
    if not (0.0 <= s.omega <= zeta + 1e-9):
        return False
    return all(abs(v) <= POSITION_BOUND for v in (*s.expert, *s.trainee, *s.reference))  # NaN fails it too


class WindowDecider:
    """Skill and decisions of one station session, from its HELLO settings.

    Parameters
    ----------
    hello : live.protocol.Hello
        The station's settings block (dt, window, ε, ζ, rate limit, contract, workspace, reference kind): the ones
        that hold.  Out of range: ``ValueError`` naming the setting.
    policy : callable
        Observation → ω̂ in [0, 1]: the paper's ``[Φ_Δ, ω, Δ/ε]``, or the forecast observation for a policy whose
        ``obs_dim`` is 8 (an agent trained with ``--observation forecast``, :mod:`shared_control.observation`).
    safety_filter : optional
        A decision bound (``decide(proposed, previous, ctx)``, :class:`safety.SafetyFilter`), or None.
    feedback : {"decision", "applied"}
        What the observation's ω and Δ report after the filter or the station's layers cut a window's
        decision, as ``SessionConfig.feedback`` (:func:`shared_control.window.decision_feedback`).
    """

    def __init__(self, hello: protocol.Hello, policy, safety_filter=None, feedback: str = "decision") -> None:
        if feedback not in FEEDBACK_MODES:
            raise ValueError(f"feedback must be one of {FEEDBACK_MODES}, got {feedback!r}")
        self.settings = hello.settings()  # the station's block, each setting in its range (else ValueError)
        self.hello = hello
        self.config = SessionConfig(settings=self.settings, reference=REFERENCES[hello.reference],
                                    feedback=feedback,
                                    observation=observation_of(policy))
        self.feedback = feedback
        self.rmse_limit = float(hello.rmse_limit)  # ε of the decisions: the HELLO's, or an instructor's tighter one
        self.policy = policy
        self.filter = safety_filter
        self.stage = DecisionStage(self.config, [] if safety_filter is None else [safety_filter])
        M = self.M = self.config.window_samples
        self.skill = OnlineSkillAssessor(self.settings.dt)
        self.look_back = LookBack(M)
        self._d = np.zeros(3)  # the deviation as fused at the last sample (the core's screen holds it when bridging)
        self._acc: WindowAccumulator | None = None
        self._timed_out = False
        self._last_sq = 0.0  # ‖X_R − X_ref‖² of the last sample received (what a lost one is held at)
        self.next_tick = 0  # the tick the skill filters have reached
        self.omega = 0.0  # the station's ω at the last sample received
        self.phi = 0.0
        self.last_delta = 0.0
        self.samples = self.predicted = self.implausible = 0
        self._lost = 0  # samples of the open window that did not arrive
        self.decisions: list[WindowDecision] = []

    def add(self, telemetry: protocol.Telemetry) -> list[WindowDecision]:
        """Take a batch of samples; returns the decisions of the windows it closed (usually none or one)."""
        out = []
        for j, s in enumerate(telemetry.samples):
            tick = telemetry.first_tick + j
            if tick < self.next_tick:
                continue  # a re-sent or reordered batch: already taken (or predicted through)
            if tick - self.next_tick > 10 * self.M:
                raise ValueError(f"telemetry jumps {tick - self.next_tick} ticks ahead; the session lost its place")
            while self.next_tick < tick:  # lost samples: the filters predict, the buffers hold
                out += self._take(self.next_tick, None)
                self.predicted += 1
            if _plausible(s, self.settings.max_authority):
                out += self._take(tick, s)
                self.samples += 1
            else:  # authentic, but not a position (a console's garbage): taken as lost, never into the filters
                out += self._take(tick, None)
                self.implausible += 1
        return out

    def _window(self) -> WindowAccumulator:
        """The open window's sums (the decision that opened it, when the decider made it)."""
        if self._acc is None:
            last = self.decisions[-1] if self.decisions else None
            if last is not None and last.window == self.next_tick // self.M:
                self._acc = WindowAccumulator(last.window, np.asarray(last.observation), 0.0, last.proposed,
                                              last.target, {"intervened": last.intervened, "fallback": False})
            else:  # a window the decider did not decide (the first one): nothing was cut of a decision of ours
                self._acc = WindowAccumulator(self.next_tick // self.M, np.zeros(3), 0.0, 0.0, 0.0,
                                              {"intervened": False, "fallback": False})
        return self._acc

    def _take(self, tick: int, s: protocol.Sample | None) -> list[WindowDecision]:
        k = tick % self.M
        acc, lb = self._window(), self.look_back
        if s is None:  # lost: the filters predict, the window's buffers hold the last sample's values
            self.skill.update(None, None)
            prev = (k - 1) % self.M
            lb.put_one(k, lb.expert[prev], lb.trainee[prev], lb.reference[prev], lb.deviation_sq[prev],
                       lb.omega[prev])
            acc.add_one(lb.omega[prev], self._last_sq)
            self._lost += 1
        else:
            xe, xt, xr = (np.asarray(v, float) for v in (s.expert, s.trainee, s.reference))
            accepted = bool(s.flags & _rt.DT_RT_ACCEPTED)
            if accepted:  # the deviation the core fused: X_T − X_E as read, else the one it held
                self._d = xt - xe
            else:
                acc.faults += 1
            acc.guard += bool(s.flags & _rt.DT_RT_GUARD)
            acc.filtered += bool(s.flags & _rt.DT_RT_FILTER)
            acc.cut += bool(s.flags & (_rt.DT_RT_GUARD | _rt.DT_RT_FILTER))
            self._timed_out |= bool(s.flags & _rt.DT_RT_DECISION_TIMEOUT)
            self.phi = self.skill.update_one(xe, xt if accepted else None)  # the samples the core accepted
            d, w = self._d, float(s.omega)
            e = xe + w * d - xr  # X_R − X_ref, Eq. (1)
            e0, e1, e2 = e.tolist()
            self._last_sq = e0 * e0 + e1 * e1 + e2 * e2
            d0, d1, d2 = d.tolist()
            lb.put_one(k, xe, xe + d, xr, d0 * d0 + d1 * d1 + d2 * d2, w)
            acc.add_one(w, self._last_sq)
            self.omega = w
        self.next_tick = tick + 1
        if k == self.M - 1:
            return [self._decide(tick // self.M + 1)]
        return []

    def _decide(self, window: int) -> WindowDecision:
        res = self._acc.close(self.M, self.rmse_limit, self.phi, self.omega, False)
        res = replace(res, timed_out=self._timed_out)
        self._acc, self._timed_out, lost = None, False, self._lost
        self._lost = 0
        self.last_delta = res.delta  # Eq. (9), over what arrived and was held
        seen = self.stage.seen(res, self.omega, self.look_back)  # the session's rule: the decision's feedback
        obs_arr = self.stage.observation(self.phi, seen, self.rmse_limit)
        obs = tuple(obs_arr.tolist())
        a = float(self.policy(obs_arr.astype(np.float32)))
        action = min(max(a, 0.0), 1.0) if math.isfinite(a) else 0.0
        acc = self.stage.take(window, obs_arr, action, self.omega, self.look_back, self.skill.expert_state(),
                              self.skill.trainee_state(), None, self.rmse_limit)
        d = WindowDecision(window, obs, action, acc.proposed, acc.target, bool(acc.info["intervened"]), self.phi,
                           self.last_delta, applied_omega=res.omega_mean,
                           applied_rmse_over_eps=res.delta / float(self.hello.rmse_limit),
                           guard_samples=res.guard_samples, filter_samples=res.filter_samples, samples_lost=lost)
        self.decisions.append(d)
        return d
