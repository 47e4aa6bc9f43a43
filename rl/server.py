"""``dualtrain serve``: the engagement server for haptic stations, over UDP.

Both consoles send their samples (:mod:`rl.protocol`); the server pairs them
by sequence number, runs one tick of the session loop per pair
(:meth:`shared_control.session.TrainingSession.tick`: watchdog, both Kalman
filters and the skill, the agent's decision at each window start, the QP
filter, the budget guard, fusion Eq. (1), the slave) and answers each sample
with the fused command, ω, Φ_Δ and status flags.

What reaches the loop, and what happens to what does not:

* a datagram from a host that is not a configured peer, or from a second
  address claiming a console already bound to another, is dropped and counted;
* a malformed datagram (size, magic, version, kind, console id, non-finite
  time) is dropped and counted;
* a duplicate (a sample already received) is dropped and counted;
* an out-of-order sample whose tick has not run yet is used (and counted);
* a tick whose samples are not all in runs when every missing console has
  moved on to a later tick, or ``max_wait`` after its first sample arrived:
  a missing or faulty **trainee** sample is bridged, as any unusable trainee
  sample is (the last usable deviation is held, so the command keeps its
  offset; after five in a row ω ramps down within the continuity contract);
  a missing **expert** sample is bridged by holding the expert's last position
  (the trainee's sample of that tick is then bridged too), and past the
  watchdog's stale timeout (5 ms) the session **stops cleanly**, every later
  sample answered with the last command held and ``FLAG_STOPPED``;
* a late sample (its tick ran without it) is answered with that tick's command
  and ``FLAG_LATE``.

The decision step (actor + QP) runs in idle time right after a window's last
reply, so no sample waits for it, and the whole loop runs with the cyclic
garbage collector off (:func:`shared_control.realtime.realtime_section`).
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from safety import InputWatchdog, RmseBudgetGuard, SafetyFilter, WatchdogConfig
from shared_control.devices import LiveConsole
from shared_control.realtime import TickTimer, realtime_section
from shared_control.session import SessionConfig, TrainingSession

from . import protocol as P

__all__ = ["ServerConfig", "ServerStats", "EngagementServer", "live_session"]

_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class ServerConfig:
    """Where the server listens, whom it accepts and how long a tick waits."""

    host: str = "127.0.0.1"
    """Address to bind; loopback by default (a rig on a LAN binds its interface's address)."""
    port: int = 47000
    """UDP port (0: any free port, see :attr:`EngagementServer.address`)."""
    peers: tuple[str, ...] = ("127.0.0.1",)
    """Host addresses whose datagrams are accepted; each console binds to the first address it uses."""
    max_wait: float = 0.002
    """How long a tick waits for a missing console after its first sample arrived (s)."""
    history: int = 256
    """Ticks whose commands are kept, to answer late samples."""
    max_ahead: int = 1000
    """A sample further ahead of the next tick than this is refused (a station restarted its numbering?)."""

    def __post_init__(self) -> None:
        if not (0 <= self.port < 65536):
            raise ValueError(f"ServerConfig.port must lie in [0, 65535], got {self.port!r}")
        if not (math.isfinite(self.max_wait) and 0 < self.max_wait <= 1.0):
            raise ValueError(f"ServerConfig.max_wait must lie in (0, 1] s, got {self.max_wait!r}")
        if self.history < 1 or self.max_ahead < 1:
            raise ValueError("ServerConfig.history and max_ahead must be >= 1")
        if not self.peers:
            raise ValueError("ServerConfig.peers must name at least one host")


@dataclass
class ServerStats:
    """What the server counted; ``tick_us`` summarises receive-to-reply latency of completed ticks."""

    datagrams: int = 0
    samples: int = 0
    malformed: int = 0
    unknown_peer: int = 0
    peer_mismatch: int = 0
    duplicates: int = 0
    out_of_order: int = 0
    late: int = 0
    too_far_ahead: int = 0
    ticks: int = 0
    trainee_fallbacks: int = 0
    expert_holds: int = 0
    guard_ticks: int = 0
    replies: int = 0
    stopped_replies: int = 0
    decisions: int = 0
    stop_reason: str = ""
    windows: int = 0
    violations: int = 0
    tick_us: dict = field(default_factory=dict)
    decision_us: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)


def live_session(rmse_limit: float, policy, *, max_authority: float = 1.0, rate_limit: float = 1.0,
                 dt: float = 1e-3, window: float = 1.0, slave=None, reference: str = "expert",
                 budget_margin: float = 0.02, record: bool = True) -> TrainingSession:
    """A session for live use: pushed consoles, the full safety stack, a guard margin for bridged samples.

    ``budget_margin`` keeps each window's RMSE of the command at or below
    ε·sqrt(1 − margin) (0.99 ε by default), which covers what the server
    cannot see: bridged expert samples and commands lost on their way back.
    """
    cfg = SessionConfig(rmse_limit=rmse_limit, dt=dt, window=window, max_authority=max_authority,
                        rate_limit=rate_limit, reference=reference)
    layers = [InputWatchdog(WatchdogConfig(dt=dt)), SafetyFilter(rmse_limit, max_authority, rate_limit, window=window),
              RmseBudgetGuard(rmse_limit, budget_margin=budget_margin)]
    desired = LiveConsole("desired") if reference == "desired" else None
    return TrainingSession(cfg, LiveConsole("expert"), LiveConsole("trainee"), desired=desired, policy=policy,
                           safety=layers, slave=slave, record=record)


