"""The decision's own feedback (shared_control.window.decision_feedback) against a per-sample oracle."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from shared_control.window import decision_feedback


def _rms(E, D, w):
    """Δ of the fused command E + ω D, summed sample by sample (the oracle)."""
    total = 0.0
    for e, d, wi in zip(E, D, w):
        r = e + wi * d
        total += float(r @ r)
    return math.sqrt(total / len(w))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(1, 80), p=st.floats(0.0, 1.0), desired=st.booleans(),
       slave=st.floats(0.0, 1e-3))
def test_the_feedback_is_the_deviation_at_the_decision_where_a_layer_cut_it(seed, n, p, desired, slave):
    rng = np.random.default_rng(seed)
    D = rng.normal(0, 5e-3, (n, 3))
    E = rng.normal(0, 2e-3, (n, 3)) if desired else np.zeros((n, 3))
    w = np.clip(p - rng.uniform(-0.3, 0.5, n), 0.0, 1.0)  # some samples cut below p, some above (a ramp down)
    # Δ as applied, with a part the fusion does not explain (the slave's tracking error), the same per sample
    lag = slave * np.ones(n)
    delta = math.sqrt(_rms(E, D, w) ** 2 + float(np.mean(lag ** 2)))
    omega, got = decision_feedback(delta, p, float(w[-1]), w, D, E if desired else None)
    u = np.maximum(w, p)
    want = math.sqrt(_rms(E, D, u) ** 2 + float(np.mean(lag ** 2)))
    assert math.isclose(got, want, rel_tol=1e-9, abs_tol=1e-15)
    assert omega == max(float(w[-1]), p)


def test_no_cut_leaves_the_applied_feedback_unchanged_and_a_full_cut_gives_the_constant_decision():
    rng = np.random.default_rng(3)
    D = rng.normal(0, 4e-3, (500, 3))
    above = np.full(500, 0.7)
    assert decision_feedback(0.0021, 0.5, 0.7, above, D) == (0.7, 0.0021)  # ω ≥ p everywhere: nothing cut
    cut = np.full(500, 0.4)  # the filter's target 0.4 for a decision of 0.6, expert reference
    delta = 0.4 * math.sqrt(float(np.mean(np.sum(D * D, axis=1))))
    omega, got = decision_feedback(delta, 0.6, 0.4, cut, D)
    assert omega == 0.6 and math.isclose(got, delta * 0.6 / 0.4, rel_tol=1e-12)  # Δ scales with ω: E = 0


def test_an_empty_window_reports_the_decision_and_the_applied_deviation():
    assert decision_feedback(0.003, 0.8, 0.2, np.zeros(0), np.zeros((0, 3))) == (0.8, 0.003)
