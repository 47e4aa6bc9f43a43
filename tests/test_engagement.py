"""The clairvoyant window bound and the engagement figures, against analytic cases and a brute-force oracle."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety.engagement import METRIC_KEYS, engagement_metrics, window_bounds

M = 100


def _offsets(levels, direction=(1.0, 0.0, 0.0)):
    """An expert at rest and a trainee offset by levels[k] (m) along ``direction`` in window k."""
    d = np.repeat(np.asarray(levels, float), M)[:, None] * np.asarray(direction)[None]
    expert = np.zeros((d.shape[0], 3))
    return expert, expert + d


def test_against_the_expert_the_bound_is_min_zeta_eps_over_d():
    levels = [0.5e-3, 2e-3, 4e-3, 1e-3]
    XE, XT = _offsets(levels)
    b = window_bounds(XE, XT, None, 2e-3, 0.9, M)
    assert b == pytest.approx([0.9, 0.9, 0.5, 0.9], rel=1e-12)  # ε/d = 4, 1, 0.5, 2, capped at ζ


def test_against_a_desired_trajectory_the_bound_solves_the_windows_quadratic():
    # expert offset e along z from X_D, trainee offset d along x from the expert: Δ(ω)² = e² + ω² d²
    e, d, eps = 1e-3, 4e-3, 2e-3
    n = 3 * M
    XD = np.zeros((n, 3))
    XE = XD + np.array([0.0, 0.0, e])
    XT = XE + np.array([d, 0.0, 0.0])
    XE[2 * M:, 2] = 3e-3  # the last window: the expert alone beyond ε, no ω keeps it
    XT[2 * M:, 2] = 3e-3
    b = window_bounds(XE, XT, XD, eps, 1.0, M)
    assert b[:2] == pytest.approx([math.sqrt(eps**2 - e**2) / d] * 2, rel=1e-12) and b[2] == 0.0


def test_a_last_partial_window_is_left_out_and_an_empty_run_has_no_bounds():
    XE, XT = _offsets([1e-3, 1e-3])
    assert window_bounds(XE[:150], XT[:150], None, 2e-3, 1.0, M).size == 1
    assert window_bounds(XE[:50], XT[:50], None, 2e-3, 1.0, M).size == 0


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(1e-5, 1e-2), min_size=1, max_size=6), st.floats(0.2, 1.0), st.integers(0, 2**31 - 1))
def test_the_bound_is_the_largest_constant_authority_keeping_each_window_within_eps(levels, zeta, seed):
    rng = np.random.default_rng(seed)
    eps = 2e-3
    n = len(levels) * M
    XE = rng.normal(0, 1e-3, (n, 3))
    XT = XE + np.repeat(levels, M)[:, None] * rng.normal(size=(n, 3))
    b = window_bounds(XE, XT, None, eps, zeta, M)
    for k, bk in enumerate(b):  # the oracle: the window's RMSE at ω, directly
        D = XT[k * M:(k + 1) * M] - XE[k * M:(k + 1) * M]
        def rmse(w, D=D):
            return math.sqrt(np.mean(np.sum((w * D) ** 2, axis=1)))

        assert 0.0 <= bk <= zeta and rmse(bk) <= eps * (1 + 1e-9)
        assert bk == pytest.approx(zeta) or rmse(bk * (1 + 1e-6)) > eps
    assert b.size == len(levels)


def test_efficiency_is_the_sum_of_authority_over_the_sum_of_bounds():
    m = engagement_metrics([0.5, 0.25, 1.0], [1.0, 0.5, 1.0], [0.5, 0.3, 1.0], violations=1, guard_samples=7,
                           interventions=2)
    assert m.efficiency == pytest.approx(1.75 / 2.5) and m.mean_authority == pytest.approx(1.75 / 3)
    assert m.bound_mean == pytest.approx(2.5 / 3) and m.decision_variability == pytest.approx(np.std([-0.2, 0.7]))
    assert (m.violations, m.guard_samples, m.interventions, m.windows) == (1, 7, 2, 3)
    assert tuple(m.as_dict()) == METRIC_KEYS


def test_unknown_bounds_give_no_efficiency_and_a_constant_schedule_no_variability():
    m = engagement_metrics([0.4] * 5, None)
    assert math.isnan(m.efficiency) and m.decision_variability == 0.0 and m.windows == 5
    assert math.isnan(engagement_metrics([0.4] * 5, [0.0] * 5).efficiency)  # nothing was allowed
