import numpy as np
import pytest

from rl import protocol as P
from rl.server import EngagementServer, ServerConfig, live_session
from shared_control import ConstantPolicy, get_scenario
from shared_control.robot import LinearSlaveModel

PEER_E, PEER_T = ("127.0.0.1", 5001), ("127.0.0.1", 5002)


def _server(n_ticks=None, **cfg):
    sc = get_scenario("I-1")
    tr = sc.generate()
    sess = live_session(sc.rmse_limit, ConstantPolicy(1.0), max_authority=sc.max_authority,
                        slave=LinearSlaveModel(0.2))
    return EngagementServer(sess, ServerConfig(port=0, **cfg)), sc, tr


def _feed(server, tr, ticks, drop=(), now0=0.0, dt=1e-3):
    replies = {}
    for k in ticks:
        now = now0 + k * dt
        for c, addr, X in ((P.EXPERT, PEER_E, tr.expert), (P.TRAINEE, PEER_T, tr.trainee)):
            if (c, k) in drop:
                continue
            server.on_datagram(P.pack_sample(c, k, float(tr.t[k]), X[k]), addr, now)
        server.poll(now + 0.9 * dt)
        for data, _ in server.take_replies():
            cmd = P.unpack_command(data)
            replies[(cmd.console, cmd.seq)] = cmd
    return replies


def test_packets_round_trip_and_malformed_ones_are_named():
    data = P.pack_sample(P.TRAINEE, 7, 1.25, (0.01, -0.02, 0.03), P.STATUS_FAULT)
    assert len(data) == P.SAMPLE_SIZE == 48
    s = P.unpack_sample(data)
    assert (s.console, s.seq, s.timestamp, s.position, s.status) == (1, 7, 1.25, (0.01, -0.02, 0.03), 1)
    c = P.unpack_command(P.pack_command(0, 9, 2, 1.0, (1.0, 2.0, 3.0), 0.5, 0.8, 3.0, P.FLAG_GUARD))
    assert (c.seq, c.window, c.command, c.omega, c.phi, c.flags) == (9, 2, (1.0, 2.0, 3.0), 0.5, 0.8, P.FLAG_GUARD)
    for bad, match in ((data[:40], "48 bytes"), (b"XX" + data[2:], "magic"), (data[:2] + b"\x09" + data[3:], "version"),
                       (data[:4] + b"\x07" + data[5:], "console")):
        with pytest.raises(P.ProtocolError, match=match):
            P.unpack_sample(bad)
    with pytest.raises(P.ProtocolError, match="console"):
        P.pack_sample(5, 0, 0.0, (0, 0, 0))


def test_a_clean_stream_gets_one_command_per_sample_equal_to_the_session_loop():
    server, sc, tr = _server()
    replies = _feed(server, tr, range(2500))
    assert len(replies) == 5000 and server.stats.ticks == 2500
    log = server.session.log()
    got = np.array([replies[(P.EXPERT, k)].command for k in range(2500)])
    assert np.allclose(got, log["fused"], atol=1e-12)
    assert all(replies[(P.TRAINEE, k)].command == replies[(P.EXPERT, k)].command for k in range(2500))
    assert replies[(P.EXPERT, 1000)].flags & P.FLAG_DECISION
    assert server.stats.trainee_fallbacks == server.stats.expert_holds == 0


def test_lost_trainee_samples_are_bridged_and_lost_expert_samples_are_held():
    server, sc, tr = _server()
    drop = {(P.TRAINEE, 300), (P.TRAINEE, 301), (P.EXPERT, 600)}
    replies = _feed(server, tr, range(1000), drop=drop)
    r300, r301 = replies[(P.EXPERT, 300)], replies[(P.EXPERT, 301)]
    assert r300.flags & P.FLAG_TRAINEE_FALLBACK and r300.omega > 0.0  # bridged: the authority is kept
    held = tr.trainee[299] - tr.expert[299]  # the deviation held through the gap
    assert np.allclose(r301.command, tr.expert[301] + r301.omega * held, atol=1e-9)
    held = replies[(P.TRAINEE, 600)]
    assert held.flags & P.FLAG_EXPERT_HOLD
    # the expert's last position held, and the trainee's offset from it bridged
    assert np.allclose(held.command, tr.expert[599] + held.omega * (tr.trainee[599] - tr.expert[599]), atol=1e-9)
    assert server.stats.trainee_fallbacks == 3 and server.stats.expert_holds == 1
    assert not server.session.stopped


