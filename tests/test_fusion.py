import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from paths import bounded_path

from shared_control.continuity import ContinuityConfig, rampdown_bound, rampdown_spend
from shared_control.fusion import Authority, AuthorityConfig, fuse, fuse_pose, slerp

rng = np.random.default_rng(0)
XE = rng.normal(size=(50, 3))
XT = rng.normal(size=(50, 3))


def test_eq1_exact_at_the_ends_and_between():
    assert np.array_equal(fuse(XE, XT, 0.0), XE)
    assert np.array_equal(fuse(XE, XT, 1.0), XT)
    assert np.allclose(fuse(XE, XT, 0.25), 0.75 * XE + 0.25 * XT, rtol=0, atol=1e-15)
    w = np.linspace(0, 1, 50)
    assert np.allclose(fuse(XE, XT, w), (1 - w)[:, None] * XE + w[:, None] * XT, rtol=0, atol=1e-15)
    assert fuse(XE[0], XT[0], 0.5).shape == (3,)


@pytest.mark.parametrize("bad", [-0.1, 1.2, float("nan")])
def test_omega_outside_unit_interval_is_refused(bad):
    with pytest.raises(ValueError, match=r"omega must lie in \[0, 1\]"):
        fuse(XE, XT, bad)


def test_slerp_and_pose_fusion():
    q0 = np.array([0.0, 0.0, 0.0, 1.0])
    q1 = np.array([0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90° about z
    half = slerp(q0, q1, 0.5)
    assert np.allclose(half, [0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)])
    assert np.allclose(slerp(q0, q1, 0.0), q0) and np.allclose(slerp(q0, q1, 1.0), q1)
    assert np.allclose(slerp(q0, -q1, 0.5), half)  # shortest arc
    p, q = fuse_pose(XE[:2], np.tile(q0, (2, 1)), XT[:2], np.tile(q1, (2, 1)), np.array([0.0, 1.0]))
    assert np.allclose(p, [XE[0], XT[1]]) and np.allclose(q, [q0, q1])


def test_authority_eq6_and_takeover():
    a = Authority(AuthorityConfig(max_authority=0.8, rate_limit=0.5))
    assert a.set_action(0.5) == pytest.approx(0.4)  # ω = ζ ω̂
    w = a.ramp(1000, 1e-3)
    assert w[-1] == pytest.approx(0.4) and np.all(np.diff(w) <= 0.5e-3 + 1e-15)  # the rate limit
    a.set_action(0.0)
    w = a.ramp(200, 1e-3)
    assert w[0] > 0.0 and w[-1] == 0.0  # decreases are ramps too, fast ones
    a.set_action(1.0)
    a.ramp(100, 1e-3)
    a.takeover()
    w = a.ramp(200, 1e-3, np.full(200, 0.01))
    assert np.all(np.diff(w) <= 0) and w[-1] == 0.0 and a.at_rest
    with pytest.raises(ValueError, match="ω̂ must lie in"):
        a.set_action(1.5)
    with pytest.raises(ValueError, match="max_authority"):
        AuthorityConfig(max_authority=1.5)
    with pytest.raises(ValueError, match="rate_limit"):
        AuthorityConfig(rate_limit=0.0)
    with pytest.raises(ValueError, match="finite"):
        Authority(omega=float("nan"))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(1e-4, 0.05), st.booleans(),
       st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 400)), min_size=1, max_size=6))
def test_every_authority_change_keeps_the_continuity_contract(seed, d0, runaway, targets):
    dt, cfg = 1e-3, ContinuityConfig()
    rng = np.random.default_rng(seed)
    n = sum(k for _, k in targets)
    D = bounded_path(rng, n + 1, cfg, dt, d0, runaway)
    a = Authority(AuthorityConfig(1.0, 1.0, cfg), omega=float(rng.uniform()))
    w = [a.omega]
    t = 1
    for target, k in targets:
        a.set_target(target)
        for _ in range(k):
            w.append(a.step(dt, float(np.linalg.norm(D[t]))))
            t += 1
    w = np.array(w)
    offset = w[:, None] * D[: len(w)]  # X_R − X_E
    step = np.linalg.norm(np.diff(offset, axis=0), axis=1)
    assert np.all(step <= cfg.v_max * dt * (1 + 1e-9))  # the velocity part (expert reference)
    delta = np.diff(w)[:, None] * D[1 : len(w)]  # the authority's share of each step
    assert np.all(np.linalg.norm(np.diff(delta, axis=0), axis=1) <= cfg.a_max * dt * dt * (1 + 1e-6))
    assert np.all(np.diff(w) <= 1.0 * dt + 1e-15)  # the rate limit on increases
    assert len(w) == n + 1


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 1.0), st.floats(0.0, 1e-3), st.floats(1e-5, 0.05),
       st.booleans())
def test_a_ramp_down_ends_and_spends_within_its_bound(seed, w0, u0, d0, runaway):
    dt, cfg = 1e-3, ContinuityConfig()
    T, _, _ = rampdown_bound(w0, u0, d0, dt, cfg)
    bound, _ = rampdown_spend(w0, u0, d0, np.inf, dt, cfg)
    assert np.isfinite(T)
    D = bounded_path(np.random.default_rng(seed), int(T) + 2, cfg, dt, d0, runaway)
    a = Authority(AuthorityConfig(1.0, 1.0, cfg), omega=w0)
    a.speed = u0
    a.takeover()
    spend, j = 0.0, 0
    while not a.at_rest:
        j += 1
        assert j <= T
        w = a.step(dt, float(np.linalg.norm(D[j])))
        spend += w * w * float(D[j] @ D[j])
    assert spend <= bound * (1 + 1e-12)


def test_the_deviation_form_of_eq1_is_the_fusion_and_the_cores_command():
    from shared_control.fusion import fuse_deviation

    rng = np.random.default_rng(7)
    XE, XT = rng.normal(size=(200, 3)) * 0.05, rng.normal(size=(200, 3)) * 0.05
    w = rng.uniform(0, 1, 200)
    assert np.array_equal(fuse_deviation(XE, XT - XE, 0.0), XE)
    assert np.allclose(fuse_deviation(XE, XT - XE, w), fuse(XE, XT, w), rtol=0, atol=1e-16)
    assert np.array_equal(fuse_deviation(XE[0], XT[0] - XE[0], 0.3), XE[0] + 0.3 * (XT[0] - XE[0]))
