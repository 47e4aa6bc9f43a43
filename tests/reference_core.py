"""Numpy references of the real-time core's rules, for the tests only.

The per-sample safety arithmetic runs in one place, the C core (``station/``); these are independent numpy
forms of its rules, written operation for operation, that the tests hold the C functions equal to (bit
for bit on finite inputs): the ramp-down bound, its closed-form spend and its plan (vectorised over many
starts), the deviation screen over a whole path, and the budget guard's per-sample rule.  Nothing in the
packages imports this module.
"""

from __future__ import annotations

import math

import numpy as np

from rtcore import lib
from shared_control.continuity import ContinuityConfig

_D_FLOOR = 1e-9  # m, as the core's D_FLOOR
PLAN_MAX = lib.DT_RT_PLAN_MAX


def _ramp_length(L, V, alpha):
    """Samples a ramp of length L needs at most: speed ≤ V, speeding up by α, braking by α/2 (trapezoid or triangle)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        tri = L <= 1.5 * V * V / alpha
        n = np.where(tri, np.sqrt(6.0 * L / alpha), L / V + 1.5 * V / alpha)
    return n + 3.0


def rampdown_bound(omega, speed, d, dt: float, cfg: ContinuityConfig):
    """Worst case of a ramp-down of ω to 0 started now: ``(T, d_hat)``, samples and deviation coefficients.

    For any trainee path within the screened bounds, :func:`step_authority` takes ω from ``omega``
    (moving at ``speed``) to 0 within T samples, and the deviation at the j-th of them obeys
    ``‖D_j‖ ≤ d̂_0 + d̂_1 j`` with ``d̂_0 = d + b``, ``d̂_1 = g dt``.  T is a super-solution of
    ``T = N(d̂(T))``: with d̂ = d + b + g T dt the caps are at least

    .. math:: V = \\min\\Big(\\frac{(v-s)dt}{\\hat d}, \\frac{a dt}{2s}\\Big), \\quad
              \\alpha = \\frac{a dt^2}{2 \\hat d}, \\quad
              N = \\frac{u}{\\alpha} + 1 + \\begin{cases} \\sqrt{6L/\\alpha} & L \\le 1.5 V^2/\\alpha \\\\
                  L/V + 1.5 V/\\alpha & \\text{else} \\end{cases} + 3

    (L: ω plus the overshoot while a rising speed u is braked), and N is increasing in d̂, so
    the least fixed point, the true bound, lies below any T with N(T) ≤ T.  ``T = inf`` when no
    such T was found (the offset cannot be brought down against the growth).  Works on floats
    and arrays alike.
    """
    w = np.asarray(omega, dtype=float)
    u = np.maximum(np.asarray(speed, dtype=float), 0.0)  # a rising speed must first be braked
    d0 = np.asarray(d, dtype=float) + cfg.d_band
    g = cfg.d_rate_max * dt

    def n_of(T0):
        T = np.where(np.isfinite(T0), T0, 0.0)  # (an unbounded T stays unbounded: see the where below)
        dh = np.maximum(d0 + g * T, _D_FLOOR)
        V = np.minimum(cfg.authority_speed * dt / dh, cfg.a_max * dt / (2.0 * cfg.step_max))
        alpha = 0.5 * cfg.a_max * dt * dt / dh
        with np.errstate(over="ignore", invalid="ignore"):
            rev = u / alpha
            L = w + u * (rev + 1.0)
        return np.where(np.isfinite(T0), np.where(L > 0, rev + 1.0 + _ramp_length(L, V, alpha), 0.0), np.inf)

    T = n_of(np.zeros_like(w))
    T1 = T2 = T
    for _ in range(12):
        T2, T1, T = T1, T, n_of(T)
    # the iterates rise to the least fixed point geometrically, at a rate r near g T / d̂ (close to 1 for a
    # large deviation): extrapolate by r / (1 − r) of the last step (Aitken), then certify with N(T) ≤ T
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        step, before = T - T1, T1 - T2
        ok = (before > 0.0) & (step >= 0.0) & (step < before)
        r = np.where(ok, step / np.where(ok, before, 1.0), 0.0)
        T = np.where(ok, T + step * r / (1.0 - r), T)
    T = 1.02 * T + 1.0
    T = np.where(n_of(T) <= T, np.ceil(T), np.inf)
    if T.ndim == 0:
        return float(T), float(d0), float(g)
    return T, d0, g


def rampdown_spend(omega, speed, d, n, dt: float, cfg: ContinuityConfig):
    """Upper bound of Σ ‖ω_j D_j‖² over the first min(n, T) samples of a ramp-down started now, and T.

    ``ω_j ≤ ω + overshoot`` and ``‖D_j‖ ≤ d̂_0 + d̂_1 j`` give
    ``Σ_{j=1}^{k} ω̄² (d̂_0 + d̂_1 j)²`` in closed form (k = min(n, T)).
    """
    T, d0, g = rampdown_bound(omega, speed, d, dt, cfg)
    w = np.asarray(omega, dtype=float)
    u = np.maximum(np.asarray(speed, dtype=float), 0.0)
    dh = np.maximum(d0 + g * np.where(np.isfinite(T), T, 0.0), _D_FLOOR)
    alpha = 0.5 * cfg.a_max * dt * dt / dh
    wbar = w + u * (u / alpha + 1.0)
    k = np.minimum(np.asarray(n, dtype=float), T)
    with np.errstate(invalid="ignore"):
        s = k * d0 * d0 + d0 * g * k * (k + 1.0) + g * g * k * (k + 1.0) * (2.0 * k + 1.0) / 6.0
    s = np.where(np.isfinite(T), wbar * wbar * s, np.where(w > 0, np.inf, 0.0))
    if np.ndim(s) == 0:
        return float(s), float(T)
    return s, T


def rampdown_plan(omega, speed, d, n, dt: float, cfg: ContinuityConfig):
    """The planned ramp-down, for arrays of starts: ``(length, in_window, total, d_hat)``.

    From ``(omega, speed)`` at deviation ``d``, ω is stepped to 0 by :func:`step_authority`'s rule at the
    constant worst-case deviation ``d̂ = d + b + g T`` (T from :func:`rampdown_bound`).  The caps at d̂ are
    the tightest of any deviation ≤ d̂, so the ramp keeps the contract whatever the trainee does within the
    screened bounds, and its spend is at most

    .. math:: \\sum_{j=1}^{L} \\omega_j^2 (d + b + g\\,j\\,dt)^2

    with ω_j the planned values, not their starting value: a third or so of :func:`rampdown_spend`'s bound
    for a straight descent.  ``in_window`` sums the first ``min(n, L)`` samples, ``total`` all ``L``; a
    ramp longer than ``DT_RT_PLAN_MAX`` (512) samples gets :func:`rampdown_spend`'s bound (constant time).  The
    block form of ``dt_rt_rampdown_plan`` (C), equal to it bit for bit (the same operations in the same
    order, lane by lane).
    """
    w = np.array(omega, dtype=float, ndmin=1)
    s = np.array(speed, dtype=float, ndmin=1) * np.ones_like(w)
    dd = np.array(d, dtype=float, ndmin=1) * np.ones_like(w)
    nn = np.array(n, dtype=float, ndmin=1) * np.ones_like(w)
    T, d0, g = rampdown_bound(w, s, dd, dt, cfg)
    T, d0 = np.broadcast_to(T, w.shape), np.broadcast_to(d0, w.shape)
    finite = np.isfinite(T)
    dh = np.where(finite, d0 + g * np.where(finite, T, 0.0), np.inf)
    dcap = np.maximum(np.where(finite, dh, 1.0), _D_FLOOR)
    v_cap = np.minimum(cfg.authority_speed * dt / dcap, cfg.a_max * dt / (2.0 * cfg.step_max))
    alpha = 0.5 * cfg.a_max * dt * dt / dcap
    inw = np.zeros_like(w)
    tot = np.zeros_like(w)
    length = np.zeros_like(w)
    long_ = finite & (np.where(finite, T, 0.0) > PLAN_MAX)  # bounded in closed form instead
    live = finite & ~long_ & ~((w == 0.0) & (s == 0.0))
    limit = np.where(finite, T, 0.0)
    j = 0
    while live.any():
        j += 1
        live &= j <= limit
        if not live.any():
            break
        # step_authority towards 0 (never rising, so no rate limit), lane by lane
        rem = -w
        at = rem == 0.0
        st = -s
        dist = np.abs(rem)
        with np.errstate(divide="ignore", invalid="ignore"):
            brake = 4.0 * dist / (1.0 + np.sqrt(1.0 + 16.0 * dist / alpha))
        s_new = np.maximum(np.minimum(st + alpha, brake), st - alpha)
        s_new = np.minimum(s_new, v_cap)
        arrive = (s_new >= dist) & (dist >= st - alpha)
        new = np.where(arrive, 0.0, np.maximum(w - s_new, 0.0))
        delta = np.where(arrive, rem, new - w)
        new = np.where(at, w, new)
        delta = np.where(at, 0.0, delta)
        w = np.where(live, new, w)
        s = np.where(live, delta, s)
        c_j = d0 + g * float(j)
        term = w * w * c_j * c_j
        tot = np.where(live, tot + term, tot)
        inw = np.where(live & (j <= nn), inw + term, inw)
        length = np.where(live, j, length)
        live &= ~((w == 0.0) & (s == 0.0))
    if long_.any():
        inw = np.where(long_, rampdown_spend(w, s, dd, nn, dt, cfg)[0], inw)
        tot = np.where(long_, rampdown_spend(w, s, dd, np.full(w.shape, np.inf), dt, cfg)[0], tot)
        length = np.where(long_, T, length)
    busy = (np.asarray(omega) > 0.0) | (np.asarray(speed) != 0.0)
    length = np.where(finite, length, np.where(busy, np.inf, 0.0))
    pos = np.broadcast_to(np.asarray(omega, dtype=float), w.shape) > 0.0
    inw = np.where(finite, inw, np.where(pos, np.inf, 0.0))
    tot = np.where(finite, tot, np.where(pos, np.inf, 0.0))
    return length, inw, tot, dh



class ScreenState:
    """The deviation screen's state (d, h, bridged, faulted, started), as the core's ``dt_rt_screen``."""

    def __init__(self, config: ContinuityConfig, dt: float) -> None:
        self.config, self.dt = config, float(dt)
        self.d = np.zeros(3)
        self.h = 0.0
        self.bridged = 0
        self.faulted = False
        self.started = False

    def clean_block(self, D: np.ndarray, usable: np.ndarray, rest_first: bool, rest_all: bool) -> bool:
        """Accept a whole block at once when every sample passes (the common case); False: screen one by one.

        ``rest_first``: the authority is 0 and at rest before the first sample; ``rest_all``: it stays so
        for the whole block (its target is 0).  Equal to :meth:`one` on every row when it returns True.
        """
        if not usable.all() or self.faulted or self.bridged:
            return False
        cfg = self.config
        n = D.shape[0]
        norms = np.sqrt(np.einsum("ij,ij->i", D, D))
        if rest_all:
            pass  # every usable sample is accepted while the authority rests at 0
        else:
            free = rest_first or not self.started  # the first sample is accepted as it is
            prev = np.vstack([D[:1] if free else self.d[None], D[:-1]])
            step = D - prev
            if np.einsum("ij,ij->i", step, step).max() > (cfg.step_max * self.dt) ** 2:
                return False
        g = cfg.d_rate_max * self.dt
        free = rest_all or rest_first or not self.started
        if rest_all:
            h_last = float(norms[-1])  # at rest the envelope restarts at every sample
        else:
            # h_t = min(h_{t−1} + g, ‖D_t‖): h_t − g t is a running minimum
            k = np.arange(n)
            if free:  # h_0 = ‖D_0‖
                run = np.minimum.accumulate(norms - g * k)
                h_prev = np.concatenate([[np.inf], run[:-1] + g * k[:-1]])
            else:  # h_{-1} = self.h
                run = np.minimum.accumulate(np.minimum(self.h, norms - g * (k + 1)))
                h_prev = np.concatenate([[self.h], run[:-1] + g * k[1:]])
            if np.any(norms > h_prev + g + cfg.d_band):
                return False
            h_last = float(run[-1] + g * (n - 1 if free else n))
        self.d[:] = D[-1]
        self.h = h_last
        self.started = True
        return True


    def restart_envelope(self, norms: np.ndarray) -> None:
        """The envelope after the authority rested before the first of ``norms`` (its samples all accepted)."""
        g = self.config.d_rate_max * self.dt
        k = np.arange(norms.shape[0])
        self.h = float(np.min(norms - g * k) + g * (norms.shape[0] - 1))




def screen_clean(D: np.ndarray, dt: float, cfg: ContinuityConfig) -> bool:
    """Whether the screen accepts every sample of the deviation path D (n, 3) from a fresh state, the authority
    away from rest (what a drawn trainee must pass): ``dt_rt_screen_clean``'s reference."""
    return ScreenState(cfg, dt).clean_block(np.asarray(D, float), np.ones(len(D), bool), False, False)