class EngagementServer:
    """Pairs console samples into session ticks and answers them; sockets optional (see :meth:`serve`).

    Parameters
    ----------
    session : TrainingSession
        A live session (:func:`live_session`); its reference kind decides whether a desired console is needed.
    config : ServerConfig, optional
    """

    def __init__(self, session: TrainingSession, config: ServerConfig | None = None) -> None:
        self.session = session
        self.config = config or ServerConfig()
        self.required = (P.EXPERT, P.TRAINEE) + ((P.DESIRED,) if session.config.reference == "desired" else ())
        self.stats = ServerStats()
        self._pending: dict[int, dict[int, tuple]] = {}
        self._first: dict[int, float] = {}
        self._highest = {c: -1 for c in self.required}
        self._peer: dict[int, tuple] = {}
        self._next: int | None = None
        H = self.config.history
        self._hist_seq = np.full(H, -1, dtype=np.int64)
        self._hist = [None] * H
        self._last_expert: tuple | None = None
        self._last_desired: tuple = _NAN3
        self._last_cmd: tuple | None = None
        self._out: list[tuple[bytes, tuple]] = []
        self._end = False
        self.tick_timer = TickTimer(2_000_000)
        self.decision_timer = TickTimer(100_000)
        self.sock: socket.socket | None = None

    # -- the logic, without sockets ---------------------------------------------
    def on_datagram(self, data, addr: tuple, now: float) -> None:
        """Take one datagram received at ``now`` (monotonic s); replies queue up for :meth:`take_replies`."""
        st = self.stats
        st.datagrams += 1
        if addr[0] not in self.config.peers:
            st.unknown_peer += 1
            return
        try:
            s = P.unpack_sample(data)
        except P.ProtocolError:
            st.malformed += 1
            return
        if s.console not in self.required:
            st.malformed += 1
            return
        bound = self._peer.setdefault(s.console, addr)
        if bound != addr:
            st.peer_mismatch += 1
            return
        st.samples += 1
        if self._next is None:
            self._next = s.seq
        if s.seq < self._next:
            self._answer_late(s, addr)
            return
        if s.seq >= self._next + self.config.max_ahead:
            st.too_far_ahead += 1
            return
        slot = self._pending.setdefault(s.seq, {})
        if s.console in slot:
            st.duplicates += 1
            return
        if s.seq < self._highest[s.console]:
            st.out_of_order += 1
        else:
            self._highest[s.console] = s.seq
        slot[s.console] = (s.timestamp, s.position, s.status, addr)
        self._first.setdefault(s.seq, now)
        self.poll(now)

    def poll(self, now: float) -> None:
        """Run every tick that is complete or overdue."""
        while self._next is not None and self._ready(self._next, now):
            self._run(self._next, now)

    def take_replies(self) -> list[tuple[bytes, tuple]]:
        """The replies queued since the last call, as ``(datagram, address)``."""
        out, self._out = self._out, []
        return out

    def _ready(self, seq: int, now: float) -> bool:
        slot = self._pending.get(seq)
        missing = [c for c in self.required if slot is None or c not in slot]
        if not missing:
            return True
        if all(self._highest[c] > seq for c in missing):  # every missing console has moved on
            return True
        first = self._first.get(seq)
        if first is None:  # nothing of this tick: overdue once a later tick has waited long enough
            later = [t for q, t in self._first.items() if q > seq]
            first = min(later) if later else None
        return first is not None and now - first >= self.config.max_wait

    def _run(self, seq: int, now: float) -> None:
        st = self.stats
        sess = self.session
        slot = self._pending.pop(seq, {})
        self._first.pop(seq, None)
        self._next = seq + 1
        e, tr, d = slot.get(P.EXPERT), slot.get(P.TRAINEE), slot.get(P.DESIRED)
        flags = 0
        if any(v[2] & P.STATUS_END for v in slot.values()):
            self._end = True
        decision = sess.decision_pending
        if not sess.stopped:
            wants_desired = self.required[-1] == P.DESIRED
            if (e is None and self._last_expert is None) or (wants_desired and d is None
                                                             and math.isnan(self._last_desired[0])):
                return  # nothing to hold yet: this tick cannot run
            if e is None:
                st.expert_holds += 1
                flags |= P.FLAG_EXPERT_HOLD
                te, xe = self._last_expert
            else:
                te, xe = e[0], (_NAN3 if e[2] & P.STATUS_FAULT else e[1])
                self._last_expert = (te, xe)
            if tr is None or e is None or tr[2] & P.STATUS_FAULT:
                st.trainee_fallbacks += 1
                flags |= P.FLAG_TRAINEE_FALLBACK
                tt, xt = (te if tr is None else tr[0]), _NAN3
            else:
                tt, xt = tr[0], tr[1]
            if d is not None:
                self._last_desired = d[1]
            cmd = sess.tick(te, xe, tt, xt, self._last_desired if wants_desired else None)
            if cmd is not None:
                self._last_cmd = tuple(cmd.tolist())
                st.ticks += 1
                if sess.guarded:
                    flags |= P.FLAG_GUARD
                    st.guard_ticks += 1
                if decision:
                    flags |= P.FLAG_DECISION
            if self._end and not sess.stopped:
                sess.stop("the station ended the session")
        if sess.stopped:
            flags |= P.FLAG_STOPPED
            st.stop_reason = sess.stop_reason
        cmd = self._last_cmd if self._last_cmd is not None else (0.0, 0.0, 0.0)
        omega = 0.0 if sess.stopped else sess.authority.omega
        rec = (cmd, omega, sess.phi, len(sess.windows), flags)
        h = seq % self.config.history
        self._hist_seq[h] = seq
        self._hist[h] = rec
        for console, v in slot.items():
            self._reply(console, seq, v[0], v[3], rec, 0)
            if flags & P.FLAG_STOPPED:
                st.stopped_replies += 1

    def _answer_late(self, s: P.Sample, addr: tuple) -> None:
        self.stats.late += 1
        h = s.seq % self.config.history
        if self._hist_seq[h] == s.seq:
            self._reply(s.console, s.seq, s.timestamp, addr, self._hist[h], P.FLAG_LATE)

    def _reply(self, console: int, seq: int, t: float, addr: tuple, rec: tuple, extra: int) -> None:
        cmd, omega, phi, window, flags = rec
        data = P.pack_command(console, seq, window, t, cmd, omega, phi, time.monotonic(), flags | extra)
        self._out.append((data, addr))
        self.stats.replies += 1

    @property
    def finished(self) -> bool:
        """The session has stopped (or the station ended it)."""
        return self.session.stopped or self._end

    # -- sockets ----------------------------------------------------------------
    def bind(self) -> tuple[str, int]:
        """Open the UDP socket; returns the bound address."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.bind((self.config.host, self.config.port))
        self.sock = sock
        return sock.getsockname()

    @property
    def address(self) -> tuple[str, int] | None:
        return None if self.sock is None else self.sock.getsockname()

    def serve(self, duration: float | None = None, idle_timeout: float | None = None, progress=None) -> ServerStats:
        """Serve until the session stops, ``duration`` s pass, or no datagram arrives for ``idle_timeout`` s
        (counted from the first datagram).

        ``progress``, if given, is called with the stats about once a second.
        """
        if self.sock is None:
            self.bind()
        sock = self.sock
        buf = bytearray(2048)
        view = memoryview(buf)
        sess = self.session
        sess.prepare()
        sock.settimeout(self.config.max_wait / 2)
        t_start = last_progress = time.monotonic()
        last_rx = None  # the idle timeout counts from the first datagram: a server may wait for its station
        try:
            with realtime_section():
                while True:
                    try:
                        n, addr = sock.recvfrom_into(buf)
                    except TimeoutError:
                        now = time.monotonic()
                        self.poll(now)
                    else:
                        now = last_rx = time.monotonic()
                        self.on_datagram(view[:n], addr, now)
                    if self._out:
                        for data, to in self.take_replies():
                            try:
                                sock.sendto(data, to)
                            except OSError:
                                pass
                        self.tick_timer.add(int((time.monotonic() - now) * 1e9))  # receipt → replies sent
                    if sess.decision_pending:  # idle time right after a window's last reply
                        t0 = time.perf_counter_ns()
                        sess.decide()
                        self.decision_timer.add(time.perf_counter_ns() - t0)
                        self.stats.decisions += 1
                    if self.finished and not self._pending:
                        break
                    if duration is not None and now - t_start >= duration:
                        break
                    if idle_timeout is not None and last_rx is not None and now - last_rx >= idle_timeout:
                        break
                    if progress is not None and now - last_progress >= 1.0:
                        last_progress = now
                        progress(self.stats)
        finally:
            sock.close()
            self.sock = None
        return self.summary()

    def summary(self) -> ServerStats:
        """The stats, with latency summaries and the session's windows filled in."""
        st = self.stats
        st.tick_us = self.tick_timer.summary()
        st.decision_us = self.decision_timer.summary()
        st.windows = len(self.session.windows)
        st.violations = int(sum(w.violation for w in self.session.windows))
        if self.session.stopped:
            st.stop_reason = self.session.stop_reason
        return st
