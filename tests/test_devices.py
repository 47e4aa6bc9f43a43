"""shared_control.devices: array replay (reads, time stamps, rewinding), the constant policy, a live console."""

import numpy as np
import pytest

from shared_control.devices import ArrayDevice, ConstantPolicy, LiveConsole


def test_an_array_device_replays_its_rows_in_reads_with_their_time_stamps():
    x = np.arange(30.0).reshape(10, 3)
    dev = ArrayDevice(x, dt=0.002)
    t1, x1 = dev.read(4)
    t2, x2 = dev.read(100)  # fewer at the end
    t3, x3 = dev.read(1)  # none when it is over
    assert np.array_equal(np.vstack([x1, x2]), x) and x3.shape == (0, 3) and t3.size == 0
    assert np.allclose(np.concatenate([t1, t2]), np.arange(10) * 0.002) and dev.remaining == 0
    dev.reset()
    assert dev.remaining == 10 and np.array_equal(dev.read(2)[1], x[:2])
    stamped = ArrayDevice(x, t=np.linspace(0, 1, 10))
    assert stamped.read(10)[0][-1] == 1.0


def test_bad_arrays_and_actions_are_refused():
    with pytest.raises(ValueError, match="shape"):
        ArrayDevice(np.zeros(5))
    with pytest.raises(ValueError):
        ConstantPolicy(1.5)
    assert ConstantPolicy(0.25)(np.zeros(3)) == 0.25


def test_a_live_console_cannot_be_read_its_samples_are_pushed():
    with pytest.raises(RuntimeError, match="push its samples with TrainingSession.tick"):
        LiveConsole("expert").read(1)
