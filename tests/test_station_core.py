"""The real-time core (station/, C99): its C unit tests, and the binding held equal to the block forms."""

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_core import rampdown_bound, rampdown_plan, rampdown_spend
from sanitizers import reported, sanitizer_flags

from rtcore import ffi, lib
from shared_control.continuity import ContinuityConfig, c_contract

ROOT = Path(__file__).resolve().parent.parent
STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off"]


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_the_c_unit_tests_build_warning_free_and_pass(tmp_path):
    exe = tmp_path / "test_core"
    subprocess.run(["gcc", *STRICT, "-I", str(ROOT / "station/include"), str(ROOT / "station/src/dualtrain_rt.c"),
                    str(ROOT / "station/tests/test_core.c"), "-lm", "-o", str(exe)], check=True, capture_output=True)
    res = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
    assert " 0 failed" in res.stdout and int(res.stdout.split(" checks")[0].split()[-1]) > 1000


def test_rampdown_scalar_c_equals_numpy_block():
    cfg = ContinuityConfig()
    rng = np.random.default_rng(0)
    n = 2000
    w = rng.uniform(0, 1, n)
    w[:100] = 0.0
    speed = rng.uniform(-0.01, 0.01, n)
    d = np.where(rng.random(n) < 0.5, rng.uniform(0, 0.002, n), rng.uniform(0, 0.3, n))
    rest = rng.integers(0, 3000, n).astype(float)
    T_np, _, _ = rampdown_bound(w, speed, d, 1e-3, cfg)
    s_np, _ = rampdown_spend(w, speed, d, rest, 1e-3, cfg)
    T = ffi.new("double *")
    d0, g = ffi.new("double *"), ffi.new("double *")
    compared = infinite = 0
    for k in range(n):
        lib.dt_rt_rampdown_bound(w[k], speed[k], d[k], 1e-3, c_contract(cfg), T, d0, g)
        assert T[0] == T_np[k]
        s = lib.dt_rt_rampdown_spend(w[k], speed[k], d[k], rest[k], 1e-3, c_contract(cfg), T)
        assert s == s_np[k] or (math.isinf(s) and math.isinf(s_np[k]))
        compared += 1
        infinite += math.isinf(T[0])
    assert compared == n and 0 < infinite < n  # both regimes were compared


def test_the_planned_rampdown_c_equals_numpy_and_stays_under_the_closed_form_bound():
    cfg = ContinuityConfig()
    rng = np.random.default_rng(1)
    n = 1500
    w = rng.uniform(0, 1, n)
    w[:50] = 0.0
    speed = rng.uniform(-0.005, 0.005, n)
    d = np.where(rng.random(n) < 0.5, rng.uniform(0, 0.005, n), rng.uniform(0, 0.2, n))
    rest = rng.integers(0, 2000, n).astype(float)
    L, inw, tot, dh = rampdown_plan(w, speed, d, rest, 1e-3, cfg)
    bound, T = rampdown_spend(w, speed, d, np.full(n, np.inf), 1e-3, cfg)
    a, b, c = ffi.new("double *"), ffi.new("double *"), ffi.new("double *")
    same = lambda x, y: x == y or (math.isinf(x) and math.isinf(y))  # noqa: E731
    for k in range(n):
        length = lib.dt_rt_rampdown_plan(w[k], speed[k], d[k], rest[k], 1e-3, c_contract(cfg), a, b, c)
        assert same(length, L[k]) and same(a[0], inw[k]) and same(b[0], tot[k]) and same(c[0], dh[k])
    fin = np.isfinite(T)
    assert fin.sum() > n // 2 and (~fin).sum() > 0  # both regimes
    assert np.all(L[fin] <= T[fin]) and np.all(tot[fin] <= bound[fin] * (1 + 1e-12))  # within the bound
    assert np.all(inw <= tot) and np.median(tot[fin & (w > 0.3)] / bound[fin & (w > 0.3)]) < 0.6  # and tighter


