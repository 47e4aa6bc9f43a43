"""The one session loop: read both consoles → estimate → assess skill → decide → bound → fuse → slave → measure.

Training, validation and live use all run :class:`TrainingSession`.  It works
on blocks of samples: a whole decision window at once in simulation, one
sample at a time live; both are the same code, and a window processed as one
block equals the same window fed sample by sample (tested to 1e-9).

The loop depends only on the small protocols of :mod:`shared_control.contracts`,
so ``safety`` and ``rl`` plug into it without this package importing them:

* :class:`OperatorDevice` yields console samples (a NaN row is a missing sample);
* :class:`AuthorityPolicy` maps the observation (Φ_Δ, ω, Δ/ε) to an action ω̂ ∈ [0, 1];
* :class:`SafetyLayer` screens samples, bounds ω at each decision and guards it per sample;
* :class:`Slave` turns the fused command into the robot's actual output.

Built in, whatever layers are plugged: every change of ω keeps the
command-continuity contract (:mod:`shared_control.continuity`); a trainee
sample that is unusable or breaks the screened deviation bounds is bridged by
holding the deviation X_T − X_E, and after a few such samples the authority
decays to 0 within the contract; a non-finite expert sample holds the last
command and stops the session with a reason.  A NaN never reaches the slave.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .contracts import (
    AuthorityPolicy,
    BlockContext,
    CoreRule,
    DecisionBound,
    DecisionContext,
    InputScreen,
    OperatorDevice,
    Prepares,
    PythonSampleGuard,
    Resets,
    SafetyLayer,
    SessionConfig,
    Slave,
    WindowResult,
)
from .core import (
    ACCEPTED,
    FAULT_BEGAN,
    FAULT_CLEARED,
    FILTER,
    GUARD,
    ROUTINE,
    STOPPED,
    SessionCore,
    event_message,
    unusual,
)
from .decision import DecisionStage, LookBack
from .devices import ArrayDevice, ConstantPolicy, LearningTraineeDevice, LiveConsole
from .observation import observation_of
from .realtime import SampleLog
from .skill import OnlineSkillAssessor
from .window import WindowAccumulator

END_OF_DATA = "a console has no more samples"
"""The stop reason when a device has no more samples (a recording's end)."""

__all__ = ["TrainingSession", "END_OF_DATA", "OperatorDevice", "AuthorityPolicy", "SafetyLayer", "Slave",
           "SessionConfig", "DecisionContext", "BlockContext", "WindowResult", "ArrayDevice", "LearningTraineeDevice",
           "LiveConsole", "ConstantPolicy"]


class _Identity:
    def reset(self) -> None:
        pass

    def track_block(self, X: np.ndarray) -> np.ndarray:
        return X

    def track_one(self, x: np.ndarray) -> np.ndarray:
        return x


def _why(events: list[tuple[int, str]]) -> str:
    """The first expert event of a screening, as the reason a stop names (empty when no layer said why)."""
    first = next((e for _, e in events if e.startswith("expert")), None)
    return f" ({first})" if first else ""


_LOG_WIDTHS = {"t": 0, "expert": 3, "trainee": 3, "reference": 3, "fused": 3, "output": 3, "omega": 0, "phi": 0,
               "error": 0, "flags": 0}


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
        In order: rules of the core (:class:`~shared_control.contracts.CoreRule`, attached to the session's
        core), input screens (run before the core) and decision bounds (at each window's start).
    slave : Slave, optional
        The robot (or its model); without one X_out = X_R.
    record : bool
        Keep per-sample logs (see :meth:`log`), in preallocated chunks.

    Notes
    -----
    Two entry points: :meth:`process` (blocks read from the devices) and :meth:`tick` (one sample of each
    console pushed in, the live path).  Both run the same stages, a block of rows in :meth:`_advance_block`
    and one sample in :meth:`_advance_one`: the decision at a window's start, the per-sample stage of the
    real-time core (:class:`~shared_control.core.SessionCore`: the watchdog, the screen, the authority, the
    guard and fusion Eq. (1), one C loop over a block or one C tick), then what is not per-sample safety
    arithmetic: the skill from the samples the core accepted, the slave, the window's sums
    (:class:`~shared_control.window.WindowAccumulator`) and the log.
    """

    def __init__(self, config: SessionConfig, expert: OperatorDevice, trainee: OperatorDevice,
                 desired: OperatorDevice | None = None, policy: AuthorityPolicy | None = None,
                 safety: tuple | list = (), slave: Slave | None = None, record: bool = True) -> None:
        if config.reference == "desired" and desired is None:
            raise ValueError("reference 'desired' needs a desired-trajectory device")
        if policy is not None:  # the observation the policy takes (an agent's obs_dim says which)
            config = replace(config, observation=observation_of(policy, config.observation))
        self.config = config
        self.expert, self.trainee, self.desired = expert, trainee, desired
        self.policy = policy
        self.safety = list(safety)
        self.core = SessionCore(config)
        for layer in self.safety:
            if isinstance(layer, CoreRule):  # its rule runs in the core, its state kept there
                layer.attach(self.core)
            elif isinstance(layer, PythonSampleGuard):
                raise TypeError(f"{type(layer).__name__} has a per-sample guard: per-sample safety runs in the "
                                "real-time core (safety.RmseBudgetGuard); a layer may screen inputs (screen) or bound "
                                "decisions (decide)")
            elif not isinstance(layer, (InputScreen, DecisionBound)):
                raise TypeError(f"{type(layer).__name__} is not a safety layer: it needs attach (a rule of the core), "
                                "screen (an input screen) or decide (a decision bound)")
        self._screens = [la for la in self.safety if not isinstance(la, CoreRule) and isinstance(la, InputScreen)]
        self.slave = slave or _Identity()
        self.record = record
        self.decisions = DecisionStage(config, [la for la in self.safety if isinstance(la, DecisionBound)])
        self.authority = self.core.authority
        self.screen = self.core.screen
        self.skill = OnlineSkillAssessor(config.dt, 3, config.kinematics)
        self._track_one = getattr(self.slave, "track_one", None) or (lambda x: self.slave.track_block(x[None])[0])
        self._observers = [dev.observe for dev in (expert, trainee) if hasattr(dev, "observe")]
        # the one-sample step's buffers: rows the devices' samples are copied into
        self._xe, self._xt, self._xd = np.zeros(3), np.zeros(3), np.zeros(3)
        self._w1 = np.zeros(1)
        self._log = SampleLog(_LOG_WIDTHS)
        self._trace = self._trace_set = None
        self._guarded = False
        self.reset()

    # -- state ----------------------------------------------------------------------
    def reset(self, initial_omega: float | None = None) -> None:
        """Rewind devices, filters, budgets and logs; start from ``initial_omega``."""
        for dev in (self.expert, self.trainee, self.desired):
            if dev is not None:
                dev.reset()
        for layer in self.safety:
            if isinstance(layer, Resets):
                layer.reset()
        self.slave.reset()
        self.skill.reset()
        self.core.reset(self.config.initial_omega if initial_omega is None else initial_omega)
        self._desired_ref = self.desired is not None and self.config.reference == "desired"
        if self._desired_ref and self.decisions.safety:  # its state goes only into the decision bounds' context
            from estimation import KinematicKF

            self._kf_ref = KinematicKF(self.config.dt, 3, self.config.kinematics, steady=True)
        else:
            self._kf_ref = None
        self._trace = self._trace_set
        self._guarded = False
        self.sample = 0
        self.stopped = False
        self.stop_reason = ""
        self.events: list[tuple[int, str]] = []
        self.windows: list[WindowResult] = []
        self._phi = 1.0
        self._last_delta = 0.0
        self.decisions.reset()
        self._seen = None  # (ω, Δ) of the next observation where they differ from the applied ones
        self._acc: WindowAccumulator | None = None
        self.look_back = LookBack(self.config.window_samples)
        self._log.clear()

    def use_skill_trace(self, trace) -> None:
        """Replay the online skill from a precomputed :class:`~shared_control.skill.SkillTrace` of the devices.

        For replayed consoles (the same recordings every episode) the skill
        does not depend on the authority, so a trace computed once
        (``session.skill.trace(X_E, X_T, window_samples)``) replaces the two
        filter passes of every whole-window block whose samples the core all
        accepted.  The first block that is not such a window (a screened or
        missing sample, a partial block) stops the replay for the rest of the
        episode, and the filters run from there on.  None switches it off.

        The trace must be of these devices' own recordings (a trace is only
        made of finite ones).
        """
        if trace is not None and trace.every != self.config.window_samples:
            raise ValueError(f"the trace was made for windows of {trace.every} samples, the session's have "
                             f"{self.config.window_samples}")
        self._trace = self._trace_set = trace

    def prepare(self) -> None:
        """Build what the layers would otherwise build lazily (solver workspaces), before a live run starts."""
        for layer in self.safety:
            if isinstance(layer, Prepares):
                layer.prepare()

    @property
    def phi(self) -> float:
        """Φ_Δ, the online skill after the last sample."""
        return self._phi

    @property
    def guarded(self) -> bool:
        """Whether the budget guard lowered ω at the last sample."""
        return self._guarded

    def stop(self, reason: str) -> None:
        """Stop the session cleanly (the last command stays held); the open window is closed."""
        self._stop(reason)
        if self._acc is not None and self._acc.samples:
            self._close_window()

    def observation(self) -> np.ndarray:
        """``[Φ_Δ, ω, Δ/ε]``: the skill so far, the current authority and the last window's deviation; with the
        forecast observation (``SessionConfig.observation``), five more (:mod:`shared_control.observation`).

        Where a safety layer lowered the last window's authority below its decision, ω and Δ are the
        decision's own (:func:`~shared_control.window.decision_feedback`), unless
        ``SessionConfig.feedback`` is "applied" (:meth:`~shared_control.decision.DecisionStage.seen`).
        Clipped to the policy's input domain (:func:`~shared_control.contracts.clip_observation`).
        """
        return self.decisions.observation(self._phi, self._seen or (self.authority.omega, self._last_delta))

    # -- decisions ------------------------------------------------------------------
    def decide(self, action: float | None = None) -> bool:
        """Take the next window's decision now, if it is not taken yet; returns whether one was taken.

        A live loop calls this in idle time right after a window closes, so
        that the decision step (policy forward pass and QP filter) is not on
        the next sample's path.  The result is the same as deciding lazily at
        that sample: no sample is processed in between.
        """
        if self.stopped or self._acc is not None:
            return False
        self._decide(action)
        return True

    @property
    def decision_pending(self) -> bool:
        """True between a window's end and the next decision."""
        return self._acc is None and not self.stopped

    def _decide(self, action: float | None) -> None:
        obs = self.observation()
        if action is None:
            if self.policy is None:
                raise ValueError("no action given and the session has no policy")
            action = float(self.policy(obs))
        bounded = bool(self.decisions.safety)  # the consoles' Kalman states are read only by decision bounds
        self._acc = self.decisions.take(len(self.windows), obs, action, self.authority.omega, self.look_back,
                                        self.skill.expert_state() if bounded else None,
                                        self.skill.trainee_state() if bounded else None,
                                        None if self._kf_ref is None else self._kf_ref.state())  # (bounded only)
        self.core.decide(self._acc.proposed, self._acc.target)

    def _close_window(self) -> WindowResult:
        cfg = self.config
        res = self._acc.close(cfg.window_samples, cfg.rmse_limit, self._phi, self.authority.omega, self.stopped)
        self._last_delta = res.delta
        self._seen = self.decisions.seen(res, self.authority.omega, self.look_back)  # (the look-back is this window's)
        self.windows.append(res)
        self._acc = None
        return res

    # -- the loop -------------------------------------------------------------------
    def process(self, n: int, action: float | None = None) -> int:
        """Process up to ``n`` samples read from the devices, never crossing a window boundary; returns the
        samples processed.

        A decision is taken first when the block starts a window (with ``action``
        or, if None, the policy).
        """
        if self.stopped:
            return 0
        n = min(n, self.config.window_samples - (self._acc.samples if self._acc is not None else 0))
        t_e, XE = self.expert.read(n)
        t_t, XT = self.trainee.read(n)
        m = min(XE.shape[0], XT.shape[0])
        XD = None
        if self.desired is not None:
            _, XD = self.desired.read(n)
            m = min(m, XD.shape[0])
        if m == 0:
            self.stop(END_OF_DATA)
            return 0
        if m == 1:  # the one-sample step
            self._xe[:], self._xt[:] = XE[0], XT[0]
            if XD is not None:
                self._xd[:] = XD[0]
            return self._advance_one(float(t_e[0]), float(t_t[0]), action)
        return self._advance_block(t_e[:m], XE[:m], t_t[:m], XT[:m], None if XD is None else XD[:m], action)

    def tick(self, t_expert: float, x_expert, t_trainee: float, x_trainee, x_desired=None,
             action: float | None = None) -> np.ndarray | None:
        """One sample of each console, pushed in: the 1 kHz live path of the loop.

        The same stages as :meth:`process` for a one-sample block (decision at a
        window's start, the core's tick: watchdog, screen, ω's ramp, the guard,
        fusion Eq. (1); both Kalman updates and the skill, the slave, the deviation, the log).

        Parameters
        ----------
        t_expert, t_trainee : float
            The samples' time stamps (s).
        x_expert, x_trainee : array_like (3,)
            Console positions (m); a non-finite trainee sample is unusable (bridged).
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
        self._xe[:] = x_expert
        self._xt[:] = x_trainee
        if x_desired is not None:
            self._xd[:] = x_desired
        if self._advance_one(float(t_expert), float(t_trainee), action) == 0:
            return None
        return self.core.out1["command"].copy()

    def _screened(self, t_e, XE, t_t, XT) -> tuple[np.ndarray, np.ndarray]:
        """The input screens' verdicts applied: an unusable sample goes to the core as missing (NaN)."""
        ok_e = np.ones(XE.shape[0], dtype=bool)
        ok_t = ok_e.copy()
        for layer in self._screens:
            se, st, events = layer.screen(t_e, XE, t_t, XT)
            ok_e &= np.asarray(se, dtype=bool)
            ok_t &= np.asarray(st, dtype=bool)
            self.events.extend((self.sample, e) for e in events)
        if not ok_e.all():
            XE = np.where(ok_e[:, None], XE, np.nan)
        if not ok_t.all():
            XT = np.where(ok_t[:, None], XT, np.nan)
        return XE, XT

    def _report(self, out: np.ndarray, XE: np.ndarray, XT: np.ndarray, acc) -> None:
        """The events and window counts of the core's rows: watchdog events, faults, bridged samples (guard cuts
        and filter holds the callers count: the block's from the core's counters, a sample's from its flags)."""
        flags = out["flags"]
        odd = unusual(out)
        wd = self.core.c.watch
        box, speed = list(wd.workspace), wd.max_speed
        rows = np.flatnonzero(odd).tolist()
        for j in rows:  # the watchdog's events first, as the screening of a block reports them
            for name, code, info, x in (("expert", out["expert_event"][j], out["expert_info"][j], XE[j]),
                                        ("trainee", out["trainee_event"][j], out["trainee_info"][j], XT[j])):
                if code:
                    self.events.append((self.sample, event_message(name, int(code), info, x, box, speed)))
        for j in rows:
            f = int(flags[j])
            if f & STOPPED:
                continue
            if f & (FAULT_BEGAN | FAULT_CLEARED):
                self.events.append(_fault_event(self.sample + j, bool(f & FAULT_BEGAN)))
            if not f & ACCEPTED:
                acc.faults += 1
                self.events.append((self.sample + j, "trainee sample bridged (deviation held)"))

    def _stopped_at(self, k: int, n_events: int) -> None:
        why = _why(self.events[n_events:])
        self._stop(f"expert console sample {self.sample + k} is unusable{why}; holding the last command")

    def _advance_block(self, t_e, XE, t_t, XT, XD, action: float | None) -> int:
        """A block of m > 1 samples within one window; returns the samples processed.

        Decision → the core over the block's rows (a bad expert sample stops the session holding the last
        command) → skill → slave → deviation, look-back, log and the window's sums.
        """
        cfg = self.config
        if self._acc is None:
            self._decide(action)
        acc = self._acc
        n_events = len(self.events)
        XE_in, XT_in = self._screened(t_e, XE, t_t, XT) if self._screens else (XE, XT)
        out = self.core.rows(t_e, XE_in, t_t, XT_in, XD)
        m = out.shape[0]
        stopped = bool(out["flags"][m - 1] & STOPPED)
        c = self.core.c  # the core counted the rows as it ticked them (dt_rt_tick_rows)
        acc.guard += c.rows_guard
        acc.filtered += c.rows_filter
        acc.cut += c.rows_cut
        if c.rows_unusual:
            self._report(out, XE, XT, acc)
        if stopped:
            m -= 1
            self._stopped_at(m, n_events)
            if m == 0:
                if acc.samples:
                    self._close_window()
                return 0
            out, t_e, XE, XT = out[:m], t_e[:m], XE[:m], XT[:m]
            XD = XD[:m] if XD is not None else None
        flags = out["flags"]
        i0 = acc.samples
        # skill (Eqs. 2-5) from the trainee samples the core accepted, and the reference's filter (a block with no
        # unusual row has every sample accepted)
        accepted = None if c.rows_unusual == 0 and not stopped else (flags & ACCEPTED) != 0
        all_ok = accepted is None or bool(accepted.all())
        trace = self._trace_window(m, all_ok)
        if trace is not None:  # a replayed window: the skill is the trace's
            phi = trace.phi[self.sample : self.sample + m]
            self.skill.restore(trace, self.sample // cfg.window_samples)
        else:
            phi = self.skill.update_block(XE, XT if all_ok else np.where(accepted[:, None], XT, np.nan))
        X_ref = XE
        if self._desired_ref:
            if self._kf_ref is not None:
                self._kf_ref.filter_block(XD)
            X_ref = XD
        # the core's command (Eq. 1) to the slave
        omega, D, XR = out["omega"], out["deviation"], out["command"]
        Xout = self.slave.track_block(XR)
        for observe in self._observers:
            observe(omega)
        if Xout is XR:  # X_out = X_R: the core's rows give both (the numpy form's bits)
            sqs, steps = self.core.row_errors(m, X_ref)
        else:
            err = Xout - X_ref
            sqs, steps = np.einsum("ij,ij->i", err, err), None
        acc.add_block(omega, sqs, steps)
        self._phi = float(phi[-1])
        self._guarded = bool(flags[-1] & GUARD)
        # what the next decision looks back on (its bounds, its feedback, the forecast observation's history). Read
        # only with a safety layer (a bound, or the guard's cuts: layers_cut), a history, or a window with a bridged
        # sample (a cut with no layer at all), so a bare session's whole window in one block skips the copies
        if (self.safety or self.decisions.history is not None or acc.faults or i0 != 0
                or m != cfg.window_samples):
            self.look_back.put_block(i0, XE, XE + D, X_ref, np.einsum("ij,ij->i", D, D), omega)
        if self.record:
            self._log.extend({"t": t_e, "expert": XE, "trainee": XT, "reference": X_ref, "fused": XR,
                              "output": Xout, "omega": omega, "phi": phi, "error": np.sqrt(sqs), "flags": flags})
        self.sample += m
        if acc.samples >= cfg.window_samples or self.stopped:
            self._close_window()
        return m

    def _advance_one(self, t_e: float, t_t: float, action: float | None) -> int:
        """One sample (in the session's buffers ``_xe``, ``_xt``, ``_xd``); returns 1, or 0 when it stopped.

        The same stages as :meth:`_advance_block`, each in its one-sample form.
        """
        cfg = self.config
        if self._acc is None:
            self._decide(action)
        acc = self._acc
        self._trace = None  # a one-sample step always runs the filters
        xe, xt, xd = self._xe, self._xt, self._xd
        desired = self._desired_ref
        row = self.core.in1
        row[0], row[1] = t_e, t_t
        n_events = len(self.events)
        if self._screens:
            XE_in, XT_in = self._screened(np.array([t_e]), xe[None], np.array([t_t]), xt[None])
            row[2:5], row[5:8] = XE_in[0], XT_in[0]
        else:
            row[2:5], row[5:8] = xe, xt
        if desired:
            row[8:11] = xd
        o = self.core.one()
        f = int(o["flags"])
        if f & (GUARD | FILTER):
            acc.guard += bool(f & GUARD)
            acc.filtered += bool(f & FILTER)
            acc.cut += 1
        if (f | ROUTINE) != ROUTINE or not f & ACCEPTED or o["expert_event"] or o["trainee_event"]:
            self._report(self.core.out_rows1, xe[None], xt[None], acc)
        if f & STOPPED:
            self._stopped_at(0, n_events)
            if acc.samples:
                self._close_window()
            return 0
        i0 = acc.samples
        phi = self.skill.update_one(xe, xt if f & ACCEPTED else None)
        x_ref = xe
        if desired:
            if self._kf_ref is not None:
                self._kf_ref.update_inplace(xd)
            x_ref = xd
        omega = float(o["omega"])
        dev, xr = o["deviation"], o["command"]
        xout = self._track_one(xr)
        if self._observers:
            self._w1[0] = omega
            for observe in self._observers:
                observe(self._w1)
        e0, e1, e2 = (xout - x_ref).tolist()
        sq = e0 * e0 + e1 * e1 + e2 * e2
        acc.add_one(omega, sq)
        self._phi = phi
        self._guarded = bool(f & GUARD)
        d0, d1, d2 = dev.tolist()
        self.look_back.put_one(i0, xe, xe + dev, x_ref, d0 * d0 + d1 * d1 + d2 * d2, omega)
        if self.record:
            slots, r = self._log.row(), self._log.index
            for key, v in (("t", t_e), ("expert", xe), ("trainee", xt), ("reference", x_ref), ("fused", xr),
                           ("output", xout), ("omega", omega), ("phi", phi), ("error", math.sqrt(sq)), ("flags", f)):
                slots[key][r] = v
            self._log.commit()
        self.sample += 1
        if acc.samples >= cfg.window_samples or self.stopped:
            self._close_window()
        return 1

    def _trace_window(self, m: int, usable: bool):
        """The skill trace, if this block is a whole window it covers with every sample accepted."""
        trace = self._trace
        if trace is None:
            return None
        M = self.config.window_samples
        k = self.sample // M
        if usable and m == M and self._acc.samples == 0 and self.sample % M == 0 and k < trace.sums.shape[0]:
            return trace
        self._trace = None  # from here on the filters run
        return None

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
        """Per-sample logs: t, expert, trainee, reference, fused (X_R), output (X_out), omega, phi, error, flags.

        ``error`` is ‖X_out − X_ref‖ per sample; ``flags`` the core's per-sample flags (``DT_RT_*``: accepted, a
        guard cut, a fault, …), as the station logs them.
        """
        return self._log.columns()

    def save(self, path, units: str = "m", overwrite: bool = False):
        """Save the per-sample log as a recorded session (time, expert, trainee, and desired if any).

        A trainee sample that was not usable (any coordinate non-finite) is saved as missing (a row of NaN),
        never filled in: loaded again, the loop bridges it as it did live.
        """
        from .recording import Session, save_session

        L = self.log()
        desired = L["reference"] if self.config.reference == "desired" else None
        trainee = np.where(np.isfinite(L["trainee"]).all(axis=1, keepdims=True), L["trainee"], np.nan)
        sess = Session(t=L["t"], expert=L["expert"], trainee=trainee, desired=desired)
        return save_session(sess, path, units=units, overwrite=overwrite)


def _fault_event(sample: int, faulted: bool) -> tuple[int, str]:
    return (sample, "trainee fault: authority decays to 0" if faulted else "trainee fault cleared: authority resumes")
