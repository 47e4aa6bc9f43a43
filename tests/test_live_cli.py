"""``dualtrain serve`` (the window-rate server) from the command line: what it refuses, and a whole session
decided by it for a station, with its decision log and summary."""

import json
import shutil
import subprocess
import sys

import pytest

from dualtrain.cli import build_parser, main
from live import protocol as P
from live.station import run_station

needs_cc = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="needs a C compiler")


def test_serve_explains_itself_and_refuses_bad_requests_before_listening(tmp_path, capsys):
    parser = build_parser()
    for sub, words in (("serve", ("UDP", "--agent", "--key", "--no-filter", "decisions.csv")),
                       ("bench", ("benchmarks.md", "--quick"))):
        with pytest.raises(SystemExit):
            parser.parse_args([sub, "--help"])
        out = capsys.readouterr().out
        assert all(w in out for w in words), sub
    key = P.write_key(tmp_path / "k.key")
    (tmp_path / "server.json").write_text("{}")
    assert main(["serve", "--key", str(key), "--port", "0", "--out", str(tmp_path), "--duration", "0.1"]) == 2
    assert "--force" in capsys.readouterr().err and (tmp_path / "server.json").read_text() == "{}"
    assert main(["serve", "--key", str(key), "--port", "0", "--agent", str(tmp_path / "no.safetensors")]) == 2
    assert "no.safetensors" in capsys.readouterr().err
    for flag, value in (("--constant", "1.5"), ("--duration", "nan"), ("--idle-timeout", "-1"), ("--port", "70000")):
        with pytest.raises(SystemExit) as e:
            main(["serve", "--key", str(key), flag, value])
        err = capsys.readouterr().err
        assert e.value.code == 2 and f"argument {flag}" in err and "must" in err, flag
    (tmp_path / "open.key").write_text("00" * 32)
    (tmp_path / "open.key").chmod(0o644)
    assert main(["serve", "--key", str(tmp_path / "open.key"), "--port", "0"]) == 2
    assert "group or others" in capsys.readouterr().err
    assert main(["serve", "--key", str(tmp_path), "--port", "0"]) == 2  # a directory
    assert "not a regular file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        parser.parse_args(["serve", "--key", str(key), "--protocol", "1"])
    assert e.value.code == 2


@needs_cc
def test_a_session_served_from_the_command_line_with_an_agent_is_logged_window_by_window(tmp_path):
    from rl.ddpg import DDPG

    agent = DDPG(3, 1).save(tmp_path / "agent.safetensors")
    key = P.write_key(tmp_path / "k.key")
    out = tmp_path / "served"
    proc = subprocess.Popen([sys.executable, "-m", "dualtrain", "serve", "--key", str(key), "--port", "0",
                             "--agent", str(agent), "--out", str(out), "--idle-timeout", "10", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "udp://" in line, proc.stderr.read()
        addr = line.split("udp://")[1].split(";")[0]
        rc, s, err = run_station(["--server", addr, "--key", str(key), "--seconds", "4", "--pace", "lockstep"],
                                 timeout=60)
        rest, _ = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert rc == 0, err
    summary = json.loads(rest.strip().splitlines()[-1])
    assert summary == json.loads((out / "server.json").read_text())
    assert summary["bye"]["ticks"] == 4000 and s["decisions_applied"] >= 3
    # windows 1-3 decided and applied; the decision for window 4 (after the session's end) may go unused
    assert s["decisions_applied"] <= summary["decisions_sent"] <= s["decisions_applied"] + 1
    rows = (out / "decisions.csv").read_text().splitlines()
    assert len(rows) == 1 + summary["decisions_sent"]
    targets = [float(r.split(",")[7]) for r in rows[1:]]
    assert all(0.0 <= w <= 1.0 for w in targets)


def test_sigterm_stops_the_server_cleanly_with_its_summary_written(tmp_path):
    import signal
    import time

    key = P.write_key(tmp_path / "k.key")
    out = tmp_path / "served"
    proc = subprocess.Popen([sys.executable, "-m", "dualtrain", "serve", "--key", str(key), "--port", "0",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "udp://" in proc.stdout.readline()
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        rest, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert json.loads((out / "server.json").read_text())["telemetry"] == 0
    assert (out / "decisions.csv").read_text().startswith("session,window")
    (tmp_path / "afile").write_text("x")
    r = subprocess.run([sys.executable, "-m", "dualtrain", "serve", "--key", str(key), "--out",
                        str(tmp_path / "afile")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "is a file, not a folder" in r.stderr and "Traceback" not in r.stderr
