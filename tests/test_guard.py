import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from safety import RmseBudgetGuard
from shared_control import BlockContext

EPS = 0.002
M = 100


def _run(guard, XE, XT, ref, omega, splits):
    out = []
    k = 0
    for n in splits:
        sl = slice(k, k + n)
        ctx = BlockContext(t=np.arange(n) * 1e-3, expert=XE[sl], trainee=XT[sl], reference=ref[sl],
                           sample_in_window=k % M, window_samples=M, rmse_limit=EPS)
        out.append(guard.guard(omega[sl], ctx))
        k += n
    return np.concatenate(out)


def _splits(draw_sizes, total):
    out, k = [], 0
    for s in draw_sizes:
        s = min(s, M - (k % M), total - k)  # blocks never cross a window boundary
        if s <= 0:
            break
        out.append(s)
        k += s
    while k < total:
        s = min(M - (k % M), total - k)
        out.append(s)
        k += s
    return out


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.1, 20.0), st.lists(st.integers(1, 60), max_size=30),
       st.sampled_from(["uniform", "spikes", "max"]))
def test_expert_reference_window_rmse_never_exceeds_the_limit(seed, level, sizes, kind):
    rng = np.random.default_rng(seed)
    n = 3 * M
    XE = np.cumsum(rng.normal(size=(n, 3)) * 1e-4, axis=0)
    XT = XE + rng.normal(size=(n, 3)) * level * EPS * rng.uniform(0, 1, (n, 1)) ** 2
    omega = {"uniform": rng.uniform(0, 1, n), "spikes": (rng.uniform(0, 1, n) > 0.7).astype(float),
             "max": np.ones(n)}[kind]
    w = _run(RmseBudgetGuard(), XE, XT, XE, omega, _splits(sizes, n))
    assert np.all(w <= omega) and np.all(w >= 0)
    XR = XE + w[:, None] * (XT - XE)  # Eq. (1)
    rmse = np.sqrt(np.mean(np.sum((XR - XE) ** 2, axis=1).reshape(-1, M), axis=1))
    assert np.all(rmse <= EPS * (1 + 1e-9))


def test_guard_leaves_authority_alone_when_the_budget_is_not_binding():
    rng = np.random.default_rng(1)
    XE = rng.normal(size=(M, 3)) * 0.01
    XT = XE + 0.1 * EPS
    omega = np.full(M, 0.9)
    assert np.array_equal(_run(RmseBudgetGuard(), XE, XT, XE, omega, [M]), omega)


def test_block_equals_per_sample():
    rng = np.random.default_rng(2)
    XE = rng.normal(size=(2 * M, 3)) * 0.01
    XT = XE + rng.normal(size=(2 * M, 3)) * 2 * EPS
    omega = rng.uniform(0.5, 1, 2 * M)
    a = _run(RmseBudgetGuard(), XE, XT, XE, omega, [M, M])
    b = _run(RmseBudgetGuard(), XE, XT, XE, omega, [1] * (2 * M))
    assert np.allclose(a, b, atol=1e-12)


def test_desired_reference_reports_windows_infeasible_for_any_omega():
    rng = np.random.default_rng(3)
    XE = rng.normal(size=(M, 3)) * 0.01
    ref = XE + 2 * EPS  # the expert alone is twice the limit away
    g = RmseBudgetGuard()
    w = _run(g, XE, XE + 0.0005, ref, np.ones(M), [M])
    assert g.infeasible_samples > 0 and np.all(w <= 1.0)
