import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimation import estimate_kinematics
from shared_control import (
    OnlineSkillAssessor,
    assess_skill,
    cumulative_jerk,
    path_length,
    similarity,
)

DT = 1e-3


def _pair(n=6000, seed=0):
    t = np.arange(n) * DT
    rng = np.random.default_rng(seed)
    expert = np.stack([0.05 * np.sin(2 * np.pi * 0.25 * t), 0.04 * np.sin(2 * np.pi * 0.5 * t), 0.01 * t], 1)
    trainee = expert + 0.004 * np.stack([np.sin(2 * np.pi * 1.3 * t), np.cos(2 * np.pi * 0.9 * t), 0 * t], 1)
    trainee = trainee + 2e-4 * np.sin(2 * np.pi * 10 * t)[:, None]  # tremor
    return expert + rng.normal(0, 1e-5, expert.shape), trainee + rng.normal(0, 1e-5, expert.shape)


def test_similarity_definition_and_edge_cases():
    assert similarity(0.0, 0.0) == 1.0
    assert similarity(2.0, 2.0) == 1.0
    assert similarity(1.0, 2.0) == pytest.approx(2.0 / 3.0, abs=1e-15)
    assert similarity(0.0, 5.0) == 0.0
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="finite and >= 0"):
            similarity(bad, 1.0)
        with pytest.raises(ValueError, match="b must be"):
            similarity(1.0, bad)


@settings(max_examples=200)
@given(st.floats(0, 1e6), st.floats(0, 1e6), st.floats(1e-3, 1e3))
def test_similarity_invariants(a, b, k):
    s = similarity(a, b)
    assert 0.0 <= s <= 1.0
    assert s == similarity(b, a)
    if a + b > 1e-300 and (k * a + k * b) > 1e-300:
        assert similarity(k * a, k * b) == pytest.approx(s, abs=1e-12)


def test_identical_trajectories_score_one():
    expert, _ = _pair()
    a = assess_skill(expert, expert.copy(), DT)
    assert a.phi_path == 1.0 and a.phi_jerk == 1.0 and a.phi == 1.0


def test_path_twice_as_long_gives_two_thirds():
    expert, _ = _pair()
    trainee = 2.0 * (expert - expert[0]) + expert[0]  # same shape, twice the size
    a = assess_skill(expert, trainee, DT)
    assert a.phi_path == pytest.approx(2.0 / 3.0, abs=1e-9)
    assert a.phi == pytest.approx(a.phi_path * a.phi_jerk, abs=1e-15)  # Eq. (5)


def test_skill_is_symmetric_bounded_and_invariant_to_translation_and_scale():
    expert, trainee = _pair()
    a = assess_skill(expert, trainee, DT)
    b = assess_skill(trainee, expert, DT)
    assert 0.0 < a.phi < 1.0
    assert a.phi == pytest.approx(b.phi, abs=1e-12)
    shift = np.array([0.3, -0.2, 0.5])
    c = assess_skill(expert + shift, trainee + shift, DT)
    assert c.phi == pytest.approx(a.phi, rel=1e-6)
    # a common scale also scales the console noise; with the filter's noise level scaled alike
    from estimation import KinematicsConfig

    cfg = KinematicsConfig(position_noise_std=3e-5)
    d = assess_skill(3 * expert, 3 * trainee, DT, config=cfg)
    assert d.phi == pytest.approx(a.phi, rel=1e-6)


def test_trainee_with_tremor_and_detours_scores_lower():
    expert, trainee = _pair()
    a = assess_skill(expert, trainee, DT)
    assert a.jerk_trainee > 2 * a.jerk_expert
    assert a.phi < 0.9
    t = np.arange(expert.shape[0]) * DT
    detour = expert + 0.01 * np.stack([np.sin(2 * np.pi * 2 * t), np.cos(2 * np.pi * 2 * t), 0 * t], 1)
    b = assess_skill(expert, detour, DT)
    assert b.path_trainee > 1.4 * b.path_expert and b.phi_path < 0.85


def test_path_length_of_a_circle():
    t = np.arange(10000) * DT
    r = 0.05
    x = np.stack([r * np.cos(2 * np.pi * 0.5 * t), r * np.sin(2 * np.pi * 0.5 * t), 0 * t], 1)
    # five full turns; the filter starts from rest, so allow for its start-up at the edges
    assert path_length(x, DT) == pytest.approx(5 * 2 * math.pi * r, rel=2e-3)
    kin = estimate_kinematics(x, DT)
    mid = slice(2000, 8000)  # 3 turns away from the edges: ‖jerk‖ = r (2πf)³ throughout
    inner = type(kin)(pos=kin.pos[mid], vel=kin.vel[mid], acc=kin.acc[mid], jerk=kin.jerk[mid], dt=DT, method="steady")
    assert cumulative_jerk(inner) == pytest.approx(r * np.pi**3 * 6.0, rel=1e-3)
    assert path_length(inner) == pytest.approx(3 * 2 * math.pi * r, rel=1e-4)


