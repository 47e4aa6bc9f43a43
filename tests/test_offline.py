import numpy as np
import pytest

from estimation import KinematicKF, estimate_kinematics

DT = 1e-3


def test_cubic_has_constant_jerk_noise_free():
    t = np.arange(8000) * DT
    x = 0.05 * t**3 - 0.02 * t**2 + 0.01 * t
    kin = estimate_kinematics(x[:, None], DT)
    mid = slice(3000, 5000)  # away from the start-up transients at both ends
    # exact up to rounding: a 1e-16 position error is amplified by ~1/dt³ in the jerk
    assert np.allclose(kin.jerk[mid, 0], 0.3, rtol=1e-6)
    assert np.allclose(kin.acc[mid, 0], 0.3 * t[mid] - 0.04, rtol=1e-8)
    assert np.allclose(kin.vel[mid, 0], 0.15 * t[mid] ** 2 - 0.04 * t[mid] + 0.01, rtol=1e-8)


def test_cubic_with_0p01mm_noise_within_stated_tolerance():
    # Stated tolerance at σ = 0.01 mm, 1 kHz, default 8 Hz bandwidth:
    # per-sample RMS jerk error ≤ 0.1 m/s³ and mean error ≤ 0.01 m/s³ (true jerk 0.3 m/s³).
    t = np.arange(4000) * DT
    x = 0.05 * t**3
    rng = np.random.default_rng(3)
    kin = estimate_kinematics((x + rng.normal(0, 1e-5, t.size))[:, None], DT)
    err = kin.jerk[500:-500, 0] - 0.3
    assert np.sqrt(np.mean(err**2)) <= 0.1
    assert abs(err.mean()) <= 0.01


def test_sinusoid_jerk_amplitude():
    A, f = 0.02, 1.0
    t = np.arange(6000) * DT
    x = A * np.sin(2 * np.pi * f * t)
    kin = estimate_kinematics(x[:, None], DT)
    mid = slice(1000, 5000)
    expected = -A * (2 * np.pi * f) ** 3 * np.cos(2 * np.pi * f * t[mid])
    amp = A * (2 * np.pi * f) ** 3
    assert np.max(np.abs(kin.jerk[mid, 0] - expected)) <= 1e-3 * amp
    assert np.max(np.abs(kin.jerk[mid, 0])) == pytest.approx(amp, rel=1e-3)


def test_kalman_jerk_beats_finite_differences_tenfold():
    A, f = 0.02, 1.0
    t = np.arange(6000) * DT
    x = A * np.sin(2 * np.pi * f * t)
    rng = np.random.default_rng(7)
    z = x + rng.normal(0, 1e-5, t.size)
    true = -A * (2 * np.pi * f) ** 3 * np.cos(2 * np.pi * f * t)
    kin = estimate_kinematics(z[:, None], DT)
    fd = np.diff(z, 3) / DT**3  # centred at t + 1.5 dt
    fd_true = -A * (2 * np.pi * f) ** 3 * np.cos(2 * np.pi * f * (t[:-3] + 1.5 * DT))
    mid = slice(1000, 5000)
    err_kf = np.sqrt(np.mean((kin.jerk[mid, 0] - true[mid]) ** 2))
    err_fd = np.sqrt(np.mean((fd[mid] - fd_true[mid]) ** 2))
    assert err_kf * 10 <= err_fd


def _noisy(n=20000, seed=0):
    t = np.arange(n) * DT
    rng = np.random.default_rng(seed)
    X = np.stack([0.05 * np.sin(2 * np.pi * 0.3 * t), 0.03 * np.cos(2 * np.pi * 0.2 * t), 0.01 * t], axis=1)
    return X + rng.normal(0, 1e-5, X.shape)


def test_steady_agrees_with_filterpy_after_burn_in():
    X = _noisy(12000)
    a = estimate_kinematics(X, DT, "steady")
    b = estimate_kinematics(X, DT, "filterpy")
    mid = slice(2000, 10000)
    for field in ("pos", "vel", "acc", "jerk"):
        ref = getattr(b, field)[mid]
        diff = np.abs(getattr(a, field)[mid] - ref).max()
        assert diff <= 1e-6 * np.abs(ref).max(), field


def test_exact_agrees_with_filterpy_everywhere():
    X = _noisy(3000)
    a = estimate_kinematics(X, DT, "exact")
    b = estimate_kinematics(X, DT, "filterpy")
    for field in ("pos", "vel", "acc", "jerk"):
        ref = getattr(b, field)
        assert np.abs(getattr(a, field) - ref).max() <= 1e-6 * np.abs(ref).max(), field


def test_causal_offline_equals_online_filter():
    X = _noisy(3000)
    kf = KinematicKF(DT, steady=True)
    online = np.array([kf.update(z).vel for z in X])
    offline = estimate_kinematics(X, DT, smooth=False).vel
    assert np.allclose(offline, online, rtol=0, atol=1e-9 * np.abs(online).max())


def test_non_finite_refused_by_steady_and_handled_by_exact():
    X = _noisy(3000)
    X[1000:1010, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite samples .first at index 1000.*exact"):
        estimate_kinematics(X, DT)
    kin = estimate_kinematics(X, DT, "exact")
    assert np.isfinite(kin.jerk).all()
    clean = estimate_kinematics(_noisy(3000), DT, "exact")
    assert np.abs(kin.pos[1005] - clean.pos[1005]).max() < 1e-4


def test_input_validation():
    with pytest.raises(ValueError, match="method"):
        estimate_kinematics(np.zeros((10, 3)), DT, "magic")
    with pytest.raises(ValueError, match="shape"):
        estimate_kinematics(np.zeros((1, 3)), DT)
