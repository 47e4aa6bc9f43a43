"""The session's per-sample stage: one real-time core (``dt_rt_core``, C), ticked one sample or a block of rows.

Every sample of a session goes through the same C function as every tick of ``dualtrain-station``,
``dt_rt_tick``: the input watchdog's rules (when the session has the watchdog), the deviation screen
and its bridging, the authority of Eq. (6) moved within the continuity contract, the budget guard
(when the session has it) and fusion Eq. (1).  A block of rows is one call of ``dt_rt_tick_rows``
(one C loop); one sample is one call of ``dt_rt_tick``.  No numpy form of these rules runs in a
session; the numpy references the tests hold the core to live with the tests.

The safety layers that are rules of the core (:class:`~shared_control.contracts.CoreRule`: the
watchdog, the budget guard) are handed this core when the session is built; each switches its rule
on, writes its settings into the core and from then on keeps its state there (``attach``).

:data:`IN_DTYPE` and :data:`OUT_DTYPE` are numpy views of the core's ``dt_rt_in`` and ``dt_rt_out``,
laid out from the compiled structs' own offsets.
"""

from __future__ import annotations

import math

import numpy as np

from rtcore import EVENT_NAMES, ffi, lib

from .continuity import ContinuityConfig, DeviationScreen
from .contracts import REFERENCES
from .fusion import Authority, AuthorityConfig

__all__ = ["SessionCore", "IN_DTYPE", "OUT_DTYPE", "event_message", "ACCEPTED", "GUARD", "STOPPED", "FILTER",
           "ROUTINE", "unusual"]

ACCEPTED, GUARD, STOPPED, FILTER = lib.DT_RT_ACCEPTED, lib.DT_RT_GUARD, lib.DT_RT_STOPPED, lib.DT_RT_FILTER
ROUTINE = ACCEPTED | GUARD | FILTER | lib.DT_RT_DECISION | lib.DT_RT_WINDOW_END  # nothing to report one by one
FAULT_BEGAN, FAULT_CLEARED = lib.DT_RT_FAULT_BEGAN, lib.DT_RT_FAULT_CLEARED


def _dtype(struct: str, fields: list[tuple[str, str, tuple]]) -> np.dtype:
    """A numpy dtype with the compiled struct's offsets and size (so a numpy row is a C row)."""
    names, formats, offsets = [], [], []
    for name, fmt, shape in fields:
        names.append(name)
        formats.append((fmt, shape) if shape else fmt)
        offsets.append(ffi.offsetof(struct, name))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": ffi.sizeof(struct)})


IN_DTYPE = _dtype("dt_rt_in", [("t_expert", "<f8", ()), ("t_trainee", "<f8", ()), ("x_expert", "<f8", (3,)),
                               ("x_trainee", "<f8", (3,)), ("x_reference", "<f8", (3,))])
"""One row of the core's input (``dt_rt_in``): time stamps (s) and positions (m) of both consoles and X_ref."""
OUT_DTYPE = _dtype("dt_rt_out", [("command", "<f8", (3,)), ("omega", "<f8", ()), ("deviation", "<f8", (3,)),
                                 ("error_sq", "<f8", ()), ("expert_info", "<f8", (2,)), ("trainee_info", "<f8", (2,)),
                                 ("flags", "<u4", ()), ("expert_event", "<i4", ()), ("trainee_event", "<i4", ())])
"""One row of the core's output (``dt_rt_out``): X_R, ω, the deviation fused, ‖X_R − X_ref‖², flags, events."""


def event_message(console: str, code: int, info, x, workspace, max_speed: float) -> str:
    """The text of a watchdog event of the core (its code and the two numbers ``info`` it reports)."""
    a, b = float(info[0]), float(info[1])
    if code == lib.DT_RT_OUT_OF_ORDER:
        return f"{console}: out-of-order time stamp {a:.6f} < {b:.6f}"
    if code == lib.DT_RT_STALE:
        return f"{console}: stale, no fresh sample for {a:.3f} s"
    if code == lib.DT_RT_TIME_JUMP:
        return f"{console}: time jump of {a:.3f} s"
    if code == lib.DT_RT_OUTSIDE:
        box = [round(float(w), 4) for w in workspace]
        return (f"{console}: outside the workspace at {np.round(np.asarray(x, float), 4).tolist()} m (the box is "
                f"±{box} m around the console's origin: WatchdogConfig.workspace)")
    if code == lib.DT_RT_POSITION_JUMP:
        return f"{console}: position jump of {a * 1e3:.1f} mm in {b * 1e3:.0f} ms (max_speed {max_speed} m/s)"
    return f"{console}: {EVENT_NAMES.get(code, 'non-finite sample')}"


