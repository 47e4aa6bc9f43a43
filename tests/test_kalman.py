import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimation import KinematicKF, KinematicsConfig, constant_jerk_model

DT = 1e-3


def _signal(n=3000, seed=0, noise=1e-5):
    t = np.arange(n) * DT
    rng = np.random.default_rng(seed)
    X = np.stack([0.05 * np.sin(2 * np.pi * 0.7 * t), 0.02 * t**2, 0.01 * np.cos(3 * t)], axis=1)
    return X + rng.normal(0, noise, X.shape)


def test_shapes_and_filterpy_attributes():
    kf = KinematicKF(DT, dims=3)
    assert kf.x.shape == (4, 3) and kf.P.shape == (4, 4)
    assert kf.F.shape == (4, 4) and kf.Q.shape == (4, 4) and kf.H.shape == (1, 4) and kf.R.shape == (1, 1)
    assert np.allclose(kf.F[0], [1, DT, DT**2 / 2, DT**3 / 6])
    est = kf.update([0.1, 0.2, 0.3])
    assert est.pos.shape == (3,) and np.allclose(est.pos, [0.1, 0.2, 0.3])


def test_matches_filterpy_step_by_step():
    from filterpy.kalman import KalmanFilter

    X = _signal(800)[:, :1]
    kf = KinematicKF(DT, dims=1)
    ref = KalmanFilter(dim_x=4, dim_z=1)
    ref.F, ref.H, ref.Q, ref.R = kf.F, kf.H, kf.Q, kf.R
    kf.update(X[0])
    ref.x = kf.x.copy()
    ref.P = kf.P.copy()
    for z in X[1:]:
        kf.update(z)
        ref.predict()
        ref.update(z)
    assert np.allclose(kf.x[:, 0], ref.x[:, 0], rtol=1e-7, atol=0)
    assert np.allclose(kf.P, ref.P, rtol=1e-6, atol=0)


@pytest.mark.parametrize("bad", [None, [np.nan, 0.0, 0.0], [np.inf, 1.0, 1.0]])
def test_missing_sample_is_predict_only(bad):
    X = _signal(400)
    kf = KinematicKF(DT)
    for z in X[:300]:
        kf.update(z)
    x_before = kf.x.copy()
    est = kf.update(bad)
    assert np.all(np.isfinite(est.pos)) and np.all(np.isfinite(est.jerk))
    assert np.allclose(kf.x, kf.F @ x_before)
    assert kf.missed == 1


def test_missing_first_samples_never_nan():
    kf = KinematicKF(DT)
    est = kf.update(None)
    assert np.all(np.isfinite(est.pos))
    assert not kf.initialized


def test_wrong_dimension_is_refused():
    with pytest.raises(ValueError, match="dims=3"):
        KinematicKF(DT).update([1.0, 2.0])


def test_time_varying_converges_to_steady_gain():
    m = constant_jerk_model(DT, KinematicsConfig())
    kf = KinematicKF(DT, dims=1)
    for z in _signal(3000)[:, 0]:
        kf.update([z])
    P_prior = kf._F @ kf._P @ kf._FT + kf._Q
    K = P_prior[:, 0] / (P_prior[0, 0] + kf._R)
    assert np.allclose(K, m.K, rtol=1e-6)


def test_block_equals_per_sample():
    X = _signal(2500)
    a = KinematicKF(DT, steady=True)
    b = KinematicKF(DT, steady=True)
    per = np.array([a.update(z).jerk for z in X])
    blk = np.concatenate([b.filter_block(X[i : i + 1000]).jerk for i in range(0, 2500, 1000)])
    assert np.allclose(blk, per, rtol=0, atol=1e-9 * np.abs(per).max())


def test_block_with_gap_equals_per_sample():
    X = _signal(1500)
    X[700:720] = np.nan
    a = KinematicKF(DT, steady=True)
    b = KinematicKF(DT, steady=True)
    per = np.array([a.update(z).pos for z in X])
    blk = b.filter_block(X).pos
    assert np.isfinite(blk).all()
    assert np.allclose(blk, per, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.one_of(st.none(), st.floats(-1, 1), st.just(float("nan"))), min_size=1, max_size=60))
def test_estimate_never_nan(samples):
    kf = KinematicKF(DT, dims=1)
    for s in samples:
        est = kf.update(None if s is None else [s])
        assert np.isfinite(est.pos).all() and np.isfinite(est.vel).all() and np.isfinite(est.jerk).all()


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="bandwidth_hz"):
        KinematicsConfig(bandwidth_hz=0)
    with pytest.raises(ValueError, match="position_noise_std"):
        KinematicsConfig(position_noise_std=float("nan"))
    with pytest.raises(ValueError, match="dt"):
        KinematicKF(-1.0)
