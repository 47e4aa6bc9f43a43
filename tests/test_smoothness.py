import math

import numpy as np
import pytest
from scipy.integrate import quad

from estimation import Kinematics, estimate_kinematics
from shared_control import ldlj, sparc

DT = 1e-3


def _gaussian_speed(sigma=0.1, half_width=4.0):
    t = np.arange(-half_width * sigma, half_width * sigma, DT)
    return t, np.exp(-(t**2) / (2 * sigma**2))


def test_sparc_of_a_gaussian_speed_profile_matches_closed_form():
    # |V(f)| of a Gaussian speed profile is Gaussian, M(f) = exp(-2π²σ²f²). The adaptive band ends
    # where M = 0.05, so with u = f/f_c the arc length is that of M(u) = 0.05^(u²) on [0, 1],
    # the same for every σ (Balasubramanian et al. 2015, SPARC definition).
    k = math.log(0.05)
    expected = -quad(lambda u: math.sqrt(1.0 + (2 * k * u * math.exp(k * u * u)) ** 2), 0.0, 1.0)[0]
    for sigma in (0.08, 0.1, 0.2):
        _, v = _gaussian_speed(sigma)
        assert sparc(v, 1.0 / DT) == pytest.approx(expected, abs=5e-3)
    assert -1.6 < expected < -1.3


def test_sparc_penalises_a_second_submovement():
    t, v = _gaussian_speed(0.1, 8.0)
    two = v + np.exp(-((t - 0.35) ** 2) / (2 * 0.1**2))
    assert sparc(two, 1.0 / DT) < sparc(v, 1.0 / DT) - 0.2


def test_ldlj_of_a_gaussian_speed_profile_matches_closed_form():
    # v = exp(-t²/2σ²): ∫ (d²v/dt²)² dt = (3√π/4) σ⁻³, so over T = 2·4σ the dimensionless jerk is
    # (T/σ)³ · 3√π/4 and LDLJ = -ln of it (Hogan & Sternad 2009; Balasubramanian et al. 2015).
    sigma = 0.1
    t, v = _gaussian_speed(sigma)
    s = t / sigma
    d2v = (s**2 - 1) / sigma**2 * v
    zero = np.zeros((t.size, 3))
    kin = Kinematics(pos=zero, vel=np.column_stack([v, 0 * v, 0 * v]), acc=zero,
                     jerk=np.column_stack([d2v, 0 * v, 0 * v]), dt=DT, method="analytic")
    expected = -math.log(8.0**3 * 3 * math.sqrt(math.pi) / 4)
    assert ldlj(kin) == pytest.approx(expected, abs=2e-3)


def test_ldlj_of_minimum_jerk_through_the_estimator():
    # A minimum-jerk point-to-point movement has dimensionless jerk 720/1.875² = 204.8.
    T, A = 1.0, 0.1
    t = np.arange(0, 3.0, DT)
    tau = np.clip((t - 1.0) / T, 0, 1)
    x = A * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    kin = estimate_kinematics(x[:, None], DT)
    inside = (t >= 1.0) & (t < 2.0)
    sub = Kinematics(pos=kin.pos[inside], vel=kin.vel[inside], acc=kin.acc[inside], jerk=kin.jerk[inside],
                     dt=DT, method="steady")
    # The true jerk steps to ±60A/T³ at both ends; an 8 Hz estimator rounds those steps off, which
    # lowers ∫‖j‖² by about 10 %: hence the tolerance (0.15 in LDLJ, i.e. ~15 % in DLJ).
    assert ldlj(sub) == pytest.approx(-math.log(204.8), abs=0.15)


def test_bad_input():
    with pytest.raises(ValueError, match="finite"):
        sparc(np.array([1.0, np.nan, 2.0]), 1000.0)
    with pytest.raises(ValueError, match="zero"):
        sparc(np.zeros(10), 1000.0)
    with pytest.raises(ValueError, match="dt is required"):
        ldlj(np.zeros((5, 3)))
