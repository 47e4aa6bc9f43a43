import shutil
import subprocess
from pathlib import Path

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


def _running_mean_oracle(x, size):
    # scipy.ndimage.uniform_filter1d(mode="nearest") written out: the ends extended by the edge values, the first
    # window summed in order, then a running sum, each output that sum over the size
    head = size // 2
    ext = np.concatenate([np.full(head, x[0]), x, np.full(size - head - 1, x[-1])])
    out, acc = np.empty_like(x), 0.0
    for j in range(size):
        acc += ext[j]
    out[0] = acc / size
    for i in range(1, len(x)):
        acc += ext[i + size - 1] - ext[i - 1]
        out[i] = acc / size
    return out


def _gain_oracle(x, window):
    # the two passes of equalizing_gain, each row's squared norm in numpy einsum's order
    if x.shape[1] == 3:
        q = (x[:, 0] * x[:, 0] + x[:, 2] * x[:, 2]) + x[:, 1] * x[:, 1]
    else:
        q = np.einsum("ij,ij->i", x, x)
    half, quarter, gain = max(window // 2, 1), max(window // 4, 1), np.ones(len(q))
    for _ in range(2):
        ms = _running_mean_oracle(gain * gain * q, half)
        gain = gain * _running_mean_oracle(1.0 / np.sqrt(np.maximum(ms, 1e-300)), quarter)
    return gain


def test_gain_and_mix_in_c_equal_the_numpy_forms_to_the_bit():
    """dt_sig_equalizing_gain and dt_sig_mix against the numpy and scipy references, and both against an oracle
    written out here, on edge sizes, windows longer than the signal, zero rows, tiny values and missing samples."""
    from shared_control.operators import (
        equalizing_gain,
        equalizing_gain_reference,
        mix_deviations,
        mix_deviations_reference,
    )

    rng = np.random.default_rng(7)
    compared = 0
    for n in (1, 2, 3, 5, 37, 1000, 3001):
        for window in (1, 2, 3, 4, 7, 100, 1000, 5000):
            for dims in (1, 2, 3):
                x = rng.standard_normal((n, dims)) * rng.uniform(0.0, 3.0, (n, dims))
                if n > 4:
                    x[n // 2], x[2] = 0.0, 1e-170  # a zero row and a tiny one, in a finite signal
                c = equalizing_gain(x, window)
                assert np.isfinite(c).all() and np.array_equal(c, equalizing_gain_reference(x, window))
                if n <= 1000 and window <= 1000:
                    assert np.array_equal(c, _gain_oracle(x, window))
                compared += 1
            a, b = rng.standard_normal((n, 3)), rng.standard_normal((n, 3))
            for equalize in (None, window):
                m = mix_deviations(a, b, 0.7, equalize)
                assert np.array_equal(m, mix_deviations_reference(a, b, 0.7, equalize))
                compared += 1
    assert compared == 7 * 8 * 5
    # a missing sample: NaN from it on, as the references have it
    x = rng.standard_normal((300, 3))
    x[100] = np.nan
    c = equalizing_gain(x, 40)
    assert np.array_equal(c, equalizing_gain_reference(x, 40), equal_nan=True) and np.isfinite(c[:70]).all()
    # what the C passes do not take goes to the references: other widths, other dtypes, other layouts (whose rows
    # einsum sums in another order)
    x = rng.standard_normal((500, 4))
    assert np.array_equal(equalizing_gain(x, 100), equalizing_gain_reference(x, 100))
    for v in (rng.standard_normal((1000, 3))[::2], np.asfortranarray(rng.standard_normal((500, 3))),
              rng.standard_normal((500, 6))[:, ::2]):
        assert np.array_equal(equalizing_gain(v, 100), equalizing_gain_reference(v, 100))
        assert np.array_equal(mix_deviations(v, v, 0.3, 100), mix_deviations_reference(v, v, 0.3, 100))


def test_the_references_keep_the_dtypes_they_had():
    """float32 shapes: the gain is float64 and an equalized mix comes back float64 (an unequalized one float32), as
    the forms before the in-place rewrite gave them; integer rows are taken too."""
    from scipy.ndimage import uniform_filter1d

    from shared_control.operators import equalizing_gain, mix_deviations

    def old_gain(x, window):  # the form before it (the oracle of dtypes and values)
        q = np.einsum("ij,ij->i", x, x)
        gain = np.ones(x.shape[0])
        for _ in range(2):
            ms = uniform_filter1d(gain * gain * q, size=max(window // 2, 1), mode="nearest")
            gain = gain * uniform_filter1d(1.0 / np.sqrt(np.maximum(ms, 1e-300)), size=max(window // 4, 1),
                                           mode="nearest")
        return gain

    rng = np.random.default_rng(3)
    f = rng.standard_normal((400, 3)).astype(np.float32)
    g = equalizing_gain(f, 50)
    assert g.dtype == np.float64 and np.array_equal(g, old_gain(f, 50))
    i = rng.integers(-5, 5, (400, 3))
    assert np.array_equal(equalizing_gain(i, 50), old_gain(i, 50))
    m = mix_deviations(f, f, 0.3, 50)
    x = np.float32(np.cos(0.3)) * f + np.float32(np.sin(0.3)) * f
    x = x * old_gain(x, 50)[:, None]
    assert m.dtype == np.float64 and np.allclose(m, x / np.sqrt(np.mean(np.sum(x * x, axis=1))), rtol=1e-12)
    assert mix_deviations(f, f, 0.3).dtype == np.float32


def test_equalized_mix_is_level_from_window_to_window():
    from shared_control.operators import mix_deviations
    from shared_control.scenarios import _task_material, window_rmse

    _, D_s, D_r = _task_material("circle", 60.0, DT, 0)
    for theta in (0.1, 0.8, 1.4):  # 1 s windows: the raw mix's spread 0.10-0.35 of its largest, equalized 0.85-0.96
        w = window_rmse(mix_deviations(D_s, D_r, theta, 1000), 1000)
        raw = window_rmse(mix_deviations(D_s, D_r, theta), 1000)
        assert abs(np.sqrt(np.mean(w**2)) - 1.0) < 1e-9  # unit RMS
        assert np.percentile(w, 5) > 0.8 * w.max() and np.percentile(raw, 5) < 0.4 * raw.max()


def test_expert_drift_is_the_drift_of_the_padded_rows():
    """expert_drift equalizes and scales its drift along z alone: the same bits as doing it on the (N, 3) rows."""
    from shared_control.operators import band_limited_noise, equalizing_gain_reference
    from shared_control.scenarios import expert_drift, window_rmse

    for seed, n, window in ((0, 20000, 1000), (3, 12345, 500)):
        rows = np.pad(band_limited_noise(np.random.default_rng(seed), n, 1, 0.3, DT), ((0, 0), (2, 0)))
        rows = rows * equalizing_gain_reference(rows, window)[:, None]
        want = rows / window_rmse(rows, window).max()
        got = expert_drift(np.random.default_rng(seed), n, window, DT)
        assert got.shape == (n, 3) and np.array_equal(got, want)


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
@pytest.mark.parametrize("sanitized", [False, True])
def test_the_signal_c_unit_tests_pass_warning_free_and_under_the_sanitizers(tmp_path, sanitized):
    # station/tests/test_signal.c: the analytical cases of dt_sig_*, with windows longer than the signal and
    # signals of one sample, under AddressSanitizer and UBSan too (no read or write out of bounds)
    from sanitizers import reported, sanitizer_flags

    root = Path(__file__).resolve().parent.parent
    exe = tmp_path / "test_signal"
    flags = sanitizer_flags(tmp_path) if sanitized else []
    subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off", *flags,
                    "-I", str(root / "station/include"), str(root / "station/src/dualtrain_signal.c"),
                    str(root / "station/tests/test_signal.c"), "-lm", "-o", str(exe)], check=True, capture_output=True)
    res = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and not reported(res.stderr), res.stdout + res.stderr
    assert " 0 failed" in res.stdout and int(res.stdout.split(" checks")[0].split()[-1]) > 100