def test_an_expert_silent_past_the_stale_timeout_stops_the_session_cleanly():
    server, sc, tr = _server()
    drop = {(P.EXPERT, k) for k in range(400, 420)}
    replies = _feed(server, tr, range(500), drop=drop)
    assert server.session.stopped and "expert" in server.session.stop_reason
    last = replies[(P.EXPERT, 399)].command
    after = [replies[(P.TRAINEE, k)] for k in range(410, 420)] + [replies[(P.EXPERT, k)] for k in range(420, 500)]
    assert all(r.flags & P.FLAG_STOPPED and r.command == after[0].command for r in after)
    assert np.linalg.norm(np.subtract(after[0].command, last)) < 1e-3  # the last command, held
    assert np.isfinite([r.command for r in replies.values()]).all()


def test_foreign_malformed_duplicate_late_and_reordered_packets_are_counted():
    server, sc, tr = _server()
    _feed(server, tr, range(50))
    st = server.stats
    server.on_datagram(P.pack_sample(P.EXPERT, 50, 0.05, tr.expert[50]), ("10.0.0.9", 5001), 0.05)
    server.on_datagram(b"\x00" * 48, PEER_E, 0.05)
    server.on_datagram(P.pack_sample(P.EXPERT, 50, 0.05, tr.expert[50]), ("127.0.0.1", 6000), 0.05)
    assert (st.unknown_peer, st.malformed, st.peer_mismatch) == (1, 1, 1)
    # tick 52's expert sample before 51's, a duplicate, then a late one (its tick already ran)
    server.on_datagram(P.pack_sample(P.EXPERT, 52, 0.052, tr.expert[52]), PEER_E, 0.0520)
    server.on_datagram(P.pack_sample(P.EXPERT, 51, 0.051, tr.expert[51]), PEER_E, 0.0521)
    server.on_datagram(P.pack_sample(P.EXPERT, 51, 0.051, tr.expert[51]), PEER_E, 0.0522)
    server.on_datagram(P.pack_sample(P.TRAINEE, 51, 0.051, tr.trainee[51]), PEER_T, 0.0523)
    server.on_datagram(P.pack_sample(P.TRAINEE, 30, 0.030, tr.trainee[30]), PEER_T, 0.0524)
    assert (st.out_of_order, st.duplicates, st.late) == (1, 1, 1)
    late = [P.unpack_command(d) for d, _ in server.take_replies() if P.unpack_command(d).seq == 30]
    assert late and late[0].flags & P.FLAG_LATE
    server.on_datagram(P.pack_sample(P.TRAINEE, 10_000, 1.0, tr.trainee[0]), PEER_T, 0.06)
    assert st.too_far_ahead == 1


def test_the_server_answers_over_loopback_udp():
    import socket
    import threading

    server, sc, tr = _server()
    host, port = server.bind()
    th = threading.Thread(target=server.serve, kwargs={"duration": 5.0, "idle_timeout": 0.5}, daemon=True)
    th.start()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    got = []
    for k in range(20):
        sock.sendto(P.pack_sample(P.EXPERT, k, float(tr.t[k]), tr.expert[k]), (host, port))
        sock.sendto(P.pack_sample(P.TRAINEE, k, float(tr.t[k]), tr.trainee[k]), (host, port))
        got.append(P.unpack_command(sock.recv(128)))
        got.append(P.unpack_command(sock.recv(128)))
    th.join(5)
    sock.close()
    assert sorted(c.seq for c in got) == sorted(list(range(20)) * 2)
    assert server.stats.peer_mismatch == 0 and server.stats.ticks == 20


def test_server_config_refuses_bad_values():
    with pytest.raises(ValueError, match="port"):
        ServerConfig(port=70000)
    with pytest.raises(ValueError, match="max_wait"):
        ServerConfig(max_wait=0)


def test_a_desired_trajectory_console_is_paired_too_and_held_when_missing():
    sc = get_scenario("III-2")
    tr = sc.generate()
    sess = live_session(sc.rmse_limit, ConstantPolicy(0.5), max_authority=sc.max_authority, reference="desired")
    server = EngagementServer(sess, ServerConfig(port=0))
    assert server.required == (P.EXPERT, P.TRAINEE, P.DESIRED)
    peers = {P.EXPERT: PEER_E, P.TRAINEE: PEER_T, P.DESIRED: ("127.0.0.1", 5003)}
    for k in range(300):
        for c, X in ((P.EXPERT, tr.expert), (P.TRAINEE, tr.trainee), (P.DESIRED, tr.desired)):
            if c == P.DESIRED and k in (0, 150):
                continue  # the first desired sample, and one later, lost
            server.on_datagram(P.pack_sample(c, k, float(tr.t[k]), X[k]), peers[c], k * 1e-3)
        server.poll(k * 1e-3 + 0.0009)
    cmds = [P.unpack_command(d) for d, _ in server.take_replies()]
    assert 0 not in {c.seq for c in cmds}  # nothing to hold at tick 0: it cannot run
    assert {c.seq for c in cmds} == set(range(1, 300)) and server.stats.ticks == 299
    assert np.isfinite([c.command for c in cmds]).all() and not server.session.stopped
