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


def _position_gain(m, f_hz):
    """|X̂/Z| of the steady filter's position estimate at f_hz (x⁺ = (I − KH) F x⁺ + K z, per sample)."""
    A = (np.eye(4) - np.outer(m.K, m.H[0])) @ m.F
    z = np.exp(2j * np.pi * f_hz * m.dt)
    return abs(m.H[0] @ np.linalg.solve(z * np.eye(4) - A, m.K) * z)


@pytest.mark.parametrize("sigma", [1e-6, 1e-5, 5e-5, 1e-3])
def test_a_noisier_console_is_filtered_at_the_lower_corner_its_noise_sets(sigma):
    """With the motion's model fixed at σ₀ (``bandwidth_noise_std``) the console's σ is the filter's R: the steady
    filter's frequency response is the one of a filter with the corner f_c (σ₀/σ)^(1/4), the response of the
    σ-tied filter at 8 Hz with its frequencies scaled by the corners' ratio (continuous-time scaling; 1 kHz is far
    above both). σ alone, tied to q, changes nothing."""
    cfg = KinematicsConfig(position_noise_std=sigma, bandwidth_hz=8.0, bandwidth_noise_std=1e-5)
    m = constant_jerk_model(1e-3, cfg)
    corner = 8.0 * (1e-5 / sigma) ** 0.25
    assert cfg.corner_hz == pytest.approx(corner, rel=1e-12)
    tied = constant_jerk_model(1e-3, KinematicsConfig(position_noise_std=sigma, bandwidth_hz=8.0))
    default = constant_jerk_model(1e-3, KinematicsConfig())
    ratios = np.array([0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0])
    got = [_position_gain(m, r * corner) for r in ratios]
    want = [_position_gain(default, r * 8.0) for r in ratios]
    assert np.allclose(got, want, rtol=0.03) and max(want) > 1.3  # the same shape, its resonance included
    assert np.allclose([_position_gain(tied, r * 8.0) for r in ratios], want, rtol=1e-6)
    if sigma > 1e-5:  # noisier than σ₀: the resonance and the roll-off below 8 Hz
        assert _position_gain(m, 8.0) < _position_gain(default, 8.0)
