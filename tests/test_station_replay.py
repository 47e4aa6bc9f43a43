"""The station's replay reads recordings as ``load_session`` does: the same refusals with the same messages, the
same samples after resampling onto the station's period (C vs numpy, held equal), on the shared files of
tests/recording_cases.py; and the station replays a 250 Hz planar recording at its rate."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from recording_cases import ACCEPTED, REFUSED
from sanitizers import reported, sanitizer_flags

from live.station import run_station
from shared_control.recording import SessionError, load_session, parse_column_map, resample

ROOT = Path(__file__).resolve().parents[1]
STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off"]
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@pytest.fixture(scope="module")
def dump(tmp_path_factory):
    exe = tmp_path_factory.mktemp("replay") / "replay_dump"
    subprocess.run(["gcc", *STRICT, "-I", str(ROOT / "station/include"), str(ROOT / "station/src/station_replay.c"),
                    str(ROOT / "station/tests/replay_dump.c"), "-lm", "-o", str(exe)], check=True, capture_output=True)
    return exe


def _write(tmp_path: Path, name: str, content: bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(content)
    return path


def _c(dump, path, dt=1e-3, columns=None, units=None):
    return subprocess.run([str(dump), str(path), repr(dt), columns or "-", units or "-"], capture_output=True,
                          text=True, timeout=30)


def _python(path, dt=1e-3, columns=None, units=None):
    return resample(load_session(path, units=units, columns=parse_column_map(columns)), 1.0 / dt)


def test_every_file_python_refuses_the_station_refuses_with_the_same_message(dump, tmp_path):
    compared = 0
    for name, fname, content, columns, units in REFUSED:
        path = _write(tmp_path, fname, content)
        with pytest.raises((SessionError, FileNotFoundError)) as exc:
            _python(path, columns=columns, units=units)
        res = _c(dump, path, columns=columns, units=units)
        assert res.returncode == 2, f"{name}: the station read it\n{res.stdout[:300]}"
        assert res.stderr.strip() == str(exc.value), name
        path.unlink()
        compared += 1
    for where in (tmp_path / "nothere.csv", tmp_path):  # no file; a directory
        with pytest.raises((SessionError, FileNotFoundError)) as exc:
            _python(where)
        assert _c(dump, where).stderr.strip() == str(exc.value)
        compared += 1
    assert compared == len(REFUSED) + 2 >= 48


@pytest.mark.parametrize("dt", [1e-3, 4e-3])
def test_every_file_python_reads_the_station_reads_to_the_same_samples(dump, tmp_path, dt):
    compared = 0
    for name, fname, content, columns, units in ACCEPTED:
        path = _write(tmp_path, fname, content)
        ref = _python(path, dt, columns, units)
        res = _c(dump, path, dt, columns, units)
        assert res.returncode == 0, f"{name}: {res.stderr}"
        head, *rows = res.stdout.splitlines()
        got = np.array([[float(v) for v in r.split(",")] for r in rows])
        rec = load_session(path, units=units, columns=parse_column_map(columns))
        assert f"rate_hz {1 / rec.dt!r}" in head or abs(float(head.split()[2]) * rec.dt - 1) < 1e-12, name
        assert got.shape == (ref.t.size, 10), name
        np.testing.assert_array_equal(got[:, 0], ref.t, err_msg=name)
        np.testing.assert_array_equal(got[:, 1:4], ref.expert, err_msg=name)
        np.testing.assert_array_equal(got[:, 4:7], ref.trainee, err_msg=name)  # NaN where missing, in both
        if ref.desired is not None:
            np.testing.assert_array_equal(got[:, 7:10], ref.desired, err_msg=name)
        compared += 1
    assert compared == len(ACCEPTED) >= 11


def test_the_station_replays_a_250_hz_planar_recording_at_its_rate_and_says_so(tmp_path):
    # 20 s of a built-in trainee, written planar at 250 Hz: the station resamples it to its 1 kHz (19 windows,
    # not 4 at the file's row rate) and its mean ω with a constant decision is the Python session's on the file
    from safety import InputWatchdog, RmseBudgetGuard
    from shared_control import ConstantPolicy, get_scenario
    from shared_control.session import ArrayDevice, SessionConfig, TrainingSession

    sc = get_scenario("II-1")
    tr = sc.generate()
    keep = np.arange(0, 20_000, 4)  # every 4th 1 kHz sample: 250 Hz
    e, x = np.asarray(tr.expert)[keep] * 1e3, np.asarray(tr.trainee)[keep] * 1e3  # mm
    path = tmp_path / "planar.csv"
    path.write_text("# units: mm\nt,expert_x,expert_y,trainee_x,trainee_y\n" + "".join(
        f"{t:.10g},{a[0]:.10g},{a[1]:.10g},{b[0]:.10g},{b[1]:.10g}\n" for t, a, b in zip(tr.t[keep], e, x)))
    rc, summary, err = run_station(["--source", f"replay:{path}", "--omega", "1", "--eps", str(sc.rmse_limit),
                                    "--reproject-period", "0", "--pace", "none"], timeout=60)
    assert rc == 0, err
    assert "recorded at 250 Hz and runs resampled to 1000 Hz" in err
    src = summary["source"]
    assert src["kind"] == "replay" and src["rate_hz"] == pytest.approx(250) and src["resampled"] is True
    rec = _python(path)
    assert src["rows"] == 5000 and src["samples"] == summary["ticks"] == rec.t.size == 19_997
    assert summary["windows"] == 19
    cfg = SessionConfig(rmse_limit=sc.rmse_limit, initial_omega=0.0)
    s = TrainingSession(cfg, ArrayDevice(rec.expert), ArrayDevice(rec.trainee), policy=ConstantPolicy(1.0),
                        safety=[InputWatchdog(), RmseBudgetGuard()])
    for k in range(rec.t.size):
        s.tick(rec.t[k], rec.expert[k], rec.t[k], rec.trainee[k])
    python_mean = float(np.mean(s.log()["omega"]))
    assert summary["mean_omega"] == pytest.approx(python_mean, abs=1e-6)  # the same samples, the same core
    assert summary["mean_omega"] > 0.3  # resampled (read at one row per tick it was 0.06)


def test_a_recording_that_changes_while_it_is_replayed_ends_the_replay_with_a_reason(dump, tmp_path):
    # the whole file is checked when it is opened and streamed as the session runs: rewritten in between (one
    # line longer than any may be, past the read buffer), the replay stops with a reason, reading nothing outside
    # its buffers (the suite's sanitizer build runs the same)
    path = tmp_path / "rec.csv"
    path.write_text("# units: mm\nt,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z\n"
                    + "".join(f"{k * 0.001:.4f},11.1,22.2,33.3,44.4,55.5,66.6\n" for k in range(40_000)))
    res = subprocess.run([str(dump), str(path), "0.001", "-", "-", "rewrite"], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 1 and "the recording changed while it was replayed" in res.stderr
    assert 0 < len(res.stdout.splitlines()) - 1 < 40_000  # what was read before the change, then the stop


def _sanitized(tmp_path) -> Path:
    """The replay reader built with AddressSanitizer and UBSan (the test skipped where gcc has no runtime)."""
    flags = sanitizer_flags(tmp_path)
    exe = tmp_path / "replay_dump_asan"
    subprocess.run(["gcc", *STRICT, *flags, "-I", str(ROOT / "station/include"),
                    str(ROOT / "station/src/station_replay.c"), str(ROOT / "station/tests/replay_dump.c"), "-lm",
                    "-o", str(exe)], check=True, capture_output=True)
    return exe


def test_the_replay_reader_reads_every_shared_file_clean_under_the_sanitizers(tmp_path):
    exe = _sanitized(tmp_path)
    runs = 0
    for name, fname, content, columns, units in REFUSED + ACCEPTED:
        path = _write(tmp_path, fname, content)
        for dt in (1e-3, 4e-3):
            res = _c(exe, path, dt, columns, units)
            assert res.returncode in (0, 2), f"{name}: {res.stderr[-600:]}"  # a sanitizer's report exits 1
            assert not reported(res.stderr), name
            runs += 1
        path.unlink()
    assert runs == 2 * (len(REFUSED) + len(ACCEPTED)) >= 110
