"""The station program and the window-rate server on protocol v4, over loopback: decisions arrive and are
applied, forged and replayed datagrams are dropped, a silent server leaves the station expert-only."""

import shutil
import socket
import threading
import time

import pytest

from live import protocol as P
from live.handshake import StationHandshake
from live.server import DECISION_COLUMNS, DecisionServer
from live.station import run_station
from safety import SafetyFilter
from shared_control import ConstantPolicy

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="needs a C compiler")


def _serve(key, **kw):
    srv = DecisionServer(key, ConstantPolicy(0.8),
                         make_filter=lambda h: SafetyFilter(h.rmse_limit, h.max_authority, h.rate_limit), **kw)
    th = threading.Thread(target=srv.serve, kwargs={"timeout": 30, "idle_timeout": 5}, daemon=True)
    th.start()
    return srv, th


def test_a_station_session_is_decided_window_by_window_by_the_server_in_real_time_and_in_lockstep(tmp_path):
    # --pace lockstep: unpaced, but each window waits for its decision; the same server decides the same windows
    key_file = P.write_key(tmp_path / "k.key")
    runs = {}
    for pace in ("realtime", "lockstep"):
        srv, th = _serve(P.read_key(key_file))
        host, port = srv.address
        rc, s, err = run_station(["--server", f"{host}:{port}", "--key", str(key_file), "--seconds", "4",
                                  "--deviation", "0.0015", "--pace", pace], timeout=30)
        th.join(10)
        srv.close()
        assert rc == 0, err
        st = srv.stats
        assert s["ticks"] == 4000 and s["violations"] == 0 and not s["server_silent"]
        assert s["decisions_applied"] >= 3 and st.decisions_sent >= 3  # windows 1, 2, 3 decided by the server
        assert st.acks["applied"] >= 3 and st.bye is not None and st.bye.ticks == 4000
        assert st.telemetry >= 390 and st.hello.window_samples == 1000  # 400 batches of 10, a few may be late
        assert sum(s["dropped"].values()) == 0 and sum(st.dropped.values()) == 0
        assert s["mean_omega"] > 0.3  # the first window waits for its decision (timeout), then ω ramps up
        runs[pace] = s
    rt, ls = runs["realtime"], runs["lockstep"]
    assert ls["pace"] == "lockstep" and ls["wall_s"] < 2.0 < 3.9 < rt["wall_s"]  # unpaced: 4 s of session in under 2
    assert ls["decisions_applied"] == rt["decisions_applied"] == 3 and ls["decision_timeouts"] == 0
    assert ls["decision_latency_max_ms"] == 0.0  # each decision applied at its window's first sample
    # the decisions apply a few samples earlier than in real time: the same authority to within that
    assert ls["mean_omega_decided"] == pytest.approx(rt["mean_omega_decided"], abs=0.01)


def test_forged_and_replayed_decisions_never_reach_the_station(tmp_path):
    key = P.new_key()
    key_file = P.write_key(tmp_path / "k.key", key)
    srv, th = _serve(key)
    host, port = srv.address
    stop = threading.Event()
    counts = {"sent": 0}

    def attack():
        # a forger who can spoof the server's source address (trivial over UDP on a LAN; the station's
        # connected socket would drop anything else): it sends from the server's own socket
        while srv._peer is None and not stop.is_set():
            stop.wait(0.01)
        a = srv.sock
        sess = srv.stats.session
        forged = P.seal(P.Decision(1, 1.0, 1.0, 1.0, 10**9), sess, 2**64 - 1, key)  # the long-term key tags nothing
        # the session's own key (the server's side of it), for another session id
        other = P.seal(P.Decision(1, 1.0, 1.0, 1.0, 10**9), sess ^ 1, 5, srv._down)
        while not stop.is_set() and counts["sent"] < 20000:
            for d in (forged, other, forged[:-3]):
                a.sendto(d, srv._peer)
                counts["sent"] += 1
            stop.wait(0.0005)

    att = threading.Thread(target=attack, daemon=True)
    att.start()
    rc, s, err = run_station(["--server", f"{host}:{port}", "--key", str(key_file), "--seconds", "3"], timeout=30)
    stop.set()
    att.join(5)
    th.join(10)
    srv.close()
    assert rc == 0, err
    assert counts["sent"] > 300  # the station was under attack for the session
    assert s["dropped"]["forged"] > 0 and s["dropped"]["wrong_session"] > 0
    assert s["decisions_refused"] == 0 and s["violations"] == 0 and s["decisions_applied"] >= 2
    # nothing forged was applied: every applied decision was the server's (ω ≤ its 0.8 target at ζ = 1)
    assert s["mean_omega"] <= 0.8


