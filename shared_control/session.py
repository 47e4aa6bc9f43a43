"""The one session loop: read both consoles → estimate → assess skill → decide → bound → fuse → slave → measure.

Training, validation and live use all run :class:`TrainingSession`.  It works
on blocks of samples: a whole decision window at once in simulation, one
sample at a time live; both are the same code, and a window processed as one
block equals the same window fed sample by sample (tested to 1e-9).

The loop depends only on the small protocols defined here, so ``safety`` and
``rl`` plug into it without this package importing them:

* :class:`OperatorDevice` yields console samples (a NaN row is a missing sample);
* :class:`AuthorityPolicy` maps the observation (Φ_Δ, ω, Δ/ε) to an action ω̂ ∈ [0, 1];
* :class:`SafetyLayer` screens samples, bounds ω at each decision and guards it per sample;
* :class:`Slave` turns the fused command into the robot's actual output.

Built in, whatever layers are plugged: a non-finite trainee sample gets ω = 0
(and the ramp restarts from 0); a non-finite expert sample holds the last
command and stops the session with a reason.  A NaN never reaches the slave.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from estimation import KinematicsConfig, KinematicState

from .devices import ArrayDevice, ConstantPolicy, LearningTraineeDevice, LiveConsole
from .fusion import Authority, AuthorityConfig
from .realtime import SampleLog
from .skill import OnlineSkillAssessor

__all__ = [
    "OperatorDevice",
    "AuthorityPolicy",
    "SafetyLayer",
    "Slave",
    "SessionConfig",
    "DecisionContext",
    "BlockContext",
    "WindowResult",
    "TrainingSession",
    "ArrayDevice",
    "LearningTraineeDevice",
    "LiveConsole",
    "ConstantPolicy",
]


@runtime_checkable
class OperatorDevice(Protocol):
    """A console, real or synthetic: :meth:`read` returns the next ``n`` samples."""

    def read(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(t, x)``: time stamps (n,) in seconds and positions (n, 3) in metres; NaN rows are missing."""

    def reset(self) -> None:
        """Rewind to the start."""


class AuthorityPolicy(Protocol):
    """Maps the observation ``[Φ_Δ, ω, Δ/ε]`` to the action ω̂ ∈ [0, 1]."""

    def __call__(self, observation: np.ndarray) -> float: ...


@dataclass(frozen=True)
class DecisionContext:
    """What a safety layer may use to bound ω at a decision (the start of a window)."""

    dt: float
    window_samples: int
    rmse_limit: float
    max_authority: float
    rate_limit: float
    expert_state: KinematicState
    trainee_state: KinematicState
    reference_state: KinematicState | None
    last_expert: np.ndarray
    last_trainee: np.ndarray
    last_reference: np.ndarray
    reference: str
    last_deviation_sq: np.ndarray | None = None
    """‖X_T − X_E‖² per sample of the last window (M,), kept by the loop as it runs (saves a pass at decisions)."""


@dataclass(frozen=True)
class BlockContext:
    """What a safety layer sees of a block of samples before they are fused."""

    t: np.ndarray
    expert: np.ndarray
    trainee: np.ndarray
    reference: np.ndarray
    sample_in_window: int
    window_samples: int
    rmse_limit: float


