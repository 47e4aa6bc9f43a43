import numpy as np
import pytest

from estimation import estimate_kinematics
from shared_control import assess_skill
from shared_control.operators import (
    TASKS,
    LearningModel,
    calibrate_trainee,
    expert_trajectory,
    min_jerk,
    rmse,
    trainee_deviations,
)

DT = 1e-3


def test_min_jerk_profile():
    s = np.linspace(0, 1, 11)
    assert min_jerk(np.array([0.0]))[0] == 0.0 and min_jerk(np.array([1.0]))[0] == 1.0
    assert np.allclose(min_jerk(s) + min_jerk(1 - s), 1.0)  # symmetric


@pytest.mark.parametrize("task", TASKS)
def test_expert_tasks_are_smooth_and_bounded(task):
    X = expert_trajectory(task, 30.0, DT, seed=1)
    assert X.shape == (30000, 3) and np.isfinite(X).all()
    assert np.abs(X).max() < 0.1  # inside an Omega.3 workspace
    step = np.linalg.norm(np.diff(X, axis=0), axis=1)
    assert step.max() < 0.5e-3  # no jumps: below 0.5 m/s
    kin = estimate_kinematics(X, DT)
    assert np.abs(kin.vel[:, 0]).max() > 0.01  # it moves


def test_expert_is_deterministic_by_seed():
    a = expert_trajectory("circle", 10.0, seed=3)
    b = expert_trajectory("circle", 10.0, seed=3)
    c = expert_trajectory("circle", 10.0, seed=4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_deviation_shapes_have_unit_rms_and_differ_in_roughness():
    X = expert_trajectory("figure_eight", 30.0)
    Ds, Dr = trainee_deviations(X, DT, seed=0)
    assert rmse(Ds, 0 * Ds) == pytest.approx(1.0) and rmse(Dr, 0 * Dr) == pytest.approx(1.0)
    js = np.abs(estimate_kinematics(Ds, DT).jerk).mean()
    jr = np.abs(estimate_kinematics(Dr, DT).jerk).mean()
    assert jr > 10 * js


@pytest.mark.parametrize("skill", [0.4, 0.6, 0.8, 0.95])
def test_calibration_hits_skill_and_deviation(skill):
    X = expert_trajectory("reach_and_place", 60.0, seed=5)
    dev = 0.002  # a 2 mm RMSE trainee can still be 0.95 skilled on this task
    cal = calibrate_trainee(X, skill, dev, seed=5)
    rng = np.random.default_rng(5 + 7919)
    noisy = X + rng.normal(0.0, 1e-5, X.shape)
    measured = assess_skill(noisy, cal.trainee, DT).phi
    assert abs(measured - skill) <= 0.01
    assert rmse(cal.trainee, noisy) == pytest.approx(dev, rel=0.05)


def test_calibration_refuses_unreachable_targets():
    X = expert_trajectory("circle", 20.0)
    with pytest.raises(ValueError, match="reachable range"):
        calibrate_trainee(X, 0.999, 0.02)
    with pytest.raises(ValueError, match="target_skill"):
        calibrate_trainee(X, 1.5, 0.01)


def test_learning_model():
    m = LearningModel(learning_rate=0.02, initial_skill=0.4)
    sigma = m.advance(0.4, np.full(100_000, 1.0), DT)  # 100 s at full authority
    assert np.all(np.diff(sigma) > 0) and sigma[-1] < 1.0
    assert 1 - sigma[-1] == pytest.approx(0.6 * np.exp(-0.02 * 100), rel=1e-9)
    assert np.all(m.advance(0.4, np.zeros(10), DT) == 0.4)  # no authority, no practice
    assert m.gap(0.4) == pytest.approx(1.0) and m.gap(1.0) == 0.0
    with pytest.raises(ValueError, match="initial_skill"):
        LearningModel(initial_skill=1.0)


def test_white_noise_is_rngs_normal_bit_for_bit():
    from shared_control.operators import white_noise

    compared = 0
    for seed, sigma, shape in ((0, 1e-5, (2, 1000, 3)), (5, 0.3, (7,)), (9, 2.0, (4, 5)), (3, 0.0, (6,))):
        ref = np.random.default_rng(seed)
        a = ref.normal(0.0, sigma, shape)
        rng = np.random.default_rng(seed)
        b = white_noise(rng, sigma, shape)
        assert b.shape == a.shape and np.array_equal(a.view(np.int64), b.view(np.int64))
        assert rng.random() == ref.random()  # the generator is left where rng.normal leaves it
        compared += a.size
    assert compared == 6000 + 7 + 20 + 6
    with pytest.raises(ValueError, match="sigma"):  # as rng.normal refuses a negative scale
        white_noise(np.random.default_rng(0), -1e-5, (3,))
