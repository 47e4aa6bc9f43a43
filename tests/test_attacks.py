"""Hostile peers on the same host, on loopback (issue "trust on the wire and in the browser"): each test is named
after a finding of the hostile-input review and fails on the protocol-3 server and dashboard.

Wire: a recorded session replayed to a fresh server, old datagrams replayed into a live session, a squatter on
the server's port, a flood of junk, junk that kept an idle server up.  Browser: the control secret, idle
connections, the stream without the secret or from another origin, CSRF, oversized bodies, log injection, TLS.
Bounded: loopback only, each attack a few seconds, a few thousand datagrams or connections at most.
"""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import pytest
from lossy_relay import LossyRelay
from sanitizers import reported, sanitizer_flags

from live import protocol as P
from live.handshake import StationHandshake
from live.server import DecisionServer
from live.station import run_station
from shared_control import ConstantPolicy
from shared_control.settings import DEFAULT_SETTINGS

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="needs a C compiler")


def _serve(key, **kw):
    srv = DecisionServer(key, ConstantPolicy(0.8), **kw)
    th = threading.Thread(target=srv.serve, kwargs={"timeout": 30, "idle_timeout": 4}, daemon=True)
    th.start()
    return srv, th


def _station(srv_address, key_file, seconds=3, extra=()):
    host, port = srv_address
    rc, s, err = run_station(["--server", f"{host}:{port}", "--key", str(key_file), "--seconds", str(seconds),
                              "--pace", "lockstep", *extra], timeout=60)
    assert rc == 0, err
    return s


def _recorded_session(tmp_path, record: int):
    """A served 3 s session through an eavesdropping relay: the key file, the key, the station's summary and the
    first ``record`` datagrams the station sent."""
    key_file = P.write_key(tmp_path / "k.key")
    key = P.read_key(key_file)
    srv, th = _serve(key)
    with LossyRelay(srv.address, record=record) as relay:
        s = _station(relay.address, key_file)
    th.join(10)
    srv.close()
    return key_file, key, s, relay.recorded


def test_a_recorded_session_replayed_to_a_fresh_server_opens_nothing(tmp_path):
    # finding: a same-host recorder's HELLO/TELEMETRY/BYE, replayed to a fresh server with the same key, opened a
    # session with the attacker as its peer, and the old BYE ended it
    key_file, key, s, recorded = _recorded_session(tmp_path, 5000)
    assert s["decisions_applied"] >= 2 and len(recorded) > 300
    fresh, th2 = _serve(key)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.settimeout(0.2)
    for d in recorded:  # paced: the kernel's receive buffer is not what is tested here
        attacker.sendto(d, fresh.address)
        time.sleep(0.0005)
    replies = []
    try:
        while True:
            replies.append(attacker.recv(4096))
    except TimeoutError:
        pass
    fresh.stop()
    th2.join(10)
    fresh.close()
    attacker.close()
    st = fresh.stats
    assert st.sessions == 0 and st.telemetry == 0 and st.bye is None and fresh.decider is None  # 0 accepted
    assert all(r[3] == P.CHALLENGE for r in replies)  # the old HELLOs only got fresh challenges, never answerable
    assert st.dropped["unexpected"] + st.dropped["replayed"] + st.dropped["forged"] >= len(recorded) - 10


def test_old_telemetry_replayed_into_a_live_session_locks_nobody_out(tmp_path):
    # finding: one old telemetry datagram every 0.5 s locked the real station out for its whole session
    key_file, key, clean, recorded = _recorded_session(tmp_path, 400)
    old = [d for d in recorded if d[3] in (P.TELEMETRY, P.HELLO, P.ANSWER, P.BYE)]
    srv2, th2 = _serve(key)
    stop = threading.Event()

    def replay():
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        k = 0
        while not stop.is_set():
            attacker.sendto(old[k % len(old)], srv2.address)
            k += 1
            stop.wait(0.05)
        attacker.close()

    t = threading.Thread(target=replay, daemon=True)
    t.start()
    attacked = _station(srv2.address, key_file)
    stop.set()
    t.join(5)
    th2.join(10)
    srv2.close()
    assert srv2.stats.sessions == 1 and srv2.stats.bye is not None and srv2.stats.bye.ticks == 3000
    assert attacked["violations"] == 0 and not attacked["server_silent"]
    assert abs(attacked["mean_omega"] - clean["mean_omega"]) <= 0.05


