"""The window-rate engagement server on protocol v4: telemetry in, one decision per window out.

One station session at a time, bound by the handshake (:mod:`live.handshake`): an authentic HELLO whose
settings are acceptable gets a CHALLENGE (one it refuses gets a REFUSE, and holds nothing); the first
ANSWER that verifies binds the session, with its own keys.  A restarted station's ANSWER (a new session
id) replaces a session only once that one has gone silent.  TELEMETRY feeds a
:class:`~live.decider.WindowDecider`; each decision is sent as a DECISION datagram and re-sent every
``resend_s`` until the station acknowledges it or it expires; BYE ends the session.  Every datagram is
authenticated (:class:`~live.protocol.Receiver`); anything else is dropped and counted.  The server holds
no per-sample safety: if it pauses or dies the station goes expert-only.

A bound session gets a socket of its own, connected to its station (on the same port, ``SO_REUSEPORT``): the
kernel hands that station's datagrams to it and everything else to the listening socket, and each has its own
receive buffer.  The session's socket is read first, and at most :data:`LISTENER_BURST` datagrams of the
listener's per turn, so a flood from elsewhere cannot crowd the station's telemetry out of the buffer nor
delay its decisions by more than a burst.
"""

from __future__ import annotations

import select
import socket
import time
from dataclasses import dataclass, field, replace

from rtcore import lib as _rt
from shared_control.contracts import REFERENCES, Prepares

from . import protocol
from .decider import WindowDecider
from .handshake import Challenger

__all__ = ["DECISION_COLUMNS", "DecisionServer", "ServerStats", "default_filter", "rig_check", "LISTENER_BURST"]

LISTENER_BURST = 16
"""Datagrams taken from the listening socket per turn of the loop, after the bound session's own socket."""
_SESSION_RCVBUF = 4 << 20  # the session socket's receive buffer asked for (the kernel caps it at rmem_max)


def _udp_socket(reuse_port: bool) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if reuse_port and hasattr(socket, "SO_REUSEPORT"):  # the kernel lets only this user's sockets share the port
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    return sock

#: The columns of the server's decision log, one row per window decided: the decision for ``window`` (the
#: observation ``phi``, ``omega``, ``delta_over_eps`` it was made from, the policy's ``action``, the ``proposed``
#: ζ·ω̂ and the ``omega_target`` sent), then what the station applied in the window before it, rebuilt from its
#: telemetry (``applied_omega``, the mean ω; ``applied_rmse_over_eps``, its RMSE over the HELLO's ε; the samples
#: the guard cut, the filter held and the network lost).
DECISION_COLUMNS = ("session", "window", "phi", "omega", "delta_over_eps", "action", "proposed", "omega_target",
                    "intervened", "applied_omega", "applied_rmse_over_eps", "guard_samples", "filter_samples",
                    "samples_lost")



def _readable(socks: list[socket.socket], timeout: float) -> list[socket.socket]:
    """The sockets of ``socks`` with a datagram waiting, within ``timeout`` s: ``poll``, not ``select``, whose
    descriptor sets end at 1024 (a process holding a thousand idle dashboard connections gave the session's
    socket a descriptor past that, and ``select`` raised: the server stopped)."""
    poller = select.poll()
    for s in socks:
        poller.register(s, select.POLLIN)
    ready = {fd for fd, _ in poller.poll(max(0.0, timeout) * 1000.0)}
    return [s for s in socks if s.fileno() in ready]


def rig_check(rig):
    """A ``check_hello`` that refuses a station whose settings block differs from a rig profile's in any setting.

    ``rig`` is a :class:`~shared_control.rig.RigProfile` (or a :class:`~shared_control.settings.Settings`, every
    setting fixed).  Every setting is compared (the sample period, the window, ζ, the rate limit, each field of
    the continuity contract and of the workspace box, both time-outs) and ε too when the rig fixes it; each one
    that disagrees is named with the station's value and the rig's.  Values agree within a relative 1e-6.
    """
    from shared_control.settings import Settings

    want = rig if isinstance(rig, Settings) else rig.settings
    skip = () if isinstance(rig, Settings) or rig.fixes_rmse_limit else ("rmse_limit",)

    def check(hello: protocol.Hello) -> str | None:
        bad = [d.replace("(here", "(the rig's") for d in want.differences(hello.settings(), skip=skip)]
        return "the station's HELLO disagrees with the rig profile: " + ", ".join(bad) if bad else None

    return check


