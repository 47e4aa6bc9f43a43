import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from paths import bounded_path

from safety import RmseBudgetGuard
from shared_control import BlockContext
from shared_control.continuity import ContinuityConfig, command_steps
from shared_control.session import ArrayDevice, SessionConfig, TrainingSession

EPS = 0.002
M = 200


def _session(XE, XT, actions, initial=0.0):
    cfg = SessionConfig(rmse_limit=EPS, window=M * 1e-3, initial_omega=initial)
    it = iter(actions)
    return TrainingSession(cfg, ArrayDevice(XE), ArrayDevice(XT), policy=lambda obs: next(it),
                           safety=[RmseBudgetGuard()])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(2e-4, 0.02), st.booleans(),
       st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4), st.sampled_from([None, 1, 37]))
def test_the_window_bound_holds_for_every_trainee_path_within_the_screened_bounds(seed, d0, runaway, actions, block):
    rng = np.random.default_rng(seed)
    n = 4 * M
    cfg = ContinuityConfig()
    XE = np.cumsum(rng.normal(size=(n, 3)) * 2e-5, axis=0)
    XT = XE + bounded_path(rng, n, cfg, 1e-3, d0, runaway)
    s = _session(XE, XT, actions)
    res = s.run(block=block)
    assert len(res) == 4  # every window was run and checked
    L = s.log()
    rmse = np.sqrt(np.mean(np.sum((L["fused"] - XE) ** 2, axis=1).reshape(-1, M), axis=1))
    assert np.all(rmse <= EPS * (1 + 1e-9))  # Δ ≤ ε by construction
    assert all(not r.violation for r in res)
    steps = command_steps(L["fused"], XE, 1e-3, cfg)
    assert steps["breaches"] == 0  # and never a jump
    assert not any("bridged" in e for _, e in s.events)  # the path was within the bounds


@pytest.mark.parametrize("runaway", [False, True])
def test_block_equals_per_sample_through_guard_ramp_downs(runaway):
    rng = np.random.default_rng(2)
    n = 5 * M
    XE = np.cumsum(rng.normal(size=(n, 3)) * 2e-5, axis=0)
    XT = XE + bounded_path(rng, n, ContinuityConfig(), 1e-3, 3 * EPS, runaway)
    logs = []
    for block in (None, 1, 23):
        s = _session(XE, XT, [1.0, 0.8, 1.0, 0.3, 1.0])
        s.run(block=block)
        logs.append((s.log()["omega"], s.safety[0].cuts))
    assert logs[0][1] > 0  # the guard did ramp down
    for w, _ in logs[1:]:
        np.testing.assert_allclose(w, logs[0][0], atol=1e-12, rtol=0)


def test_guard_leaves_authority_alone_when_the_budget_is_not_binding():
    rng = np.random.default_rng(1)
    XE = np.cumsum(rng.normal(size=(M, 3)) * 2e-5, axis=0)
    XT = XE + 0.1 * EPS
    g = RmseBudgetGuard()
    omega = np.full(M, 0.9)
    ctx = BlockContext(t=np.arange(M) * 1e-3, expert=XE, trainee=XT, reference=XE, sample_in_window=0,
                       window_samples=M, rmse_limit=EPS, omega_prev=0.9)
    assert np.array_equal(g.guard(omega, ctx), omega) and g.cuts == 0


def test_desired_reference_reports_windows_infeasible_for_any_omega():
    rng = np.random.default_rng(3)
    XE = np.cumsum(rng.normal(size=(M, 3)) * 2e-5, axis=0)
    ref = XE + 2 * EPS  # the expert alone is twice the limit away
    g = RmseBudgetGuard()
    ctx = BlockContext(t=np.arange(M) * 1e-3, expert=XE, trainee=XE + 0.0005, reference=ref, sample_in_window=0,
                       window_samples=M, rmse_limit=EPS, omega_prev=1.0)
    w = g.guard(np.ones(M), ctx)
    assert g.infeasible_samples > 0 and np.all(w >= 0.0)
    assert w.min() < 1.0 and w[-1] == 0.0  # it did cut, and ω is at 0 by the window's end (the expert alone overspends)


def test_a_ramp_down_ends_as_soon_as_the_budget_allows_the_proposal_again():
    # III-1 at its ω* = 0.60: the guard acts near the end of most windows; a ramp-down to 0 there would leave
    # the next window to climb back at the rate limit (1/s: 0.6 s).  The guard hands ω back once the proposal
    # passes its check again, so ω never falls far and no window breaks ε.
    from shared_control.devices import ConstantPolicy
    from shared_control.scenarios import build_session, get_scenario

    sc = get_scenario("III-1")
    g = RmseBudgetGuard()
    s = build_session(sc, policy=ConstantPolicy(0.6), safety=[g], initial_omega=0.6)
    res = s.run(windows=10)
    w = s.log()["omega"]
    assert len(res) == 10 and g.cuts > 100  # the guard did act, in many samples
    assert not any(r.violation for r in res)
    assert w.min() > 0.45 and w.mean() > 0.58  # a ramp to 0 gave min 0 and mean 0.50


@pytest.mark.parametrize("desired", [False, True])
def test_the_cores_guard_equals_its_numpy_reference_sample_for_sample(desired):
    """dt_rt_guard_rows (C, what every session and station runs) against GuardReference, written from the rule's
    definition on the numpy ramp-down references: the same ω bit for bit, through ramp-downs and window ends."""
    from reference_core import GuardReference

    rng = np.random.default_rng(11 + desired)
    cfg = ContinuityConfig()
    n, dt = 6 * M, 1e-3
    XE = np.cumsum(rng.normal(size=(n, 3)) * 2e-5, axis=0)
    XT = XE + bounded_path(rng, n, cfg, dt, 3 * EPS, False)
    XR = XE - 0.4 * EPS * np.stack([np.sin(np.arange(n) * 3e-3)] * 3, 1) / np.sqrt(3) if desired else XE
    proposals = np.repeat(rng.uniform(0.3, 1.0, n // 50), 50)  # a staircase of proposals
    c_guard, ref = RmseBudgetGuard(), GuardReference()
    out = np.empty(n)
    w_prev = s_prev = 0.0
    for k0 in range(0, n, M):  # one window per call, as the session's rows are
        sl = slice(k0, k0 + M)
        ctx = BlockContext(t=None, expert=XE[sl], trainee=XT[sl], reference=XR[sl], sample_in_window=0,
                           window_samples=M, rmse_limit=EPS, dt=dt, continuity=cfg, omega_prev=w_prev,
                           speed_prev=s_prev)
        out[sl] = c_guard.guard(proposals[sl], ctx)
        w_prev, s_prev = out[k0 + M - 1], out[k0 + M - 1] - out[k0 + M - 2]
    want = np.empty(n)
    for k in range(n):
        wp = want[k - 1] if k else 0.0
        sp = (want[k - 1] - (want[k - 2] if k > 1 else 0.0)) if k else 0.0
        want[k] = ref.one(proposals[k], XE[k], XT[k], XR[k], k % M, M, EPS, dt, cfg, wp, sp)
    assert np.array_equal(out, want)
    assert c_guard.cuts == ref.cuts > 50 and c_guard.spent == ref.spent  # ramp-downs were compared
