import numpy as np
import pytest

from shared_control.robot import IiwaModel, LinearSlaveModel, SlaveConfig, SlaveRobot

DT = 1e-3


@pytest.fixture(scope="module")
def model():
    return IiwaModel()


def test_limits_from_the_data_sheet(model):
    assert model.nq == 7
    assert np.allclose(np.degrees(model.q_max), [170, 120, 170, 120, 170, 120, 175])
    assert np.allclose(np.degrees(model.v_max), [85, 85, 100, 75, 130, 135, 135])
    assert np.allclose(model.tau_max, [320, 320, 176, 176, 110, 40, 40])


def test_fk_straight_up_and_a_bent_pose(model):
    # straight up: 360 + 420 + 400 + 126 mm
    assert np.allclose(model.ee_position(np.zeros(7)), [0, 0, 1.306], atol=1e-12)
    # A2 at +90°: the arm lies along +x from the shoulder at 0.36 m height (rotation about +y)
    q = np.zeros(7)
    q[1] = np.pi / 2
    assert np.allclose(model.ee_position(q), [0.946, 0, 0.36], atol=1e-12)
    # A4 at +90° (axis −y): the forearm and hand point along −x from the elbow at 0.78 m
    q = np.zeros(7)
    q[3] = np.pi / 2
    assert np.allclose(model.ee_position(q), [-0.526, 0, 0.78], atol=1e-12)


def test_jacobian_against_finite_differences_on_the_manifold(model):
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = rng.uniform(model.q_min * 0.8, model.q_max * 0.8)
        J = model.jacobian(q)
        h = 1e-6
        for k in range(7):
            dq = np.zeros(7)
            dq[k] = h
            fd = (model.ee_position(model.integrate(q, dq)) - model.ee_position(model.integrate(q, -dq))) / (2 * h)
            assert np.allclose(J[:3, k], fd, atol=1e-7)


def test_manipulability_vanishes_when_straight(model):
    assert model.manipulability(np.zeros(7)) < 1e-9
    assert model.manipulability(np.array(SlaveConfig().home_q)) > 0.05


def test_ik_reaches_reachable_targets_within_0p1mm():
    robot = SlaveRobot()
    rng = np.random.default_rng(2)
    for _ in range(5):
        target = rng.uniform(-0.08, 0.08, 3)
        out = robot.track_block(np.tile(target, (600, 1)))
        assert np.linalg.norm(out[-1] - target) < 1e-4
        assert robot.model.within_limits(robot.q)


def test_ik_never_leaves_the_joint_limits_outside_the_workspace():
    robot = SlaveRobot()
    for target in ([1.5, 0, 0], [0, 0, 1.2], [-0.6, -0.6, -0.6]):
        path = np.linspace(0, 1, 3000)[:, None] * np.array(target)
        out = robot.track_block(path)
        assert robot.model.within_limits(robot.q)
        assert np.isfinite(out).all()
        assert (~robot.reachable).any()  # reported as unreachable


def test_tracking_error_at_scenario_speed_below_0p5mm():
    robot = SlaveRobot()
    t = np.arange(0, 6, DT)
    X = np.stack([0.05 * np.sin(2 * np.pi * 0.25 * t), 0.05 * (np.cos(2 * np.pi * 0.25 * t) - 1),
                  0.02 * np.sin(2 * np.pi * 0.5 * t)], 1)
    out = robot.track_block(X)
    assert np.abs(out - X).max() < 5e-4
    assert robot.reachable.all()


def test_linear_model_fits_the_pinocchio_slave():
    robot = SlaveRobot()
    t = np.arange(0, 4, DT)
    X = np.stack([0.04 * np.sin(2 * np.pi * 0.4 * t), 0.03 * np.sin(2 * np.pi * 0.3 * t), 0 * t], 1)
    out = robot.track_block(X)
    lin = LinearSlaveModel.fit(X, out)
    assert 0.0 <= lin.pole < 1.0
    pred = LinearSlaveModel(lin.pole).track_block(X)
    assert np.sqrt(np.mean((pred - out) ** 2)) <= np.sqrt(np.mean((X - out) ** 2)) + 1e-12
    # blocks of any size give the same output
    m = LinearSlaveModel(0.3)
    whole = m.track_block(X)
    m.reset()
    parts = np.concatenate([m.track_block(X[i : i + 7]) for i in range(0, X.shape[0], 7)])
    assert np.allclose(parts, whole, atol=1e-15)
    assert lin.transfer_function.dt == DT


def test_config_validation():
    with pytest.raises(ValueError, match="gain·dt"):
        SlaveConfig(gain=2000.0)
    with pytest.raises(ValueError, match="rotation"):
        SlaveConfig(rotation=((2.0, 0, 0), (0, 1, 0), (0, 0, 1)))
    with pytest.raises(ValueError, match="pole"):
        LinearSlaveModel(pole=1.0)