def default_filter(hello: protocol.Hello):
    """The predictive filter for a session (the ``make_filter`` of the CLI and the fault campaign): ε, ζ, the rate
    limit and the window are the session's, read at each decision."""
    from safety import SafetyFilter

    return SafetyFilter()


@dataclass
class ServerStats:
    """What a session's server saw and did."""

    session: int | None = None
    hello: protocol.Hello | None = None
    telemetry: int = 0
    decisions_sent: int = 0
    resends: int = 0
    acks: dict[str, int] = field(default_factory=lambda: {"applied": 0, "expired": 0, "refused": 0})
    dropped: dict[str, int] = field(default_factory=lambda: {r: 0 for r in protocol.DROP_REASONS})
    bye: protocol.Bye | None = None
    decide_seconds: float = 0.0
    sessions: int = 0
    refused: list[str] = field(default_factory=list)
    """Why authentic HELLOs were refused (settings that disagree with the server's rig profile or lie out of range,
    an old protocol's HELLO); each refused station is sent the reason (REFUSE)."""
    applied: dict = field(default_factory=lambda: {"windows": 0, "mean_omega": 0.0, "violations": 0,
                                                   "worst_rmse_over_eps": 0.0, "guard_samples": 0,
                                                   "filter_samples": 0, "samples_lost": 0})
    """What the station applied in the windows the server rebuilt from its telemetry (the session's last one):
    their number, the mean ω, the windows over ε, the worst RMSE/ε, the guard's and the filter's samples, and
    the samples lost on the way."""

    def summary(self, rig=None) -> dict:
        """What ``serve`` writes to ``server.json``: the session, the datagrams, the station's BYE, what it applied
        (:attr:`applied`), the refusals, and the settings that ran: the session's block from its HELLO, and the
        rig profile the HELLOs were held to (``"none"`` when every station's own settings were accepted)."""
        from dataclasses import asdict

        settings = None
        if self.hello is not None:
            s = self.hello.settings()
            settings = {"dt": s.dt, "rate_hz": s.rate_hz, "window": s.window, "rmse_limit": s.rmse_limit,
                        "max_authority": s.max_authority, "rate_limit": s.rate_limit,
                        "workspace": list(s.workspace), "decision_timeout": s.decision_timeout,
                        "server_timeout": s.server_timeout, "continuity": asdict(s.continuity),
                        "reference": REFERENCES[self.hello.reference]}
        return {"session": None if self.session is None else f"{self.session:016x}", "sessions": self.sessions,
                "telemetry": self.telemetry, "decisions_sent": self.decisions_sent, "resends": self.resends,
                "acks": self.acks, "dropped": self.dropped, "bye": None if self.bye is None else asdict(self.bye),
                "decide_seconds": round(self.decide_seconds, 4), "refused_hellos": self.refused,
                "applied": self.applied, "settings": settings,
                "rig": "none (every station's own settings accepted)" if rig is None else rig.as_dict()}

    def count_applied(self, d) -> None:
        """Add the window a decision closed (:class:`~live.decider.WindowDecision`'s ``applied_*``)."""
        a, n = self.applied, self.applied["windows"]
        a["mean_omega"] = (a["mean_omega"] * n + d.applied_omega) / (n + 1)
        a["windows"] = n + 1
        a["violations"] += int(d.applied_rmse_over_eps > 1.0 + 1e-9)
        a["worst_rmse_over_eps"] = max(a["worst_rmse_over_eps"], d.applied_rmse_over_eps)
        a["guard_samples"] += d.guard_samples
        a["filter_samples"] += d.filter_samples
        a["samples_lost"] += d.samples_lost


