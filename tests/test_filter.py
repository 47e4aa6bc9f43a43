import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety import FilterConfig, SafetyFilter, deviation_coefficients, feasible_interval

EPS = 0.002
M = 200


def _forecast(rng, scale=0.003, windows=1, offset=0.0):
    XE = rng.normal(size=(windows * M, 3)) * 0.01
    D = rng.normal(size=(windows * M, 3)) * scale
    ref = XE - offset * rng.normal(size=(windows * M, 3)) * EPS
    return XE, XE + D, ref


@settings(max_examples=60, deadline=None)
@given(st.floats(0, 1), st.floats(0, 1), st.floats(0.0005, 0.01), st.integers(0, 10_000))
def test_scalar_case_equals_clipping_to_the_closed_form_interval(proposed, previous, scale, seed):
    rng = np.random.default_rng(seed)
    XE, XT, _ = _forecast(rng, scale)
    f = SafetyFilter(EPS, max_authority=0.9, rate_limit=0.5)
    res = f.filter(proposed, previous, XE, XT)
    c = float(np.mean(np.sum((1.05 * (XT - XE)) ** 2, axis=1)))  # margin 0.05
    hi = min(0.9, EPS / math.sqrt(c), previous + 0.5)
    lo = max(0.0, previous - 0.5)
    if lo <= hi:
        assert res.feasible
        assert res.omega == pytest.approx(min(max(proposed, lo), hi), abs=1e-9)
        assert res.predicted_rmse <= EPS * (1 + 1e-9)
    else:
        assert not res.feasible and res.omega == 0.0


def test_a_safe_proposal_passes_unchanged_bit_for_bit():
    rng = np.random.default_rng(0)
    XE, XT, _ = _forecast(rng, 0.0005)
    f = SafetyFilter(EPS)
    for p in (0.0, 0.123456789, 0.3):
        res = f.filter(p, 0.2, XE, XT)
        assert res.omega == p and not res.intervened and res.feasible


def _random_problem(seed, windows):
    rng = np.random.default_rng(seed)
    XE, XT, ref = _forecast(rng, rng.uniform(0.001, 0.006), windows, offset=0.3)
    return XE, XT, ref, float(rng.uniform(0.6, 1.0)), float(rng.uniform(0.2, 1.0))


@pytest.mark.parametrize("windows", [1, 5, 25])
def test_osqp_agrees_with_other_qpsolvers_backends(windows):
    import qpsolvers

    others = [s for s in ("clarabel", "daqp") if s in qpsolvers.available_solvers]
    assert others, "a second qpsolvers backend is needed for the cross-check"
    for seed in range(8):
        XE, XT, ref, p, prev = _random_problem(seed, windows)
        base = SafetyFilter(EPS, rate_limit=0.3, horizon=windows, closed_form=False).filter(p, prev, XE, XT, ref)
        exact = SafetyFilter(EPS, rate_limit=0.3, horizon=windows).filter(p, prev, XE, XT, ref)
        assert exact.omega == pytest.approx(base.omega, abs=1e-6)  # N = 1: the clip is the QP's solution
        for name in others:
            res = SafetyFilter(EPS, rate_limit=0.3, horizon=windows, solver=name,
                               closed_form=False).filter(p, prev, XE, XT, ref)
            assert res.feasible == base.feasible
            assert res.omega == pytest.approx(base.omega, abs=1e-6), name


def _casadi_reference(coefs, eps, zeta, step, previous, proposed):
    """The exact problem: quadratic RMSE constraints over the horizon, solved by IPOPT (shipped with casadi)."""
    import casadi as ca

    N = coefs.shape[0]
    w = ca.SX.sym("w", N)
    # scaled by ε² so that IPOPT's absolute tolerances are relative ones
    g = [(coefs[j, 0] + 2 * coefs[j, 1] * w[j] + coefs[j, 2] * w[j] ** 2) / eps**2 for j in range(N)]
    g += [w[0] - previous] + [w[j] - w[j - 1] for j in range(1, N)]
    nlp = {"x": w, "f": 0.5 * (w[0] - proposed) ** 2 + 1e-9 * ca.sumsqr(w), "g": ca.vertcat(*g)}
    solver = ca.nlpsol("s", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-12,
                                           "ipopt.sb": "yes"})
    lbg = [-np.inf] * N + [-step] * N
    ubg = [1.0] * N + [step] * N
    sol = solver(x0=np.full(N, 0.5 * zeta), lbx=0, ubx=zeta, lbg=lbg, ubg=ubg)
    return float(sol["x"][0]), solver.stats()["success"]