# -- the authority's step and the budget guard, one sample at a time ------------------------------------------


def _caps(d: float, dt: float, c: ContinuityConfig) -> tuple[float, float]:
    dd = d if d > _D_FLOOR else _D_FLOOR
    v_cap = min((c.v_max - c.step_max) * dt / dd, c.a_max * dt / (2.0 * c.step_max))
    return v_cap, 0.5 * c.a_max * dt * dt / dd


def step_authority(omega: float, speed: float, target: float, d: float, dt: float, c: ContinuityConfig,
                   rate_limit: float) -> tuple[float, float]:
    """``dt_rt_step_authority``: one sample of ω towards ``target`` within the contract; ``(ω, Δω)``."""
    rem = target - omega
    if rem == 0.0:
        return omega, 0.0
    v_cap, alpha = _caps(d, dt, c)
    up = rem > 0.0
    if up:
        v_cap = min(v_cap, rate_limit * dt)
    s = speed if up else -speed
    dist = abs(rem)
    brake = 4.0 * dist / (1.0 + math.sqrt(1.0 + 16.0 * dist / alpha))
    s_new = max(min(s + alpha, brake), s - alpha)
    s_new = min(s_new, v_cap)
    if s_new >= dist and dist >= s - alpha:
        return target, rem
    nw = omega + s_new if up else omega - s_new
    nw = max(nw, 0.0)
    return nw, nw - omega


