"""The one settings block: defined once, embedded by every config, the C core's table equal to it."""

import inspect
import math
from dataclasses import fields, replace

import pytest

from rtcore import ffi, lib
from safety import RmseBudgetGuard, WatchdogConfig
from shared_control import SessionConfig, get_scenario
from shared_control.continuity import ContinuityConfig
from shared_control.rig import RigProfile
from shared_control.settings import DEFAULT_SETTINGS, Settings, SettingsError, tighter_rmse_limit


def test_the_c_cores_defaults_are_the_settings_defaults():
    core = ffi.new("dt_rt_core *")
    lib.dt_rt_core_defaults(core)
    s = Settings()
    assert (core.dt, core.window_samples, core.rmse_limit) == (s.dt, s.window_samples, s.rmse_limit)
    assert (core.authority.max_authority, core.authority.rate_limit) == (s.max_authority, s.rate_limit)
    assert core.decision_timeout == s.decision_timeout
    assert list(core.watch.workspace) == list(s.workspace) and core.watch.dt == s.dt
    compared = 0
    for f in fields(ContinuityConfig):
        assert getattr(core.contract, f.name) == getattr(s.continuity, f.name), f.name
        compared += 1
    w = WatchdogConfig()
    assert (core.watch.stale_timeout, core.watch.max_gap, core.watch.max_speed) == (w.stale_timeout, w.max_gap,
                                                                                     w.max_speed)
    guard = inspect.signature(RmseBudgetGuard).parameters
    assert core.guard.reserve_margin == guard["reserve_margin"].default
    assert core.guard.memory == guard["memory"].default and core.guard.budget_margin == guard["budget_margin"].default
    assert compared == 6


def test_a_config_embeds_the_block_and_keeps_the_old_keywords():
    c = SessionConfig(rmse_limit=0.003, dt=2e-3, window=0.5, reference="desired")
    assert c.settings == replace(DEFAULT_SETTINGS, rmse_limit=0.003, dt=2e-3, window=0.5)
    assert (c.rmse_limit, c.dt, c.window, c.window_samples, c.reference) == (0.003, 2e-3, 0.5, 250, "desired")
    d = replace(c, rmse_limit=0.001)  # replace() takes the old names too
    assert d.settings.rmse_limit == 0.001 and d.settings.dt == 2e-3 and d.reference == "desired"
    assert replace(c, initial_omega=0.5).settings is c.settings  # embedded, not copied field by field
    sc = get_scenario("II-2")
    assert sc.rmse_limit == sc.settings.rmse_limit == 0.0015 and sc.dt == sc.settings.dt
    assert replace(sc, dt=2e-3).settings.dt == 2e-3
    rig = RigProfile(settings=replace(DEFAULT_SETTINGS, dt=2e-3))
    assert rig.rate_hz == pytest.approx(500.0) and rig.rmse_limit_cm is None  # ε not fixed: each task's own


def test_a_bad_setting_is_refused_naming_the_config_and_the_field():
    with pytest.raises(ValueError, match=r"SessionConfig.window must hold at least one sample period"):
        SessionConfig(dt=0.04, window=0.01)
    with pytest.raises(ValueError, match=r"SessionConfig.rmse_limit must be a number in \[1e-07, 1\] m"):
        SessionConfig(rmse_limit=math.inf)
    with pytest.raises(SettingsError, match=r"rate_limit must be a number") as e:
        Settings(rate_limit=True)  # a boolean is not a rate
    assert e.value.field == "rate_limit"
    with pytest.raises(SettingsError, match="workspace"):
        Settings(workspace=(0.1, 0.1))
    with pytest.raises(SettingsError, match="10\\^6 samples"):
        Settings(dt=1e-5, window=100.0)


def test_a_layer_may_only_tighten_eps():
    assert tighter_rmse_limit(None, 0.002, "X") == 0.002
    assert tighter_rmse_limit(0.001, 0.002, "X") == 0.001
    with pytest.raises(ValueError, match="X.rmse_limit 0.003 m would loosen the session's ε 0.002 m"):
        tighter_rmse_limit(0.003, 0.002, "X")


def test_differences_name_each_setting_that_disagrees():
    a = Settings()
    b = replace(a, rate_limit=2.0, workspace=(0.12, 0.2, 0.12), continuity=ContinuityConfig(v_max=0.3))
    diff = a.differences(b)
    assert diff == ["rate_limit 2 (here 1)", "continuity.v_max 0.3 (here 0.25)", "workspace.y 0.2 (here 0.12)"]
    assert a.differences(replace(a)) == []
