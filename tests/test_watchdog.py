import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safety import InputWatchdog, WatchdogConfig, default_layers
from shared_control import ArrayDevice, ConstantPolicy, SessionConfig, TrainingSession
from shared_control.continuity import command_steps
from shared_control.settings import DEFAULT_SETTINGS


def _screen(t, x):
    wd = InputWatchdog()
    ok_e, ok_t, events = wd.screen(t, np.zeros_like(x), t, x)
    return ok_t, events


def test_each_check():
    t = np.arange(10) * 1e-3
    x = np.zeros((10, 3))
    x[2] = np.nan
    x[4, 0] = 0.5  # outside the ±0.12 m box
    ok, ev = _screen(t, x)
    assert not ok[2] and not ok[4] and ok.sum() == 8
    assert any("non-finite" in e for e in ev) and any("outside the workspace" in e for e in ev)
    t2 = t.copy()
    t2[6] = t2[3]  # out of order
    ok, ev = _screen(t2, np.zeros((10, 3)))
    assert not ok[6] and any("out-of-order" in e for e in ev)
    t3 = t.copy()
    t3[5:] += 0.2  # a jump
    ok, ev = _screen(t3, np.zeros((10, 3)))
    assert not ok[5] and ok[6] and any("time jump" in e for e in ev)
    t4 = np.concatenate([t[:3], np.full(20, t[2]), t[3:] + 0.02])  # frozen for 20 samples
    ok, ev = _screen(t4, np.zeros((t4.size, 3)))
    assert ok[:8].all() and not ok[10] and any("stale" in e for e in ev)


def test_a_position_jump_is_screened_the_same_in_block_and_per_sample_form():
    cfg = WatchdogConfig()
    dt = DEFAULT_SETTINGS.dt
    reach = cfg.max_speed * dt
    rng = np.random.default_rng(5)
    where = set()
    for _ in range(20):
        n = 60
        t = np.arange(n) * dt
        steps = rng.uniform(0.0, 0.9, size=(n, 1)) * reach * np.array([[1.0, 0.0, 0.0]])
        k = int(rng.integers(5, n - 5))
        steps[k, 0] = rng.uniform(1.05, 40.0) * reach  # a glitch: faster than any hand
        x = np.cumsum(steps, axis=0) - 0.05
        x[k + 1 :] -= steps[k]  # it comes back at once: the path goes on from before it
        ok_block, ev = _screen(t, x)
        wd = InputWatchdog()
        ok_one = [wd.screen_one(t[j], np.zeros(3), t[j], x[j])[1] for j in range(n)]
        # oracle: each sample against the last accepted one, reach scaled by the time since it
        want, last = [], 0
        for j in range(n):
            good = j == 0 or np.linalg.norm(x[j] - x[last]) <= reach * (j - last)
            want.append(good)
            last = j if good else last
        assert ok_block.tolist() == want == ok_one
        assert not want[k] and all(want[:k]) and "position jump" in " ".join(ev)
        where.add(k)
    assert len(where) >= 12  # glitches early, late and in between, each held to the oracle


def test_config_validation():
    with pytest.raises(ValueError):
        WatchdogConfig(stale_timeout=0.0)
    with pytest.raises(ValueError):
        WatchdogConfig(workspace=(0.1, -1.0, 0.1))
    with pytest.raises(ValueError, match="max_speed"):
        WatchdogConfig(max_speed=0.0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 0.3), st.booleans())
def test_no_nan_ever_reaches_the_command(seed, p_bad, safety_on):
    rng = np.random.default_rng(seed)
    n = 1500
    XE = np.cumsum(rng.normal(size=(n, 3)) * 1e-4, axis=0)
    XT = XE + rng.normal(size=(n, 3)) * 1e-3
    bad = rng.random(n) < p_bad
    XT[bad] = rng.choice([np.nan, np.inf, -np.inf], size=(int(bad.sum()), 1))
    layers = default_layers(0.002) if safety_on else []
    s = TrainingSession(SessionConfig(rmse_limit=0.002), ArrayDevice(XE), ArrayDevice(XT),
                        policy=ConstantPolicy(1.0), safety=layers)
    s.run()
    log = s.log()
    assert np.isfinite(log["fused"]).all() and np.isfinite(log["output"]).all()
    assert np.all((log["omega"] >= 0.0) & (log["omega"] <= 1.0))
    # a bad trainee sample is bridged (the deviation held), never a jump of the command
    assert command_steps(log["fused"], log["reference"], 1e-3, s.config.continuity)["breaches"] == 0


def test_a_bad_expert_sample_stops_the_session_with_a_reason():
    n = 2000
    XE = np.zeros((n, 3))
    t = np.arange(n) * 1e-3
    t_bad = t.copy()
    t_bad[1200] = t[1100]  # the expert's clock runs backwards
    expert = ArrayDevice(XE, t=t_bad)
    s = TrainingSession(SessionConfig(rmse_limit=0.002), expert, ArrayDevice(XE + 1e-4),
                        policy=ConstantPolicy(1.0), safety=[InputWatchdog()])
    s.run()
    assert s.stopped and "expert console sample 1200" in s.stop_reason
    assert np.isfinite(s.log()["fused"]).all()


def test_in_a_session_the_watchdog_takes_the_sessions_sample_period():
    from safety import default_layers
    from shared_control import ArrayDevice, SessionConfig, TrainingSession

    layers = default_layers(0.002)
    dog = layers[0]
    assert isinstance(dog, InputWatchdog) and dog.config.dt is None  # none of its own: the session's
    x = np.zeros((600, 3))
    s = TrainingSession(SessionConfig(rmse_limit=0.002, dt=2e-3, window=0.5), ArrayDevice(x, dt=2e-3),
                        ArrayDevice(x + 0.001, dt=2e-3), policy=lambda o: 0.5, safety=layers)
    assert dog.config.dt == 2e-3 and dog.config.stale_timeout >= 2e-3
    s.run(2)
    assert not s.stopped and len(s.windows) == 2 and not any("stale" in e for _, e in s.events)