@pytest.mark.parametrize("windows", [1, 4])
def test_osqp_solution_is_feasible_for_and_matches_the_exact_casadi_problem(windows):
    compared = infeasible = 0
    for seed in range(60):
        if compared == 6:
            break
        XE, XT, ref, p, prev = _random_problem(seed + 100, windows)
        cfg = FilterConfig(rmse_limit=EPS, rate_limit=0.3, horizon=windows)
        res = SafetyFilter(config=cfg).filter(p, prev, XE, XT, ref)
        coefs = deviation_coefficients(XE, XT, ref, windows, cfg.margin)
        exact, ok = _casadi_reference(coefs, EPS, cfg.max_authority, 0.3, prev, p)
        if not res.feasible:
            infeasible += 1
            assert not ok or exact == pytest.approx(0.0, abs=1e-6)  # casadi finds no better answer
            continue
        assert ok
        a, b, c = coefs[0]
        assert a + 2 * b * res.omega + c * res.omega**2 <= EPS**2 * (1 + 1e-9)  # feasible for the exact problem
        assert res.omega == pytest.approx(exact, abs=1e-5)
        compared += 1
    assert compared == 6  # six feasible problems compared (the infeasible ones checked on their own)


def test_horizon_lowers_authority_before_a_forecast_rise_arrives():
    rng = np.random.default_rng(3)
    n = 4
    XE = rng.normal(size=(n * M, 3)) * 0.01
    D = rng.normal(size=(n * M, 3))
    D /= np.sqrt(np.mean(np.sum(D**2, axis=1)))
    level = np.repeat([0.5, 0.5, 0.5, 4.0], M)[:, None] * EPS  # the third window ahead is much harder
    XT = XE + D * level
    short = SafetyFilter(EPS, rate_limit=0.2, horizon=1, margin=0.0).filter(0.95, 0.95, XE[:M], XT[:M])
    long = SafetyFilter(EPS, rate_limit=0.2, horizon=n, margin=0.0).filter(0.95, 0.95, XE, XT)
    assert short.omega == 0.95 and not short.intervened
    assert long.feasible and long.omega < 0.95 - 0.1  # it starts descending now
    assert long.omega <= 0.25 + 3 * 0.2 + 1e-9


def test_infeasible_falls_back_to_the_expert_alone():
    rng = np.random.default_rng(4)
    XE = rng.normal(size=(M, 3)) * 0.01
    ref = XE + 0.01  # the expert alone is 1 cm off a 2 mm limit
    res = SafetyFilter(EPS).filter(0.7, 0.7, XE, XE + 0.001, ref)
    assert not res.feasible and res.omega == 0.0 and res.intervened


def test_repeatable_and_bounded_interval_helper():
    XE, XT, ref, p, prev = _random_problem(9, 5)
    f = SafetyFilter(EPS, horizon=5, rate_limit=0.3)
    a = [f.filter(p, prev, XE, XT, ref).omega for _ in range(3)]
    g = SafetyFilter(EPS, horizon=5, rate_limit=0.3)
    b = [g.filter(p, prev, XE, XT, ref).omega for _ in range(3)]
    assert a == b
    lo, hi, boxes = feasible_interval(np.array([[0.0, 0.0, 1.0]]), 0.5, 1.0, 1.0, 0.0)
    assert (lo, hi) == (0.0, 0.5) and boxes == [(0.0, 0.5)]


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match="rmse_limit"):
        SafetyFilter(-1.0)
    with pytest.raises(ValueError, match="horizon"):
        SafetyFilter(EPS, horizon=0)
    with pytest.raises(ValueError, match="multiple of the horizon"):
        SafetyFilter(EPS, horizon=3).filter(0.5, 0.5, np.zeros((10, 3)), np.zeros((10, 3)))


@pytest.mark.parametrize("reference", ["expert", "desired"])
def test_forecast_coefficients_equal_the_reduced_sample_forecast(reference):
    from estimation import KinematicState
    from safety import forecast, forecast_coefficients
    from shared_control import DecisionContext

    rng = np.random.default_rng(3)
    M = 1000

    def state():
        return KinematicState(*(rng.normal(size=3) * s for s in (0.003, 0.02, 0.1, 1.0)))

    last_e = rng.normal(size=(M, 3)) * 0.01
    ctx = DecisionContext(dt=1e-3, window_samples=M, rmse_limit=0.002, max_authority=1.0, rate_limit=1.0,
                          expert_state=state(), trainee_state=state(), reference_state=None, last_expert=last_e,
                          last_trainee=last_e + rng.normal(size=(M, 3)) * 0.002,
                          last_reference=last_e + rng.normal(size=(M, 3)) * 0.001, reference=reference)
    XE, XT, XR = forecast(ctx, 1)
    want = deviation_coefficients(XE, XT, None if reference == "expert" else XR, 1, 0.05)[0]
    assert np.allclose(forecast_coefficients(ctx, 0.05), want, rtol=1e-12, atol=1e-18)


