"""The predictive filter's re-projection inside the window (dt_rt_filter, C): against its numpy reference, and in
sessions whose trainee's level jumps at any sample of a window: no window over ε, increases only where the guard's
invariant holds at the raised ω, never above the proposal or ζ."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_core import filter_bound, filter_margin, rampdown_plan

from rtcore import ffi, lib
from safety import FilterConfig, default_layers
from shared_control import ArrayDevice, SessionConfig, TrainingSession
from shared_control.continuity import ContinuityConfig, command_steps


def test_the_cores_bound_equals_its_numpy_reference():
    rng = np.random.default_rng(4)
    cfg = ContinuityConfig()
    core = ffi.new("dt_rt_core *")
    compared = guarded = capped = 0
    for n in range(400):
        lib.dt_rt_core_defaults(core)
        M = int(rng.choice([250, 1000]))
        eps = float(rng.choice([0.0015, 0.002, 0.005]))
        desired = n % 3 == 0
        core.window_samples, core.rmse_limit, core.use_filter, core.use_guard = M, eps, 1, int(n % 4 != 0)
        core.sample_in_window = int(rng.integers(0, M))
        core.window_sumsq = float(rng.uniform(0.0, 1.1) * M * eps * eps * (core.sample_in_window / M) ** 0.5)
        core.proposal = float(rng.uniform(0.2, 1.0))
        f = core.filter
        f.dd = float((rng.uniform(0.2, 3.0) * eps) ** 2)
        f.ed = float(rng.normal(0.0, 0.2) * eps * eps) if desired else 0.0
        f.ee = float((rng.uniform(0.0, 0.6) * eps) ** 2) if desired else 0.0
        f.cap = float(rng.uniform(0.0, 1.0)) if n % 2 else math.inf
        g = core.guard
        g.peak = float((rng.uniform(0.0, 0.7) * eps) ** 2) if desired else 0.0
        g.n_peaks = 2
        g.peaks[0], g.peaks[1] = (float((rng.uniform(0.0, 0.6) * eps) ** 2) if desired else 0.0 for _ in range(2))
        got = lib.dt_rt_filter_bound(core)
        guard = None if not core.use_guard else {
            "rmse_limit": 0.0, "budget_margin": 0.0, "reserve_peak": True, "reserve_margin": g.reserve_margin,
            "peak": g.peak, "peaks": [g.peaks[0], g.peaks[1]]}
        want = filter_bound(spent=core.window_sumsq, sample_in_window=core.sample_in_window, M=M, eps=eps,
                            proposal=core.proposal, dd=f.dd, ed=f.ed, ee=f.ee, cap=f.cap, margin=f.margin,
                            tolerance=f.tolerance, peak_growth=f.peak_growth, lookahead=f.lookahead, dt=core.dt, c=cfg,
                            guard=guard)
        assert got == want, n
        compared += 1
        guarded += bool(guard) and 0.0 < got < core.proposal
        capped += got == 0.0
    assert compared == 400 and guarded > 50 and capped > 5  # the guard's cap and the empty budget were compared
    f = ffi.new("dt_rt_filter *")
    f.margin, f.tolerance = 0.2, 0.6
    for R, M in ((1000, 1000), (500, 1000), (50, 1000), (1, 250)):
        assert lib.dt_rt_filter_margin(f, R, M) == filter_margin(0.2, 0.6, R, M)


def _jumping(rng, n, M, k_jump, factor, cfg, dt=1e-3):
    """A trainee whose deviation level changes by ``factor`` from sample k_jump on, as fast as the screened bounds
    allow (within them: never bridged); the direction turns slowly."""
    t = np.arange(n) * dt
    u = np.stack([np.cos(0.9 * t + 0.3), np.sin(0.9 * t + 0.3), 0.3 * np.sin(0.5 * t)], 1)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    level = np.empty(n)
    level[0] = 0.0012
    goal = 0.0012 * factor
    for k in range(1, n):  # at most 0.9 of the sustained growth, and of the step, the screen accepts
        step = 0.9 * min(cfg.d_rate_max, cfg.step_max) * dt
        target = goal if k >= k_jump else level[0]
        level[k] = level[k - 1] + np.clip(target - level[k - 1], -step, step)
    return u * level[:, None]


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(0, 399), st.sampled_from([0.3, 2.0, 3.5]), st.booleans())
def test_with_the_level_jumping_at_any_sample_no_window_exceeds_eps_and_rises_keep_the_invariant(seed, k, factor,
                                                                                                 desired):
    rng = np.random.default_rng(seed)
    cfg, M, eps, windows = ContinuityConfig(), 400, 0.002, 3
    n = M * windows
    XE = np.stack([0.03 * np.sin(np.arange(n) * 1e-3), 0.02 * np.cos(np.arange(n) * 1e-3), np.zeros(n)], 1)
    XT = XE + _jumping(rng, n, M, M + k, factor, cfg)  # the jump in window 1, at sample k of it
    XD = XE + 0.0004 * np.stack([np.sin(np.arange(n) * 2e-3), np.zeros(n), np.zeros(n)], 1) if desired else None
    sc = SessionConfig(rmse_limit=eps, window=M * 1e-3, reference="desired" if desired else "expert")
    s = TrainingSession(sc, ArrayDevice(XE), ArrayDevice(XT), desired=None if XD is None else ArrayDevice(XD),
                        policy=lambda obs: 1.0, safety=default_layers())
    res = s.run()
    L = s.log()
    assert len(res) == windows and not any("bridged" in e for _, e in s.events)  # within the screened bounds
    ref = XE if XD is None else XD
    err2 = np.sum((L["fused"] - ref) ** 2, axis=1)
    assert np.all(err2.reshape(windows, M).sum(axis=1) <= M * eps * eps * (1 + 1e-9))  # Δ ≤ ε in every window
    assert command_steps(L["fused"], ref, 1e-3, cfg)["breaches"] == 0
    w = L["omega"]
    props = np.repeat([r.proposed for r in res], M)
    assert np.all(w <= props + 1e-15) and np.all(w <= sc.max_authority)
    # where ω rose, the guard's invariant holds at the raised ω: the window's spend so far and the reserve of the
    # ramp-down planned from there fit the budget (the numpy reference of the plan, not the core's)
    D = XT - XE
    rises = 0
    for j in np.flatnonzero(np.diff(w) > 0.0)[::13] + 1:
        i0, i = (j // M) * M, j % M
        spent = float(err2[i0: j + 1].sum())
        length, reserve, _, _ = rampdown_plan(w[j], w[j] - w[j - 1], float(np.linalg.norm(D[j])), M - (i + 1), 1e-3,
                                              cfg)
        peak_term = 0.0
        if desired:  # the guard's peak reserve for the expert's own error (its rule, RmseBudgetGuard)
            e2 = float(np.max(np.sum((XE[max(0, i0 - 5 * M): j + 1] - ref[max(0, i0 - 5 * M): j + 1]) ** 2,
                                     axis=1))) * 1.5
            rest = M - (i + 1)
            peak_term = rest * e2 + 2 * math.sqrt(e2) * math.sqrt(min(rest, float(length[0])) * float(reserve[0]))
        assert spent + float(reserve[0]) + peak_term <= M * eps * eps * (1 + 1e-9), j
        rises += 1
    assert rises > 10


def test_a_correct_proposal_passes_and_a_too_high_one_is_held_down_by_the_filter_not_cut_by_the_guard():
    # proposed each window's own bound b_k, the filter holds ω below it on few samples and the windows spend nearly
    # their budget; proposed the maximum, the filter holds ω down where the guard alone would cut it
    from safety.engagement import window_bounds

    n, M, eps = 6000, 1000, 0.002
    t = np.arange(n) * 1e-3
    XE = np.stack([0.03 * np.sin(t), 0.02 * np.cos(t), 0 * t], 1)
    XT = XE + 0.003 * np.stack([np.sin(7.3 * t), np.cos(5.1 * t), 0 * t], 1)
    bounds = window_bounds(XE, XT, None, eps, 1.0, M)
    out = {}
    for name, policy in (("clairvoyant", None), ("maximum", lambda obs: 1.0)):
        for filtered in (True, False):
            it = iter(bounds)
            s = TrainingSession(SessionConfig(rmse_limit=eps, initial_omega=float(bounds[0])), ArrayDevice(XE),
                                ArrayDevice(XT), policy=policy or (lambda obs, it=it: float(next(it))),
                                safety=default_layers(filter=filtered))
            res = s.run()
            out[name, filtered] = (sum(r.omega_mean for r in res) / bounds.sum(), sum(r.filter_samples for r in res),
                                   sum(r.guard_samples for r in res), max(r.delta for r in res) / eps)
    eta, held, cuts, worst = out["clairvoyant", True]
    assert eta > 0.95 and held < 0.35 * n and worst <= 1.0 + 1e-9  # a correct proposal passes
    eta, held, cuts, worst = out["maximum", True]
    eta_g, _, cuts_g, _ = out["maximum", False]
    assert held > 0.8 * n and cuts <= 0.25 * cuts_g and cuts_g > 500 and worst <= 1.0 + 1e-9
    assert eta > eta_g + 0.05  # the filter's hold wastes less than the guard's cuts


def test_the_station_defaults_are_the_filter_config_defaults():
    """The station's re-projection flags default to the core's table (``dt_rt_core_defaults``), which is
    ``FilterConfig``'s defaults."""
    cfg, compared = FilterConfig(), 0
    core = ffi.new("dt_rt_core *")
    lib.dt_rt_core_defaults(core)
    for name in ("period", "memory", "margin", "tolerance", "hysteresis", "peak_growth", "lookahead"):
        assert getattr(cfg, "reproject_" + name) == getattr(core.filter, name), name
        compared += 1
    assert compared == 7
