import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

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
    assert w[0] == pytest.approx(0.0005) and w[-1] == pytest.approx(0.4)
    a.set_action(0.0)
    assert a.ramp(3, 1e-3).tolist() == [0.0, 0.0, 0.0]  # decreases are immediate
    a.set_action(1.0)
    a.ramp(100, 1e-3)
    a.takeover()
    assert a.omega == 0.0 and a.ramp(5, 1e-3).max() == 0.0
    with pytest.raises(ValueError, match="ω̂ must lie in"):
        a.set_action(1.5)
    with pytest.raises(ValueError, match="max_authority"):
        AuthorityConfig(max_authority=1.5)
    with pytest.raises(ValueError, match="rate_limit"):
        AuthorityConfig(rate_limit=0.0)


@settings(max_examples=100, deadline=None)
@given(
    st.floats(0.0, 1.0), st.floats(0.01, 5.0),
    st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 300)), min_size=1, max_size=20),
)
def test_authority_bounds_and_rate_limit(zeta, rate, actions):
    dt = 1e-3
    a = Authority(AuthorityConfig(zeta, rate))
    prev = a.omega
    for action, n in actions:
        a.set_action(action)
        w = a.ramp(n, dt)
        assert np.all(w >= 0.0) and np.all(w <= zeta + 1e-12)
        steps = np.diff(np.concatenate([[prev], w]))
        assert np.all(steps <= rate * dt + 1e-12)
        prev = w[-1]


@pytest.mark.parametrize("w0,target,rate,n", [(0.2, 1.0, 1.0, 1000), (0.2, 0.5, 1.0, 1000), (0.0, 1.0, 0.3, 1000),
                                              (0.7, 0.3, 1.0, 1000), (0.4, 0.4, 1.0, 50), (0.1, 0.9, 50.0, 1000),
                                              (0.5, 0.5005, 1.0, 1000), (0.3, 0.9, 1.0, 0)])
def test_the_ramps_closed_form_gives_the_same_samples_and_state(w0, target, rate, n):
    a = Authority(AuthorityConfig(1.0, rate), omega=w0)
    b = Authority(AuthorityConfig(1.0, rate), omega=w0)
    a.set_target(target)
    b.set_target(target)
    w = a.ramp(n, 1e-3)
    v0, step, J = b.ramp_closed_form(n, 1e-3)
    j = np.arange(n)
    assert np.array_equal(np.where(j < J, v0 + step * (j + 1), target), w)
    assert b.omega == a.omega
