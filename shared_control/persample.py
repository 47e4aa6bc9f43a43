"""The one-sample path of the session loop: :meth:`TrainingSession.tick`, the 1 kHz live path.

:class:`PerSamplePath` holds the methods of
:class:`~shared_control.session.TrainingSession` that process one sample of
each console in scalar arithmetic on preallocated buffers; it is not used on
its own.  The block path (:meth:`TrainingSession.process`) hands one-sample
blocks to it, and tests hold the two equal to 1e-9, faults and every safety
layer included.
"""

from __future__ import annotations

import math

import numpy as np

from .continuity import c_contract
from .contracts import BlockContext
from .rtcore import as_doubles
from .rtcore import ffi as _ffi
from .rtcore import lib as _lib

__all__ = ["PerSamplePath"]


class _BlockAsOne:
    """Calls a layer's block methods with one-row arrays, for layers without the scalar fast paths."""

    def __init__(self, layer) -> None:
        self.layer = layer

    def screen_one(self, t_e, x_e, t_t, x_t):
        se, st, ev = self.layer.screen(np.array([t_e]), x_e[None], np.array([t_t]), x_t[None])
        return bool(se[0]), bool(st[0]), list(ev)

    @property
    def overrides(self) -> bool:
        return bool(getattr(self.layer, "overrides", False))

    def guard_one(self, omega, expert, trainee, reference, sample_in_window, window_samples, rmse_limit, **kw):
        ctx = BlockContext(t=np.zeros(1), expert=expert[None], trainee=trainee[None], reference=reference[None],
                           sample_in_window=sample_in_window, window_samples=window_samples, rmse_limit=rmse_limit,
                           **kw)
        return float(self.layer.guard(np.array([omega]), ctx)[0])