class GuardReference:
    """The budget guard's per-sample rule (``dt_rt_guard_one``), written from its definition in
    :mod:`safety.guard`: keep the proposal when the window's spend, this sample's and the reserve of the planned
    ramp-down still fit the budget M ε², else run that ramp-down."""

    def __init__(self, rmse_limit: float = 0.0, reserve_peak: bool = True, reserve_margin: float = 0.5,
                 memory: int = 5, budget_margin: float = 0.0) -> None:
        self.rmse_limit, self.reserve_peak, self.reserve_margin = rmse_limit, reserve_peak, reserve_margin
        self.memory, self.budget_margin = memory, budget_margin
        self.spent = self.peak = 0.0
        self.peaks: list[float] = []
        self.exhausted = self.ramp_active = False
        self.ramp_w = self.ramp_s = self.ramp_d = 0.0
        self.d_prev, self.has_d_prev = 0.0, False
        self.cuts = self.infeasible = 0

    def new_window(self) -> None:
        self.spent = 0.0
        self.exhausted = False
        if self.memory > 0:
            self.peaks = (self.peaks + [self.peak])[-self.memory:]
        else:
            self.peaks = []
        self.peak = 0.0

    def _reserve(self, w, speed, d, rest, dt, c, plan: bool) -> tuple[float, float]:
        if plan:
            length, ramp, ramp_all, _ = (float(v[0]) for v in rampdown_plan(w, speed, d, rest, dt, c))
            T = length
        else:
            ramp, T = rampdown_spend(w, speed, d, rest, dt, c)
            ramp_all, _ = rampdown_spend(w, speed, d, math.inf, dt, c)
        e2 = max([self.peak, *self.peaks]) * (1.0 + self.reserve_margin) if self.reserve_peak else 0.0
        return _reserve_with(e2, w, rest, T, ramp, ramp_all)

    def one(self, omega, xe, xt, xref, k0: int, M: int, eps: float, dt: float, c: ContinuityConfig,
            omega_prev: float, speed_prev: float, window_opened: bool = False) -> float:
        e_ = self.rmse_limit if self.rmse_limit > 0.0 else eps
        if k0 == 0 and not window_opened:
            self.new_window()
        budget = M * e_ * e_ * (1.0 - self.budget_margin) * (1 - 1e-12)
        D = [xt[k] - xe[k] for k in range(3)]
        E = [xe[k] - xref[k] for k in range(3)]
        dd = D[0] * D[0] + D[1] * D[1] + D[2] * D[2]
        ed = E[0] * D[0] + E[1] * D[1] + E[2] * D[2]
        ee = E[0] * E[0] + E[1] * E[1] + E[2] * E[2]
        d = math.sqrt(dd)
        rest = float(M - (k0 + 1))
        self.peak = max(self.peak, ee)
        v_cap, alpha = _caps(d, dt, c)
        step = omega - omega_prev
        in_contract = (omega >= 0.0 and abs(step) <= v_cap * (1.0 + 1e-12)
                       and abs(step - speed_prev) <= alpha * (1.0 + 1e-12) + 1e-15)
        if not (self.ramp_active or self.exhausted) or (self.ramp_active and in_contract):
            total = self.spent + (ee + 2.0 * omega * ed + omega * omega * dd)
            reserve, full = self._reserve(omega, omega - omega_prev, d, rest, dt, c, plan=False)
            if total + reserve > budget or full > budget:
                reserve, full = self._reserve(omega, omega - omega_prev, d, rest, dt, c, plan=True)
            if not (total + reserve > budget or full > budget):
                self.ramp_active = self.exhausted = False
                self.spent = total
                self.d_prev, self.has_d_prev = d, True
                return omega
        if not (self.ramp_active or self.exhausted):
            if budget - self.spent < ee * (1 + rest):
                self.infeasible += 1
            T, d0, g = rampdown_bound(omega_prev, speed_prev, self.d_prev if self.has_d_prev else d, dt, c)
            self.ramp_d = d0 + g * T if math.isfinite(T) else d + c.d_band
            self.ramp_active = self.exhausted = True
            self.ramp_w, self.ramp_s = omega_prev, speed_prev
        out = omega
        if self.ramp_active:
            w, delta = step_authority(self.ramp_w, self.ramp_s, 0.0, self.ramp_d, dt, c, 1.0)
            out, self.ramp_w, self.ramp_s = w, w, delta
            if w == 0.0 and delta == 0.0:
                self.ramp_active = self.exhausted = False
                out = 0.0
        elif self.exhausted:
            out = 0.0
        self.cuts += out < omega
        self.spent += ee + 2.0 * out * ed + out * out * dd
        self.d_prev, self.has_d_prev = d, True
        return out