def test_a_silent_server_leaves_the_station_expert_only_to_the_end(tmp_path):
    key_file = P.write_key(tmp_path / "k.key")
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a server that never answers
    sink.bind(("127.0.0.1", 0))
    host, port = sink.getsockname()
    rc, s, err = run_station(["--server", f"{host}:{port}", "--key", str(key_file), "--seconds", "3",
                              "--server-timeout", "0.5", "--pace", "lockstep"], timeout=30)  # (no wait: no session)
    sink.close()
    assert rc == 0, err
    assert s["server_silent"] == 1 and s["stop_reason"] == "server silent" and s["ticks"] == 3000
    assert s["mean_omega"] == 0.0 and s["violations"] == 0 and s["decisions"] == 0


class _RawStation:
    """A station written by hand: the handshake, then authentic datagrams of one session to a server in a thread."""

    SAMPLE = P.Sample(0.0, (0.0, 0.0, 0.0), (0.001, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5, 1, 0)

    def __init__(self, srv: DecisionServer, key: bytes, session: int, pace_s: float = 0.0) -> None:
        self.srv, self.key, self.session, self.pace_s = srv, key, session, pace_s
        self.hs: StationHandshake | None = None
        self.thread = threading.Thread(target=srv.serve, kwargs={"timeout": 10, "idle_timeout": 2}, daemon=True)
        self.thread.start()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(5)

    def hello(self, hello: P.Hello):
        """The handshake for ``hello``: the server's reply (a Challenge, answered; or a Refuse)."""
        self.hs = StationHandshake(self.key, hello, session=self.session)
        self.sock.sendto(self.hs.hello_datagram(), self.srv.address)
        reply = self.hs.take(self.sock.recv(4096))
        if isinstance(reply, P.Challenge):
            self.sock.sendto(self.hs.answer_datagram(), self.srv.address)
            assert self.hs.accepted(self.sock.recv(4096))  # the session is bound: the station may stream
        return reply

    def send(self, msg) -> None:
        self.sock.sendto(self.hs.seal(msg), self.srv.address)
        if self.pace_s:
            time.sleep(self.pace_s)

    def finish(self) -> None:
        """Wait for the server to end its session, then close both ends."""
        self.thread.join(10)
        self.srv.close()
        self.sock.close()


def test_the_server_survives_a_burst_of_telemetry_far_ahead_of_time():
    # an authentic station that jumps 20 000 samples ahead (a bug, or a restarted numbering) is dropped,
    # never a crash, and the session's own telemetry goes on being taken
    key = P.new_key()
    srv = DecisionServer(key, ConstantPolicy(0.5))
    st = _RawStation(srv, key, 77)
    sample = st.SAMPLE
    st.hello(P.Hello(1e-3, 100, 0, 0.002, 1.0, 1.0, 10))
    st.send(P.Telemetry(0, (sample,) * 10))
    st.send(P.Telemetry(20_000, (sample,) * 10))  # far ahead
    for k in range(1, 30):
        st.send(P.Telemetry(10 * k, (sample,) * 10))
    st.send(P.Bye(300, 3, 0.5, 0, 0))
    st.finish()
    assert srv.stats.bye is not None and srv.stats.dropped["malformed"] == 1
    assert srv.stats.telemetry == 31 and srv.stats.decisions_sent == 3  # windows 1, 2, 3 of 100 samples


def test_authentic_settings_out_of_range_open_no_session_and_every_decision_is_logged_as_sent(tmp_path):
    key = P.new_key()
    log = tmp_path / "decisions.csv"
    srv = DecisionServer(key, ConstantPolicy(0.5), log=log)
    st_ = _RawStation(srv, key, 5)
    send, sample = st_.send, st_.SAMPLE
    for bad in (P.Hello(1e-3, 100, 0, 5.0, 1.0, 1.0, 10), P.Hello(0.0, 100, 0, 0.002, 1.0, 1.0, 10)):
        refused = st_.hello(bad)  # ε = 5 m, dt = 0: refused, said why, nothing bound; the server goes on
        assert isinstance(refused, P.Refuse) and refused.code == P.REFUSE_RANGE and srv._rx is None
    assert isinstance(st_.hello(P.Hello(1e-3, 100, 0, 0.002, 0.8, 1.0, 10)), P.Challenge)
    for k in range(40):
        send(P.Telemetry(10 * k, (sample,) * 10))
    send(P.Bye(400, 4, 0.5, 0, 0))
    st_.finish()
    st = srv.stats
    assert st.dropped["malformed"] == 2 and st.hello.max_authority == 0.8 and st.decisions_sent == 4
    rows = log.read_text().splitlines()
    assert rows[0].split(",") == list(DECISION_COLUMNS) and len(rows) == 1 + 4
    got = [r.split(",") for r in rows[1:]]
    assert [int(r[1]) for r in got] == [1, 2, 3, 4]
    assert all(float(r[6]) == pytest.approx(0.8 * 0.5) and float(r[7]) == pytest.approx(0.4) for r in got)


def test_a_station_whose_rate_disagrees_with_the_rig_is_refused_and_said_so_and_500_hz_gets_1_s_windows():
    from dataclasses import replace

    from live.server import rig_check
    from shared_control.rig import RigProfile
    from shared_control.settings import DEFAULT_SETTINGS

    rig = RigProfile(settings=replace(DEFAULT_SETTINGS, dt=2e-3, rmse_limit=0.002), fixes_rmse_limit=True)
    check = rig_check(rig)
    assert check(P.Hello(2e-3, 500, 0, 0.002, 1.0, 1.0, 10)) is None
    why = check(P.Hello(1e-3, 1000, 0, 0.003, 1.0, 1.0, 10))
    assert "dt 0.001 (the rig's 0.002)" in why and "rmse_limit 0.003 (the rig's 0.002)" in why
    assert "window" not in why  # 1000 samples at 1 kHz is the rig's 1 s
    assert rig_check(replace(rig, fixes_rmse_limit=False))(P.Hello(2e-3, 500, 0, 0.003, 1.0, 1.0, 10)) is None
    key = P.new_key()
    srv = DecisionServer(key, ConstantPolicy(0.5), check_hello=check)
    # paced like a station: a burst overflows the socket buffer while a window is decided
    station = _RawStation(srv, key, 9, pace_s=0.002)
    sample = station.SAMPLE
    refused = station.hello(P.Hello(1e-3, 1000, 0, 0.002, 1.0, 1.0, 10))  # 1 kHz against the 500 Hz rig
    assert isinstance(refused, P.Refuse) and refused.reason.startswith("rig: dt 0.001")
    assert srv._rx is None and srv.stats.sessions == 0  # the refused station holds nothing
    station.hello(P.Hello(2e-3, 500, 0, 0.002, 1.0, 1.0, 10))
    for k in range(150):  # 1500 samples at 500 Hz: three 1 s windows
        station.send(P.Telemetry(10 * k, (sample,) * 10))
    station.send(P.Bye(1500, 3, 0.5, 0, 0))
    station.finish()
    st = srv.stats
    assert st.refused == ["the station's HELLO disagrees with the rig profile: dt 0.001 (the rig's 0.002)"]
    assert st.hello.dt == 2e-3 and st.telemetry == 150 and st.decisions_sent == 3


def test_a_socket_past_descriptor_1024_is_still_heard():
    """The server waits on its sockets with poll: a session socket whose descriptor lies past select's 1024 (a
    process holding a thousand idle connections) is heard, where select raised and stopped the server."""
    import os
    import resource

    from live.server import _readable

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and hard < 1200:
        pytest.skip(f"the descriptor limit ({hard}) is below the 1200 this needs")
    resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, 1200), hard))
    held = [os.open(os.devnull, os.O_RDONLY) for _ in range(1100)]
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        assert rx.fileno() > 1024
        assert _readable([rx], 0.0) == []  # nothing waiting: nothing ready, no wait
        tx.sendto(b"x", rx.getsockname())
        assert _readable([rx], 1.0) == [rx]
    finally:
        for fd in held:
            os.close(fd)
        rx.close()
        tx.close()
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