def test_online_and_offline_path_length_agree():
    # Without tremor the causal filter and the smoother see the same motion: ϱ agrees to 1 %.
    # (With 10 Hz tremor they do not: the causal filter passes more of it; see OnlineSkillAssessor.)
    expert, _ = _pair()
    t = np.arange(expert.shape[0]) * DT
    trainee = expert + 0.004 * np.stack([np.sin(2 * np.pi * 1.3 * t), np.cos(2 * np.pi * 0.9 * t), 0 * t], 1)
    online = OnlineSkillAssessor(DT)
    for xe, xt in zip(expert, trainee):
        s = online.update(xe, xt)
    offline = assess_skill(expert, trainee, DT)
    assert online.rho_e == pytest.approx(offline.path_expert, rel=0.01)
    assert online.rho_t == pytest.approx(offline.path_trainee, rel=0.01)
    assert s.phi_path == pytest.approx(offline.phi_path, abs=0.01)
    assert 0.0 <= s.phi <= 1.0


def test_online_block_equals_per_sample():
    expert, trainee = _pair(3000)
    a = OnlineSkillAssessor(DT)
    b = OnlineSkillAssessor(DT)
    per = np.array([a.update(xe, xt).phi for xe, xt in zip(expert, trainee)])
    blk = np.concatenate([b.update_block(expert[i : i + 1000], trainee[i : i + 1000]) for i in range(0, 3000, 1000)])
    assert np.allclose(blk, per, rtol=0, atol=1e-9)
    assert b.current().phi == pytest.approx(a.current().phi, abs=1e-9)


def test_online_tolerates_missing_samples():
    expert, trainee = _pair(1000)
    a = OnlineSkillAssessor(DT)
    for i, (xe, xt) in enumerate(zip(expert, trainee)):
        s = a.update(xe, None if i % 7 == 0 else xt)
    assert math.isfinite(s.phi)


def test_positions_need_dt():
    with pytest.raises(ValueError, match="dt is required"):
        path_length(np.zeros((10, 3)))


def test_the_c_skill_trace_equals_the_sample_by_sample_filter_and_the_numpy_block_form():
    # the definition: OnlineSkillAssessor.update on every sample (the sequential Kalman recursion, Eqs. (2)-(5));
    # the C pass (dualtrain_skill.c) and the numpy block form (modal recursion) both equal it to rounding
    from shared_control.skill import OnlineSkillAssessor

    rng = np.random.default_rng(4)
    n, every = 2500, 400
    t = np.arange(n) * 1e-3
    XE = np.column_stack([0.05 * np.sin(2.1 * t), 0.03 * np.cos(1.3 * t), 0.01 * np.sin(0.7 * t)]) + 0.3
    XT = XE + 0.002 * np.cumsum(rng.normal(size=(n, 3)), axis=0) / np.sqrt(n)
    a = OnlineSkillAssessor(1e-3, 3)
    c, ref = a.trace(XE, XT, every), a.trace_reference(XE, XT, every)
    seq = OnlineSkillAssessor(1e-3, 3)
    phi, states = [], []
    for k in range(n):
        seq.update(XE[k], XT[k])
        s = seq.current()
        phi.append(s.phi)
        if (k + 1) % every == 0:
            states.append((seq._kf_e.scaled_x.copy(), seq._kf_t.scaled_x.copy(),
                           [seq.rho_e, seq.rho_t, seq.nu_e, seq.nu_t]))
    assert len(states) == c.sums.shape[0] == n // every == 6
    np.testing.assert_allclose(c.phi, phi, rtol=1e-12, atol=1e-14)
    for k, (xe, xt, sums) in enumerate(states):
        np.testing.assert_allclose(c.x_expert[k], xe, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(c.x_trainee[k], xt, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(c.sums[k], sums, rtol=1e-12)
    np.testing.assert_allclose(c.phi, ref.phi, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(c.sums, ref.sums, rtol=1e-9)
    np.testing.assert_allclose(c.deviation_sq, ref.deviation_sq, rtol=1e-14)
    assert c.phi.min() < 0.99  # the trainee is not the expert: the comparison saw skill below 1


def test_the_c_skill_trace_gives_the_same_bits_compiled_for_the_build_and_for_avx():
    # the pass is compiled for the build's target and for AVX (taken where the CPU has it); each coordinate's
    # four filter states are one vector, so five coordinates check the loop over coordinates too
    from shared_control.skill import OnlineSkillAssessor

    rng = np.random.default_rng(11)
    n, every = 3000, 250
    XE = np.cumsum(rng.normal(scale=1e-4, size=(n, 5)), axis=0)
    XT = XE + np.cumsum(rng.normal(scale=5e-5, size=(n, 5)), axis=0)
    a = OnlineSkillAssessor(1e-3, 5)
    base = a._trace_c(XE, XT, every, avx=0)
    try:
        wide = a._trace_c(XE, XT, every, avx=1)
    except RuntimeError:
        pytest.skip("this CPU has no AVX")
    best = a._trace_c(XE, XT, every)
    compared = 0
    for other in (wide, best):
        for name in ("phi", "sums", "x_expert", "x_trainee", "deviation_sq"):
            x, y = getattr(base, name), getattr(other, name)
            assert x.shape == y.shape and x.size > 0
            assert np.array_equal(x.view(np.int64), y.view(np.int64)), name
            compared += x.size
    assert compared == 2 * (2 * n + 4 * (n // every) + 2 * 20 * (n // every))
    np.testing.assert_allclose(base.phi, a.trace_reference(XE, XT, every).phi, rtol=1e-9, atol=1e-12)