# -- the predictive filter's re-projection inside the window ------------------------------------------------


def filter_margin(margin: float, tolerance: float, R: float, M: float) -> float:
    """``dt_rt_filter_margin``: the factor on the forecast deviation with R samples left of M."""
    return (1.0 + margin * min(1.0, (M / 10.0) / max(R, 1.0))) / math.sqrt(1.0 + tolerance * R / M)


def _upper_root(a: float, b: float, c: float) -> float:
    disc = b * b - a * c
    if not (disc >= 0.0) or not (a > 0.0):
        return 0.0
    return max((-b + math.sqrt(disc)) / a, 0.0)


def _reserve_with(e2, w, rest, T, ramp, ramp_all):
    if e2 > 0.0:
        e, kk = math.sqrt(e2), min(rest, T)
        reserve = rest * e2 + 2.0 * e * math.sqrt(kk * ramp) + ramp if math.isfinite(ramp) else math.inf
        if math.isfinite(T) and math.isfinite(ramp_all):
            full = T * e2 + 2.0 * e * math.sqrt(T * ramp_all) + ramp_all
        else:
            full = math.inf if w > 0.0 else 0.0
        return reserve, full
    return ramp, ramp_all


def _guard_keeps(w, s, d, left, R, M, eps, budget_margin, e2, lookahead, dt, c):
    """Would the guard still keep ω = w ``lookahead`` samples from now (the filter's test of a candidate)?"""
    if w <= 0.0:
        return True
    budget = M * eps * eps * (1.0 - budget_margin) * (1 - 1e-12)
    K = min(float(lookahead), R - 1.0)
    rest = R - 1.0 - K
    T, _, _ = rampdown_bound(w, 0.0, d, dt, c)
    if not math.isfinite(T):
        return False
    ramp, _ = rampdown_spend(w, 0.0, d, rest, dt, c)
    ramp_all, _ = rampdown_spend(w, 0.0, d, math.inf, dt, c)
    reserve, full = _reserve_with(e2, w, rest, T, ramp, ramp_all)
    if (K + 1.0) * s + reserve <= left and full <= budget:
        return True
    L, ramp, ramp_all, _ = (float(v[0]) for v in rampdown_plan(w, 0.0, d, rest, dt, c))
    reserve, full = _reserve_with(e2, w, rest, L, ramp, ramp_all)
    return (K + 1.0) * s + reserve <= left and full <= budget


