"""estimation.model: the constant-jerk model against its closed form, and the steady-state filter's fixed point."""

import math

import numpy as np
import pytest

from estimation.model import KinematicsConfig, constant_jerk_model


def test_the_transition_is_the_constant_jerk_taylor_series():
    dt = 1e-3
    m = constant_jerk_model(dt)
    F = m.physical("F")
    exact = np.array([[1, dt, dt**2 / 2, dt**3 / 6], [0, 1, dt, dt**2 / 2], [0, 0, 1, dt], [0, 0, 0, 1]])
    assert np.allclose(F, exact, rtol=1e-12, atol=1e-18)


def test_the_process_noise_is_symmetric_positive_definite_and_scales_with_the_bandwidth():
    q = [constant_jerk_model(1e-3, KinematicsConfig(bandwidth_hz=f)).physical("Q") for f in (4.0, 8.0)]
    for Q in q:
        assert np.allclose(Q, Q.T, rtol=1e-12) and np.all(np.linalg.eigvalsh(Q) > 0)
    assert q[1][3, 3] > q[0][3, 3]  # a wider band lets the jerk wander more


def test_the_steady_state_gain_is_the_riccati_fixed_point():
    m = constant_jerk_model(1e-3)
    F, Q, H = m.F, m.Q, m.H
    R = m.R if np.ndim(m.R) else np.array([[m.R]])
    P = m.P_post
    prior = F @ P @ F.T + Q  # one predict-update cycle leaves the steady covariance where it was
    K = prior @ H.T @ np.linalg.inv(H @ prior @ H.T + R)
    post = (np.eye(4) - K @ H) @ prior
    assert np.allclose(post, P, rtol=1e-7, atol=0) and np.allclose(K[:, 0], m.K, rtol=1e-7)
    assert np.all(np.abs(np.linalg.eigvals(m.A)) < 1)  # the steady filter is stable


def test_bad_tuning_is_refused_naming_the_field():
    for name in ("position_noise_std", "bandwidth_hz", "initial_jerk_std"):
        with pytest.raises(ValueError, match=name):
            KinematicsConfig(**{name: math.nan})


@pytest.mark.parametrize("dt, bandwidth", [(1e-3, 8.0), (2e-3, 8.0), (1e-3, 3.0), (5e-4, 12.0)])
def test_the_prior_covariance_is_python_controls_dlqe_bit_for_bit(dt, bandwidth):
    control = pytest.importorskip("control")
    cfg = KinematicsConfig(bandwidth_hz=bandwidth)
    m = constant_jerk_model(dt, cfg)
    G = np.eye(4)
    _, P, _ = control.dlqe(m.F, G, m.H, m.Q / m.R, np.eye(1))  # an independent solver's entry point
    P = np.asarray(P) * m.R
    assert np.array_equal(0.5 * (P + P.T), m.P_prior)
