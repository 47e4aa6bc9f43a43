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

import numpy as np

from .authority_stage import AuthorityStage
from .contracts import (
    AuthorityPolicy,
    BlockContext,
    DecisionContext,
    OperatorDevice,
    SafetyLayer,
    SessionConfig,
    Slave,
    WindowResult,
    clip_observation,
)
from .decision import DecisionStage, LookBack
from .devices import ArrayDevice, ConstantPolicy, LearningTraineeDevice, LiveConsole
from .fusion import fuse_deviation
from .realtime import SampleLog
from .skill import OnlineSkillAssessor
from .window import WindowAccumulator, decision_feedback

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


def _usable(X: np.ndarray) -> np.ndarray:
    """Rows of X that are finite, (n,) bool; one sum decides for a clean block (NaN and inf propagate)."""
    with np.errstate(invalid="ignore", over="ignore"):  # inf − inf is NaN: not finite either way
        total = float(X.sum())
    if math.isfinite(total):
        return np.ones(X.shape[0], dtype=bool)
    return np.isfinite(X).all(axis=1)


def _why(events: list[tuple[int, str]]) -> str:
    """The first expert event of a screening, as the reason a stop names (empty when no layer said why)."""
    first = next((e for _, e in events if e.startswith("expert")), None)
    return f" ({first})" if first else ""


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
    Two entry points run the same loop body (:meth:`_advance`): :meth:`process`
    (blocks read from the devices) and :meth:`tick` (one sample of each console
    pushed in, the live path).  Each stage is called once per step in its block
    form or, for a one-sample step, its one-sample form (the stages' two forms
    are held equal by the tests): screening, skill, the authority stage
    (:class:`~shared_control.authority_stage.AuthorityStage`), fusion Eq. (1),
    the slave, the window's sums (:class:`~shared_control.window.WindowAccumulator`).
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
        for layer in self.safety:  # layers that keep a copy of the session's settings take them from it
            bind = getattr(layer, "bind", None)
            if bind is not None:
                bind(config)
        self.slave = slave or _Identity()
        self.record = record
        self.stage = AuthorityStage(config, self.safety)
        self.decisions = DecisionStage(config, self.safety)
        self.authority = self.stage.authority
        self.screen = self.stage.screen
        self.skill = OnlineSkillAssessor(config.dt, 3, config.kinematics)
        self._track_one = getattr(self.slave, "track_one", None) or (lambda x: self.slave.track_block(x[None])[0])
        self._observers = [dev.observe for dev in (expert, trainee) if hasattr(dev, "observe")]
        # the one-sample step's buffers: rows of (1, 3) arrays, the core reading and writing them in place
        self._XE1, self._XT1, self._XD1, self._D1, self._XR1 = (np.zeros((1, 3)) for _ in range(5))
        self._xe, self._xt, self._xd, self._dev, self._xr = (a[0] for a in (self._XE1, self._XT1, self._XD1, self._D1,
                                                                            self._XR1))  # their rows, as views
        self._t1 = np.zeros((2, 1))
        self.stage.bind_one(self._xe, self._dev, self._xd, self._XR1)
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
        self.stage.reset(self.config.initial_omega if initial_omega is None else initial_omega)
        if self.desired is not None and self.config.reference == "desired":
            from estimation import KinematicKF

            self._kf_ref = KinematicKF(self.config.dt, 3, self.config.kinematics, steady=True)
        else:
            self._kf_ref = None
        self._trace = self._trace_set
        self.sample = 0
        self.stopped = False
        self.stop_reason = ""
        self.events: list[tuple[int, str]] = []
        self.windows: list[WindowResult] = []
        self._phi = 1.0
        self._last_delta = 0.0
        self._seen = None  # (ω, Δ) of the next observation where they differ from the applied ones
        self._acc: WindowAccumulator | None = None
        self.look_back = LookBack(self.config.window_samples)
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

        The trace must be of these devices' own recordings (a trace is only
        made of finite ones): a bare replayed window (no safety layers, slave,
        log or learning trainee) is then summed from the trace alone.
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

    @property
    def guarded(self) -> bool:
        """Whether the budget guard lowered ω at the last sample."""
        return self.stage.guarded

    def stop(self, reason: str) -> None:
        """Stop the session cleanly (the last command stays held); the open window is closed."""
        self._stop(reason)
        if self._acc is not None and self._acc.samples:
            self._close_window()

    def observation(self) -> np.ndarray:
        """``[Φ_Δ, ω, Δ/ε]``: the skill so far, the current authority and the last window's deviation.

        Where a safety layer lowered the last window's authority below its decision, ω and Δ are the
        decision's own (:func:`~shared_control.window.decision_feedback`), unless
        ``SessionConfig.feedback`` is "applied".  Clipped to the policy's input domain
        (:func:`~shared_control.contracts.clip_observation`).
        """
        omega, delta = self._seen or (self.authority.omega, self._last_delta)
        return clip_observation(self._phi, omega, delta / self.config.rmse_limit)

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
        self._acc = self.decisions.take(len(self.windows), obs, action, self.authority, self.look_back,
                                        self.skill.expert_state(), self.skill.trainee_state(),
                                        None if self._kf_ref is None else self._kf_ref.state())
        self.stage.set_decision(self._acc.target)

    def _close_window(self) -> WindowResult:
        cfg = self.config
        res = self._acc.close(cfg.window_samples, cfg.rmse_limit, self._phi, self.authority.omega, self.stopped)
        self._last_delta = res.delta
        self._seen = None
        cut = res.guard_samples or res.trainee_faults or res.omega_target < res.proposed
        if cfg.feedback == "decision" and self.safety and cut:
            n, lb = res.samples, self.look_back  # a layer cut the decision: observe what the decision did
            ref = None if cfg.reference == "expert" else lb.expert[:n] - lb.reference[:n]
            self._seen = decision_feedback(res.delta, res.proposed, self.authority.omega, lb.omega[:n],
                                           lb.trainee[:n] - lb.expert[:n], ref)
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
        if m == 1:  # the one-sample step runs on its own buffers
            self._xe[:], self._xt[:] = XE[0], XT[0]
            if XD is not None:
                self._xd[:] = XD[0]
            self._t1[0, 0], self._t1[1, 0] = t_e[0], t_t[0]
            return self._advance(self._t1[0], self._XE1, self._t1[1], self._XT1, None if XD is None else self._XD1,
                                 action)
        return self._advance(t_e[:m], XE[:m], t_t[:m], XT[:m], None if XD is None else XD[:m], action)

    def tick(self, t_expert: float, x_expert, t_trainee: float, x_trainee, x_desired=None,
             action: float | None = None) -> np.ndarray | None:
        """One sample of each console, pushed in: the 1 kHz live path of the loop.

        The same loop body as :meth:`process` for a one-sample block (decision at a
        window's start, screening, both Kalman updates and the skill, ω's ramp,
        the guards, fusion Eq. (1), the slave, the deviation, the log), in its
        one-sample forms on preallocated buffers.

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
        self._t1[0, 0], self._t1[1, 0] = t_expert, t_trainee
        XD = self._XD1 if self._kf_ref is not None else None
        if self._advance(self._t1[0], self._XE1, self._t1[1], self._XT1, XD, action) == 0:
            return None
        return self._xr.copy()

    def _advance(self, t_e, XE, t_t, XT, XD, action: float | None) -> int:
        """The loop body: m ≥ 1 samples of each console, within one window; returns the samples processed.

        Each stage in its block form, or for m = 1 its one-sample form on the session's buffers
        (``XE`` is then ``self._XE1`` and so on).  Decision → screening (a bad expert sample stops the
        session holding the last command) → skill → the authority stage → fusion Eq. (1) → slave →
        deviation, log and the window's sums.
        """
        cfg = self.config
        M = cfg.window_samples
        one = XE.shape[0] == 1
        if self._acc is None:
            self._decide(action)
        acc = self._acc
        # screening: the input watchdog and whatever the layers check
        if one:
            self._trace = None  # a one-sample step always runs the filters
            xe, xt = self._xe, self._xt
            a, b, c = xe.tolist()
            ok_e = math.isfinite(a) and math.isfinite(b) and math.isfinite(c)
            a, b, c = xt.tolist()
            ok_t = math.isfinite(a) and math.isfinite(b) and math.isfinite(c)
            n_events = len(self.events)  # the screening's events are the ones it appends
            for layer in self.stage.one_layers:
                se, st, events = layer.screen_one(t_e[0], xe, t_t[0], xt)
                ok_e, ok_t = ok_e and se, ok_t and st
                if events:
                    self.events.extend((self.sample, e) for e in events)
            if not ok_e:  # hold the last safe command and stop cleanly
                why = _why(self.events[n_events:])
                self.stop(f"expert console sample {self.sample} is unusable{why}; holding the last command")
                return 0
        else:
            ok_e, ok_t = _usable(XE), _usable(XT)
            n_events = len(self.events)
            for layer in self.safety:
                se, st, events = layer.screen(t_e, XE, t_t, XT)
                ok_e &= se
                ok_t &= st
                self.events.extend((self.sample, e) for e in events)
            if not ok_e.all():  # hold the last safe command and stop at the first bad expert sample
                k = int(np.argmin(ok_e))
                why = _why(self.events[n_events:])
                self._stop(f"expert console sample {self.sample + k} is unusable{why}; holding the last command")
                if k == 0:
                    if acc.samples:
                        self._close_window()
                    return 0
                t_e, XE, t_t, XT, ok_t = t_e[:k], XE[:k], t_t[:k], XT[:k], ok_t[:k]
                XD = XD[:k] if XD is not None else None
        m = XE.shape[0]
        i0 = acc.samples
        # skill (Eqs. 2-5) and the reference's filter
        if one:
            phi = self.skill.update_one(xe, xt if ok_t else None)
        else:
            all_t = bool(ok_t.all())
            trace = self._trace_window(m, all_t)
            if trace is not None:  # a replayed window: the skill is the trace's
                phi = trace.phi[self.sample : self.sample + m]
                self.skill.restore(trace, self.sample // M)
            else:
                phi = self.skill.update_block(XE, np.where(ok_t[:, None], XT, np.nan))
        X_ref = XE
        if self._kf_ref is not None:
            if one:
                self._kf_ref.update_inplace(self._xd)
            else:
                self._kf_ref.filter_block(XD)
            X_ref = XD
        # the authority stage, fusion Eq. (1) and the slave
        if one:
            x_ref = xe if X_ref is XE else self._xd
            np.subtract(xt, xe, out=self._dev)
            g, dev = self.stage.one(xe, self._dev, ok_t, x_ref, x_ref is not xe, i0, self.sample, acc, self.events)
            XR, xr = self._XR1, self._xr
            if self.stage.rt_guard is None:  # with hooks the core did not fuse: Eq. (1) here
                xr[:] = fuse_deviation(xe, dev, g)  # Eq. (1)
            xout = self._track_one(xr)
            if self._observers:
                self._w1[0] = g
                for observe in self._observers:
                    observe(self._w1)
            e0, e1, e2 = (xout - x_ref).tolist()
            sq = e0 * e0 + e1 * e1 + e2 * e2
            d0, d1, d2 = dev.tolist()
            dd = d0 * d0 + d1 * d1 + d2 * d2
            acc.add_one(g, sq)
            self._phi = phi
        else:
            XT_use = XT if all_t else np.where(ok_t[:, None], XT, XE)
            omega, D = self.stage.block(XE, XT_use - XE, ok_t, X_ref, t_e, i0, self.sample, acc, self.events)
            XR = fuse_deviation(XE, D, omega)  # Eq. (1)
            Xout = self.slave.track_block(XR)
            for observe in self._observers:
                observe(omega)
            err = Xout - X_ref
            sqs = np.einsum("ij,ij->i", err, err)
            dd = np.einsum("ij,ij->i", D, D)
            acc.add_block(omega, sqs)
            self._phi = float(phi[-1])
        # what the layers' next decision looks back on, and the log
        if one:
            self.look_back.put_one(i0, xe, xe + dev, x_ref, dd, g)
        elif self.safety:
            self.look_back.put_block(i0, XE, XE + D, X_ref, dd, omega)
        if self.record:
            if one:
                row, r = self._log.row(), self._log.index
                for key, v in (("t", t_e[0]), ("expert", xe), ("trainee", xt), ("reference", x_ref),
                               ("fused", xr), ("output", xout), ("omega", g), ("phi", phi), ("error", math.sqrt(sq))):
                    row[key][r] = v
                self._log.commit()
            else:
                self._log.extend({"t": t_e, "expert": XE, "trainee": XT, "reference": X_ref, "fused": XR,
                                  "output": Xout, "omega": omega, "phi": phi, "error": np.sqrt(sqs)})
        self.sample += m
        if acc.samples >= M or self.stopped:
            self._close_window()
        return m

    def _trace_window(self, m: int, usable: bool):
        """The skill trace, if this block is a whole window it covers with every sample usable."""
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
        """Per-sample logs: t, expert, trainee, reference, fused (X_R), output (X_out), omega, phi, error.

        ``error`` is ‖X_out − X_ref‖ per sample.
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