def filter_bound(*, spent: float, sample_in_window: int, M: int, eps: float, proposal: float, dd: float, ed: float,
                 ee: float, cap: float, margin: float, tolerance: float, peak_growth: float, lookahead: int,
                 dt: float, c: ContinuityConfig, guard: dict | None) -> float:
    """``dt_rt_filter_bound``: the re-projection's bound on ω for the rest of the window, written from its
    definition (:mod:`safety.filter`) on the numpy ramp-down references.  ``guard``: the guard's settings and
    peaks (``rmse_limit``, ``budget_margin``, ``reserve_peak``, ``reserve_margin``, ``peak``, ``peaks``), or None
    without the guard."""
    e_ = guard["rmse_limit"] if guard and guard["rmse_limit"] > 0.0 else eps
    budget = M * e_ * e_ * (1.0 - (guard["budget_margin"] if guard else 0.0)) * (1 - 1e-12)
    left, R = budget - spent, float(M - sample_in_window)
    m = filter_margin(margin, tolerance, R, float(M))
    q_dd, q_ed, q_ee = m * m * dd, m * ed, ee
    if not (left > 0.0) or R < 1.0:
        return 0.0
    w = min(_upper_root(R * q_dd, R * q_ed, R * q_ee - left), proposal)
    if guard is None:
        return w
    e2 = 0.0
    if guard["reserve_peak"]:
        e2 = max([guard["peak"] * (1.0 + peak_growth), *guard["peaks"]]) * (1.0 + guard["reserve_margin"])

    def keeps(x):
        return _guard_keeps(x, q_ee + 2.0 * x * q_ed + x * x * q_dd, math.sqrt(dd), left, R, M, e_,
                            guard["budget_margin"], e2, lookahead, dt, c)

    if keeps(w):
        return w
    lo, hi, k = 0.0, w, 0
    if cap < w:
        if keeps(cap):
            lo, k = cap, 3
        else:
            hi = cap
    for _ in range(k, 6):
        mid = 0.5 * (lo + hi)
        if keeps(mid):
            lo = mid
        else:
            hi = mid
    return lo
