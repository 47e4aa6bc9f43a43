"""The server's side of a station session: skill from telemetry, and one decision per window.

A :class:`WindowDecider` is fed the station's telemetry samples (in any batches, with gaps: a lost
datagram's samples are predicted by the Kalman filters and held in the window's buffers) and, when a
window has closed, returns the decision for the next one: the observation (Φ_Δ, ω, Δ/ε), the
policy's action ω̂, the proposal ζ·ω̂ (Eq. 6) and the predictive filter's bound on it.  The per-sample
safety (screening, ramps, the budget guard, fusion) stays at the station; what is decided here only
sets the station's target for a window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared_control.contracts import FEEDBACK_MODES, DecisionContext, clip_observation
from shared_control.rtcore import lib as _rt
from shared_control.skill import OnlineSkillAssessor
from shared_control.window import decision_feedback

from . import protocol as P

__all__ = ["WindowDecider", "WindowDecision"]

_CUT_FLAGS = _rt.DT_RT_GUARD | _rt.DT_RT_DECISION_TIMEOUT  # the core's per-sample flags of a cut decision


@dataclass(frozen=True)
class WindowDecision:
    """A decision for ``window`` and what it was made from."""

    window: int
    observation: tuple[float, float, float]
    action: float
    proposed: float
    target: float
    intervened: bool
    skill: float
    last_delta: float


class WindowDecider:
    """Skill and decisions of one station session, from its HELLO settings.

    Parameters
    ----------
    hello : live.protocol.Hello
        The station's settings (dt, window, ε, ζ, rate limit, reference kind): the ones that hold.
    policy : callable
        Observation ``[Φ_Δ, ω, Δ/ε]`` → ω̂ in [0, 1].
    safety_filter : optional
        A layer with ``decide(proposed, previous, ctx)`` (:class:`safety.SafetyFilter`), or None.
    feedback : {"decision", "applied"}
        What the observation's ω and Δ report after the filter or the station's layers cut a window's
        decision, as ``SessionConfig.feedback`` (:func:`shared_control.window.decision_feedback`).
    """

    def __init__(self, hello: P.Hello, policy, safety_filter=None, feedback: str = "decision") -> None:
        if feedback not in FEEDBACK_MODES:
            raise ValueError(f"feedback must be one of {FEEDBACK_MODES}, got {feedback!r}")
        self.feedback = feedback
        if not (hello.dt > 0 and math.isfinite(hello.dt) and 1 <= hello.window_samples <= 10**6):
            raise ValueError(f"HELLO: dt must be > 0 and window_samples in [1, 1e6], got {hello.dt}, "
                             f"{hello.window_samples}")
        if not (0 < hello.rmse_limit < 1 and 0 <= hello.max_authority <= 1):
            raise ValueError(f"HELLO: rmse_limit must lie in (0, 1) m and max_authority in [0, 1], got "
                             f"{hello.rmse_limit}, {hello.max_authority}")
        self.hello = hello
        self.rmse_limit = float(hello.rmse_limit)  # ε of the decisions: the HELLO's, or an instructor's tighter one
        self.policy = policy
        self.filter = safety_filter
        M = self.M = int(hello.window_samples)
        self.skill = OnlineSkillAssessor(hello.dt)
        self._buf = {k: np.zeros((M, 3)) for k in ("expert", "trainee", "reference")}
        self._err_sq = np.zeros(M)
        self._omega = np.zeros(M)  # ω applied per sample of the window
        self._cut = False  # whether a layer at the station cut the window's authority (guard, bridged sample)
        self.next_tick = 0  # the tick the skill filters have reached
        self.omega = 0.0  # the station's ω at the last sample received
        self.phi = 0.0
        self.last_delta = 0.0
        self.samples = self.predicted = 0
        self.decisions: list[WindowDecision] = []

    def add(self, telemetry: P.Telemetry) -> list[WindowDecision]:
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
            out += self._take(tick, s)
            self.samples += 1
        return out

    def _take(self, tick: int, s: P.Sample | None) -> list[WindowDecision]:
        k = tick % self.M
        if s is None:
            self.skill.update(None, None)
            prev = (k - 1) % self.M
            for b in self._buf.values():
                b[k] = b[prev]
            self._err_sq[k] = self._err_sq[prev]
            self._omega[k] = self._omega[prev]
        else:
            xe, xt, xr = (np.asarray(v, float) for v in (s.expert, s.trainee, s.reference))
            self.phi = self.skill.update_one(xe, xt)
            self._buf["expert"][k], self._buf["trainee"][k], self._buf["reference"][k] = xe, xt, xr
            e = xe + s.omega * (xt - xe) - xr  # X_R − X_ref, Eq. (1)
            self._err_sq[k] = float(e @ e)
            self.omega = self._omega[k] = float(s.omega)
            self._cut |= bool(s.flags & _CUT_FLAGS or not s.flags & _rt.DT_RT_ACCEPTED)  # or a bridged sample
        self.next_tick = tick + 1
        if k == self.M - 1:
            return [self._decide(tick // self.M + 1)]
        return []

    def _decide(self, window: int) -> WindowDecision:
        h = self.hello
        self.last_delta = math.sqrt(float(self._err_sq.mean()))  # Eq. (9), over what arrived and was held
        omega, delta = self.omega, self.last_delta
        last = self.decisions[-1] if self.decisions and self.decisions[-1].window == window - 1 else None
        if self.feedback == "decision" and last is not None and (self._cut or last.target < last.proposed):
            B = self._buf  # a layer cut the decision: observe what the decision did, as the session does
            offset = B["expert"] - B["reference"] if h.reference else None
            omega, delta = decision_feedback(delta, last.proposed, self.omega, self._omega, B["trainee"] - B["expert"],
                                             offset)
        self._cut = False
        obs_arr = clip_observation(self.phi, omega, delta / self.rmse_limit)  # the env's, clipped alike
        obs = tuple(obs_arr.tolist())
        a = float(self.policy(obs_arr.astype(np.float32)))
        action = min(max(a, 0.0), 1.0) if math.isfinite(a) else 0.0
        proposed = h.max_authority * action  # Eq. (6)
        target, intervened = proposed, False
        if self.filter is not None:
            D = self._buf["trainee"] - self._buf["expert"]
            ctx = DecisionContext(
                dt=h.dt, window_samples=self.M, rmse_limit=self.rmse_limit, max_authority=h.max_authority,
                rate_limit=h.rate_limit, expert_state=self.skill.expert_state(),
                trainee_state=self.skill.trainee_state(), reference_state=None,
                last_expert=self._buf["expert"].copy(), last_trainee=self._buf["trainee"].copy(),
                last_reference=self._buf["reference"].copy(), reference="desired" if h.reference else "expert",
                last_deviation_sq=np.einsum("ij,ij->i", D, D))
            target, rec = self.filter.decide(proposed, self.omega, ctx)
            intervened = bool(rec.get("intervened", False))
        target = min(max(float(target), 0.0), h.max_authority) if math.isfinite(target) else 0.0
        d = WindowDecision(window, obs, action, proposed, target, intervened, self.phi, self.last_delta)
        self.decisions.append(d)
        return d