@pytest.mark.parametrize("reference", ["expert", "desired"])
def test_a_decrease_is_bounded_for_the_ramp_that_makes_it(reference):
    """Oracle: run the contract's ramp (step_authority) from ω_0 to the decided ω_1 over the forecast window."""
    from estimation import KinematicState
    from safety import forecast
    from shared_control import DecisionContext
    from shared_control.continuity import ContinuityConfig, step_authority

    cont = ContinuityConfig()
    M, dt = 2000, 1e-3
    compared = needed = 0
    for seed in range(12):
        rng = np.random.default_rng(100 + seed)
        zero = KinematicState(*(np.zeros(3) for _ in range(4)))
        d = rng.uniform(0.005, 0.03)  # a large deviation: slow ramps
        w0 = min(1.0, 1.5 * 0.004 / d)  # 1.5 times what ε allows
        last_e = np.zeros((M, 3))
        last_t = last_e + d * np.array([1.0, 0.0, 0.0])
        last_r = last_e + (rng.normal(size=(M, 3)) * 3e-4 if reference == "desired" else 0.0)
        ctx = DecisionContext(dt=dt, window_samples=M, rmse_limit=0.004, max_authority=1.0, rate_limit=1.0,
                              expert_state=zero, trainee_state=KinematicState(last_t[0], *(np.zeros(3),) * 3),
                              reference_state=None, last_expert=last_e, last_trainee=last_t, last_reference=last_r,
                              reference=reference, continuity=cont)
        f = SafetyFilter(0.004, window=M * dt, margin=0.0, forecast="last_window")  # the forecast the test replays
        omega, info = f.decide(w0, w0, ctx)
        XE, XT, XR = forecast(ctx, 1)
        E, D = XE - XR, XT - XE

        def window_rmse(target, w0=w0, E=E, D=D):
            w, v, dev = w0, 0.0, []
            for k in range(M):
                w, v = step_authority(w, v, target, float(np.linalg.norm(D[k])), dt, cont, 1.0)
                dev.append(E[k] + w * D[k])
            return float(np.sqrt(np.mean(np.sum(np.square(dev), axis=1))))

        assert 0.0 <= omega < w0 and not info["fallback"]
        assert window_rmse(omega) <= 0.004 * (1 + 1e-9)
        plain = f.filter_coefficients(w0, w0, deviation_coefficients(XE, XT, None if reference == "expert" else XR,
                                                                       1, 0.0)).omega
        needed += window_rmse(plain) > 0.004  # the constant-ω answer alone breaks ε once ramped
        compared += 1
    assert compared == 12 and needed >= 6


def test_in_a_session_the_filter_reads_eps_zeta_rate_and_window_from_the_context():
    from shared_control import ArrayDevice, SessionConfig, TrainingSession

    n = 3000
    rng = np.random.default_rng(5)
    xe = np.cumsum(rng.normal(size=(n, 3)) * 2e-5, axis=0)
    xt = xe + 0.003 * np.stack([np.sin(np.arange(n) * 1e-3 * 2.1)] * 3, 1)
    out = []
    for filter_eps in (None, 0.002, 0.001):  # the session's ε, its own equal to it, and its own tighter
        s = TrainingSession(SessionConfig(rmse_limit=0.002), ArrayDevice(xe), ArrayDevice(xt),
                            policy=lambda obs: 1.0, safety=[SafetyFilter(filter_eps)])
        s.run(3)
        out.append([w.omega_target for w in s.windows])
    assert out[0] == out[1] and min(out[0][1:]) < 1.0  # the same targets: the session's ε rules, and it bound them
    assert all(a <= b for a, b in zip(out[2], out[0])) and out[2] != out[0]  # a tighter ε of its own: lower targets
    with pytest.raises(ValueError, match="SafetyFilter.rmse_limit 0.02 m would loosen the session's ε"):
        TrainingSession(SessionConfig(rmse_limit=0.002), ArrayDevice(xe), ArrayDevice(xt), safety=[SafetyFilter(0.02)])
