"""The non-stationary trainee models: each kind's stated statistics, the screen, determinism, bad settings."""

import numpy as np
import pytest
from reference_core import screen_clean as reference_screen_clean

from shared_control.continuity import ContinuityConfig, screen_clean
from shared_control.nonstationary import NONSTATIONARY_KINDS, NonStationaryTrainee, heldout_trainees, level_cap
from shared_control.operators import ALL_TASKS, TASKS, expert_trajectory, task_segments
from shared_control.scenarios import window_rmse

SHORT = 60.0  # s: every statistic below is stated for a minute of a session


def _windows(x: np.ndarray, M: int = 1000) -> np.ndarray:
    K = x.size // M
    return x[: K * M].reshape(K, M).mean(axis=1)


def _screen_accepts(expert, trainee) -> bool:
    D = trainee - expert
    ok = screen_clean(D, 1e-3, ContinuityConfig())  # the core's screen (C) and its numpy reference agree
    assert ok == reference_screen_clean(D, 1e-3, ContinuityConfig())
    return ok


@pytest.mark.parametrize("pooled", [False, True])
@pytest.mark.parametrize("kind", NONSTATIONARY_KINDS)
def test_every_kind_passes_the_default_continuity_screen_and_is_deterministic_in_its_seed(kind, pooled):
    m = NonStationaryTrainee(kind=kind, duration=SHORT, seed=3, pooled=pooled)
    d = m.generate(_screen_accepts)
    assert _screen_accepts(d.expert, d.trainee) and d.subseed == 0  # accepted at the first draw
    again = NonStationaryTrainee(kind=kind, duration=SHORT, seed=3, pooled=pooled).generate()
    other = NonStationaryTrainee(kind=kind, duration=SHORT, seed=4, pooled=pooled).generate()
    assert np.array_equal(d.trainee, again.trainee) and not np.allclose(d.trainee, other.trainee)
    assert np.isfinite(d.trainee).all() and d.trainee.shape == (int(SHORT * 1000), 3)


@pytest.mark.parametrize("pooled", [False, True])
def test_an_equalized_shape_makes_each_window_level_the_profile_window_mean(pooled):
    m = NonStationaryTrainee(kind="jumps", duration=SHORT, seed=1, equalize=True, pooled=pooled)
    d = m.generate()
    measured = d.window_levels()
    profile = np.sqrt(_windows(np.asarray(d.level) ** 2))  # the shape's window RMS is 1
    r = measured / profile
    assert measured.size == 60
    assert np.mean(np.abs(r - 1) < 0.05) >= 0.9 and np.abs(r - 1).max() < 0.25  # a ramp within a window: ≤ 25 %


def test_jumps_change_the_level_by_up_to_the_ratio_under_the_cap():
    m = NonStationaryTrainee(kind="jumps", duration=200.0, seed=2, equalize=True)
    d = m.generate()
    lv = np.asarray(d.level)[500::1000]  # each window's own level, at its centre (the ramps are over by then)
    assert lv.max() / lv.min() > 0.5 * m.level_ratio  # a 30x range in 200 windows
    assert lv.max() <= m.max_deviation / m.rmse_limit + 1e-12
    held = np.abs(np.diff(np.log(lv))) < 1e-9
    assert 0.4 < held.mean() < 0.85  # a level holds about hold_windows = 3 windows (2 of 3 changes are holds)


def test_fatigue_and_learning_move_the_level_by_their_gain():
    f = NonStationaryTrainee(kind="fatigue", duration=SHORT, level=0.3, fatigue_gain=3.0, seed=1).generate()
    lv = _windows(np.asarray(f.level))
    assert lv[-1] / lv[0] == pytest.approx(3.0, rel=0.05)
    g = NonStationaryTrainee(kind="learning", duration=SHORT, level=0.3, learning_gain=4.0, learning_time=20.0,
                             seed=1).generate()
    lv = _windows(np.asarray(g.level))
    expected = (1.0 + 3.0 * np.exp(-0.5 / 20.0)) / (1.0 + 3.0 * np.exp(-59.5 / 20.0))  # the windows' centres
    assert lv[0] / lv[-1] == pytest.approx(expected, rel=0.01)


def test_segments_make_the_fast_strokes_the_worst_done():
    m = NonStationaryTrainee(kind="segments", duration=SHORT, level=0.3, seed=1, equalize=True)
    d = m.generate()
    X = expert_trajectory(m.task, SHORT, m.dt, seed=m.seed * 101)  # the model's expert, without sensor noise
    speed = np.linalg.norm(np.gradient(X, m.dt, axis=0), axis=1)
    assert np.corrcoef(_windows(speed), d.window_levels())[0, 1] > 0.8


def test_bursts_lift_some_windows_far_above_the_base_level():
    m = NonStationaryTrainee(kind="bursts", duration=200.0, level=0.3, seed=1, equalize=True)
    lv = _windows(np.asarray(m.generate().level)) / m.level
    high = lv > 2.0
    assert 0.02 < high.mean() < 0.4 and lv.min() == pytest.approx(1.0, abs=1e-9)  # mostly at the base level


