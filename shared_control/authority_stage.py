"""The session loop's authority stage: screen the trainee's deviation, move ω within the contract, guard it.

Per sample the stage takes the trainee's deviation D = X_T − X_E and

1. screens it (:class:`~shared_control.continuity.DeviationScreen`): an unusable or too-fast sample is
   bridged by holding the last used D; after ``bridge_samples`` in a row the authority decays to 0;
2. steps ω towards the decision's target within the continuity contract (:class:`~shared_control.fusion.
   Authority`, Eq. 6 with its rate limit);
3. lets the per-sample guards bound it (the budget guard's planned ramp-down) and adopts what they allow.

With the built-in layers the whole stage is the real-time core's ``dt_rt_fuse_rows`` (C), which also
fuses the command (Eq. 1); a custom per-sample guard runs through its ``guard_one`` hook between the
core's step and its adoption.  A *clean* block (every sample accepted by the screen, the authority's
ramp in closed form, no guard cut) takes the vectorised form: :meth:`Authority.ramp` and the layers'
block ``guard``; whenever the guard steps in, the block is redone sample by sample from a snapshot of
the core's states, so both forms give the same ω bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from .continuity import DeviationScreen, c_contract
from .contracts import BlockContext, SessionConfig
from .fusion import Authority, AuthorityConfig
from .rtcore import as_doubles
from .rtcore import ffi as _ffi
from .rtcore import lib as _lib

__all__ = ["AuthorityStage"]


class _BlockAsOne:
    """Calls a layer's block methods with one-row arrays, for layers without the one-sample hooks."""

    def __init__(self, layer) -> None:
        self.layer = layer

    def screen_one(self, t_e, x_e, t_t, x_t):
        se, st, ev = self.layer.screen(np.array([t_e]), x_e[None], np.array([t_t]), x_t[None])
        return bool(se[0]), bool(st[0]), list(ev)

    def guard_one(self, omega, expert, trainee, reference, sample_in_window, window_samples, rmse_limit, **kw):
        ctx = BlockContext(t=np.zeros(1), expert=expert[None], trainee=trainee[None], reference=reference[None],
                           sample_in_window=sample_in_window, window_samples=window_samples, rmse_limit=rmse_limit,
                           **kw)
        return float(self.layer.guard(np.array([omega]), ctx)[0])