def _python_tick_session(XE, XT, actions, eps, M, initial):
    from safety import InputWatchdog, RmseBudgetGuard
    from shared_control import ArrayDevice, SessionConfig, TrainingSession

    cfg = SessionConfig(rmse_limit=eps, window=M * 1e-3, initial_omega=initial)
    s = TrainingSession(cfg, ArrayDevice(XE), ArrayDevice(XT), safety=[InputWatchdog(), RmseBudgetGuard()])
    s.reset()
    omega, cmd = [], []
    t = np.arange(XE.shape[0]) * 1e-3
    for k in range(XE.shape[0]):
        out = s.tick(t[k], XE[k], t[k], XT[k], action=actions[k // M])
        if out is None:
            break
        omega.append(s.authority.omega)
        cmd.append(out)
    return np.array(omega), np.array(cmd)


def _c_tick(XE, XT, actions, eps, M, initial):
    core = ffi.new("dt_rt_core *")
    lib.dt_rt_core_defaults(core)
    core.window_samples, core.rmse_limit, core.decision_timeout = M, eps, math.inf
    lib.dt_rt_core_reset(core, initial)
    inp, out = ffi.new("dt_rt_in *"), ffi.new("dt_rt_out *")
    omega, cmd = [], []
    for k in range(XE.shape[0]):
        if k % M == 0:
            lib.dt_rt_core_decide(core, actions[k // M])
        inp.t_expert = inp.t_trainee = k * 1e-3
        inp.x_expert, inp.x_trainee = XE[k].tolist(), XT[k].tolist()
        lib.dt_rt_tick(core, inp, out)
        if out.flags & lib.DT_RT_STOPPED:
            break
        omega.append(out.omega)
        cmd.append(list(out.command))
    return np.array(omega), np.array(cmd)


@pytest.mark.parametrize("case", ["clean", "faults"])
def test_the_c_tick_equals_the_sessions_tick(case):
    """dt_rt_tick (the station's whole core) against TrainingSession.tick with the watchdog and the guard."""
    rng = np.random.default_rng(7)
    M, windows, eps = 400, 6, 0.0015
    n = M * windows
    XE = np.cumsum(rng.normal(size=(n, 3)) * 5e-5, axis=0)
    dev = 2e-3 * np.sin(np.arange(n)[:, None] * 2e-3 + np.array([0.0, 1.0, 2.0]))
    XT = XE + dev
    if case == "faults":
        XT[rng.random(n) < 0.05] = np.nan  # 5 % lost samples
        XT[900:930] += 0.03  # a lunge screened by the deviation screen
        XT[1500, 0] = 0.5  # outside the workspace
    actions = rng.uniform(0, 1, windows)
    w_py, c_py = _python_tick_session(XE, XT, actions, eps, M, 0.3)
    w_c, c_c = _c_tick(XE, XT, actions, eps, M, 0.3)
    assert w_py.shape == w_c.shape == (n,)
    np.testing.assert_allclose(w_c, w_py, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c_c, c_py, rtol=0, atol=1e-12)
    assert w_py.max() > 0.2 and (np.diff(w_py) < 0).any()  # the authority moved both ways


finite_or_not = st.one_of(st.floats(-0.2, 0.2), st.sampled_from([math.nan, math.inf, -math.inf]))


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(finite_or_not, finite_or_not, finite_or_not), min_size=50, max_size=400),
       st.floats(0.0, 1.0), st.floats(1e-4, 5e-3), st.booleans())
def test_the_binding_holds_its_invariants_on_any_input(trainee, action, eps, desired):
    core = ffi.new("dt_rt_core *")
    lib.dt_rt_core_defaults(core)
    core.window_samples, core.rmse_limit, core.desired_reference = 50, eps, int(desired)
    core.decision_timeout = math.inf
    lib.dt_rt_core_reset(core, 0.0)
    inp, out = ffi.new("dt_rt_in *"), ffi.new("dt_rt_out *")
    sumsq, windows, k = 0.0, 0, 0
    for k, x in enumerate(trainee):
        if k % 50 == 0:
            lib.dt_rt_core_decide(core, action)
        inp.t_expert = inp.t_trainee = k * 1e-3
        inp.x_expert = [0.01, 0.0, -0.01]
        inp.x_trainee = list(x)
        inp.x_reference = [0.01, 0.0, -0.01]  # the desired trajectory is the expert's own path here
        lib.dt_rt_tick(core, inp, out)
        assert 0.0 <= out.omega <= 1.0
        assert all(math.isfinite(v) for v in out.command)
        assert not (out.flags & lib.DT_RT_STOPPED)  # the expert is always fine
        if not all(math.isfinite(v) and abs(v) <= 0.12 for v in x):  # (a finite one may be screened too: a jump)
            assert out.flags & lib.DT_RT_TRAINEE_FALLBACK
        sumsq += out.error_sq
        if out.flags & lib.DT_RT_WINDOW_END:
            assert math.sqrt(sumsq / 50) <= eps * (1 + 1e-9)  # Eq. (9) within ε, every window
            assert core.last_window_rmse == pytest.approx(math.sqrt(sumsq / 50), rel=1e-12)
            sumsq, windows = 0.0, windows + 1
    assert windows == (k + 1) // 50


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_the_cores_unit_tests_run_clean_under_the_sanitizers(tmp_path):
    # the core's every rule and its block entry points under AddressSanitizer and UBSan (the protocol's and the
    # replay reader's have theirs): no read or write out of bounds, no undefined arithmetic
    flags = sanitizer_flags(tmp_path)
    exe = tmp_path / "test_core_asan"
    subprocess.run(["gcc", *STRICT, *flags, "-I", str(ROOT / "station/include"),
                    str(ROOT / "station/src/dualtrain_rt.c"), str(ROOT / "station/tests/test_core.c"), "-lm", "-o",
                    str(exe)], check=True, capture_output=True)
    res = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and not reported(res.stderr), res.stderr
    assert " 0 failed" in res.stdout and int(res.stdout.split(" checks")[0].split()[-1]) > 1000


def test_the_block_entry_point_counts_its_rows_as_their_flags_say():
    """dt_rt_tick_rows' counters (guard cuts, filter holds, both once, rows to report) against each row's own
    flags and events, block by block, over a session with every layer, faults, a screened lunge and a stop."""
    from safety import default_layers
    from shared_control import ArrayDevice, SessionConfig, TrainingSession
    from shared_control.core import FILTER, GUARD, unusual

    rng = np.random.default_rng(3)
    M, windows, eps = 400, 8, 0.0015
    n = M * windows
    XE = np.cumsum(rng.normal(size=(n, 3)) * 5e-5, axis=0)
    XT = XE + 2.5e-3 * np.sin(np.arange(n)[:, None] * 3e-3 + np.array([0.0, 1.0, 2.0]))
    XT[rng.random(n) < 0.03] = np.nan  # lost trainee samples: bridged
    XT[900:930] += 0.03  # a lunge the deviation screen bridges
    XT[1500, 0] = 0.5  # outside the workspace: a watchdog event
    XE[n - 150] = np.nan  # an unusable expert sample stops the session
    s = TrainingSession(SessionConfig(rmse_limit=eps, window=M * 1e-3, initial_omega=0.9), ArrayDevice(XE),
                        ArrayDevice(XT), safety=default_layers())
    seen = {"blocks": 0, "guard": 0, "filter": 0, "unusual": 0}
    rows = s.core.rows

    def checked(*args):
        out = rows(*args)
        f, c = out["flags"], s.core.c
        assert c.rows_guard == int(np.count_nonzero(f & GUARD))
        assert c.rows_filter == int(np.count_nonzero(f & FILTER))
        assert c.rows_cut == int(np.count_nonzero(f & (GUARD | FILTER)))
        assert c.rows_unusual == int(np.count_nonzero(unusual(out)))
        seen["blocks"] += 1
        seen["guard"] += c.rows_guard
        seen["filter"] += c.rows_filter
        seen["unusual"] += c.rows_unusual
        return out

    s.core.rows = checked
    s.reset()
    for _ in range(4 * windows):
        s.run_window(action=float(rng.uniform(0.5, 1.0)), block=int(rng.integers(50, 400)))
        if s.stopped:
            break
    assert s.stopped and seen["blocks"] > 20  # the stop's block compared too
    assert seen["guard"] > 0 and seen["filter"] > 0 and seen["unusual"] > 0  # every counter was exercised
    assert sum(w.guard_samples for w in s.windows) == seen["guard"]
