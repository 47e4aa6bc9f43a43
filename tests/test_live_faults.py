"""Station and server as separate parties over loopback, under faults (protocol v4's fault tests; bounded):
loss and jitter, a flood of forged decisions, a paused server, a killed server."""

import json
import shutil
import signal
import subprocess
import sys
import time

import pytest
from loopback import decided_session, paused_server_session

from live import protocol as P
from live.station import build_station

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="needs a C compiler")


def test_five_percent_loss_and_jitter_cost_little_authority():
    # unpaced, each window waiting for its decision (--pace lockstep): the same loss and re-sending, in a second
    # (the real-time decision latency is test_live_server's real-time session and bench_station's)
    clean = decided_session(6.0, seed=1, pace="lockstep")
    lossy = decided_session(6.0, loss=0.05, jitter=0.0005, seed=1, pace="lockstep")
    assert lossy["relay_dropped"]["up"] > 20 and lossy["relay_dropped"]["down"] > 0  # it did drop, both ways
    assert clean["violations"] == 0 and lossy["violations"] == 0
    assert clean["decisions_applied"] >= 4 and lossy["decisions_applied"] >= 4  # re-sent until acknowledged
    assert abs(clean["mean_omega"] - lossy["mean_omega"]) <= 0.05  # v1 fell from 0.758 to 0.009 at 5 % loss


def test_a_flood_of_forged_decisions_changes_nothing():
    clean = decided_session(4.0, seed=2, pace="lockstep")
    attacked = decided_session(4.0, seed=2, flood_hz=20000.0, pace="lockstep")
    assert attacked["forged_sent"] > 2000  # up to 20 kHz for the (unpaced) session
    d = attacked["dropped"]
    assert d["forged"] > 0 and d["wrong_session"] > 0 and d["truncated"] > 0
    assert attacked["forged_accepted"] == 0 and attacked["decisions_refused"] == 0
    assert attacked["violations"] == 0 and attacked["decisions_applied"] == clean["decisions_applied"]
    assert abs(attacked["mean_omega"] - clean["mean_omega"]) < 0.02  # the same session, attacked or not


def test_a_paused_server_costs_windows_not_safety(tmp_path):
    log = tmp_path / "paused.csv"
    s = paused_server_session(9.0, pause_at=3.0, pause_s=3.0, log=str(log))
    assert s["ticks"] == 9000 and s["violations"] == 0 and not s["server_silent"]  # 3 s < the 5 s timeout
    assert s["decision_timeouts"] >= 1 and s["decisions_applied"] >= 4  # decisions before the pause and after it
    # (its period under the pause is measured in bench/bench_station.py, not asserted here)
    omega = [float(r.split(",")[14]) for r in log.read_text().splitlines()[1:]]
    assert len(omega) == 9000
    assert max(omega[4300:6000]) == 0.0  # expert only from within a window of the pause (3 s to 6 s) ...
    assert max(omega[8000:]) > 0.3  # ... and the trainee's authority back after it


def test_a_killed_server_leaves_the_station_expert_only_to_the_end_with_its_log(tmp_path):
    key_file = P.write_key(tmp_path / "k.key")
    proc = subprocess.Popen([sys.executable, "-m", "dualtrain.cli", "serve", "--key", str(key_file),
                             "--port", "0", "--constant", "0.8", "--idle-timeout", "30"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    addr = proc.stdout.readline().split("udp://")[1].split(";")[0]
    log = tmp_path / "killed.csv"
    st = subprocess.Popen([str(build_station()), "--server", addr, "--key", str(key_file), "--seconds", "5",
                           "--server-timeout", "1", "--log", str(log)], stdout=subprocess.PIPE, text=True)
    time.sleep(2.5)
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    out, _ = st.communicate(timeout=30)
    s = json.loads(out.strip().splitlines()[-1])
    assert s["ticks"] == 5000 and s["server_silent"] == 1 and s["stop_reason"] == "server silent"
    assert s["violations"] == 0 and s["decisions_applied"] >= 1
    rows = log.read_text().splitlines()
    assert len(rows) == 5001  # the whole session logged, header included
    assert max(float(r.split(",")[14]) for r in rows[-500:]) == 0.0  # expert only to the end


def test_a_restarted_station_gets_a_new_session_and_a_replayed_hello_displaces_nothing(tmp_path):
    import threading

    from lossy_relay import LossyRelay

    from live.server import DecisionServer
    from shared_control import ConstantPolicy

    key_file = P.write_key(tmp_path / "k.key")
    key = P.read_key(key_file)
    srv = DecisionServer(key, ConstantPolicy(0.8))
    th = threading.Thread(target=srv.serve, kwargs={"timeout": 40, "idle_timeout": 8}, daemon=True)
    th.start()
    host, port = srv.address
    args = ["--server", f"{host}:{port}", "--key", str(key_file)]
    with LossyRelay(srv.address, record=50) as relay:  # an eavesdropper records the first station's datagrams
        rh, rp = relay.address
        first = subprocess.Popen([str(build_station()), "--server", f"{rh}:{rp}", "--key", str(key_file),
                                  "--seconds", "60", "--pace", "lockstep"], stdout=subprocess.PIPE, text=True)
        while srv.stats.telemetry < 150:  # a window and a half streamed (unpaced: 60 s would take a few)
            time.sleep(0.02)
        first.kill()  # a crash: no BYE, its numbering lost
        first.wait(10)
    old_session = srv.stats.session
    replayed = [d for d in relay.recorded if d[3] in (P.HELLO, P.ANSWER)]
    assert {d[3] for d in replayed} == {P.HELLO, P.ANSWER}
    # a replay of the old HELLO and ANSWER while the next station streams must not take the server from it
    second = subprocess.Popen([str(build_station()), *args, "--seconds", "4", "--pace", "lockstep"],
                              stdout=subprocess.PIPE, text=True)
    while second.poll() is None:  # replayed again and again while the next station is served
        for d in replayed:
            srv.sock.sendto(d, srv.address)
        time.sleep(0.05)
    out, _ = second.communicate(timeout=30)
    th.join(15)
    srv.close()
    s = json.loads(out.strip().splitlines()[-1])
    assert srv.stats.sessions == 2 and srv.stats.session != old_session  # the restarted station was served
    assert s["decisions_applied"] >= 2 and s["violations"] == 0 and not s["server_silent"]
