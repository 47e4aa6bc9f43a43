"""The predictive QP safety filter: minimal change to the agent's proposal that keeps Δ ≤ ε.

For each future window j = 1 … N of the horizon, with the authority ω_j held
constant inside it, the forecast deviation is

.. math::

    \\Delta_j(\\omega)^2 = \\frac{1}{M}\\sum_{k \\in j} \\lVert E_k + \\omega D_k \\rVert^2
                    = a_j + 2 b_j \\omega + c_j \\omega^2,
    \\quad E = X_E - X_{ref}, \\; D = (1 + m)(X_T - X_E),

with a stated margin ``m`` for forecast error.  The filter solves

.. math::

    \\min_{\\omega_1..\\omega_N} \\tfrac12 (\\omega_1 - \\omega_{rl})^2 \\quad \\text{s.t.} \\quad
    0 \\le \\omega_j \\le \\zeta,\\;\\; |\\omega_j - \\omega_{j-1}| \\le r T,\\;\\;
    a_j + 2 b_j \\omega_j + c_j \\omega_j^2 \\le \\varepsilon^2

with ω_0 the previous authority.  Each quadratic constraint is convex in a
single variable, so its feasible set is an interval whose end points are the
roots of the quadratic: the filter uses **the exact interval, not a
linearization** (exact for piecewise-constant ω).  The resulting QP has box
and difference constraints only; OSQP solves it with a workspace set up once
per horizon and only ``update()``d per call, warm-started, with iteration-based
(deterministic) ρ adaptation.  The answer is finally projected onto the exact
feasible interval of ω_1 (computed by interval propagation), so tolerances of
the iterative solver never make an unsafe ω; a proposal that is already safe
is returned bit for bit.  Infeasible → ω = 0 (the expert alone), flagged.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, replace

import numpy as np

from rtcore import ffi as _ffi
from rtcore import lib as _lib
from shared_control.continuity import rampdown_bound
from shared_control.settings import DEFAULT_SETTINGS, tighter_rmse_limit
from shared_control.window import quadratic_interval as _quadratic_interval

__all__ = ["FilterConfig", "FilterResult", "SafetyFilter", "FORECASTS", "deviation_coefficients", "feasible_interval",
           "forecast", "forecast_coefficients", "recent_forecast"]


FORECASTS = ("recent", "last_window")
"""The filter's forecasts at a window's start (:attr:`FilterConfig.forecast`)."""


@dataclass(frozen=True)
class FilterConfig:
    """Settings of the predictive safety filter."""

    rmse_limit: float | None = None
    """ε, the RMSE limit on the window deviation (m); None: the session's (a filter used on its own needs one).
    In a session a filter's own ε may only be tighter than the session's."""
    max_authority: float = DEFAULT_SETTINGS.max_authority
    """ζ, the cap on ω, when the filter is used on its own (in a session: the session's)."""
    rate_limit: float = DEFAULT_SETTINGS.rate_limit
    """Largest change of ω per second between windows (1/s), on its own (in a session: the session's)."""
    window: float = DEFAULT_SETTINGS.window
    """Decision period T (s), on its own (in a session: the session's)."""
    horizon: int = 1
    """Number of future windows N predicted."""
    margin: float = 0.05
    """Relative margin on the forecast trainee deviation (0.05: assume it 5 % larger than forecast)."""
    solver: str = "osqp"
    """"osqp" (persistent workspace) or any qpsolvers backend name, e.g. "clarabel", "daqp" (one-shot)."""
    closed_form: bool = True
    """N = 1: return the QP's exact solution, the clip to the feasible interval, without a solver call."""
    forecast: str = "recent"
    """The forecast at the window's start: "recent" (the recent deviation: the exponential average over the last
    ``reproject_memory`` samples that the core re-projects with inside the window, at its margin for a whole
    window) or "last_window" (the last window's deviation pattern repeated, the Kalman trend for its first
    0.25 s, with ``margin``)."""
    reproject_period: int = 10
    """Inside the window, the core projects the proposal again every this many samples (10 ms at 1 kHz); 0: only
    at the window's start."""
    reproject_memory: float = 25.0
    """Samples the in-window forecast averages the deviation over (an exponential average)."""
    reproject_margin: float = 0.2
    """Relative margin on the in-window forecast deviation over the window's last tenth (0.2: assume it 20 %
    larger than measured)."""
    reproject_tolerance: float = 0.6
    """Relative forecast overspend let through at the window's start (none at its end): later re-projections
    correct an early forecast error, so a correct proposal is not cut on the forecast's noise."""
    reproject_hysteresis: float = 0.02
    """A rise of the in-window target smaller than this waits (no chattering on the forecast's noise)."""
    reproject_peak_growth: float = 0.5
    """Against a desired trajectory, the relative growth of the expert's own peak error, later in the window, that
    the in-window target leaves room for in the guard's reserve (the guard reserves the recent peak)."""
    reproject_lookahead: int = 100
    """Samples ahead (0.1 s at 1 kHz) at which the in-window target must still pass the budget guard's check, so
    that the guard need not cut it; after that the target may still come down within the contract."""

    def __post_init__(self) -> None:
        if self.rmse_limit is not None and not (math.isfinite(self.rmse_limit) and self.rmse_limit > 0):
            raise ValueError(f"FilterConfig.rmse_limit must be None (the session's) or a finite number > 0 (m), "
                             f"got {self.rmse_limit!r}")
        if not (0.0 <= self.max_authority <= 1.0):
            raise ValueError(f"FilterConfig.max_authority must lie in [0, 1], got {self.max_authority!r}")
        for name, unit in (("rate_limit", "1/s"), ("window", "s")):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"FilterConfig.{name} must be a finite number > 0 ({unit}), got {v!r}")
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"FilterConfig.horizon must be an integer >= 1, got {self.horizon!r}")
        if not (self.margin >= 0):
            raise ValueError(f"FilterConfig.margin must be >= 0, got {self.margin!r}")
        if self.forecast not in FORECASTS:
            raise ValueError(f"FilterConfig.forecast must be one of {', '.join(FORECASTS)}, got {self.forecast!r}")
        if int(self.reproject_period) != self.reproject_period or not 0 <= self.reproject_period <= 10**6:
            raise ValueError(f"FilterConfig.reproject_period must be an integer in [0, 10^6] samples, got "
                             f"{self.reproject_period!r}")
        if not (math.isfinite(self.reproject_memory) and 1.0 <= self.reproject_memory <= 1e6):
            raise ValueError(f"FilterConfig.reproject_memory must lie in [1, 10^6] samples, got "
                             f"{self.reproject_memory!r}")
        if int(self.reproject_lookahead) != self.reproject_lookahead or not 0 <= self.reproject_lookahead <= 10**6:
            raise ValueError(f"FilterConfig.reproject_lookahead must be an integer in [0, 10^6] samples, got "
                             f"{self.reproject_lookahead!r}")
        for name, hi in (("reproject_margin", 10.0), ("reproject_tolerance", 10.0), ("reproject_hysteresis", 1.0),
                         ("reproject_peak_growth", 10.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= hi):
                raise ValueError(f"FilterConfig.{name} must lie in [0, {hi:g}], got {v!r}")


@dataclass(frozen=True)
class FilterResult:
    """What the filter did with one proposal."""

    omega: float
    """The authority to apply."""
    proposed: float
    """The proposal ω_rl it was given."""
    intervened: bool
    """Whether ω differs from the proposal."""
    feasible: bool
    """False when no ω satisfied the constraints; ω is then 0 (the expert alone)."""
    predicted_rmse: float
    """Forecast Δ of the next window at the returned ω (m)."""
    solve_time_s: float
    """Wall time of the call (s)."""


def deviation_coefficients(expert: np.ndarray, trainee: np.ndarray, reference: np.ndarray | None,
                           windows: int, margin: float = 0.0) -> np.ndarray:
    """(a_j, b_j, c_j) for each of ``windows`` equal windows of the forecast, shape (windows, 3).

    ``Δ_j(ω)² = a_j + 2 b_j ω + c_j ω²`` with E = X_E − X_ref and D = (1 + margin)(X_T − X_E).
    """
    XE = np.asarray(expert, dtype=float)
    XT = np.asarray(trainee, dtype=float)
    if XE.shape != XT.shape or XE.ndim != 2 or XE.shape[1] != 3:
        raise ValueError(f"expert and trainee forecasts must both have shape (M, 3), got {XE.shape} and {XT.shape}")
    if XE.shape[0] % windows:
        raise ValueError(f"forecast length {XE.shape[0]} is not a multiple of the horizon {windows}")
    M = XE.shape[0] // windows
    D = (XT - XE).reshape(windows, 3 * M)  # one row per window: row · row = Σ‖D_k‖² over the window
    c = np.einsum("ij,ij->i", D, D) / M * (1.0 + margin) ** 2
    if reference is None:  # expert reference: E = 0
        a = b = np.zeros(windows)
    else:
        E = (XE - np.asarray(reference, dtype=float)).reshape(windows, 3 * M)
        a = np.einsum("ij,ij->i", E, E) / M
        b = np.einsum("ij,ij->i", E, D) / M * (1.0 + margin)
    return np.stack([a, b, c], axis=1)


def feasible_interval(coefs: np.ndarray, rmse_limit: float, max_authority: float, step: float,
                      previous: float) -> tuple[float, float, list[tuple[float, float]]]:
    """The exact set of feasible ω_1 (an interval) and the per-window boxes, by backward propagation.

    ``F_N = B_N``, ``F_j = B_j ∩ (F_{j+1} ⊕ [−s, s])``, ``ω_1 ∈ F_1 ∩ [ω_0 − s, ω_0 + s]``.
    """
    eps2 = rmse_limit**2
    if coefs.shape[0] == 1:  # one window: scalar arithmetic (the live decision path)
        a, b, c = coefs[0].tolist()
        lo, hi = _quadratic_interval(a, b, c, eps2)
        box = (max(lo, 0.0), min(hi, max_authority)) if lo <= hi else (math.inf, -math.inf)
        return max(box[0], previous - step), min(box[1], previous + step), [box]
    a, b, c = coefs[:, 0], coefs[:, 1], coefs[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - c * (a - eps2)
        root = np.sqrt(np.maximum(disc, 0.0))
        lo_q = np.where(c > 1e-300, (-b - root) / c, -np.inf)
        hi_q = np.where(c > 1e-300, (-b + root) / c, np.inf)
    empty = (c > 1e-300) & (disc < 0)
    flat = c <= 1e-300  # no trainee deviation forecast: linear (or constant) in ω
    if flat.any():
        for j in np.flatnonzero(flat):
            lo_q[j], hi_q[j] = _quadratic_interval(float(a[j]), float(b[j]), 0.0, eps2)
    lo_b = np.maximum(lo_q, 0.0)
    hi_b = np.minimum(hi_q, max_authority)
    lo_b[empty], hi_b[empty] = np.inf, -np.inf
    boxes = list(zip(lo_b.tolist(), hi_b.tolist()))
    lo, hi = boxes[-1]
    for j in range(len(boxes) - 2, -1, -1):
        lo, hi = max(boxes[j][0], lo - step), min(boxes[j][1], hi + step)
    lo, hi = max(lo, previous - step), min(hi, previous + step)
    return lo, hi, boxes


class SafetyFilter:
    """Predictive QP safety filter; also a session :class:`~shared_control.SafetyLayer`.

    Parameters
    ----------
    rmse_limit : float
        ε (m).
    max_authority : float
        ζ.
    rate_limit : float
        Largest change of ω per second (1/s).
    config : FilterConfig, optional
        Full settings (overrides the three above).
    **kwargs
        Further :class:`FilterConfig` fields (``horizon``, ``margin``, ``window``, ``solver``).
    """

    def __init__(self, rmse_limit: float | None = None, max_authority: float = DEFAULT_SETTINGS.max_authority,
                 rate_limit: float = DEFAULT_SETTINGS.rate_limit, config: FilterConfig | None = None,
                 **kwargs) -> None:
        if config is None:
            config = FilterConfig(rmse_limit=rmse_limit, max_authority=max_authority, rate_limit=rate_limit,
                                  **kwargs)
        self.config = config
        self._workspaces: dict[int, object] = {}
        self._session_cfg = None

    # -- the QP ------------------------------------------------------------------
    def _osqp(self, N: int):
        ws = self._workspaces.get(N)
        if ws is None:
            import osqp
            import scipy.sparse as sp

            P = sp.csc_matrix(([1.0], ([0], [0])), shape=(N, N))
            D = sp.eye(N, format="csc") - sp.eye(N, k=-1, format="csc")  # ω_1 − ω_0, ω_j − ω_{j−1}
            A = sp.vstack([sp.eye(N, format="csc"), D], format="csc")
            ws = osqp.OSQP()
            ws.setup(P, np.zeros(N), A, np.zeros(2 * N), np.ones(2 * N), verbose=False, polishing=True,
                     eps_abs=1e-8, eps_rel=1e-8, max_iter=4000, adaptive_rho_interval=25, warm_starting=True)
            self._workspaces[N] = ws
        return ws

    def _solve(self, proposed: float, boxes: list[tuple[float, float]], previous: float, step: float) -> float:
        N = len(boxes)
        lo = np.array([b[0] for b in boxes] + [previous - step] + [-step] * (N - 1))
        hi = np.array([b[1] for b in boxes] + [previous + step] + [step] * (N - 1))
        q = np.zeros(N)
        q[0] = -proposed
        if self.config.solver == "osqp":
            ws = self._osqp(N)
            ws.update(q=q, l=lo, u=hi)
            res = ws.solve(raise_error=False)
            if res.info.status_val not in (1, 2):  # solved, solved inaccurate
                return math.nan
            return float(res.x[0])
        import qpsolvers
        import scipy.sparse as sp

        P = sp.diags([1.0] + [1e-12] * (N - 1), format="csc")
        Dm = sp.eye(N, format="csc") - sp.eye(N, k=-1, format="csc")
        G = sp.vstack([Dm, -Dm], format="csc")
        h = np.concatenate([hi[N:], -lo[N:]])
        x = qpsolvers.solve_qp(P, q, G, h, lb=lo[:N], ub=hi[:N], solver=self.config.solver)
        return math.nan if x is None else float(x[0])

    def filter(self, proposed: float, previous: float, expert: np.ndarray, trainee: np.ndarray,
               reference: np.ndarray | None = None) -> FilterResult:
        """Bound the proposal for the next window(s).

        Parameters
        ----------
        proposed : float
            ω_rl, the agent's authority (already ζ·ω̂).
        previous : float
            The authority applied until now.
        expert, trainee : ndarray (N·M, 3)
            Forecast positions over the horizon (N windows of M samples).
        reference : ndarray (N·M, 3), optional
            Forecast reference; the expert by default (scenarios I, II).

        Returns
        -------
        FilterResult
        """
        t0 = time.perf_counter()
        if self.config.rmse_limit is None:
            raise ValueError("SafetyFilter.filter needs the filter's own ε: SafetyFilter(rmse_limit=...) (in a "
                             "session it takes the session's)")
        coefs = deviation_coefficients(expert, trainee, reference, self.config.horizon, self.config.margin)
        return self.filter_coefficients(proposed, previous, coefs, t0)

    def filter_coefficients(self, proposed: float, previous: float, coefs: np.ndarray,
                            t0: float | None = None, config: FilterConfig | None = None) -> FilterResult:
        """:meth:`filter` on a forecast already reduced to ``(a_j, b_j, c_j)`` per window, shape (N, 3).

        See :func:`deviation_coefficients` (the margin is already in the coefficients).  ``config``: the
        settings to use instead of the filter's own (:meth:`decide` passes the session's ε, ζ, rate, window).
        """
        t0 = time.perf_counter() if t0 is None else t0
        cfg = config or self.config
        p = float(proposed)
        if not math.isfinite(p):
            p = 0.0
        step = cfg.rate_limit * cfg.window
        lo, hi, boxes = feasible_interval(coefs, cfg.rmse_limit, cfg.max_authority, step, float(previous))
        if lo > hi + 1e-12:  # no authority keeps the forecast within ε
            omega, feasible = 0.0, False
        elif lo <= p <= hi:  # already safe: unchanged, bit for bit
            omega, feasible = p, True
        elif len(boxes) == 1 and cfg.closed_form:  # min ½(ω − p)² on [lo, hi]: the clip is the solution
            omega, feasible = min(max(p, lo), hi), True
        else:
            w = self._solve(p, boxes, float(previous), step)
            omega = min(max(w if math.isfinite(w) else lo, lo), hi)  # exact projection
            feasible = True
        a, b, c = coefs[0]
        pred = math.sqrt(max(a + 2 * b * omega + c * omega * omega, 0.0))
        intervened = omega != p
        return FilterResult(omega=omega, proposed=p, intervened=intervened, feasible=feasible,
                            predicted_rmse=pred, solve_time_s=time.perf_counter() - t0)

    def prepare(self) -> None:
        """Set up the OSQP workspace for the configured horizon now (a live loop calls this before starting)."""
        if self.config.solver == "osqp" and not (self.config.horizon == 1 and self.config.closed_form):
            self._osqp(self.config.horizon)

    # -- a session's decision bound -------------------------------------------------
    def attach(self, core) -> None:
        """Join a session (:class:`~shared_control.core.SessionCore`): its own ε, if any, may only tighten the
        session's (checked); ζ, the rate limit and the window are read from the session at every decision; the
        core runs the filter's re-projection inside each window (``reproject_period`` > 0)."""
        tighter_rmse_limit(self.config.rmse_limit, core.config.rmse_limit, "SafetyFilter")
        cfg = self.config
        if cfg.reproject_period > 0:
            core.attach_filter(cfg.reproject_period, cfg.reproject_memory, cfg.reproject_margin,
                               cfg.reproject_tolerance, cfg.reproject_hysteresis, cfg.reproject_peak_growth,
                               cfg.reproject_lookahead)

    def decide(self, proposed: float, previous: float, ctx) -> tuple[float, dict]:
        """Forecast the next windows and bound the proposal (the projection at the window's start).

        The forecast is the recent deviation (``FilterConfig.forecast = "recent"``: :func:`recent_forecast`, the
        one the core re-projects with inside the window) or the last window's pattern with the Kalman trend
        ("last_window": :func:`forecast`), repeated over the horizon and reduced to one window's coefficients,
        without building the N·M samples.
        """
        t0 = time.perf_counter()
        cfg = self.config_for(ctx)
        terms = _recent_terms(ctx, cfg) if cfg.forecast == "recent" else _forecast_terms(ctx, cfg.margin, 0.25)
        row = _coefficients(terms, ctx.window_samples)
        res = self.filter_coefficients(proposed, previous, np.tile(row, (cfg.horizon, 1)), t0, cfg)
        omega, feasible = res.omega, res.feasible
        if omega < previous and feasible:
            omega, feasible = self._ramp_down(omega, float(previous), ctx, row, terms, cfg)
        return omega, {"intervened": omega != res.proposed, "fallback": not feasible,
                       "predicted_rmse": res.predicted_rmse, "solve_time_s": time.perf_counter() - t0}

    def config_for(self, ctx) -> FilterConfig:
        """The filter's settings with the session's ε (or its own when tighter), ζ, rate limit and window (the
        context is their one source; the filter's own values serve :meth:`filter` on its own)."""
        cfg = self.config
        window = ctx.window_samples * ctx.dt
        eps = ctx.rmse_limit if cfg.rmse_limit is None else min(cfg.rmse_limit, ctx.rmse_limit)  # only tighter
        if (cfg.rmse_limit, cfg.max_authority, cfg.rate_limit, cfg.window) == (eps, ctx.max_authority,
                                                                             ctx.rate_limit, window):
            return cfg
        key = (eps, ctx.max_authority, ctx.rate_limit, window)
        if self._session_cfg is None or self._session_cfg[0] != key:
            self._session_cfg = (key, replace(cfg, rmse_limit=eps, max_authority=ctx.max_authority,
                                              rate_limit=ctx.rate_limit, window=window))
        return self._session_cfg[1]

    def _ramp_down(self, omega: float, previous: float, ctx, row: np.ndarray, terms,
                   cfg: FilterConfig) -> tuple[float, bool]:
        """Bound a decrease for the ramp that makes it: ω moves from ω_0 to ω_1 over the window's first T samples.

        During the ramp ω ∈ [ω_1, ω_0] ⊂ [0, ω_0], so each of its samples costs at most
        ``‖E‖² + 2 ω_0 max(E·D, 0) + ω_0² ‖D‖²``; T is the contract's worst-case ramp-down length
        (:func:`~shared_control.continuity.rampdown_bound`) at the forecast's largest deviation.  The window is
        then safe when

        .. math:: \\bar S_{ramp}(\\omega_0) + S_{rest}(\\omega_1) \\le M \\varepsilon^2

        besides ``S(ω_1) ≤ M ε²``; returns the largest such ω_1 ≤ the filter's answer, or (0, False).
        """
        M = ctx.window_samples
        e2, ed, d2 = terms
        T, _, _ = rampdown_bound(previous, 0.0, math.sqrt(float(d2.max())), float(ctx.dt), ctx.continuity)
        n = M if not math.isfinite(T) else min(int(T), M)
        ramp = float((e2[:n] + 2.0 * previous * np.maximum(ed[:n], 0.0) + previous * previous * d2[:n]).sum()) / M
        a, b, c = (row - _coefficients(terms, M, n)).tolist()
        lo, hi = _quadratic_interval(a, b, c, cfg.rmse_limit ** 2 - ramp)
        lo = max(lo, 0.0, previous - cfg.rate_limit * cfg.window)
        if lo <= omega <= hi:
            return omega, True
        if lo <= hi and hi >= 0.0 and lo <= omega:
            return max(min(omega, hi), 0.0), True
        return 0.0, False


def forecast(ctx, horizon: int, trend_time: float = 0.25) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forecast both consoles (and the reference) over ``horizon`` windows.

    The deviation D = X_T − X_E starts from the Kalman estimate of its current
    value and rate, extrapolated linearly for ``trend_time`` seconds, where it
    is taken whenever it is larger than the last window's deviation at the
    same point; beyond ``trend_time`` the last window's deviation pattern is
    assumed to repeat (a stationary trainee's best predictor).  The reference offset
    E = X_E − X_ref (desired reference) repeats the last window's.  Positions
    are relative (only differences matter to the filter).
    """
    M = ctx.window_samples
    tau = (np.arange(1, M + 1) * ctx.dt)[:, None]
    d0 = ctx.trainee_state.pos - ctx.expert_state.pos  # (a change here must also go into forecast_coefficients)
    dv = ctx.trainee_state.vel - ctx.expert_state.vel
    trend = d0 + dv * np.minimum(tau, trend_time)
    last_D = ctx.last_trainee - ctx.last_expert
    last_E = ctx.last_expert - ctx.last_reference
    # per sample, the larger of the extrapolated trend (within trend_time) and the last window's pattern
    use_trend = (np.einsum("ij,ij->i", trend, trend) > np.einsum("ij,ij->i", last_D, last_D)) & (
        tau[:, 0] <= trend_time + 1e-12)
    D = np.where(use_trend[:, None], trend, last_D)
    D = np.tile(D, (horizon, 1))
    E = np.tile(last_E, (horizon, 1))
    XE = np.zeros_like(D)
    return XE, XE + D, XE - E


def forecast_coefficients(ctx, margin: float = 0.0, trend_time: float = 0.25) -> np.ndarray:
    """One window of :func:`forecast`, reduced to ``(a, b, c)`` (see :func:`deviation_coefficients`), shape (3,).

    The same numbers as ``deviation_coefficients(*forecast(ctx, 1), margin)``
    (to rounding), computed on per-sample scalars: with the trend
    ``d(τ) = d_0 + d_v s(τ)``, ``s = min(τ, trend_time)``,

    .. math:: \\lVert d \\rVert^2 = \\lVert d_0 \\rVert^2 + 2 (d_0 \\cdot d_v) s + \\lVert d_v \\rVert^2 s^2,

    and each sample within ``trend_time`` takes the trend or the last window's deviation, whichever is
    larger; later samples take the last window's.
    """
    return _coefficients(_forecast_terms(ctx, margin, trend_time), ctx.window_samples)


def _coefficients(terms: tuple[np.ndarray, np.ndarray, np.ndarray], M: int, n: int | None = None) -> np.ndarray:
    """``(a, b, c)`` from per-sample forecast terms, summed over the first ``n`` samples (all by default) / M."""
    e2, ed, d2 = terms
    k = slice(0, n)
    return np.array([float(e2[k].sum()) / M, float(ed[k].sum()) / M, float(d2[k].sum()) / M])


def _forecast_terms(ctx, margin: float, trend_time: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per sample of the forecast window: ‖E‖², E·D and ‖D‖² (D with the margin), each (M,)."""
    M = ctx.window_samples
    s = _trend_ramp(M, float(ctx.dt), float(trend_time))
    d0 = ctx.trainee_state.pos - ctx.expert_state.pos
    dv = ctx.trainee_state.vel - ctx.expert_state.vel
    trend2 = float(d0 @ d0) + (2.0 * float(d0 @ dv) + float(dv @ dv) * s) * s
    trend2[_trend_samples(M, float(ctx.dt), float(trend_time)) :] = 0.0  # beyond trend_time: the last window's
    last2 = getattr(ctx, "last_deviation_sq", None)  # kept by the session loop as it runs
    if last2 is None:
        last_D = ctx.last_trainee - ctx.last_expert
        last2 = np.einsum("ij,ij->i", last_D, last_D)
    k = 1.0 + margin
    d2 = np.maximum(trend2, last2) * (k * k)
    if ctx.reference == "expert":
        zero = np.zeros(M)
        return zero, zero, d2
    use_trend = trend2 > last2
    last_D = ctx.last_trainee - ctx.last_expert
    E = ctx.last_expert - ctx.last_reference
    ed = np.where(use_trend, E @ d0 + (E @ dv) * s, np.einsum("ij,ij->i", E, last_D)) * k
    return np.einsum("ij,ij->i", E, E), ed, d2


@functools.lru_cache(maxsize=8)
def _trend_ramp(M: int, dt: float, trend_time: float) -> np.ndarray:
    """``min(τ, trend_time)`` for τ = dt … M·dt (read-only, shared)."""
    s = np.minimum(np.arange(1, M + 1) * dt, trend_time)
    s.flags.writeable = False
    return s


@functools.lru_cache(maxsize=8)
def _trend_samples(M: int, dt: float, trend_time: float) -> int:
    """How many of the window's samples lie within ``trend_time`` (τ = dt … M·dt)."""
    return int(np.count_nonzero(np.arange(1, M + 1) * dt <= trend_time + 1e-12))


def recent_forecast(ctx, memory: float) -> tuple[float, float, float]:
    """The recent deviation at the window's start: ``(‖D‖², E·D, ‖E‖²)`` per sample, averaged exponentially over the
    last ``memory`` samples of the last window (D = X_T − X_E as fused, E = X_E − X_ref).

    The same average the core keeps sample by sample for its re-projections inside the window
    (``dt_rt_filter``), taken here from the window's look-back so that the live server, which has no core, forms
    it alike: weights α(1 − α)^k on the k-th sample from the window's end, α = 1/memory, normalised.  Its
    assumption is that the deviation's level over the next window is the level of the last few tens of
    milliseconds; where it is wrong (a trainee who gets worse at once) the re-projections inside the window and
    the budget guard take over.
    """
    M = ctx.window_samples
    w = _recent_weights(M, float(memory))
    dd = ctx.last_deviation_sq
    if dd is None:
        D = ctx.last_trainee - ctx.last_expert
        dd = np.einsum("ij,ij->i", D, D)
    if ctx.reference == "expert":
        return float(w @ dd), 0.0, 0.0
    D = ctx.last_trainee - ctx.last_expert
    E = ctx.last_expert - ctx.last_reference
    return float(w @ dd), float(w @ np.einsum("ij,ij->i", E, D)), float(w @ np.einsum("ij,ij->i", E, E))


def _recent_terms(ctx, cfg: FilterConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`recent_forecast` as per-sample terms of one window (constant), D at the core's margin for a whole
    window (``dt_rt_filter_margin`` at R = M)."""
    M = ctx.window_samples
    dd, ed, ee = recent_forecast(ctx, cfg.reproject_memory)
    f = _ffi.new("dt_rt_filter *")
    f.margin, f.tolerance = cfg.reproject_margin, cfg.reproject_tolerance
    k = _lib.dt_rt_filter_margin(f, float(M), float(M))
    return np.full(M, ee), np.full(M, k * ed), np.full(M, k * k * dd)


@functools.lru_cache(maxsize=8)
def _recent_weights(M: int, memory: float) -> np.ndarray:
    """α(1 − α)^(M−1−j), j = 0 … M−1, normalised (read-only, shared)."""
    a = 1.0 / max(memory, 1.0)
    w = a * (1.0 - a) ** np.arange(M - 1, -1, -1, dtype=float)
    w /= w.sum()
    w.flags.writeable = False
    return w