class PerSamplePath:
    """The per-sample methods of :class:`~shared_control.session.TrainingSession` (a mixin)."""

    def _process_one(self, action: float | None) -> int:
        """:meth:`process` for one sample: read each device once, then :meth:`tick`."""
        t_e, XE = self.expert.read(1)
        t_t, XT = self.trainee.read(1)
        XD = self.desired.read(1)[1] if self.desired is not None else None
        if XE.shape[0] == 0 or XT.shape[0] == 0 or (XD is not None and XD.shape[0] == 0):
            self.stop("a console has no more samples")
            return 0
        done = self.tick(t_e[0], XE[0], t_t[0], XT[0], None if XD is None else XD[0], action)
        return 0 if done is None else 1

    def _fuse_one(self, xe: np.ndarray, dev: np.ndarray, usable: bool, x_ref: np.ndarray, i: int
                  ) -> tuple[float, np.ndarray]:
        """Screen the deviation, move ω within the contract, let the guards bound it; returns ``(ω, D used)``.

        The one-sample form of the loop's authority stage (the block form is the fast path of
        :meth:`process`, which runs this one row by row whenever a block is not clean).  With the
        built-in layers the whole stage is the core's ``dt_rt_fuse_rows`` (C); a custom per-sample
        guard runs between the core's step and its adoption.
        """
        if self._rt_guard is not None:
            return self._fuse_core_one(dev, usable, x_ref is not xe, i)
        cfg = self.config
        auth = self.authority
        accepted, changed = self.screen.one(dev, usable, auth.at_rest)
        if changed:  # a fault began (decay to 0) or ended (back towards the decision)
            auth.set_target(0.0 if self.screen.faulted else self._decision_target)
            self._fault_event(self.sample, self.screen.faulted)
        if not accepted:
            self._win["faults"] += 1
            self.events.append((self.sample, "trainee sample bridged (deviation held)"))
        used = self.screen.d
        u0, u1, u2 = used.tolist()
        w_prev, s_prev = auth.omega, auth.speed
        w = auth.step(cfg.dt, math.sqrt(u0 * u0 + u1 * u1 + u2 * u2))
        g = w
        xt_used = xe + used
        for layer in self._guard_layers:
            g = layer.guard_one(g, xe, xt_used, x_ref, i, cfg.window_samples, cfg.rmse_limit, dt=cfg.dt,
                                continuity=cfg.continuity, omega_prev=w_prev, speed_prev=s_prev)
        self.guarded = g < w - 1e-15
        if self.guarded:
            self._win["guard"] += 1
        if g != w:
            auth.adopt(g, g - w_prev)
        return g, used

    def _fuse_core_one(self, dev: np.ndarray, usable: bool, desired: bool, i: int) -> tuple[float, np.ndarray]:
        """``dt_rt_fuse_rows`` for one row on the tick's own buffers (the pointers to them made once)."""
        cfg = self.config
        p = self._core_one
        if p is None or p[0] is not cfg or p[1] is not dev:
            omega, used, ok, flags = np.zeros(1), np.zeros((1, 3)), np.zeros(1, np.uint8), np.zeros(1, np.uint32)
            p = self._core_one = (cfg, dev, omega, used, ok, flags, as_doubles(self._xe), as_doubles(dev),
                                  as_doubles(self._xd), c_contract(cfg.continuity), as_doubles(omega),
                                  as_doubles(used), as_doubles(self._xr1),
                                  _ffi.cast("unsigned char *", _ffi.from_buffer(ok)),
                                  _ffi.cast("unsigned *", _ffi.from_buffer(flags)))
        _, _, omega, used, ok, flags, p_xe, p_dev, p_xd, contract, p_omega, p_used, p_cmd, p_ok, p_flags = p
        ok[0] = usable
        _lib.dt_rt_fuse_rows(1, p_xe, p_dev, p_ok, p_xd if desired else p_xe, i, cfg.window_samples,
                             cfg.rmse_limit, cfg.dt, contract, self.authority._c, self.screen._c, self._rt_guard,
                             self._decision_target, p_omega, p_used, p_cmd, p_flags)
        f = int(flags[0])
        if f != _lib.DT_RT_ACCEPTED:
            self._report_flags(flags)
        self.guarded = bool(f & _lib.DT_RT_GUARD)
        return float(omega[0]), used[0]

    def _report_flags(self, flags: np.ndarray) -> None:
        """The events and window counts of the core's per-row flags (faults, bridged samples, guard cuts)."""
        for j in np.flatnonzero(flags != _lib.DT_RT_ACCEPTED).tolist():
            f = int(flags[j])
            if f & (_lib.DT_RT_FAULT_BEGAN | _lib.DT_RT_FAULT_CLEARED):
                self._fault_event(self.sample + j, bool(f & _lib.DT_RT_FAULT_BEGAN))
            if not f & _lib.DT_RT_ACCEPTED:
                self._win["faults"] += 1
                self.events.append((self.sample + j, "trainee sample bridged (deviation held)"))
        self._win["guard"] += int(np.count_nonzero(flags & _lib.DT_RT_GUARD))

    def _fault_event(self, sample: int, faulted: bool) -> None:
        self.events.append((sample, "trainee fault: authority decays to 0" if faulted
                            else "trainee fault cleared: authority resumes"))

    def _fuse_rows(self, XE: np.ndarray, D: np.ndarray, usable: np.ndarray, X_ref: np.ndarray,
                   i0: int | None = None, command: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_fuse_one` over a block's rows: the authority (n,) and the deviations used (n, 3).

        ``command`` (n, 3), with the built-in layers: receives the fused command X_R (Eq. 1) from the core.
        """
        n = XE.shape[0]
        i0 = self._in_window if i0 is None else i0
        omega = np.empty(n)
        used = np.empty((n, 3))
        if self._rt_guard is None:  # a custom per-sample guard: row by row through the hooks
            ok = usable.tolist()
            for j in range(n):
                omega[j], used[j] = self._fuse_one(XE[j], D[j], ok[j], X_ref[j], i0 + j)
                self.sample += 1  # events name their own sample
            self.sample -= n
            return omega, used
        cfg = self.config
        flags = np.empty(n, dtype=np.uint32)
        f64 = np.float64
        XE, D, X_ref = (np.ascontiguousarray(a, dtype=f64) for a in (XE, D, X_ref))
        ok = np.ascontiguousarray(usable, dtype=np.uint8)
        _lib.dt_rt_fuse_rows(n, as_doubles(XE), as_doubles(D), _ffi.cast("unsigned char *", _ffi.from_buffer(ok)),
                             as_doubles(X_ref), i0, cfg.window_samples, cfg.rmse_limit, cfg.dt,
                             c_contract(cfg.continuity), self.authority._c, self.screen._c, self._rt_guard,
                             self._decision_target, as_doubles(omega), as_doubles(used),
                             _ffi.NULL if command is None else as_doubles(command),
                             _ffi.cast("unsigned *", _ffi.from_buffer(flags)))
        if not (flags == _lib.DT_RT_ACCEPTED).all():  # something to report: faults, bridged samples, guard cuts
            self._report_flags(flags)
        self.guarded = bool(flags[-1] & _lib.DT_RT_GUARD) if n else False
        return omega, used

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
            self.stop(f"expert console sample {self.sample} is unusable; holding the last command")
            return None
        phi = self.skill.update_one(xe, xt if ok_t else None)
        x_ref = xe
        if self._kf_ref is not None:
            xd = self._xd
            xd[:] = x_desired
            self._kf_ref.update_inplace(xd)
            x_ref = xd
        xr = self._xr
        np.subtract(xt, xe, out=xr)
        g, dev = self._fuse_one(xe, xr, ok_t, x_ref, self._in_window)
        d0, d1, d2 = dev.tolist()
        if self._rt_guard is not None:  # the core fused it: Eq. (1)
            xr[:] = self._xr1[0]
        else:
            np.multiply(dev, g, out=xr)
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
        self._last["trainee"][i0] = xe + dev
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
