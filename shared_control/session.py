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

from .continuity import DeviationScreen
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
from .devices import ArrayDevice, ConstantPolicy, LearningTraineeDevice, LiveConsole
from .fusion import Authority, AuthorityConfig
from .persample import PerSamplePath, _BlockAsOne
from .realtime import SampleLog
from .rtcore import ffi as _ffi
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


_LOG_WIDTHS = {"t": 0, "expert": 3, "trainee": 3, "reference": 3, "fused": 3, "output": 3, "omega": 0, "phi": 0,
               "error": 0}


class TrainingSession(PerSamplePath):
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
        self.authority = Authority(AuthorityConfig(config.max_authority, config.rate_limit, config.continuity))
        self.screen = DeviationScreen(config.continuity, config.dt)
        self.skill = OnlineSkillAssessor(config.dt, 3, config.kinematics)
        self._one_layers = [layer if hasattr(layer, "screen_one") and hasattr(layer, "guard_one")
                            else _BlockAsOne(layer) for layer in self.safety]
        self._guard_layers = [one for one, layer in zip(self._one_layers, self.safety)
                              if getattr(layer, "per_sample_guard", True)]
        # the built-in per-sample stage runs in the core (C): no guard (NULL) or the budget guard's own state
        guards = [layer for layer in self.safety if getattr(layer, "per_sample_guard", True)]
        if not guards:
            self._rt_guard = _ffi.NULL
        elif len(guards) == 1 and getattr(guards[0], "rt_guard", None) is not None:
            self._rt_guard = guards[0].rt_guard
        else:
            self._rt_guard = None  # a custom per-sample guard: the hooks run row by row
        self._track_one = getattr(self.slave, "track_one", None) or (lambda x: self.slave.track_block(x[None])[0])
        self._observers = [dev.observe for dev in (expert, trainee) if hasattr(dev, "observe")]
        self._xe, self._xt, self._xd, self._xr = (np.zeros(3) for _ in range(4))
        self._xr1 = np.zeros((1, 3))  # the core's fused command of a tick
        self._core_one = None  # the tick's buffers as the core's pointers, made at the first tick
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
        self.screen.reset()
        self._decision_target = self.authority.target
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

    def stop(self, reason: str) -> None:
        """Stop the session cleanly (the last command stays held); the open window is closed."""
        self._stop(reason)
        if self._win is not None and self._in_window:
            self._close_window()

    def observation(self) -> np.ndarray:
        """``[Φ_Δ, ω, Δ/ε]``: the skill so far, the current authority and the last window's deviation.

        Clipped to the policy's input domain (:func:`~shared_control.contracts.clip_observation`).
        """
        return clip_observation(self._phi, self.authority.omega, self._last_delta / self.config.rmse_limit)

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
        self._decision_target = float(omega)
        self.authority.set_target(0.0 if self.screen.faulted else omega)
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
            continuity=cfg.continuity,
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
        M = cfg.window_samples
        delta = math.sqrt(self._sumsq / n)  # Eq. (9), RMSE over the window
        # the guarantee bounds the window's sum, Σ‖e‖² ≤ M ε²: a window cut short is judged by that sum
        over = math.sqrt(self._sumsq / M) > cfg.rmse_limit * (1 + 1e-9)
        self._last_delta = delta
        res = WindowResult(
            index=w["index"], observation=w["obs"], action=w["action"], proposed=w["proposed"],
            omega_target=w["target"], omega_mean=w["omega_sum"] / n, omega_last=self.authority.omega,
            delta=delta, cost=max(0.0, delta - cfg.rmse_limit), violation=over,
            skill=self._phi, intervened=w["info"]["intervened"], fallback=w["info"]["fallback"],
            guard_samples=w["guard"], trainee_faults=w["faults"], samples=self._in_window,
            stopped=self.stopped, filter_info=w["info"], partial=self._in_window < M,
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
            self.stop("a console has no more samples")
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
        D = XT_use - XE
        auth = self.authority
        rest_first = auth.at_rest
        rest_all = rest_first and auth.target == 0.0
        odd = auth.omega == 0.0 and auth.target == 0.0 and auth.speed != 0.0  # comes to rest inside the block
        snap = self._snapshot()  # (before the screen's block test, which advances it)
        if odd or any(getattr(layer, "overrides", False) for layer in self.safety) or not self.screen.clean_block(
                D, ok_t, rest_first, rest_all):
            guarded, D = self._fuse_rows(XE, D, ok_t, X_ref)  # screened, bridged or guarded: sample by sample
        else:
            w_prev, s_prev = auth.omega, auth.speed
            dnorm = np.sqrt(np.einsum("ij,ij->i", D, D))
            omega = auth.ramp(m, cfg.dt, dnorm)
            guarded = omega
            redone = False
            if self.safety:
                ctx = BlockContext(t=t_e, expert=XE, trainee=XE + D, reference=X_ref, sample_in_window=self._in_window,
                                   window_samples=M, rmse_limit=cfg.rmse_limit, dt=cfg.dt, continuity=cfg.continuity,
                                   omega_prev=w_prev, speed_prev=s_prev)
                for layer in self.safety:
                    guarded = layer.guard(guarded, ctx)
                if (guarded != omega).any() and snap is not None:
                    # the budget guard stepped in: once it lets go, the authority rises again from where the
                    # guard left it, which only the sample-by-sample form (C) follows; redo the block so
                    self._restore(snap)
                    guarded, D = self._fuse_rows(XE, D, ok_t, X_ref)
                    redone = True
                elif (guarded != omega).any():
                    self._win["guard"] += int(np.count_nonzero(guarded < omega - 1e-15))
                    auth.adopt(float(guarded[-1]), float(guarded[-1] - (guarded[-2] if m > 1 else w_prev)))
            prev = np.concatenate([[w_prev], guarded[:-1]])
            rest = np.flatnonzero((prev == 0.0) & (np.concatenate([[s_prev], np.diff(prev)]) == 0.0))
            if rest.size and not redone:  # the authority rested before these samples: the envelope restarts
                self.screen.restart_envelope(dnorm[int(rest[-1]):])
        XR = XE + guarded[:, None] * D  # Eq. (1): (1 − ω) X_E + ω X_T
        Xout = self.slave.track_block(XR)
        for observe in self._observers:
            observe(guarded)
        err = Xout - X_ref
        sq = np.einsum("ij,ij->i", err, err)
        self._sumsq += float(sq.sum())
        i0 = self._in_window
        if self.safety:  # what the layers' next decision looks back on
            self._last["expert"][i0 : i0 + m] = XE
            self._last["trainee"][i0 : i0 + m] = XE + D
            self._last["reference"][i0 : i0 + m] = X_ref
            self._last_dd[i0 : i0 + m] = np.einsum("ij,ij->i", D, D)
        if self.record:
            self._log.extend({"t": t_e, "expert": XE, "trainee": XT, "reference": X_ref, "fused": XR,
                              "output": Xout, "omega": guarded, "phi": phi, "error": np.sqrt(sq)})
        self._win["omega_sum"] += float(guarded.sum())
        self._phi = float(phi[-1])
        self.sample += m
        self._in_window += m
        if self._in_window >= M or self.stopped:
            self._close_window()
        return m

    def _snapshot(self):
        """Copies of the core's states (authority, screen, budget guard) before a block the budget guard may
        step into; None without it (no per-sample guard, or a custom one: nothing to redo)."""
        if self._rt_guard is None or self._rt_guard == _ffi.NULL:
            return None
        return [(c, _ffi.new(_ffi.typeof(c), c[0])) for c in (self.authority._c, self.screen._c, self._rt_guard)]

    def _restore(self, snap) -> None:
        for c, copy in snap:
            c[0] = copy[0]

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