class DecisionServer:
    """Serve decisions to one station over UDP (protocol v4).

    Parameters
    ----------
    key : bytes
        The long-term key (32 bytes), the station's; every session's keys are derived from it at the handshake.
    policy : callable
        Observation → ω̂ (an agent, or a constant).
    make_filter : callable, optional
        ``make_filter(hello)`` → the predictive filter for the session's settings, or None for none.
    host, port : str, int
        Where to listen (loopback by default; port 0 picks a free one, see :attr:`address`).
    resend_s : float
        Interval of re-sending an unacknowledged decision (s).
    takeover_s : float
        A new session (an authentic ANSWER with another session id) replaces the current one only after the
        current one has been silent this long (s).
    log : path, optional
        A CSV file that gets one row per decision as it is sent (:data:`DECISION_COLUMNS`), flushed at once, so
        that a killed server leaves every decision it made on disk.
    check_hello : callable, optional
        ``check_hello(hello)`` → why the station's settings are refused (a string), or None to accept them;
        e.g. :func:`rig_check`, so that a 500 Hz station is not decided on as if it ran at 1 kHz.
    hub : live.dashboard.DashboardHub, optional
        Fed with the session's settings, telemetry, decisions and acknowledgements (the live dashboard).
    controls : live.controls.InstructorControls, optional
        The instructor's controls: each decision's target goes through them (takeover, pause, a tighter ε);
        after "end", the server stops once the station has acknowledged the last decision (target 0).
    """

    def __init__(self, key: bytes, policy, make_filter=None, host: str = "127.0.0.1", port: int = 0,
                 resend_s: float = 0.02, takeover_s: float = 1.0, log=None, check_hello=None, hub=None,
                 controls=None) -> None:
        protocol._check_key(key)
        self._log = None
        if log is not None:
            self._log = open(log, "w", newline="")
            self._log.write(",".join(DECISION_COLUMNS) + "\n")
            self._log.flush()
        self.policy, self.make_filter, self.resend_s = policy, make_filter, float(resend_s)
        self._challenger = Challenger(key)
        self._down: bytes | None = None  # the bound session's key for its ACCEPT and DECISIONs
        self._accept: protocol.Accept | None = None
        self.takeover_s = float(takeover_s)
        self.check_hello = check_hello
        self.hub, self.controls = hub, controls
        self._end_window: int | None = None  # the window whose acknowledgement ends an instructor-ended session
        self._heard = time.monotonic()
        self.sock = _udp_socket(reuse_port=True)
        self.sock.bind((host, port))
        self.address = self.sock.getsockname()
        self._session_sock: socket.socket | None = None  # the bound station's own, connected
        self._listener_first = False  # the listener's queue holds the station's datagrams from before the connect
        self.stats = ServerStats()
        self.decider: WindowDecider | None = None
        self._rx: protocol.Receiver | None = None
        self._peer = None
        self._seq = 0
        self._pending: tuple[int, protocol.Decision, float] | None = None  # (window, decision, last sent)
        self._stop = False

    def stop(self) -> None:
        """Ask :meth:`serve` to return after the datagram in hand."""
        self._stop = True

    def close(self) -> None:
        """Close the socket and the decision log."""
        self.sock.close()
        if self._session_sock is not None:
            self._session_sock.close()
            self._session_sock = None
        if self._log is not None:
            self._log.close()
            self._log = None

    def serve(self, timeout: float | None = None, idle_timeout: float | None = None) -> ServerStats:
        """Run until the station's BYE, :meth:`stop`, ``timeout`` seconds, or ``idle_timeout`` without a datagram."""
        start = self._heard = time.monotonic()
        while not self._stop:
            if self.controls is not None and self.controls.ended and self.decider is None:
                break  # ended by the instructor before any session began
            now = time.monotonic()  # idle: without an authentic datagram (junk never keeps the server up)
            if (timeout is not None and now - start > timeout) or (idle_timeout is not None and now - self._heard >
                                                                   idle_timeout):
                break
            socks = [self.sock] if self._session_sock is None else [self._session_sock, self.sock]
            ready = _readable(socks, self.resend_s / 2)
            if self._listener_first:  # what the station sent before its socket was connected comes first
                self._listener_first = False
                if self._take(self.sock, 256):
                    return self.stats
            if self._session_sock is not None and self._session_sock in ready:
                if self._take(self._session_sock, 256):
                    return self.stats
            if self.sock in ready and self._take(self.sock, LISTENER_BURST):
                return self.stats
            self._resend()
        self._drain()
        return self.stats

    def _take(self, sock: socket.socket, most: int) -> bool:
        """Handle what ``sock`` holds, at most ``most`` datagrams, without waiting; True when the session ended."""
        for _ in range(most):
            try:
                data, addr = sock.recvfrom(4096, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return False
            except OSError:  # a connected socket's pending ICMP error (a decision re-sent to a station that has
                continue  # exited): reported once, instead of the data queued behind it, which the next read gets
            if self._datagram(data, addr):
                return True
        return False

    def _drain(self, most: int = 512) -> None:
        """Stopped: take what has already arrived (the station's last telemetry and BYE among it), at most
        ``most`` datagrams, without waiting, so that the summary says what the station sent before the stop."""
        if self._session_sock is not None and self._take(self._session_sock, most):
            return
        self._take(self.sock, most)

    def _connect_session(self, addr) -> None:
        """The bound station's own socket: on the server's port, connected to ``addr``."""
        if self._session_sock is not None:
            self._session_sock.close()
        s = _udp_socket(reuse_port=True)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _SESSION_RCVBUF)
            s.bind(self.address)
            s.connect(addr)
        except OSError:  # no SO_REUSEPORT here: the listener serves the session too
            s.close()
            s = None
        self._session_sock = s
        self._listener_first = True

    def warm_up(self) -> float:
        """Import and prepare what a session needs (the decider, the filter and its solver, one decision of the
        policy) before any station speaks, so that a HELLO is taken in milliseconds, not the seconds of the first
        imports (a station streaming unpaced, ``--pace lockstep``, would otherwise outrun the receive buffer);
        returns the seconds it took.  Nothing of it is kept."""
        from shared_control.settings import DEFAULT_SETTINGS

        t0 = time.perf_counter()
        hello = protocol.Hello.of(DEFAULT_SETTINGS)
        filt = self.make_filter(hello) if self.make_filter else None
        decider = WindowDecider(hello, self.policy, filt)
        if isinstance(filt, Prepares):
            filt.prepare()
        still = protocol.Sample(0.0, (0.0, 0.0, 0.0), (1e-4, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, _rt.DT_RT_ACCEPTED, 0)
        for first in range(0, hello.window_samples, protocol.MAX_BATCH):  # one window: its decision runs the policy
            n = min(protocol.MAX_BATCH, hello.window_samples - first)
            decider.add(protocol.Telemetry(first, tuple(replace(still, t=(first + j) * hello.dt) for j in range(n))))
        return time.perf_counter() - t0

    # -- datagrams ------------------------------------------------------------------------------
    def _refuse(self, why: str, code: int, session: int, hello: protocol.Hello, addr) -> None:
        """Say why a station's settings are refused (logged once) and tell it (REFUSE); nothing is bound."""
        if why not in self.stats.refused:
            self.stats.refused.append(why)
        short = why.replace("the station's HELLO disagrees with the rig profile: ", "rig: ")
        self.sock.sendto(self._challenger.refuse(session, hello, code, short), addr)

    def _datagram(self, data: bytes, addr) -> bool:
        """Handle one datagram; True when the session has ended (BYE)."""
        old = protocol.is_old_hello(data)
        if old:  # a station of protocol 2 or 3: its HELLO carries no settings block, or no nonce
            why = (f"a protocol-{old} station's HELLO was refused (this server speaks protocol "
                   f"{protocol.VERSION}, with the "
                   f"session handshake): rebuild the station (dualtrain station --build)")
            if why not in self.stats.refused:
                self.stats.refused.append(why)
            self.stats.dropped["malformed"] += 1
            return False
        head = protocol.peek_header(data)
        if head is None:
            short = len(data) < protocol.HEADER_BYTES + protocol.TAG_BYTES
            self.stats.dropped["truncated" if short else "malformed"] += 1
            return False
        kind, session = head
        rx = self._rx
        try:
            if kind == protocol.HELLO:
                self._hello(data, addr)
                return False
            if kind == protocol.ANSWER and (rx is None or session != rx.session):
                self._answer(data, addr)
                return False
            if rx is None:
                raise protocol.Dropped("unexpected", "no session bound")
            highest = rx.highest
            seq, msg = rx.open(data)
        except protocol.Dropped as e:
            self.stats.dropped[e.reason] += 1
            return False
        self._heard = time.monotonic()
        if addr != self._peer and seq > highest:  # authentic and newest, from the station's new address (a restart
            self._peer = addr  # of its socket); an older datagram replayed from elsewhere does not move the peer
            self._connect_session(addr)
        return self._message(msg)

    def _hello(self, data: bytes, addr) -> None:
        """An authentic HELLO: its settings checked, then a CHALLENGE (or a REFUSE); the server keeps nothing."""
        session, hello = self._challenger.open_hello(data)
        try:
            hello.settings()  # each setting in its range
            why = self.check_hello(hello) if self.check_hello else None
        except (ValueError, OverflowError) as exc:  # authentic settings out of range: no session on them
            self.stats.dropped["malformed"] += 1
            self._refuse(f"the station's settings are out of range: {exc}", protocol.REFUSE_RANGE, session, hello, addr)
            return
        if why:  # authentic, but not the rig this server decides for: no session on these settings
            self._refuse(why, protocol.REFUSE_RIG, session, hello, addr)
            return
        self.sock.sendto(self._challenger.challenge(session, hello), addr)

    def _answer(self, data: bytes, addr) -> None:
        """An ANSWER that verifies binds its session (a live one is never displaced: only after takeover_s of
        silence does a new station's session replace it)."""
        if self._rx is not None and time.monotonic() - self._heard <= self.takeover_s:
            raise protocol.Dropped("unexpected", "a session is bound")
        session, hello, challenge, down, rx = self._challenger.open_answer(data)
        try:
            filt = self.make_filter(hello) if self.make_filter else None
            decider = WindowDecider(hello, self.policy, filt)
        except ValueError as exc:  # settings the decider refuses (the HELLO's checks passed): no session on them;
            self.stats.dropped["malformed"] += 1  # the station, still in its handshake, is told why
            self._refuse(f"the station's settings are out of range: {exc}", protocol.REFUSE_RANGE, session, hello, addr)
            return
        if isinstance(filt, Prepares):
            filt.prepare()  # the solver's workspace now, not at the first window's decision
        self._rx, self._down, self._peer, self.decider, self._pending = rx, down, addr, decider, None
        self._connect_session(addr)
        self._seq = 0  # the session's own keys: its ACCEPT and DECISIONs are numbered from 1
        self._accept = protocol.Accept(challenge.nonce)
        self._send_accept()
        self._heard = time.monotonic()
        self.stats.session, self.stats.hello = session, hello
        self.stats.sessions += 1
        self.stats.applied = ServerStats().applied  # the session's own
        if self.controls is not None:
            self.controls.start(hello.rmse_limit)
        if self.hub is not None:
            self.hub.on_hello(hello)

    def _message(self, msg) -> bool:
        """An authentic datagram of the bound session; True when the session has ended."""
        if isinstance(msg, protocol.Answer):  # the station's ANSWER again: our ACCEPT was lost
            self._send_accept()
            return False
        if isinstance(msg, protocol.Telemetry) and self.decider is not None:
            self.stats.telemetry += 1
            t0 = time.perf_counter()
            if self.controls is not None:  # an instructor's tighter ε, for the observation and the filter
                self.decider.rmse_limit = self.controls.rmse_limit or self.decider.hello.rmse_limit
            try:
                decisions = self.decider.add(msg)
            except ValueError:  # authentic but inconsistent (a jump far ahead): dropped, the session goes on
                self.stats.dropped["malformed"] += 1
                decisions = []
            for d in decisions:
                self.stats.count_applied(d)
                self._send_decision(d)
            self.stats.decide_seconds += time.perf_counter() - t0
            if self.hub is not None:  # after the decisions: the dashboard never delays one
                self.hub.on_telemetry(msg)
                if self.stats.telemetry % 25 == 1:
                    self.hub.on_stats(self.stats)
        elif isinstance(msg, protocol.Ack):
            name = {protocol.ACK_APPLIED: "applied", protocol.ACK_EXPIRED: "expired"}.get(msg.status, "refused")
            self.stats.acks[name] += 1
            if self._pending and msg.window == self._pending[0]:
                self._pending = None
            if self.hub is not None:
                self.hub.on_ack(msg.window)
            if self._end_window is not None and msg.window >= self._end_window:
                return True  # the instructor ended the session and the station has the last decision
        elif isinstance(msg, protocol.Bye):
            self.stats.bye = msg
            if self.hub is not None:
                self.hub.on_bye(msg)
            return True
        return False

    def _send_accept(self) -> None:
        """ACCEPT, under the session's K_down: the station's loop starts on it."""
        self._seq += 1
        self.sock.sendto(protocol.seal(self._accept, self._rx.session, self._seq, self._down), self._peer)

    def _send_decision(self, d) -> None:
        M = self.decider.M
        target = d.target if self.controls is None else self.controls.target(d.target)
        # the proposal bounds the station's re-projections inside the window: under an instructor's override the
        # target sent is the most the window may have
        proposed = min(d.proposed, target) if self.controls is not None and self.controls.overriding else d.proposed
        msg = protocol.Decision(window=d.window, omega_target=target, proposed=proposed, skill=d.skill,
                         valid_until_tick=(d.window + 1) * M - 1, filter_flags=int(d.intervened))
        if self.controls is not None and self.controls.ended and self._end_window is None:
            self._end_window = d.window
        if self.hub is not None:
            self.hub.on_decision(d, target, self.decider.rmse_limit,
                                 "agent" if self.controls is None else self.controls.mode)
        self._pending = (d.window, msg, 0.0)
        self._transmit()
        self.stats.decisions_sent += 1
        if self._log is not None:
            phi, omega, ratio = d.observation[:3]  # the paper's three (a forecast observation has five more)
            self._log.write(f"{self._rx.session:016x},{d.window},{phi:.6f},{omega:.6f},{ratio:.6f},{d.action:.6f},"
                            f"{d.proposed:.6f},{target:.6f},{int(d.intervened)},{d.applied_omega:.6f},"
                            f"{d.applied_rmse_over_eps:.6f},{d.guard_samples},{d.filter_samples},{d.samples_lost}\n")
            self._log.flush()

    def _transmit(self) -> None:
        window, msg, _ = self._pending
        self._seq += 1  # every copy is sealed afresh: the station acknowledges each, a replay of none
        self.sock.sendto(protocol.seal(msg, self._rx.session, self._seq, self._down), self._peer)
        self._pending = (window, msg, time.monotonic())

    def _resend(self) -> None:
        if self._pending is None or self.decider is None:
            return
        window, _, sent = self._pending
        if self.decider.next_tick > (window + 1) * self.decider.M:  # expired at the station by now
            self._pending = None
            return
        if time.monotonic() - sent >= self.resend_s:
            self._transmit()
            self.stats.resends += 1
