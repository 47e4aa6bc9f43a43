"""dualtrain-station, the C program: built warning-free, its loop equal to the Python session's tick, its errors."""

import shutil

import numpy as np
import pytest

from live.station import build_station, run_station
from rtcore import lib
from safety import FilterConfig, InputWatchdog, RmseBudgetGuard
from shared_control import ConstantPolicy, get_scenario
from shared_control.recording import Session, load_session, save_session
from shared_control.session import ArrayDevice, SessionConfig, TrainingSession

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="needs a C compiler")


def _log(path):
    return np.genfromtxt(path, delimiter=",", names=True)


def test_a_synthetic_session_runs_at_1khz_and_logs_every_sample(tmp_path):
    log = tmp_path / "station.csv"
    rc, summary, err = run_station(["--omega", "0.8", "--seconds", "2", "--log", str(log)], timeout=30)
    assert rc == 0, err
    assert summary["ticks"] == 2000 and summary["windows"] == 2 and summary["violations"] == 0
    assert summary["stop_reason"] == "consoles ended" and 1.9 < summary["wall_s"] < 10.0
    L = _log(log)
    assert L.size == 2000 and np.array_equal(L["tick"], np.arange(2000))
    w = L["omega"]
    assert np.all((w >= 0.0) & (w <= 0.8 + 1e-12)) and w[-1] == pytest.approx(0.8)  # ramped up to ζ·ω̂
    for axis in "xyz":  # Eq. (1): X_R = X_E + ω (X_T − X_E), with the deviation the core used
        fused = L[f"expert_{axis}"] + w * (L[f"trainee_{axis}"] - L[f"expert_{axis}"])
        np.testing.assert_allclose(L[f"command_{axis}"], fused, atol=1e-8)


class _InWindowFilter:
    """The filter's re-projection inside the window alone (no projection at the window's start), as a station
    with --omega runs it: a rule of the core."""

    def attach(self, core) -> None:
        f = FilterConfig()
        core.attach_filter(f.reproject_period, f.reproject_memory, f.reproject_margin, f.reproject_tolerance,
                           f.reproject_hysteresis, f.reproject_peak_growth, f.reproject_lookahead)


@pytest.mark.parametrize("filtered", [False, True])
def test_the_station_loop_equals_the_python_session_tick_on_a_recorded_case(tmp_path, filtered):
    # the same samples through the station program and through TrainingSession.tick (watchdog and guard, and the
    # filter's re-projection inside the window, a constant decision): the same core, so the same authority and
    # command at every sample
    sc = get_scenario("I-1")
    tr = sc.generate()
    n = 3000
    path = tmp_path / "i1.csv"
    save_session(Session(t=tr.t[:n], expert=np.asarray(tr.expert)[:n], trainee=np.asarray(tr.trainee)[:n]), path)
    log = tmp_path / "station.csv"
    rc, summary, err = run_station(["--source", f"replay:{path}", "--omega", "1", "--eps", str(sc.rmse_limit),
                                    "--log", str(log), "--pace", "none"]
                                   + ([] if filtered else ["--reproject-period", "0"]), timeout=30)
    assert rc == 0, err
    L = _log(log)
    assert L.size == n and summary["violations"] == 0
    cfg = SessionConfig(rmse_limit=sc.rmse_limit, dt=sc.dt, window=sc.window, initial_omega=0.0)
    rec = load_session(path)  # the samples as the station read them (the CSV keeps 10 significant digits)
    XE, XT = rec.expert, rec.trainee
    layers = [InputWatchdog(), RmseBudgetGuard()] + ([_InWindowFilter()] if filtered else [])
    s = TrainingSession(cfg, ArrayDevice(XE), ArrayDevice(XT), policy=ConstantPolicy(1.0), safety=layers)
    commands = np.array([s.tick(tr.t[k], XE[k], tr.t[k], XT[k]) for k in range(n)])
    omega = s.log()["omega"]
    assert np.count_nonzero(omega < 1.0 - 1e-9) > 100  # the ramp-up and the guard's (or filter's) cuts were compared
    flags = s.log()["flags"].astype(int)
    assert ((flags & lib.DT_RT_FILTER) != 0).sum() > (100 if filtered else -1) and summary["filter_samples"] == (
        (flags & lib.DT_RT_FILTER) != 0).sum()
    # the station's log writes ω with 6 decimals
    np.testing.assert_allclose(L["omega"], omega, atol=1e-6)
    np.testing.assert_allclose(np.column_stack([L["command_x"], L["command_y"], L["command_z"]]), commands,
                               atol=1e-8)


def test_bad_options_and_an_existing_log_are_refused_with_a_clear_message(tmp_path):
    exe = build_station()
    assert exe.exists()
    rc, _, err = run_station(["--omega", "1.5"], timeout=10)
    assert rc == 2 and "--omega must be a number in [0, 1]" in err
    rc, _, err = run_station(["--seconds", "1"], timeout=10)
    assert rc == 2 and "--server" in err and "--omega" in err
    rc, _, err = run_station(["--omega", "1", "--source", "replay:" + str(tmp_path / "missing.csv")], timeout=10)
    assert rc == 2 and "missing.csv" in err
    log = tmp_path / "kept.csv"
    log.write_text("recorded\n")
    rc, _, err = run_station(["--omega", "1", "--seconds", "0.1", "--log", str(log)], timeout=10)
    assert rc == 2 and "may exist" in err and log.read_text() == "recorded\n"  # never replaced
    bad = tmp_path / "bad.csv"
    bad.write_text("t,expert_x,expert_y,expert_z,trainee_x,trainee_y\n0,0,0,0,0,0\n")
    rc, _, err = run_station(["--omega", "1", "--source", f"replay:{bad}"], timeout=10)
    assert rc == 2 and "missing column(s) trainee_z" in err