class SessionCore:
    """One ``dt_rt_core`` configured from a :class:`~shared_control.contracts.SessionConfig`.

    Parameters
    ----------
    config : SessionConfig
        ε, ζ, dt, the window, the rate limit, the contract and the workspace box (its settings) and the
        reference kind.  The watchdog and the guard are off until a layer attaches them.

    Attributes
    ----------
    c : cdata ``dt_rt_core *``
        The core itself.
    authority : Authority
        Eq. (6)'s authority, its state the core's.
    screen : DeviationScreen
        The deviation screen, its state the core's.
    """

    def __init__(self, config) -> None:
        st = config.settings
        self.config = config
        self.c = c = ffi.new("dt_rt_core *")
        lib.dt_rt_core_defaults(c)
        c.dt, c.window_samples, c.rmse_limit = st.dt, config.window_samples, st.rmse_limit
        c.desired_reference = REFERENCES.index(config.reference)  # 0 the expert, 1 a desired trajectory
        c.decision_timeout = math.inf  # a session decides at each window's start, never late
        c.use_watchdog = c.use_guard = 0
        _set_contract(c.contract, st.continuity)
        c.watch.dt = st.dt
        c.watch.workspace = list(st.workspace)
        c.authority.max_authority, c.authority.rate_limit = st.max_authority, st.rate_limit
        self.authority = Authority(AuthorityConfig(st.max_authority, st.rate_limit, st.continuity),
                                   state=ffi.addressof(c[0], "authority"))
        self.screen = DeviationScreen(st.continuity, st.dt, state=ffi.addressof(c[0], "screen"))
        M = config.window_samples
        self._in, self._out = np.zeros(M, IN_DTYPE), np.zeros(M, OUT_DTYPE)
        self._p_in = ffi.cast("dt_rt_in *", ffi.from_buffer(self._in))
        self._p_out = ffi.cast("dt_rt_out *", ffi.from_buffer(self._out))
        self._in1, self._out1 = np.zeros(1, IN_DTYPE), np.zeros(1, OUT_DTYPE)
        self.in1 = self._in1.view(np.float64)  # the one-sample row as 11 floats: t_e, t_t, X_E, X_T, X_ref
        self._p_in1 = ffi.cast("dt_rt_in *", ffi.from_buffer(self._in1))
        self._p_out1 = ffi.cast("dt_rt_out *", ffi.from_buffer(self._out1))
        self.out1 = self._out1[0]
        self.out_rows1 = self._out1  # the same row, as a block of one

    # -- the rules a layer attaches -------------------------------------------------------------------
    def attach_watchdog(self, stale_timeout: float, max_gap: float, max_speed: float, workspace) -> None:
        """Switch the input watchdog's rules on with these thresholds (s, s, m/s and the box's half-widths, m)."""
        c = self.c
        c.use_watchdog = 1
        c.watch.stale_timeout, c.watch.max_gap, c.watch.max_speed = stale_timeout, max_gap, max_speed
        c.watch.workspace = [float(w) for w in workspace]

    def attach_guard(self, rmse_limit: float, reserve_peak: bool, reserve_margin: float, memory: int,
                     budget_margin: float) -> object:
        """Switch the budget guard on with these settings; returns its state (``dt_rt_guard *``, the core's)."""
        c = self.c
        c.use_guard = 1
        guard = c.guard
        guard.rmse_limit, guard.reserve_peak, guard.reserve_margin = rmse_limit, int(reserve_peak), reserve_margin
        guard.memory, guard.budget_margin = int(memory), budget_margin
        return ffi.addressof(c[0], "guard")

    def attach_filter(self, period: int, memory: float, margin: float, tolerance: float, hysteresis: float,
                      peak_growth: float, lookahead: int) -> None:
        """Switch the predictive filter's re-projection inside the window on: every ``period`` samples, from a
        forecast over about ``memory`` samples, with a relative ``margin`` on the deviation at the window's end, a
        ``tolerance`` of overspend at its start, a ``hysteresis`` on rises, room for the expert's peak error to
        grow by ``peak_growth``, and the guard's check passed ``lookahead`` samples ahead (``dt_rt_filter``)."""
        c = self.c
        c.use_filter = 1
        c.filter.period, c.filter.memory, c.filter.margin = int(period), float(memory), float(margin)
        c.filter.tolerance, c.filter.hysteresis = float(tolerance), float(hysteresis)
        c.filter.peak_growth, c.filter.lookahead = float(peak_growth), int(lookahead)

    def consoles(self) -> tuple[object, object, object]:
        """The watchdog's states: both consoles' ``dt_rt_console *`` and the ``dt_rt_watch_config *``."""
        c = self.c
        return ffi.addressof(c[0], "expert"), ffi.addressof(c[0], "trainee"), ffi.addressof(c[0], "watch")

    # -- running --------------------------------------------------------------------------------------
    def reset(self, initial_omega: float) -> None:
        """Rewind every state (consoles, screen, authority, guard, window sums) and start from ``initial_omega``."""
        self.authority.reset(initial_omega)  # validates it (a finite number), clipped to [0, ζ]
        lib.dt_rt_core_reset(self.c, self.authority.omega)

    def decide(self, proposal: float, target: float) -> None:
        """The window's decision: the proposal ζ·ω̂ and the target the layers allowed at the window's start."""
        lib.dt_rt_core_decide_target(self.c, proposal, target)

    @property
    def decision_target(self) -> float:
        """The window's target (0 under a takeover)."""
        return self.c.decision_target

    def rows(self, t_e, XE, t_t, XT, XD=None) -> np.ndarray:
        """Tick the core over a block of n ≤ M rows; returns its output rows (:data:`OUT_DTYPE`), fewer than n when
        a row stopped the core (then the last one, flagged ``STOPPED``)."""
        n = XE.shape[0]
        cols = (t_e, XE, t_t, XT) if XD is None else (t_e, XE, t_t, XT, XD)
        shapes = ((n,), (n, 3), (n,), (n, 3), (n, 3))
        if n <= self._in.shape[0] and all(_packed(a, shape) for a, shape in zip(cols, shapes)):  # filled in C
            p = [ffi.from_buffer("double[]", a) for a in cols]
            lib.dt_rt_fill_in(n, p[0], p[1], p[2], p[3], p[4] if XD is not None else ffi.NULL, self._p_in)
        else:
            inp = self._in[:n]
            inp["t_expert"], inp["t_trainee"] = t_e, t_t
            inp["x_expert"], inp["x_trainee"] = XE, XT
            if XD is not None:
                inp["x_reference"] = XD
        done = lib.dt_rt_tick_rows(self.c, n, self._p_in, self._p_out)
        return self._out[:done]

    def row_errors(self, n: int, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For the first ``n`` output rows of the last :meth:`rows`: ‖X_R − ref‖² per row (n,), in numpy einsum's
        order, and the steps |ω_{j+1} − ω_j| (n − 1,) (``dt_rt_rows_errors``); ``ref`` (n, 3) float64."""
        ref = np.ascontiguousarray(ref, dtype=np.float64)
        if not 0 <= n <= self._out.shape[0] or ref.shape != (n, 3):
            raise ValueError(f"row_errors needs 0 <= n <= {self._out.shape[0]} and a reference of ({n}, 3), got "
                             f"{ref.shape}")
        sq, steps = np.empty(n), np.empty(max(n - 1, 0))
        lib.dt_rt_rows_errors(n, self._p_out, ffi.from_buffer("double[]", ref), ffi.from_buffer("double[]", sq),
                              ffi.from_buffer("double[]", steps) if n > 1 else ffi.NULL)
        return sq, steps

    def one(self) -> np.void:
        """Tick the core on the one-sample row written into :attr:`in1`; returns its output row."""
        lib.dt_rt_tick(self.c, self._p_in1, self._p_out1)
        return self.out1


def _packed(a: np.ndarray, shape: tuple[int, ...]) -> bool:
    """Whether ``a`` is a block's column as dt_rt_fill_in reads it: C-contiguous float64 of ``shape``."""
    return isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous and a.shape == shape


def unusual(out: np.ndarray) -> np.ndarray:
    """The rows of the core's output with something to report one by one: a watchdog event, a trainee sample not
    accepted, a fault beginning or ending, a stop (guard cuts and filter holds are only counted)."""
    return ((out["flags"] | ROUTINE) != ROUTINE) | ((out["flags"] & ACCEPTED) == 0) | (out["expert_event"] != 0) \
        | (out["trainee_event"] != 0)


def _set_contract(dst, cfg: ContinuityConfig) -> None:
    dst.v_max, dst.a_max, dst.step_max = cfg.v_max, cfg.a_max, cfg.step_max
    dst.d_rate_max, dst.d_band, dst.bridge_samples = cfg.d_rate_max, cfg.d_band, int(cfg.bridge_samples)