class AuthorityStage:
    """The authority ω per sample, within the contract and the guards (see the module's text).

    Parameters
    ----------
    config : SessionConfig
        The session's settings (ε, ζ, dt, window, contract).
    safety : list of SafetyLayer
        The session's layers; those with ``per_sample_guard`` (default True) guard every sample.
    """

    def __init__(self, config: SessionConfig, safety: list) -> None:
        self.config = config
        self.safety = safety
        self.authority = Authority(AuthorityConfig(config.max_authority, config.rate_limit, config.continuity))
        self.screen = DeviationScreen(config.continuity, config.dt)
        self.one_layers = [layer if hasattr(layer, "screen_one") and hasattr(layer, "guard_one")
                           else _BlockAsOne(layer) for layer in safety]
        self._guard_layers = [one for one, layer in zip(self.one_layers, safety)
                              if getattr(layer, "per_sample_guard", True)]
        # the built-in stage runs in the core (C): no guard (NULL) or the budget guard's own state
        guards = [layer for layer in safety if getattr(layer, "per_sample_guard", True)]
        if not guards:
            self.rt_guard = _ffi.NULL
        elif len(guards) == 1 and getattr(guards[0], "rt_guard", None) is not None:
            self.rt_guard = guards[0].rt_guard
        else:
            self.rt_guard = None  # a custom per-sample guard: the hooks run sample by sample
        self.decision_target = 0.0
        self.guarded = False
        self._one = None

    def reset(self, initial_omega: float) -> None:
        """Start from ``initial_omega`` at rest, the screen cleared."""
        self.authority.reset(initial_omega)
        self.screen.reset()
        self.decision_target = self.authority.target
        self.guarded = False

    def set_decision(self, target: float) -> None:
        """A decision's target (already bounded by the layers); 0 while a trainee fault lasts."""
        self.decision_target = float(target)
        self.authority.set_target(0.0 if self.screen.faulted else target)

    def bind_one(self, xe: np.ndarray, dev: np.ndarray, xd: np.ndarray, command: np.ndarray) -> None:
        """The one-sample buffers (3,), (3,), (3,) and (1, 3) the core reads and writes through :meth:`one`."""
        cfg = self.config
        omega, used, ok, flags = np.zeros(1), np.zeros((1, 3)), np.zeros(1, np.uint8), np.zeros(1, np.uint32)
        self._one = (omega, used, ok, flags, as_doubles(xe), as_doubles(dev), as_doubles(xd),
                     c_contract(cfg.continuity), as_doubles(omega), as_doubles(used), as_doubles(command),
                     _ffi.cast("unsigned char *", _ffi.from_buffer(ok)),
                     _ffi.cast("unsigned *", _ffi.from_buffer(flags)))

    # -- the stage, three forms ----------------------------------------------------------------
    def block(self, XE, D, usable, X_ref, t, i0: int, sample: int, acc, events) -> tuple[np.ndarray, np.ndarray]:
        """A block of n > 1 samples: the authority (n,) and the deviations used (n, 3)."""
        cfg = self.config
        auth = self.authority
        rest_first = auth.at_rest
        rest_all = rest_first and auth.target == 0.0
        odd = auth.omega == 0.0 and auth.target == 0.0 and auth.speed != 0.0  # comes to rest inside the block
        snap = self._snapshot()  # (before the screen's block test, which advances it)
        if odd or any(getattr(layer, "overrides", False) for layer in self.safety) or not self.screen.clean_block(
                D, usable, rest_first, rest_all):
            return self.rows(XE, D, usable, X_ref, i0, sample, acc, events)  # screened, bridged or guarded
        m = XE.shape[0]
        w_prev, s_prev = auth.omega, auth.speed
        dnorm = np.sqrt(np.einsum("ij,ij->i", D, D))
        omega = auth.ramp(m, cfg.dt, dnorm)
        guarded = omega
        if self.safety:
            ctx = BlockContext(t=t, expert=XE, trainee=XE + D, reference=X_ref, sample_in_window=i0,
                               window_samples=cfg.window_samples, rmse_limit=cfg.rmse_limit, dt=cfg.dt,
                               continuity=cfg.continuity, omega_prev=w_prev, speed_prev=s_prev)
            for layer in self.safety:
                guarded = layer.guard(guarded, ctx)
            if (guarded != omega).any() and snap is not None:
                # the budget guard stepped in: once it lets go, the authority rises again from where the
                # guard left it, which only the sample-by-sample form (C) follows; redo the block so
                self._restore(snap)
                return self.rows(XE, D, usable, X_ref, i0, sample, acc, events)
            if (guarded != omega).any():
                acc.guard += int(np.count_nonzero(guarded < omega - 1e-15))
                auth.adopt(float(guarded[-1]), float(guarded[-1] - (guarded[-2] if m > 1 else w_prev)))
        prev = np.concatenate([[w_prev], guarded[:-1]])
        rest = np.flatnonzero((prev == 0.0) & (np.concatenate([[s_prev], np.diff(prev)]) == 0.0))
        if rest.size:  # the authority rested before these samples: the envelope restarts
            self.screen.restart_envelope(dnorm[int(rest[-1]):])
        return guarded, D

    def rows(self, XE, D, usable, X_ref, i0: int, sample: int, acc, events,
             command: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Sample by sample over a block's rows: the authority (n,) and the deviations used (n, 3).

        ``command`` (n, 3), with the built-in layers: receives the fused command X_R (Eq. 1) from the core.
        """
        n = XE.shape[0]
        omega = np.empty(n)
        used = np.empty((n, 3))
        if self.rt_guard is None:  # a custom per-sample guard: row by row through the hooks
            ok = usable.tolist()
            for j in range(n):
                omega[j], used[j] = self._hooks_one(XE[j], D[j], ok[j], X_ref[j], i0 + j, sample + j, acc, events)
            return omega, used
        cfg = self.config
        flags = np.empty(n, dtype=np.uint32)
        f64 = np.float64
        XE, D, X_ref = (np.ascontiguousarray(a, dtype=f64) for a in (XE, D, X_ref))
        ok = np.ascontiguousarray(usable, dtype=np.uint8)
        _lib.dt_rt_fuse_rows(n, as_doubles(XE), as_doubles(D), _ffi.cast("unsigned char *", _ffi.from_buffer(ok)),
                             as_doubles(X_ref), i0, cfg.window_samples, cfg.rmse_limit, cfg.dt,
                             c_contract(cfg.continuity), self.authority._c, self.screen._c, self.rt_guard,
                             self.decision_target, as_doubles(omega), as_doubles(used),
                             _ffi.NULL if command is None else as_doubles(command),
                             _ffi.cast("unsigned *", _ffi.from_buffer(flags)))
        if not (flags == _lib.DT_RT_ACCEPTED).all():  # something to report: faults, bridged samples, guard cuts
            self._report(flags, sample, acc, events)
        self.guarded = bool(flags[-1] & _lib.DT_RT_GUARD) if n else False
        return omega, used

    def one(self, xe, dev, usable: bool, x_ref, desired: bool, i: int, sample: int, acc, events
            ) -> tuple[float, np.ndarray]:
        """One sample on the bound buffers (:meth:`bind_one`): ``(ω, D used)``; the core writes X_R."""
        if self.rt_guard is None:
            return self._hooks_one(xe, dev, usable, x_ref, i, sample, acc, events)
        cfg = self.config
        omega, used, ok, flags, p_xe, p_dev, p_xd, contract, p_omega, p_used, p_cmd, p_ok, p_flags = self._one
        ok[0] = usable
        _lib.dt_rt_fuse_rows(1, p_xe, p_dev, p_ok, p_xd if desired else p_xe, i, cfg.window_samples,
                             cfg.rmse_limit, cfg.dt, contract, self.authority._c, self.screen._c, self.rt_guard,
                             self.decision_target, p_omega, p_used, p_cmd, p_flags)
        f = int(flags[0])
        if f != _lib.DT_RT_ACCEPTED:
            self._report(flags, sample, acc, events)
        self.guarded = bool(f & _lib.DT_RT_GUARD)
        return float(omega[0]), used[0]

    # -- helpers -------------------------------------------------------------------------------
    def _hooks_one(self, xe, dev, usable: bool, x_ref, i: int, sample: int, acc, events) -> tuple[float, np.ndarray]:
        """The stage for one sample with a custom per-sample guard: the core's screen and step, the hooks."""
        cfg = self.config
        auth = self.authority
        accepted, changed = self.screen.one(dev, usable, auth.at_rest)
        if changed:  # a fault began (decay to 0) or ended (back towards the decision)
            auth.set_target(0.0 if self.screen.faulted else self.decision_target)
            events.append(_fault_event(sample, self.screen.faulted))
        if not accepted:
            acc.faults += 1
            events.append((sample, "trainee sample bridged (deviation held)"))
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
            acc.guard += 1
        if g != w:
            auth.adopt(g, g - w_prev)
        return g, used

    def _report(self, flags: np.ndarray, sample: int, acc, events) -> None:
        """The events and window counts of the core's per-row flags (faults, bridged samples, guard cuts)."""
        for j in np.flatnonzero(flags != _lib.DT_RT_ACCEPTED).tolist():
            f = int(flags[j])
            if f & (_lib.DT_RT_FAULT_BEGAN | _lib.DT_RT_FAULT_CLEARED):
                events.append(_fault_event(sample + j, bool(f & _lib.DT_RT_FAULT_BEGAN)))
            if not f & _lib.DT_RT_ACCEPTED:
                acc.faults += 1
                events.append((sample + j, "trainee sample bridged (deviation held)"))
        acc.guard += int(np.count_nonzero(flags & _lib.DT_RT_GUARD))

    def _snapshot(self):
        """Copies of the core's states (authority, screen, budget guard) before a block the budget guard may
        step into; None without it (no per-sample guard, or a custom one: nothing to redo)."""
        if self.rt_guard is None or self.rt_guard == _ffi.NULL:
            return None
        return [(c, _ffi.new(_ffi.typeof(c), c[0])) for c in (self.authority._c, self.screen._c, self.rt_guard)]

    @staticmethod
    def _restore(snap) -> None:
        for c, copy in snap:
            c[0] = copy[0]


def _fault_event(sample: int, faulted: bool) -> tuple[int, str]:
    return (sample, "trainee fault: authority decays to 0" if faulted else "trainee fault cleared: authority resumes")