def test_a_lagging_trainee_replays_the_expert_late_by_a_lag_in_its_range():
    m = NonStationaryTrainee(kind="lagging", duration=SHORT, level_min=1e-6, seed=1, sensor_noise=0.0)
    d = m.generate()
    lags = np.arange(0, 121)  # samples
    found = []
    for k in (5, 20, 40):  # three windows: the lag whose delayed expert best matches the trainee
        i = slice(k * 1000, (k + 1) * 1000)
        err = [np.sqrt(np.mean(np.sum((d.trainee[i] - d.expert[k * 1000 - L:(k + 1) * 1000 - L]) ** 2, 1)))
               for L in lags]
        found.append(lags[int(np.argmin(err))] / 1000)
    lo, hi = m.lag_range
    assert all(lo - 0.005 <= f <= hi + 0.005 for f in found) and len(found) == 3


def test_the_level_cap_holds_the_deviation_below_half_the_screens_speed():
    m = NonStationaryTrainee(kind="fatigue", duration=SHORT, level=5.0, seed=2)
    d = m.generate()
    speed = np.linalg.norm(np.diff(d.trainee - d.expert, axis=0), axis=1).max() / m.dt
    assert speed < ContinuityConfig().step_max  # the cap was binding (level 5ε asked) and the screen is kept
    assert np.asarray(d.level).max() < 5.0


def test_heldout_trainees_cover_every_kind_from_their_own_seeds():
    models = heldout_trainees(7, seed=0)
    assert [m.kind for m in models] == list(NONSTATIONARY_KINDS)
    assert all(m.seed >= 30_000 for m in models) and models[3].reference == "desired"
    assert heldout_trainees(7, 1)[0].seed != models[0].seed


def test_the_library_has_tasks_beyond_the_papers_and_the_population_keeps_its_five():
    assert set(TASKS) < set(ALL_TASKS) and {"strokes", "reach_3d"} <= set(ALL_TASKS)
    X = expert_trajectory("reach_3d", 10.0)
    assert np.ptp(X[:, 2]) > 0.05 and np.ptp(expert_trajectory("strokes", 10.0)[:, 2]) == 0.0  # 3-D vs planar
    with pytest.raises(ValueError, match="reach_3d"):
        task_segments("nope")


@pytest.mark.parametrize("field, value, words", [
    ("kind", "sleepy", "NonStationaryTrainee.kind must be one of jumps"),
    ("rmse_limit", -1.0, "NonStationaryTrainee.rmse_limit must be a finite number > 0"),
    ("level_ratio", 0.5, "NonStationaryTrainee.level_ratio must be a finite number >= 1"),
    ("lag_range", (0.3, 0.1), "NonStationaryTrainee.lag_range must satisfy"),
    ("task", "juggling", "NonStationaryTrainee.task must be one of"),
])
def test_a_bad_setting_is_refused_naming_its_field_and_range(field, value, words):
    with pytest.raises(ValueError, match=words):
        NonStationaryTrainee(**{field: value})


def test_level_cap_is_lower_for_a_faster_shape():
    m = NonStationaryTrainee()
    t = np.arange(5000)[:, None] * 1e-3
    slow = np.hstack([np.sin(2 * np.pi * 0.2 * t), np.zeros((5000, 2))]) * np.sqrt(2)
    fast = np.hstack([np.sin(2 * np.pi * 2.0 * t), np.zeros((5000, 2))]) * np.sqrt(2)
    assert level_cap(m, fast) < level_cap(m, slow) and window_rmse(slow, 1000).mean() == pytest.approx(1, rel=0.05)


def test_a_pooled_training_draw_takes_the_populations_material_and_keeps_its_own_profile():
    from shared_control.scenarios import TraineePopulation, _task_material

    m = NonStationaryTrainee(kind="jumps", duration=SHORT, seed=6, pooled=True)
    d = m.generate()
    X, _, _ = _task_material(m.task, SHORT, m.dt, (m.seed * 101) % TraineePopulation.material_seeds)
    assert np.abs(d.expert - X).max() < 1e-4  # the pool's expert trajectory, plus 10 µm sensor noise
    own = NonStationaryTrainee(kind="jumps", duration=SHORT, seed=6).generate()
    r = np.asarray(d.level)[500::1000] / np.asarray(own.level)[500::1000]  # each window's level, at its centre
    assert r.size == 60 and np.ptp(r) < 1e-9 * r.mean()  # the seed's profile, scaled to the material's speed cap


def test_the_pooled_sensor_noise_is_independent_normal_noise_repeatable_from_the_rng_state():
    from shared_control.scenarios import sensor_noise

    a = sensor_noise(np.random.default_rng(5), 50_000, 1e-5)
    b = sensor_noise(np.random.default_rng(5), 50_000, 1e-5)
    c = sensor_noise(np.random.default_rng(6), 50_000, 1e-5)
    assert a.shape == (2, 50_000, 3) and np.array_equal(a, b) and not np.array_equal(a, c)
    x = a.reshape(-1, 3)[:, 0] / 1e-5
    assert abs(x.std() - 1.0) < 0.02 and abs(x.mean()) < 0.02
    lag1 = np.corrcoef(a[1, 1:, 0], a[1, :-1, 0])[0, 1]
    assert abs(lag1) < 0.02 and abs(np.corrcoef(a[0, :, 0], a[1, :, 0])[0, 1]) < 0.02  # white, and per console