def test_a_squatter_on_the_servers_port_gets_no_session_and_the_server_refuses_to_start(tmp_path):
    # finding: a same-host user who bound the server's UDP port first recorded authentic datagrams (now worthless,
    # see the replay test); the real server cannot start on that port and says so, and the station the squatter
    # talks to never gets a session: it runs expert only
    key_file = P.write_key(tmp_path / "k.key")
    squat = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    squat.bind(("127.0.0.1", 0))
    port = squat.getsockname()[1]
    res = subprocess.run([sys.executable, "-m", "dualtrain", "serve", "--key", str(key_file), "--port", str(port),
                          "--duration", "1"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "cannot listen" in res.stderr and "Traceback" not in res.stderr
    rc, s, err = run_station(["--server", f"127.0.0.1:{port}", "--key", str(key_file), "--seconds", "2",
                              "--server-timeout", "0.3", "--window", "0.2", "--pace", "lockstep"], timeout=30)
    squat.close()
    assert rc == 0, err
    assert s["server_silent"] == 1 and s["mean_omega"] == 0.0 and s["violations"] == 0 and s["decisions"] == 0


def test_a_flood_without_the_key_costs_the_station_less_than_0_05_of_omega(tmp_path):
    # finding: a same-host flood without the key cut mean ω from 0.43 to 0.17 (safe direction, 0 violations)
    key_file = P.write_key(tmp_path / "k.key")
    key = P.read_key(key_file)
    srv, th = _serve(key)
    clean = _station(srv.address, key_file, seconds=4)
    th.join(10)
    srv.close()
    srv2, th2 = _serve(key)
    host, port = srv2.address
    code = ("import os, socket, struct, time\n"
            f"s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); end = time.monotonic() + 8; n = 0\n"
            "while time.monotonic() < end and n < 400000:\n"
            "    kind = (1, 2, 8)[n % 3]; size = {1: 168, 2: 976, 8: 256}[kind]\n"
            "    head = b'DT' + bytes([4, kind]) + struct.pack('<IQQ', size, n, n + 1)\n"
            f"    s.sendto(head + os.urandom(size + 32), ('{host}', {port})); n += 1\n")
    flood = subprocess.Popen([sys.executable, "-c", code])
    try:
        time.sleep(0.3)
        attacked = _station(srv2.address, key_file, seconds=4)
    finally:
        flood.kill()
        flood.wait(10)
    th2.join(10)
    srv2.close()
    st = srv2.stats
    assert st.dropped["forged"] > 1000 and st.sessions == 1 and st.bye is not None  # it was flooded, and served
    assert attacked["violations"] == 0 and abs(attacked["mean_omega"] - clean["mean_omega"]) <= 0.05


def test_junk_never_keeps_an_idle_server_up():
    # finding: a --idle-timeout never fired while anyone sent junk
    srv = DecisionServer(P.new_key(), ConstantPolicy(0.5))
    stop = threading.Event()

    def junk():
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        while not stop.is_set():
            s.sendto(b"DT" + os.urandom(100), srv.address)
            stop.wait(0.01)
        s.close()

    t = threading.Thread(target=junk, daemon=True)
    t.start()
    t0 = time.monotonic()
    srv.serve(timeout=10, idle_timeout=0.5)
    took = time.monotonic() - t0
    stop.set()
    t.join(5)
    srv.close()
    assert took < 5.0 and sum(srv.stats.dropped.values()) > 10  # idle after 0.5 s, junk or not (else 10 s)


def _handshake(srv, hello):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(5)
    hs = StationHandshake(srv._challenger.key, hello)
    sock.sendto(hs.hello_datagram(), srv.address)
    reply = hs.take(sock.recv(4096))
    sock.close()
    return reply


def test_an_authentic_hello_with_a_huge_dt_is_refused_in_words_not_an_overflow():
    # finding: an authentic HELLO with dt >= 1e37 raised OverflowError in the server thread
    srv = DecisionServer(P.new_key(), ConstantPolicy(0.5))
    th = threading.Thread(target=srv.serve, kwargs={"timeout": 10, "idle_timeout": 2}, daemon=True)
    th.start()
    from dataclasses import replace

    replies = [_handshake(srv, replace(P.Hello.of(DEFAULT_SETTINGS), dt=dt, window_samples=w))
               for dt, w in ((1e37, 1000), (1e300, 10**6), (float("inf"), 1), (1.0, 10**6), (1e-9, 1000))]
    srv.stop()
    th.join(10)
    srv.close()
    assert [type(r).__name__ for r in replies] == ["Refuse"] * 5
    assert all(r.code == P.REFUSE_RANGE and ("dt" in r.reason or "window" in r.reason) for r in replies)
    assert srv.stats.sessions == 0 and len(srv.stats.refused) == 5


# -- the dashboard ----------------------------------------------------------------------------------------------

def _dashboard(tmp_path, **kw):
    pytest.importorskip("uvicorn")
    from live.controls import InstructorControls, new_token
    from live.dashboard import Dashboard, DashboardHub

    controls = InstructorControls(new_token(), log=tmp_path / "controls.csv")
    return Dashboard(DashboardHub(), controls, **kw).start(), controls


def _post(url, body: bytes, content_type="application/json", headers=None, context=None):
    req = urllib.request.Request(url, data=body, method="POST",
                                 headers={"Content-Type": content_type, **(headers or {})})
    try:
        with urllib.request.urlopen(req, timeout=10, context=context) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def test_the_dashboard_control_secret_is_never_the_session_key_and_off_loopback_needs_tls(tmp_path):
    # finding: off loopback the dashboard's control token was the session's HMAC key, sent in clear HTTP
    key_file = P.write_key(tmp_path / "k.key")
    key_hex = P.read_key(key_file).hex()
    proc = subprocess.Popen([sys.executable, "-m", "dualtrain", "serve", "--key", str(key_file), "--port", "0",
                             "--dashboard", "0", "--duration", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    out, err = proc.communicate(timeout=60)
    token = out.split("token=")[1].split()[0]
    assert proc.returncode == 0, err
    assert len(token) == 32 and token != key_hex and token not in key_hex
    res = subprocess.run([sys.executable, "-m", "dualtrain", "serve", "--key", str(key_file), "--port", "0",
                          "--dashboard", "0", "--dashboard-host", "0.0.0.0", "--duration", "1"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "only over TLS" in res.stderr and "Traceback" not in res.stderr


def test_idle_connections_are_capped_and_closed_so_the_dashboard_holds_no_descriptors(tmp_path):
    # finding: 1,100 idle TCP connections used up the process's file descriptors, and serve died at the HELLO
    from live.dashboard import MAX_CONNECTIONS

    idle_s = 1.0  # (serve's is IDLE_S, 5 s)
    dash, controls = _dashboard(tmp_path, idle_s=idle_s)
    socks = []
    try:
        for _ in range(300):
            socks.append(socket.create_connection(dash.address, timeout=5))
        time.sleep(0.5)
        held = len(dash._server.server_state.connections)
        assert held <= MAX_CONNECTIONS
        time.sleep(idle_s + 1.0)
        assert len(dash._server.server_state.connections) == 0  # the idle ones closed
        closed = 0
        for s in socks:
            s.settimeout(0.5)
            try:
                closed += s.recv(1) == b""
            except (ConnectionResetError, TimeoutError):
                closed += 1
        assert closed == 300
        # and the page still answers
        with urllib.request.urlopen(f"http://{dash.address[0]}:{dash.address[1]}/", timeout=5) as r:
            assert r.status == 200
    finally:
        for s in socks:
            s.close()
        dash.stop()
        controls.close()


def test_the_stream_needs_the_secret_and_the_pages_own_origin_and_host(tmp_path):
    # finding: /ws streamed positions, ω, Φ, ε to any client with no token and no Origin check
    ws_client = pytest.importorskip("websockets.sync.client")
    from websockets.exceptions import WebSocketException

    dash, controls = _dashboard(tmp_path)
    host, port = dash.address
    base = f"ws://{host}:{port}/ws"
    good_origin = f"http://{host}:{port}"
    attempts = {"no secret": (base, good_origin), "wrong secret": (base + "?token=" + "0" * 32, good_origin),
                "another origin": (base + "?token=" + controls.token, "http://evil.example")}
    try:
        for what, (url, origin) in attempts.items():
            with pytest.raises(WebSocketException) as exc:
                with ws_client.connect(url, origin=origin, open_timeout=5) as ws:
                    ws.recv(timeout=2)
            assert "403" in str(exc.value) or "1008" in str(exc.value), what
        with ws_client.connect(base + "?token=" + controls.token, origin=good_origin, open_timeout=5) as ws:
            frame = json.loads(ws.recv(timeout=5))
        assert "health" in frame
        # DNS rebinding: a page that names another host is refused before any route
        req = urllib.request.Request(f"http://{host}:{port}/", headers={"Host": f"attacker.example:{port}"})
        with pytest.raises(urllib.error.HTTPError) as exc:
            urllib.request.urlopen(req, timeout=5)
        assert exc.value.code == 403
    finally:
        dash.stop()
        controls.close()


def test_controls_refuse_csrf_text_plain_oversized_bodies_and_cannot_forge_log_rows(tmp_path):
    # findings: /control took text/plain from any origin (CSRF), logged refused values unescaped into controls.csv
    # (forged "end, takeover" rows), and read unbounded bodies (300 MB: RSS 1.58 GB)
    import csv

    from live.dashboard import BODY_BYTES

    dash, controls = _dashboard(tmp_path)
    host, port = dash.address
    url = f"http://{host}:{port}/control"
    ok = json.dumps({"token": controls.token, "action": "pause"}).encode()
    try:
        assert _post(url, ok, content_type="text/plain")[0] == 415
        assert _post(url, ok, headers={"Origin": "http://evil.example"})[0] == 403
        t0 = time.monotonic()
        assert _post(url, b"{" + b" " * (50 * BODY_BYTES) + b"}")[0] == 413  # refused by its length, unread
        assert time.monotonic() - t0 < 5
        forged = "x\n1700000000.000,end,,1,,ended,\n1700000000.001,takeover,,1,,takeover,"
        status, body = _post(url, json.dumps({"token": "wrong", "action": "tighten", "value": forged}).encode())
        assert status == 403 and controls.mode == "agent"
        assert _post(url, json.dumps({"token": "wrong", "action": forged}).encode())[0] == 403
        assert _post(url, ok)[0] == 200 and controls.mode == "paused"
    finally:
        dash.stop()
        controls.close()
    rows = list(csv.DictReader(open(tmp_path / "controls.csv", newline="")))
    assert len(rows) == 3  # the two refused (the wrong token), and the pause: no forged row
    assert [r["accepted"] for r in rows] == ["0", "0", "1"] and {r["action"] for r in rows[:2]} <= {"tighten",
                                                                                                  forged[:20].replace(
                                                                                                      "\n", "?")}
    assert all("\n" not in v for r in rows for v in r.values())


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")
def test_keygen_tls_makes_a_pair_the_dashboard_serves_https_with(tmp_path):
    import ssl

    from dualtrain.cli import main

    assert main(["keygen", "--tls", str(tmp_path / "tls")]) == 0
    crt, key = tmp_path / "tls" / "dashboard.crt", tmp_path / "tls" / "dashboard.key"
    assert key.stat().st_mode & 0o777 == 0o600
    assert main(["keygen", "--tls", str(tmp_path / "tls")]) == 2  # never replaced without --force
    dash, controls = _dashboard(tmp_path, certfile=str(crt), keyfile=str(key))
    try:
        assert dash.url.startswith("https://")
        ctx = ssl.create_default_context(cafile=str(crt))
        host, port = dash.address
        with urllib.request.urlopen(f"https://localhost:{port}/", timeout=10, context=ctx) as r:
            assert r.status == 200
        status, _ = _post(f"https://localhost:{port}/control",
                          json.dumps({"token": controls.token, "action": "pause"}).encode(), context=ctx)
        assert status == 200 and controls.mode == "paused"
        with pytest.raises(OSError):  # plain HTTP to the TLS port: no page
            urllib.request.urlopen(f"http://{host}:{port}/", timeout=5).read()
    finally:
        dash.stop()
        controls.close()



def test_a_burst_of_samples_at_1e300_leaves_the_servers_skill_finite():
    # finding: a burst of 10 samples at 1e300 left the server's skill at NaN for the rest of the session
    import math
    from dataclasses import replace

    from live.decider import WindowDecider
    from rtcore import lib

    hello = replace(P.Hello.of(DEFAULT_SETTINGS), window_samples=100)
    good = P.Sample(0.0, (0.0, 0.0, 0.0), (1e-3, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5, lib.DT_RT_ACCEPTED, 0)
    burst = {"1e300": replace(good, trainee=(1e300, 0.0, 0.0)), "nan": replace(good, expert=(math.nan, 0.0, 0.0)),
             "omega": replace(good, omega=7.0)}
    for what, bad in burst.items():
        d = WindowDecider(hello, ConstantPolicy(0.5))
        out = []
        for k in range(50):
            out += d.add(P.Telemetry(10 * k, tuple(replace(bad if k == 10 else good, t=(10 * k + j) * 1e-3)
                                                   for j in range(10))))
        assert len(out) == 5 and d.implausible == 10, what
        assert all(math.isfinite(x.skill) and all(map(math.isfinite, x.observation)) for x in out), what


@pytest.mark.parametrize("delay", [0.0, 0.05, 0.1])
def test_a_sigterm_just_after_the_session_ends_never_loses_server_json(tmp_path, delay):
    # finding: a SIGTERM 0–0.1 s after the session's end lost server.json in 4 of 5 trials
    pytest.importorskip("uvicorn")
    key_file = P.write_key(tmp_path / "k.key")
    out = tmp_path / "served"
    proc = subprocess.Popen([sys.executable, "-m", "dualtrain", "serve", "--key", str(key_file), "--port", "0",
                             "--out", str(out), "--dashboard", "0", "--idle-timeout", "20"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    while "udp://" not in line:  # the dashboard's address comes first
        line = proc.stdout.readline()
    host, port = line.split("udp://")[1].split(";")[0].rsplit(":", 1)
    s = _station((host, int(port)), key_file, seconds=2)
    time.sleep(delay)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=60)
    summary = json.loads((out / "server.json").read_text())
    assert s["decisions_applied"] >= 1 and summary["bye"]["ticks"] == 2000


def _serve_cli(tmp_path, name, *extra):
    """``dualtrain serve`` in its own process with the dashboard; returns the process, the UDP address, the page."""
    key_file = tmp_path / "k.key"
    if not key_file.exists():
        P.write_key(key_file)
    proc = subprocess.Popen([sys.executable, "-m", "dualtrain", "serve", "--key", str(key_file), "--port", "0",
                             "--out", str(tmp_path / name), "--dashboard", "0", "--idle-timeout", "20", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    page = udp = None
    while udp is None:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(proc.stderr.read())
        if "dashboard at " in line:
            page = line.split("dashboard at ")[1].split()[0]
        if "udp://" in line:
            host, port = line.split("udp://")[1].split(";")[0].rsplit(":", 1)
            udp = (host, int(port))
    return proc, udp, page, key_file


def test_a_thousand_idle_dashboard_connections_cannot_stop_the_decisions(tmp_path):
    # finding: 1,100 idle TCP connections used up serve's file descriptors; at the station's HELLO it failed
    # importing the filter, exited 2, wrote no server.json, and the station got 0 decisions
    import resource
    from urllib.parse import urlparse

    pytest.importorskip("uvicorn")
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (min(max(soft, 4096), hard), hard))  # the attacker's own sockets
    runs = {}
    for name in ("clean", "attacked"):
        proc, udp, page, key_file = _serve_cli(tmp_path, name)
        socks = []
        if name == "attacked":
            where = urlparse(page)
            for _ in range(1100):
                try:
                    socks.append(socket.create_connection((where.hostname, where.port), timeout=2))
                except OSError:
                    break  # the backlog is full: the server is refusing, as it should
        try:
            runs[name] = _station(udp, key_file, seconds=3)
        finally:
            for s in socks:
                s.close()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
        assert (tmp_path / name / "server.json").is_file(), (name, proc.returncode, out[-2000:], err[-4000:])
        summary = json.loads((tmp_path / name / "server.json").read_text())
        assert proc.returncode == 0 and summary["bye"] and summary["bye"]["ticks"] == 3000, (name, summary, runs[name])
    clean, attacked = runs["clean"], runs["attacked"]
    assert attacked["decisions_applied"] >= 2 and attacked["violations"] == 0
    assert abs(attacked["mean_omega"] - clean["mean_omega"]) <= 0.05


def test_a_refused_station_holds_nothing_and_the_next_station_is_served_at_once(tmp_path):
    # finding: a station the server refused (wrong rig) still held the server's one session
    from live.server import rig_check
    from shared_control.settings import Settings

    key_file = P.write_key(tmp_path / "k.key")
    srv, th = _serve(P.read_key(key_file), check_hello=rig_check(Settings(rate_limit=0.5)))
    host, port = srv.address
    rc, refused, err = run_station(["--server", f"{host}:{port}", "--key", str(key_file), "--seconds", "1"],
                                   timeout=30)
    assert rc == 1 and "refused" in err and refused["stop_reason"] == "refused by the server"
    assert srv._rx is None and srv.stats.sessions == 0
    served = _station(srv.address, key_file, seconds=2, extra=("--rate-limit", "0.5"))
    th.join(10)
    srv.close()
    assert srv.stats.sessions == 1 and served["decisions_applied"] >= 1 and srv.stats.bye is not None


def test_a_fifo_as_the_stations_key_file_is_refused_at_once(tmp_path):
    # finding: a FIFO key file blocked the station
    from live.station import build_station

    fifo = tmp_path / "k.key"
    os.mkfifo(fifo, 0o600)
    t0 = time.monotonic()
    res = subprocess.run([str(build_station()), "--server", "127.0.0.1:9", "--key", str(fifo), "--seconds", "1"],
                         capture_output=True, text=True, timeout=20)
    assert res.returncode == 2 and "not a regular file" in res.stderr and time.monotonic() - t0 < 5


# -- findings of the review of protocol 4 -------------------------------------------------------------------------

def test_a_station_whose_answers_are_lost_past_the_cookies_life_starts_over_and_is_served(tmp_path):
    # review: a 2 s flood dropping the station's ANSWERs left it repeating an ANSWER whose cookie had expired, expert
    # only for the whole session; now it waits for the server's ACCEPT and starts over with a new nonce
    key_file = P.write_key(tmp_path / "k.key")
    srv, th = _serve(P.read_key(key_file))
    front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    front.bind(("127.0.0.1", 0))
    back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    back.bind(("127.0.0.1", 0))
    stop, seen, station_addr = threading.Event(), {"answers_dropped": 0, "nonces": set()}, []
    t_start = time.monotonic()

    def relay():  # every ANSWER of the first 1.7 s is lost (the station starts over at 1.5 s); the rest passes
        import select

        while not stop.is_set():
            ready, _, _ = select.select([front, back], [], [], 0.01)
            for s in ready:
                data, addr = s.recvfrom(4096)
                if s is front:
                    station_addr[:] = [addr]
                    if data[3] == P.HELLO:
                        seen["nonces"].add(data[-64:-32])  # the HELLO's nonce: the payload's last 32 bytes
                    if data[3] == P.ANSWER and time.monotonic() - t_start < 1.7:
                        seen["answers_dropped"] += 1
                        continue
                    back.sendto(data, srv.address)
                elif station_addr:
                    front.sendto(data, station_addr[0])

    t = threading.Thread(target=relay, daemon=True)
    t.start()
    s = _station(front.getsockname(), key_file, seconds=2, extra=("--server-timeout", "6"))
    stop.set()
    t.join(5)
    th.join(10)
    srv.close()
    front.close()
    back.close()
    assert seen["answers_dropped"] >= 10 and len(seen["nonces"]) >= 2  # it started over, with a fresh nonce
    assert srv.stats.sessions == 1 and s["decisions_applied"] >= 1 and not s["server_silent"]


def test_an_older_authentic_datagram_from_elsewhere_does_not_move_the_servers_peer():
    # review: the server followed any authentic, unseen datagram to a new address (a LAN replay within the
    # 64-packet window took the decisions until the station's next datagram)
    key = P.new_key()
    srv = DecisionServer(key, ConstantPolicy(0.5))
    th = threading.Thread(target=srv.serve, kwargs={"timeout": 10, "idle_timeout": 2}, daemon=True)
    th.start()
    station = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    station.settimeout(5)
    hs = StationHandshake(key, P.Hello.of(DEFAULT_SETTINGS))
    station.sendto(hs.hello_datagram(), srv.address)
    hs.take(station.recv(4096))
    station.sendto(hs.answer_datagram(), srv.address)
    assert hs.accepted(station.recv(4096))
    sample = P.Sample(0.0, (0.0, 0.0, 0.0), (1e-3, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5, 1, 0)
    held_back = hs.seal(P.Telemetry(0, (sample,)))  # sealed, never sent by the station: the attacker's copy
    station.sendto(hs.seal(P.Telemetry(1, (sample,))), srv.address)
    time.sleep(0.2)
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.sendto(held_back, srv.address)
    time.sleep(0.2)
    peer = srv._peer
    srv.stop()
    th.join(10)
    srv.close()
    assert peer[1] == station.getsockname()[1] and srv.stats.telemetry == 2  # taken (authentic), not followed
    station.close()
    attacker.close()


def test_the_python_station_takes_only_the_first_challenge_and_keys_never_change():
    # review: StationHandshake re-derived its keys on every later CHALLENGE (a spoofed HELLO re-keyed it)
    from live.handshake import Challenger

    key = P.new_key()
    ch, hs = Challenger(key), StationHandshake(key, P.Hello.of(DEFAULT_SETTINGS))
    session, hello = ch.open_hello(hs.hello_datagram())
    hs.take(ch.challenge(session, hello))
    up = hs.up
    with pytest.raises(P.Dropped, match="second CHALLENGE"):
        hs.take(ch.challenge(session, hello))
    assert hs.up == up


def test_a_planted_link_in_the_key_files_place_is_never_followed_even_with_force(tmp_path):
    target = tmp_path / "victim.txt"
    target.write_text("precious")
    link = tmp_path / "k.key"
    link.symlink_to(target)
    with pytest.raises(P.KeyFileError, match="link is never followed"):
        P.write_key(link, force=True)
    assert target.read_text() == "precious"


def test_a_control_that_declares_a_body_and_never_sends_it_cannot_hold_the_dashboard(tmp_path):
    # review: 32 connections with full POST headers and no body held every slot; the instructor was locked out
    from live.dashboard import MAX_CONNECTIONS

    dash, controls = _dashboard(tmp_path, idle_s=1.0)
    host, port = dash.address
    socks = []
    try:
        for _ in range(MAX_CONNECTIONS):
            s = socket.create_connection((host, port), timeout=5)
            s.sendall(f"POST /control HTTP/1.1\r\nHost: {host}:{port}\r\nContent-Type: application/json\r\n"
                      f"Content-Length: 4096\r\n\r\n".encode())
            socks.append(s)
        time.sleep(3.0)  # two idle periods: the stalled requests are answered (408) or closed
        assert len(dash._server.server_state.connections) == 0
        with urllib.request.urlopen(f"http://{host}:{port}/", timeout=5) as r:
            assert r.status == 200
    finally:
        for s in socks:
            s.close()
        dash.stop()
        controls.close()


def test_controls_log_no_formula_and_strangers_at_a_bounded_rate(tmp_path):
    # review: a refused control's value '=HYPERLINK(...)' went into controls.csv as is, and anyone who could connect
    # could grow the log without bound
    import csv

    from live.controls import STRANGER_ROWS_PER_S, InstructorControls, new_token

    c = InstructorControls(new_token(), log=tmp_path / "controls.csv")
    c.apply("wrong", "tighten", '=HYPERLINK("http://evil.example")')
    for _ in range(500):
        c.apply("wrong", "pause")
    c.apply(c.token, "pause")
    c.close()
    rows = list(csv.DictReader(open(tmp_path / "controls.csv", newline="")))
    assert rows[0]["value"].startswith("'=")
    logged = len(rows) - 2  # the owner's pause and the count row are always there
    assert logged <= 2 * STRANGER_ROWS_PER_S + 2 and rows[-1]["action"] == "unlogged"
    assert int(rows[-1]["value"]) + logged == 501 and rows[-2]["accepted"] == "1"


def test_the_station_program_runs_the_handshake_and_a_session_clean_under_the_sanitizers(tmp_path):
    # the station's own handshake, receive loop and refusals (station_main.c) under ASan and UBSan, against the
    # server with junk and replayed datagrams mixed in
    from live.station import HEADERS, STATION_SOURCES

    flags = sanitizer_flags(tmp_path)
    exe = tmp_path / "station_asan"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off", *flags, "-I",
                    str(HEADERS[0].parent), *map(str, STATION_SOURCES), "-lm", "-o", str(exe)], check=True,
                   capture_output=True)
    key_file = P.write_key(tmp_path / "k.key")
    key = P.read_key(key_file)
    srv, th = _serve(key)
    stop = threading.Event()

    def junk():  # at the station: from the server's own socket (the station's is connected to it)
        while srv._peer is None and not stop.is_set():
            stop.wait(0.005)
        k = 0
        while not stop.is_set():
            kind = (P.DECISION, P.ACCEPT, P.CHALLENGE, P.REFUSE, 0)[k % 5]
            head = b"DT" + bytes([4, kind]) + os.urandom(20)
            srv.sock.sendto(head + os.urandom(k % 300), srv._peer)
            k += 1
            stop.wait(0.0005)

    t = threading.Thread(target=junk, daemon=True)
    t.start()
    host, port = srv.address
    res = subprocess.run([str(exe), "--server", f"{host}:{port}", "--key", str(key_file), "--seconds", "2.5"],
                         capture_output=True, text=True, timeout=120)  # in real time: the junk meets its every tick
    stop.set()
    t.join(5)
    th.join(10)
    srv.close()
    assert res.returncode == 0 and not reported(res.stderr), res.stderr
    s = json.loads(res.stdout.strip().splitlines()[-1])
    assert s["decisions_applied"] >= 2 and s["violations"] == 0 and sum(s["dropped"].values()) > 100