class SafetyLayer(Protocol):
    """A safety hook. All three methods are called by the loop; return inputs unchanged to abstain."""

    def reset(self) -> None: ...

    def screen(self, t_expert: np.ndarray, x_expert: np.ndarray, t_trainee: np.ndarray, x_trainee: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Masks of usable expert and trainee samples (n,) and event strings."""

    def decide(self, proposed: float, previous: float, ctx: DecisionContext) -> tuple[float, dict]:
        """The bounded authority for the next window and a record of what was done."""

    def guard(self, omega: np.ndarray, ctx: BlockContext) -> np.ndarray:
        """Per-sample authority (n,), never above ``omega``."""

    # Optional scalar fast paths for the 1 kHz live path (:meth:`TrainingSession.tick`); a layer without
    # them is called through ``screen``/``guard`` with one-row arrays, with the same result:
    #   screen_one(t_e: float, x_e: (3,), t_t: float, x_t: (3,)) -> (ok_e: bool, ok_t: bool, events)
    #   guard_one(omega: float, expert, trainee, reference: (3,), sample_in_window, window_samples,
    #             rmse_limit) -> float


class Slave(Protocol):
    """The slave robot (or a model of it): fused command block (n, 3) → actual output (n, 3)."""

    def reset(self) -> None: ...

    def track_block(self, X: np.ndarray) -> np.ndarray: ...

    # optional: track_one(x: (3,)) -> (3,), the same for one sample (the live path)


@dataclass(frozen=True)
class SessionConfig:
    """The session loop's settings."""

    rmse_limit: float
    """ε, the expert's RMSE threshold on Δ (m)."""
    dt: float = 1e-3
    """Sample interval (s)."""
    window: float = 1.0
    """Decision window (s); one agent decision per window."""
    max_authority: float = 1.0
    """ζ, the instructor's cap (Eq. 6)."""
    rate_limit: float = 1.0
    """Largest increase of ω per second (1/s)."""
    reference: str = "expert"
    """"expert" (X_E is the reference) or "desired" (a desired-trajectory device is)."""
    initial_omega: float = 0.0
    """Authority at the start (clipped to [0, ζ])."""
    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    """Tuning of the online Kalman filters."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rmse_limit) and self.rmse_limit > 0):
            raise ValueError(f"SessionConfig.rmse_limit must be a finite number > 0 (m), got {self.rmse_limit!r}")
        if not (self.dt > 0 and self.window >= self.dt):
            raise ValueError("SessionConfig needs dt > 0 and window >= dt (s)")
        if self.reference not in ("expert", "desired"):
            raise ValueError(f"SessionConfig.reference must be 'expert' or 'desired', got {self.reference!r}")
        AuthorityConfig(self.max_authority, self.rate_limit)  # validates both

    @property
    def window_samples(self) -> int:
        """Samples per decision window."""
        return int(round(self.window / self.dt))


@dataclass(frozen=True)
class WindowResult:
    """One decision window: what was decided and what happened."""

    index: int
    observation: np.ndarray
    action: float
    proposed: float
    omega_target: float
    omega_mean: float
    omega_last: float
    delta: float
    cost: float
    violation: bool
    skill: float
    intervened: bool
    fallback: bool
    guard_samples: int
    trainee_faults: int
    samples: int
    stopped: bool
    filter_info: dict


class _Identity:
    def reset(self) -> None:
        pass

    def track_block(self, X: np.ndarray) -> np.ndarray:
        return X

    def track_one(self, x: np.ndarray) -> np.ndarray:
        return x


def _usable(X: np.ndarray) -> np.ndarray:
    """Rows of X that are finite, (n,) bool; one sum decides for a clean block (NaN and inf propagate)."""
    with np.errstate(invalid="ignore", over="ignore"):  # inf − inf is NaN: not finite either way
        total = float(X.sum())
    if math.isfinite(total):
        return np.ones(X.shape[0], dtype=bool)
    return np.isfinite(X).all(axis=1)


class _BlockAsOne:
    """Calls a layer's block methods with one-row arrays, for layers without the scalar fast paths."""

    def __init__(self, layer) -> None:
        self.layer = layer

    def screen_one(self, t_e, x_e, t_t, x_t):
        se, st, ev = self.layer.screen(np.array([t_e]), x_e[None], np.array([t_t]), x_t[None])
        return bool(se[0]), bool(st[0]), list(ev)

    def guard_one(self, omega, expert, trainee, reference, sample_in_window, window_samples, rmse_limit):
        ctx = BlockContext(t=np.zeros(1), expert=expert[None], trainee=trainee[None], reference=reference[None],
                           sample_in_window=sample_in_window, window_samples=window_samples, rmse_limit=rmse_limit)
        return float(self.layer.guard(np.array([omega]), ctx)[0])


_LOG_WIDTHS = {"t": 0, "expert": 3, "trainee": 3, "reference": 3, "fused": 3, "output": 3, "omega": 0, "phi": 0,
               "error": 0}


class TrainingSession:
    """The one session core.

    Parameters
    ----------
    config : SessionConfig
    expert, trainee : OperatorDevice
        The two consoles.
    desired : OperatorDevice, optional
        The desired trajectory X_D (``config.reference == "desired"``).
    policy : AuthorityPolicy, optional
        Asked at every decision unless :meth:`run_window` is given an action.
    safety : sequence of SafetyLayer
        Applied in order.
    slave : Slave, optional
        The robot (or its model); without one X_out = X_R.
    record : bool
        Keep per-sample logs (see :meth:`log`), in preallocated chunks.

    Notes
    -----
    Two entry points run the same loop: :meth:`process` (blocks read from the
    devices; one-sample blocks take the scalar path) and :meth:`tick` (one
    sample of each console pushed in, the live path).  The safety layers and
    the slave are looked up for their scalar fast paths at construction.
    """

    def __init__(self, config: SessionConfig, expert: OperatorDevice, trainee: OperatorDevice,
                 desired: OperatorDevice | None = None, policy: AuthorityPolicy | None = None,
                 safety: tuple | list = (), slave: Slave | None = None, record: bool = True) -> None:
        if config.reference == "desired" and desired is None:
            raise ValueError("reference 'desired' needs a desired-trajectory device")
        self.config = config
        self.expert, self.trainee, self.desired = expert, trainee, desired
        self.policy = policy
        self.safety = list(safety)
        self.slave = slave or _Identity()
        self.record = record
        self.authority = Authority(AuthorityConfig(config.max_authority, config.rate_limit))
        self.skill = OnlineSkillAssessor(config.dt, 3, config.kinematics)
        self._one_layers = [layer if hasattr(layer, "screen_one") and hasattr(layer, "guard_one")
                            else _BlockAsOne(layer) for layer in self.safety]
        self._track_one = getattr(self.slave, "track_one", None) or (lambda x: self.slave.track_block(x[None])[0])
        self._observers = [dev.observe for dev in (expert, trainee) if hasattr(dev, "observe")]
        self._xe, self._xt, self._xd, self._xr = (np.zeros(3) for _ in range(4))
        self._w1 = np.zeros(1)
        self._log = SampleLog(_LOG_WIDTHS)
        self._trace = self._trace_set = None
        self.reset()

    # -- state ----------------------------------------------------------------------
    def reset(self, initial_omega: float | None = None) -> None:
        """Rewind devices, filters, budgets and logs; start from ``initial_omega``."""
        for dev in (self.expert, self.trainee, self.desired):
            if dev is not None:
                dev.reset()
        for layer in self.safety:
            layer.reset()
        self.slave.reset()
        self.skill.reset()
        w0 = self.config.initial_omega if initial_omega is None else initial_omega
        self.authority.reset(w0)
        if self.desired is not None and self.config.reference == "desired":
            from estimation import KinematicKF

            self._kf_ref = KinematicKF(self.config.dt, 3, self.config.kinematics, steady=True)
        else:
            self._kf_ref = None
        self._trace = self._trace_set
        self.sample = 0
        self.guarded = False
        self.stopped = False
        self.stop_reason = ""
        self.events: list[tuple[int, str]] = []
        self.windows: list[WindowResult] = []
        self._phi = 1.0
        self._last_delta = 0.0
        self._sumsq = 0.0
        self._in_window = 0
        self._win = None
        M = self.config.window_samples
        self._last = {k: np.zeros((M, 3)) for k in ("expert", "trainee", "reference")}
        self._last_dd = np.zeros(M)
        self._log.clear()

    def use_skill_trace(self, trace) -> None:
        """Replay the online skill from a precomputed :class:`~shared_control.skill.SkillTrace` of the devices.

        For replayed consoles (the same recordings every episode) the skill
        does not depend on the authority, so a trace computed once
        (``session.skill.trace(X_E, X_T, window_samples)``) replaces the two
        filter passes of every whole-window block whose samples are all
        usable.  The first block that is not such a window (a screened or
        missing sample, a partial block) stops the replay for the rest of the
        episode, and the filters run from there on.  None switches it off.
        """
        if trace is not None and trace.every != self.config.window_samples:
            raise ValueError(f"the trace was made for windows of {trace.every} samples, the session's have "
                             f"{self.config.window_samples}")
        self._trace = self._trace_set = trace

    def prepare(self) -> None:
        """Build what the layers would otherwise build lazily (solver workspaces), before a live run starts."""
        for layer in self.safety:
            prepare = getattr(layer, "prepare", None)
            if prepare is not None:
                prepare()

    @property
    def phi(self) -> float:
        """Φ_Δ, the online skill after the last sample."""
        return self._phi

    def stop(self, reason: str) -> None:
        """Stop the session cleanly (the last command stays held); the open window is closed."""
        self._stop(reason)
        if self._win is not None and self._in_window:
            self._close_window()

    def observation(self) -> np.ndarray:
        """``[Φ_Δ, ω, Δ/ε]``: the skill so far, the current authority and the last window's deviation."""
        return np.array([self._phi, self.authority.omega, self._last_delta / self.config.rmse_limit])

    # -- the loop -------------------------------------------------------------------
    def decide(self, action: float | None = None) -> bool:
        """Take the next window's decision now, if it is not taken yet; returns whether one was taken.

        A live loop calls this in idle time right after a window closes, so
        that the decision step (policy forward pass and QP filter) is not on
        the next sample's path.  The result is the same as deciding lazily at
        that sample: no sample is processed in between.
        """
        if self.stopped or self._win is not None:
            return False
        self._decide(action)
        return True

    @property
    def decision_pending(self) -> bool:
        """True between a window's end and the next decision."""
        return self._win is None and not self.stopped

    def _decide(self, action: float | None) -> None:
        obs = self.observation()
        if action is None:
            if self.policy is None:
                raise ValueError("no action given and the session has no policy")
            action = float(self.policy(obs))
        proposed = self.authority.set_action(action)
        omega, info = proposed, {"intervened": False, "fallback": False}
        if self.safety:
            omega = self._bound(omega, info)
        self.authority.set_target(omega)
        self._win = {"index": len(self.windows), "obs": obs, "action": float(action), "proposed": proposed,
                     "target": float(omega), "info": info, "omega_sum": 0.0, "guard": 0, "faults": 0}
        self._sumsq = 0.0
        self._in_window = 0

    def _bound(self, omega: float, info: dict) -> float:
        """The safety layers' decisions on the proposal, in order."""
        cfg = self.config
        ctx = DecisionContext(
            dt=cfg.dt, window_samples=cfg.window_samples, rmse_limit=cfg.rmse_limit,
            max_authority=cfg.max_authority, rate_limit=cfg.rate_limit,
            expert_state=self.skill.expert_state(), trainee_state=self.skill.trainee_state(),
            reference_state=None if self._kf_ref is None else self._kf_ref.state(),
            last_expert=self._last["expert"], last_trainee=self._last["trainee"],
            last_reference=self._last["reference"], reference=cfg.reference, last_deviation_sq=self._last_dd,
        )
        for layer in self.safety:
            omega, rec = layer.decide(omega, self.authority.omega, ctx)
            info["intervened"] |= bool(rec.get("intervened", False))
            info["fallback"] |= bool(rec.get("fallback", False))
            info.update({k: v for k, v in rec.items() if k not in ("intervened", "fallback")})
        return omega

    def _close_window(self) -> WindowResult:
        cfg = self.config
        w = self._win
        n = max(self._in_window, 1)
        delta = math.sqrt(self._sumsq / n)  # Eq. (9), RMSE over the window
        self._last_delta = delta
        res = WindowResult(
            index=w["index"], observation=w["obs"], action=w["action"], proposed=w["proposed"],
            omega_target=w["target"], omega_mean=w["omega_sum"] / n, omega_last=self.authority.omega,
            delta=delta, cost=max(0.0, delta - cfg.rmse_limit), violation=delta > cfg.rmse_limit * (1 + 1e-9),
            skill=self._phi, intervened=w["info"]["intervened"], fallback=w["info"]["fallback"],
            guard_samples=w["guard"], trainee_faults=w["faults"], samples=self._in_window,
            stopped=self.stopped, filter_info=w["info"],
        )
        self.windows.append(res)
        self._win = None
        self._in_window = 0
        self._sumsq = 0.0
        return res

    def process(self, n: int, action: float | None = None) -> int:
        """Process up to ``n`` samples, never crossing a window boundary; returns samples processed.

        A decision is taken first when the block starts a window (with ``action``
        or, if None, the policy).
        """
        cfg = self.config
        M = cfg.window_samples
        if self.stopped:
            return 0
        n = min(n, M - self._in_window)
        if n == 1:
            return self._process_one(action)
        t_e, XE = self.expert.read(n)
        t_t, XT = self.trainee.read(n)
        m = min(XE.shape[0], XT.shape[0])
        if self.desired is not None:
            _, XD = self.desired.read(n)
            m = min(m, XD.shape[0])
        if m == 0:
            self._stop("a console has no more samples")
            if self._win is not None and self._in_window:
                self._close_window()
            return 0
        if self._win is None:
            self._decide(action)
        t_e, XE, t_t, XT = t_e[:m], XE[:m], t_t[:m], XT[:m]
        ok_e = _usable(XE)
        ok_t = _usable(XT)
        for layer in self.safety:
            se, st, events = layer.screen(t_e, XE, t_t, XT)
            ok_e &= se
            ok_t &= st
            self.events.extend((self.sample, e) for e in events)
        if not ok_e.all():  # hold the last safe command and stop cleanly at the first bad expert sample
            k = int(np.argmin(ok_e))
            self._stop(f"expert console sample {self.sample + k} is unusable; holding the last command")
            if k == 0:
                if self._in_window:
                    self._close_window()
                return 0
            m = k
            t_e, XE, t_t, XT, ok_t = t_e[:m], XE[:m], t_t[:m], XT[:m], ok_t[:m]
        XD = XD[:m] if self.desired is not None else None
        all_t = bool(ok_t.all())
        XT_use = XT if all_t else np.where(ok_t[:, None], XT, XE)
        trace = self._trace_window(m, all_t)
        if trace is not None:  # a replayed window: the skill is the trace's
            k = self.sample // M
            phi = trace.phi[self.sample : self.sample + m]
            self.skill.restore(trace, k)
        else:
            phi = self.skill.update_block(XE, np.where(ok_t[:, None], XT, np.nan))
        if self._kf_ref is not None:
            self._kf_ref.filter_block(XD)
        X_ref = XE if cfg.reference == "expert" else XD
        omega = self.authority.ramp(m, cfg.dt)
        if not all_t:
            omega = np.where(ok_t, omega, 0.0)
            last_bad = int(np.flatnonzero(~ok_t)[-1])
            # after a bad trainee sample the ramp restarts from 0 at the rate limit
            tail = np.arange(1, m - last_bad) * cfg.rate_limit * cfg.dt
            omega[last_bad + 1 :] = np.minimum(omega[last_bad + 1 :], tail)
            self._win["faults"] += int((~ok_t).sum())
            self.events.extend((self.sample + int(i), "trainee sample unusable: omega = 0")
                               for i in np.flatnonzero(~ok_t))
        guarded = omega
        if self.safety:
            ctx = BlockContext(t=t_e, expert=XE, trainee=XT_use, reference=X_ref,
                               sample_in_window=self._in_window, window_samples=M, rmse_limit=cfg.rmse_limit)
            for layer in self.safety:
                guarded = layer.guard(guarded, ctx)
            self._win["guard"] += int(np.count_nonzero(guarded < omega - 1e-15))
        self.authority.omega = float(guarded[-1])
        D = XT_use - XE
        XR = XE + guarded[:, None] * D  # Eq. (1): (1 − ω) X_E + ω X_T
        Xout = self.slave.track_block(XR)
        for dev in (self.expert, self.trainee):
            observe = getattr(dev, "observe", None)
            if observe is not None:
                observe(guarded)
        err = Xout - X_ref
        sq = np.einsum("ij,ij->i", err, err)
        self._sumsq += float(sq.sum())
        self._win["omega_sum"] += float(guarded.sum())
        self._phi = float(phi[-1])
        i0 = self._in_window
        if self.safety:  # what the layers' next decision looks back on
            self._last["expert"][i0 : i0 + m] = XE
            self._last["trainee"][i0 : i0 + m] = XT_use
            self._last["reference"][i0 : i0 + m] = X_ref
            self._last_dd[i0 : i0 + m] = np.einsum("ij,ij->i", D, D)
        if self.record:
            self._log.extend({"t": t_e, "expert": XE, "trainee": XT, "reference": X_ref, "fused": XR,
                              "output": Xout, "omega": guarded, "phi": phi, "error": np.sqrt(sq)})
        self.sample += m
        self._in_window += m
        if self._in_window >= M or self.stopped:
            self._close_window()
        return m

    def _trace_window(self, m: int, usable: bool):
        """The skill trace, if this block is a whole window it covers with every sample usable."""
        trace = self._trace
        if trace is None:
            return None
        M = self.config.window_samples
        k = self.sample // M
        if usable and m == M and self._in_window == 0 and self.sample % M == 0 and k < trace.sums.shape[0]:
            return trace
        self._trace = None  # from here on the filters run
        return None

    def _process_one(self, action: float | None) -> int:
        """:meth:`process` for one sample: read each device once, then :meth:`tick`."""
        t_e, XE = self.expert.read(1)
        t_t, XT = self.trainee.read(1)
        XD = self.desired.read(1)[1] if self.desired is not None else None
        if XE.shape[0] == 0 or XT.shape[0] == 0 or (XD is not None and XD.shape[0] == 0):
            self._stop("a console has no more samples")
            if self._win is not None and self._in_window:
                self._close_window()
            return 0
        done = self.tick(t_e[0], XE[0], t_t[0], XT[0], None if XD is None else XD[0], action)
        return 0 if done is None else 1

    def tick(self, t_expert: float, x_expert, t_trainee: float, x_trainee, x_desired=None,
             action: float | None = None) -> np.ndarray | None:
        """One sample of each console, pushed in: the 1 kHz live path of the loop.

        Does what :meth:`process` does for a one-sample block (decision at a
        window's start, screening, both Kalman updates and the skill, ω's ramp,
        the guards, fusion Eq. (1), the slave, the deviation, the log) in
        scalar arithmetic on preallocated buffers.

        Parameters
        ----------
        t_expert, t_trainee : float
            The samples' time stamps (s).
        x_expert, x_trainee : array_like (3,)
            Console positions (m); a non-finite trainee sample is unusable (ω = 0).
        x_desired : array_like (3,), optional
            The desired trajectory's sample (``reference == "desired"``).
        action : float, optional
            ω̂ for a decision taken at this sample (else the policy is asked).

        Returns
        -------
        ndarray (3,) or None
            The fused command X_R sent to the slave, or None when the session
            has stopped (an unusable expert sample stops it, holding the last command).
        """
        if self.stopped:
            return None
        cfg = self.config
        self._trace = None  # the per-sample path always runs the filters
        if self._win is None:
            self._decide(action)
        xe, xt = self._xe, self._xt
        xe[:] = x_expert
        xt[:] = x_trainee
        a, b, c = xe.tolist()
        ok_e = math.isfinite(a) and math.isfinite(b) and math.isfinite(c)
        a, b, c = xt.tolist()
        ok_t = math.isfinite(a) and math.isfinite(b) and math.isfinite(c)
        for layer in self._one_layers:
            se, st, events = layer.screen_one(t_expert, xe, t_trainee, xt)
            ok_e = ok_e and se
            ok_t = ok_t and st
            if events:
                self.events.extend((self.sample, e) for e in events)
        if not ok_e:  # hold the last safe command and stop cleanly
            self._stop(f"expert console sample {self.sample} is unusable; holding the last command")
            if self._in_window:
                self._close_window()
            return None
        phi = self.skill.update_one(xe, xt if ok_t else None)
        xt_use = xt if ok_t else xe
        x_ref = xe
        if self._kf_ref is not None:
            xd = self._xd
            xd[:] = x_desired
            self._kf_ref.update_inplace(xd)
            x_ref = xd
        w = self.authority.step(cfg.dt)
        if not ok_t:  # the ramp restarts from 0 after a bad trainee sample
            w = 0.0
            self._win["faults"] += 1
            self.events.append((self.sample, "trainee sample unusable: omega = 0"))
        g = w
        for layer in self._one_layers:
            g = layer.guard_one(g, xe, xt_use, x_ref, self._in_window, cfg.window_samples, cfg.rmse_limit)
        self.guarded = g < w - 1e-15
        if self.guarded:
            self._win["guard"] += 1
        self.authority.omega = g
        xr = self._xr
        np.subtract(xt_use, xe, out=xr)
        d0, d1, d2 = xr.tolist()
        xr *= g
        xr += xe  # Eq. (1): X_R = (1 − ω) X_E + ω X_T
        xout = self._track_one(xr)
        if self._observers:
            self._w1[0] = g
            for observe in self._observers:
                observe(self._w1)
        e0, e1, e2 = (xout - x_ref).tolist()
        sq = e0 * e0 + e1 * e1 + e2 * e2
        self._sumsq += sq
        self._win["omega_sum"] += g
        self._phi = phi
        i0 = self._in_window
        self._last["expert"][i0] = xe
        self._last["trainee"][i0] = xt_use
        self._last["reference"][i0] = x_ref
        self._last_dd[i0] = d0 * d0 + d1 * d1 + d2 * d2
        if self.record:
            L, r = self._log.row(), self._log.index
            L["t"][r] = t_expert
            L["expert"][r] = xe
            L["trainee"][r] = xt
            L["reference"][r] = x_ref
            L["fused"][r] = xr
            L["output"][r] = xout
            L["omega"][r] = g
            L["phi"][r] = phi
            L["error"][r] = math.sqrt(sq)
            self._log.commit()
        self.sample += 1
        self._in_window += 1
        if self._in_window >= cfg.window_samples:
            self._close_window()
        return xr.copy()

    def _stop(self, reason: str) -> None:
        if not self.stopped:
            self.stopped = True
            self.stop_reason = reason
            self.events.append((self.sample, f"stop: {reason}"))

    def run_window(self, action: float | None = None, block: int | None = None) -> WindowResult | None:
        """Run one decision window, as one block (default) or in blocks of ``block`` samples.

        Returns the window's result, or None when the session had already stopped.
        """
        M = self.config.window_samples
        step = M if block is None else int(block)
        start = len(self.windows)
        first = True
        while len(self.windows) == start:
            done = self.process(step, action if first else None)
            first = False
            if done == 0 and len(self.windows) == start:
                return None
        return self.windows[-1]

    def run(self, windows: int | None = None, block: int | None = None) -> list[WindowResult]:
        """Run until the consoles end, the session stops, or ``windows`` windows are done."""
        out = []
        while not self.stopped and (windows is None or len(out) < windows):
            r = self.run_window(block=block)
            if r is None:
                break
            out.append(r)
        return out

    # -- logs -----------------------------------------------------------------------
    def log(self) -> dict[str, np.ndarray]:
        """Per-sample logs: t, expert, trainee, reference, fused (X_R), output (X_out), omega, phi, error.

        ``error`` is ‖X_out − X_ref‖ per sample.
        """
        return self._log.columns()

    def save(self, path, units: str = "m", overwrite: bool = False):
        """Save the per-sample log as a recorded session (time, expert, trainee, and desired if any)."""
        from .recording import Session, save_session

        L = self.log()
        desired = L["reference"] if self.config.reference == "desired" else None
        sess = Session(t=L["t"], expert=L["expert"], trainee=np.where(np.isfinite(L["trainee"]), L["trainee"],
                                                                       L["expert"]), desired=desired)
        return save_session(sess, path, units=units, overwrite=overwrite)
