"""shared_control.observation: the forecast observation's bounds against a bisection, and in the environment
against the consoles' own samples, worked by hand."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared_control.observation import (
    ForecastHistory,
    observation_dim,
    observation_for_dim,
    observation_high,
    window_bound,
)


def _grid_bound(D, E, eps):
    """The largest ω in [0, 1] with mean ‖E + ωD‖² ≤ ε², on the window's samples themselves: the largest point of
    a fine grid that keeps it (0 when none does), refined by bisection towards the next grid point."""
    def ok(w):
        return np.mean(np.sum((E + w * D) ** 2, axis=1)) <= eps * eps

    grid = np.linspace(0.0, 1.0, 2001)
    good = [w for w in grid if ok(w)]
    if not good:
        return 0.0
    lo = good[-1]
    if lo == 1.0:
        return 1.0
    hi = lo + grid[1]
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _means(D, E):
    n = D.shape[0]
    return np.sum(D * D) / n, np.sum(E * D) / n, np.sum(E * E) / n


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), offset=st.floats(0.0, 1.5), level=st.floats(0.2, 8.0),
       against=st.floats(0.0, 1.0))
def test_the_window_bound_is_the_search_of_the_windows_own_samples(seed, offset, level, against):
    """Against a grid search over ω on the samples, including experts over ε whom a trainee erring the other
    way (E partly −D) brings back within it."""
    rng = np.random.default_rng(seed)
    eps = 0.002
    D = level * eps * rng.normal(size=(200, 3)) / math.sqrt(3)
    E = offset * eps * rng.normal(size=(200, 3)) / math.sqrt(3) - against * 0.8 * D
    got = window_bound(*_means(D, E), eps)
    want = _grid_bound(D, E, eps)
    assert 0.0 <= got <= 1.0
    assert got == pytest.approx(want, abs=1e-9)


def test_an_expert_over_eps_whom_the_trainee_errs_against_has_a_bound_above_zero():
    """E = −a·D: ‖E + ωD‖ = |ω − a|·‖D‖, within ε for ω in [a − ε/‖D‖, a + ε/‖D‖] although ω = 0 is not."""
    D = np.tile([0.004, 0.0, 0.0], (50, 1))  # ‖D‖ = 4 mm
    E = -0.6 * D  # the expert 2.4 mm off the reference, over ε = 2 mm alone
    assert window_bound(*_means(D, E), 0.002) == 1.0  # 0.6 + 0.5, clipped to 1
    assert window_bound(*_means(D, -0.3 * D), 0.0005) == pytest.approx(0.3 + 0.125)
    assert window_bound(*_means(D, 0.9 * D), 0.002) == 0.0  # the interval lies below 0


def test_the_window_bound_against_the_expert_is_eps_over_the_deviations_rms():
    D = np.tile([0.003, 0.0, 0.004], (100, 1))  # ‖D‖ = 5 mm everywhere
    assert window_bound(*_means(D, np.zeros_like(D)), 0.002) == pytest.approx(0.4)
    assert window_bound(0.0, 0.0, 0.0, 0.002) == 1.0  # no deviation: any ω
    assert window_bound(1.0, 0.0, 0.002**2 * 1.01, 0.002) == 0.0  # the expert alone over ε: none


def test_the_history_keeps_three_windows_newest_first_and_reads_unseen_ones_as_one():
    h = ForecastHistory()
    assert h.features(0.002) == [1.0, 1.0, 1.0, 1.0, 0.0]
    levels = [0.004, 0.005, 0.008, 0.010]  # ‖D‖ per window; the bound is ε / ‖D‖
    for k, lv in enumerate(levels):
        D = np.tile([lv, 0.0, 0.0], (100, 1))
        D[75:] *= 2.0  # the last quarter twice the rest
        h.close(np.zeros((100, 3)), D, np.zeros((100, 3)), cut_samples=10 * (k + 1))
    rms = [math.sqrt((75 * lv**2 + 25 * (2 * lv) ** 2) / 100) for lv in levels]
    want = [0.002 / rms[3], 0.002 / rms[2], 0.002 / rms[1], 0.002 / (2 * levels[3]), 0.4]
    assert h.features(0.002) == pytest.approx(want, rel=1e-12)
    h.reset()
    assert h.features(0.002) == [1.0, 1.0, 1.0, 1.0, 0.0]


def test_the_kinds_and_their_sizes():
    assert (observation_dim("paper"), observation_dim("forecast"), observation_dim("worst")) == (3, 8, 9)
    assert observation_for_dim(8) == "forecast" and observation_for_dim(3) == "paper"
    assert observation_for_dim(9) == "worst"
    assert observation_high("forecast").shape == (8,) and observation_high("worst").shape == (9,)
    with pytest.raises(ValueError, match="observation"):
        observation_dim("clairvoyant")
    with pytest.raises(ValueError, match="5 entries"):
        observation_for_dim(5)


def test_the_env_observes_the_last_windows_bounds_from_the_consoles_by_hand():
    """Scenario II-2 (expert reference) without layers: the fused deviation is X_T − X_E of the case's own
    consoles, so each observed bound is ε / rms(X_T − X_E) of that window, clipped at 1 (6 windows compared);
    the paper's three entries are those of the paper's observation on the same run, and so are the rewards."""
    from rl.env import EngagementEnv

    env = EngagementEnv(scenario="II-2", safety=False, observation="forecast")
    paper = EngagementEnv(scenario="II-2", safety=False)
    assert env.observation_space.shape == (8,) and paper.observation_space.shape == (3,)
    obs, _ = env.reset(seed=3)
    p_obs, _ = paper.reset(seed=3)
    assert list(obs[3:]) == [1.0, 1.0, 1.0, 1.0, 0.0]
    d = env._draw
    M = env.config.resolved_settings.window_samples
    eps = env.session.config.rmse_limit
    dev = np.asarray(d.trainee) - np.asarray(d.expert)
    bounds, compared = [], 0
    for k, a in enumerate([0.2, 0.9, 0.5, 0.7, 0.3, 0.6]):
        obs, r, *_ = env.step(np.array([a], np.float32))
        p_obs, p_r, *_ = paper.step(np.array([a], np.float32))
        np.testing.assert_array_equal(obs[:3], p_obs)
        assert r == p_r
        w = dev[k * M:(k + 1) * M]
        bounds.insert(0, min(1.0, eps / math.sqrt(np.mean(np.sum(w * w, axis=1)))))
        q = w[M - M // 4:]
        want = (bounds + [1.0, 1.0])[:3] + [min(1.0, eps / math.sqrt(np.mean(np.sum(q * q, axis=1)))), 0.0]
        np.testing.assert_allclose(obs[3:], np.float32(want), rtol=1e-6)
        compared += 1
    assert compared == 6 and min(bounds) < 0.9  # the bounds are the trainee's, not 1


def test_regulate_gives_an_agent_the_observation_it_was_trained_on():
    from rl.ddpg import DDPG
    from rl.env import EngagementEnv
    from rl.training import regulate

    env = EngagementEnv(scenario="I-1")
    tr = regulate(DDPG(8, 1), env, steps=3, seed=0)
    assert env.config.observation == "forecast" and len(tr.omega) == 3
    with pytest.raises(ValueError, match="5 entries"):
        regulate(DDPG(5, 1), env, steps=1)


def test_a_session_gives_its_policy_the_observation_its_obs_dim_names():
    from rl.ddpg import DDPG
    from shared_control import get_scenario
    from shared_control.scenarios import build_session

    sc = get_scenario("II-2")
    forecast = build_session(sc, policy=DDPG(8, 1), record=False)
    paper = build_session(sc, policy=DDPG(3, 1), record=False)
    forecast.reset()
    paper.reset()
    wf, wp = forecast.run(windows=4), paper.run(windows=4)
    assert forecast.config.observation == "forecast" and paper.config.observation == "paper"
    assert [w.observation.shape for w in wf] == [(8,)] * 4 and [w.observation.shape for w in wp] == [(3,)] * 4
    assert wf[3].observation[3] < 1.0  # the bounds of windows that closed


def test_the_worst_bound_is_the_smallest_of_the_last_windows_bounds_each_from_its_own_samples(monkeypatch):
    """The "worst" observation's ninth entry against the grid search of each window's own samples: the smallest
    over the session's windows, its memory bounded (here at 60 windows, so that an early bad window falls out of
    it); again at a tighter ε."""
    import shared_control.observation as obs
    from shared_control.observation import make_observation

    monkeypatch.setattr(obs, "WORST_WINDOWS", 60)
    WORST_WINDOWS = obs.WORST_WINDOWS
    rng = np.random.default_rng(8)
    eps, n = 0.002, 100
    h = ForecastHistory()
    assert make_observation("worst", 0.9, 0.5, 0.5, h, eps)[8] == 1.0  # nothing closed yet
    bounds, compared = {eps: [], 0.8 * eps: []}, 0  # each window's own bound, by grid search, at both ε
    levels = np.r_[3.0, np.full(WORST_WINDOWS + 9, 1.0) + 0.2 * rng.random(WORST_WINDOWS + 9)]  # a bad first one
    for k, level in enumerate(levels):
        D = level * eps * rng.normal(size=(n, 3)) / math.sqrt(3)
        X_E = rng.normal(size=(n, 3)) * 0.01
        h.close(X_E, X_E + D, X_E, 0)
        for e in bounds:
            bounds[e].append(_grid_bound(D, np.zeros_like(D), e))
        if k % 7 == 0 or k == len(levels) - 1:
            for e in bounds:  # the bounds at another ε are worked out again
                got = make_observation("worst", 0.9, 0.5, 0.5, h, e)
                assert got.shape == (9,) and got[8] == pytest.approx(min(bounds[e][-WORST_WINDOWS:]), abs=1e-9)
                compared += 1
    assert compared == 2 * 11  # windows 0, 7, …, 63 and the last, 69
    worst_ever = min(bounds[eps])
    assert make_observation("worst", 0.9, 0.5, 0.5, h, eps)[8] > worst_ever + 0.1  # the bad first one forgotten
    assert len(h._windows) == WORST_WINDOWS  # its memory is bounded
    h.reset()
    assert make_observation("worst", 0.9, 0.5, 0.5, h, eps)[8] == 1.0  # a new session has seen no window


def test_the_worst_bounds_age_and_the_recent_worst_against_each_windows_own_bound():
    """The "worst-age" observation's last three entries against each window's grid-searched bound: the smallest
    of all, the windows closed since the newest window with it (as a / (a + 30)), and the smallest of the last
    RECENT_WINDOWS; on a trainee whose level falls (the bounds rise), so that the recent worst leaves the
    session's behind, and one bad window in the middle that the age then counts from."""
    from shared_control.observation import RECENT_WINDOWS, make_observation

    rng = np.random.default_rng(9)
    eps, n = 0.002, 100
    h = ForecastHistory()
    assert list(make_observation("worst-age", 0.9, 0.5, 0.5, h, eps)[8:]) == [1.0, 0.0, 1.0]  # nothing seen
    levels = np.r_[np.linspace(2.5, 1.0, 30), 4.0, np.full(25, 1.0) + 0.1 * rng.random(25)]
    bounds, compared, stale = [], 0, False
    for level in levels:
        D = level * eps * rng.normal(size=(n, 3)) / math.sqrt(3)
        X_E = rng.normal(size=(n, 3)) * 0.01
        h.close(X_E, X_E + D, X_E, 0)
        bounds.append(_grid_bound(D, np.zeros_like(D), eps))
        got = make_observation("worst-age", 0.9, 0.5, 0.5, h, eps)
        worst = min(bounds)
        age = len(bounds) - 1 - max(i for i, b in enumerate(bounds) if b <= worst + 1e-9)
        assert got.shape == (11,)
        assert got[8] == pytest.approx(worst, abs=1e-9)
        assert got[9] == pytest.approx(age / (age + 30.0), abs=1e-6)
        assert got[10] == pytest.approx(min(bounds[-RECENT_WINDOWS:]), abs=1e-9)
        stale |= got[10] > got[8] + 0.2
        compared += 1
    assert compared == len(levels) == 56 and stale  # the recent worst left the bad window's behind
    assert got[9] == pytest.approx(25 / 55, abs=1e-6)  # 25 windows since the bad one
    assert observation_for_dim(11) == "worst-age" and observation_high("worst-age").shape == (11,)
