"""A loopback load test of ``dualtrain serve``: a scenario replayed at 1 kHz with injected loss and jitter.

The server runs in its own process (as on a rig); this process plays both
consoles of a station: every millisecond it sends the expert's and the
trainee's sample of the scenario, each delayed by a random jitter and each
dropped with probability ``loss``; replies are dropped on their way back with
the same probability.  It measures what a station sees — round-trip time
from a sample's send to its command's arrival, commands lost, fallbacks — and
checks safety from the station's side: the command the slave would actually
apply at each tick (the last command received, held when one is missing)
against the scenario's true expert trajectory, window by window against ε.
Bounded in time: the whole test ends within ``seconds`` + a few seconds.
"""

from __future__ import annotations

import json
import math
import re
import select
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from . import protocol as P

__all__ = ["LoadTestResult", "run_loadtest"]


@dataclass
class LoadTestResult:
    """What the station saw, and what the server counted (``server``)."""

    scenario: str
    seconds: float
    loss: float
    jitter_ms: float
    samples_sent: int
    samples_dropped: int
    replies_received: int
    replies_dropped: int
    lost_commands: int
    rtt_p50_ms: float
    rtt_p99_ms: float
    rtt_max_ms: float
    held_ticks: int
    unhandled_affected: int
    windows: int
    violations: int
    worst_rmse_over_limit: float
    mean_omega: float
    server: dict

    def as_dict(self) -> dict:
        return asdict(self)


def run_loadtest(scenario: str = "I-1", seconds: float = 5.0, loss: float = 0.0, jitter_ms: float = 0.2,
                 seed: int = 0, action: float | None = None, agent: str | None = None) -> LoadTestResult:
    """Replay ``seconds`` of a scenario through ``dualtrain serve`` in another process; see the module docstring.

    Parameters
    ----------
    scenario : str
        One of the expert-reference cases (I-1 … II-3).
    seconds : float
        Replay length (s), at the scenario's rate.
    loss : float
        Probability that a sample, or a reply, is lost, in [0, 0.5].
    jitter_ms : float
        Each datagram is sent up to this late (uniform), which also reorders them (ms).
    seed : int
        The loss and jitter draws.
    action, agent
        The server's policy: a constant ω̂ (default 1.0, which makes the safety layers work hardest) or a
        DDPG checkpoint.
    """
    from shared_control import get_scenario

    if not (0.0 <= loss <= 0.5):
        raise ValueError(f"loss must lie in [0, 0.5], got {loss!r}")
    if not (0.0 <= jitter_ms <= 50.0):
        raise ValueError(f"jitter_ms must lie in [0, 50], got {jitter_ms!r}")
    if not (0.0 < seconds <= 600.0):
        raise ValueError(f"seconds must lie in (0, 600], got {seconds!r}")
    sc = get_scenario(scenario)
    if sc.reference == "desired":
        raise ValueError("the load test replays expert-reference cases (I-1 … II-3)")
    tr = sc.generate()
    ticks = min(int(round(seconds / sc.dt)), tr.t.size)
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "rl.cli", "serve", "--scenario", scenario, "--port", "0", "--idle-timeout",
               "1.5", "--out", tmp, "--no-record", "--quiet"]
        cmd += ["--agent", agent] if agent else ["--constant", str(1.0 if action is None else action)]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            addr = _listening(proc, timeout=60.0)
            station = _station(addr, tr, ticks, sc.dt, loss, jitter_ms * 1e-3, seed)
            proc.communicate(timeout=15.0)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.communicate()  # drains and closes the pipes
        path = Path(tmp) / "server.json"
        server = json.loads(path.read_text()) if path.exists() else {}
    return _evaluate(sc, tr, ticks, loss, jitter_ms, station, server)


def _listening(proc: subprocess.Popen, timeout: float) -> tuple[str, int]:
    """The address from the server's first line (``listening on udp://HOST:PORT``)."""
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    line = proc.stdout.readline() if ready else ""
    m = re.search(r"udp://([\d.]+):(\d+)", line)
    if not m:
        err = proc.stderr.read() if proc.poll() is not None else ""
        raise RuntimeError(f"the server did not start: {line.strip() or err.strip() or 'no output'}")
    return m.group(1), int(m.group(2))


def _station(addr, tr, ticks: int, dt: float, loss: float, jitter: float, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    XE, XT, t = np.asarray(tr.expert), np.asarray(tr.trainee), np.asarray(tr.t)
    # the schedule: (send time, console, seq), jittered and hence sometimes reordered
    n = 2 * ticks
    seq = np.repeat(np.arange(ticks), 2)
    console = np.tile([P.EXPERT, P.TRAINEE], ticks)
    when = seq * dt + rng.uniform(0.0, jitter, n)
    dropped = rng.random(n) < loss
    order = np.argsort(when, kind="stable")
    drop_reply = rng.random(n) < loss  # per sample: is its reply lost on the way back
    sent_at = np.full((ticks, 2), np.nan)
    rtt = np.full((ticks, 2), np.nan)
    got = np.zeros((ticks, 2), bool)  # a reply arrived at the socket
    applied = np.full((ticks, 3), np.nan)  # the command the slave receives for each tick
    omega = np.full(ticks, np.nan)
    flags = np.zeros((ticks, 2), np.int64)
    buf = bytearray(2048)
    clock = time.perf_counter

    def drain() -> None:
        while True:
            try:
                m = sock.recv_into(buf)
            except BlockingIOError:
                return
            now = clock()
            try:
                c = P.unpack_command(memoryview(buf)[:m])
            except P.ProtocolError:
                continue
            if c.seq >= ticks or c.console > 1:
                continue
            k, j = c.seq, c.console
            got[k, j] = True
            rtt[k, j] = now - sent_at[k, j]
            flags[k, j] = c.flags
            if drop_reply[2 * k + j]:
                continue  # lost on the way back: the slave never sees it
            if np.isnan(applied[k, 0]):
                applied[k] = c.command
                omega[k] = c.omega

    # tick 0 first, alone: the server homes the slave onto the first command (as a rig is homed before a
    # session starts); the 1 kHz stream begins once its reply is back, and tick 0 is left out of the figures
    for j, x in ((P.EXPERT, XE[0]), (P.TRAINEE, XT[0])):
        sent_at[0, j] = clock()
        sock.sendto(P.pack_sample(j, 0, float(t[0]), x), addr)
    deadline = clock() + 5.0
    while not got[0].all() and clock() < deadline:
        drain()
    rest = seq > 0
    when, order = when - dt, order[rest[order]]
    t0 = clock() + 0.05
    for i in order:
        due = t0 + when[i]
        while clock() < due:
            drain()
        k, j = int(seq[i]), int(console[i])
        x = XE[k] if j == P.EXPERT else XT[k]
        sent_at[k, j] = clock()
        if dropped[i]:
            continue
        sock.sendto(P.pack_sample(j, k, float(t[k]), x), addr)
    end = clock() + 0.2
    while clock() < end:
        drain()
    sock.sendto(P.pack_sample(P.EXPERT, ticks, float(t[ticks - 1]) + dt, XE[ticks - 1], P.STATUS_END), addr)
    sock.sendto(P.pack_sample(P.TRAINEE, ticks, float(t[ticks - 1]) + dt, XT[ticks - 1], P.STATUS_END), addr)
    end = clock() + 0.05
    while clock() < end:
        drain()
    sock.close()
    return {"dropped": dropped.reshape(ticks, 2), "drop_reply": drop_reply.reshape(ticks, 2), "got": got,
            "rtt": rtt, "applied": applied, "omega": omega, "flags": flags}


def _evaluate(sc, tr, ticks, loss, jitter_ms, st: dict, server: dict) -> LoadTestResult:
    dropped, got, rtt = st["dropped"].copy(), st["got"], st["rtt"]
    dropped[0] = False  # tick 0 is always sent (the homing tick)
    sent = ~dropped
    sent[0] = False  # ... and left out of the figures
    lost = int(np.count_nonzero(sent & ~got))
    r = rtt[sent & got] * 1e3
    # the slave applies each tick's command; a tick without one holds the previous command
    applied = st["applied"].copy()
    held = np.isnan(applied[:, 0])
    XE = np.asarray(tr.expert)[:ticks]
    first = int(np.argmax(~held)) if (~held).any() else ticks
    applied[:first] = XE[:first]  # before the first command the slave has not moved: count it as on the expert
    for k in range(first, ticks):
        if held[k]:
            applied[k] = applied[k - 1]
    M = sc.window_samples
    K = ticks // M
    err = np.sum((applied[: K * M] - XE[: K * M]) ** 2, axis=1).reshape(K, M)
    rmse = np.sqrt(err.mean(axis=1)) if K else np.zeros(0)
    fl = st["flags"]
    # an affected sample is handled when the other console's reply for that tick carries the fallback flag
    e_lost = dropped[:, 0] & got[:, 1]
    t_lost = dropped[:, 1] & got[:, 0]
    unhandled = int(np.count_nonzero(e_lost & ((fl[:, 1] & P.FLAG_EXPERT_HOLD) == 0)
                                     & ((fl[:, 1] & P.FLAG_STOPPED) == 0))
                    + np.count_nonzero(t_lost & ((fl[:, 0] & (P.FLAG_TRAINEE_FALLBACK | P.FLAG_STOPPED)) == 0)))
    om = st["omega"]
    return LoadTestResult(
        scenario=sc.name, seconds=ticks * sc.dt, loss=loss, jitter_ms=jitter_ms,
        samples_sent=int(sent.sum()), samples_dropped=int(dropped.sum()),
        replies_received=int(got.sum()), replies_dropped=int(np.count_nonzero(got & st["drop_reply"])),
        lost_commands=lost,
        rtt_p50_ms=float(np.percentile(r, 50)) if r.size else math.nan,
        rtt_p99_ms=float(np.percentile(r, 99)) if r.size else math.nan,
        rtt_max_ms=float(r.max()) if r.size else math.nan,
        held_ticks=int(held[first:].sum()), unhandled_affected=unhandled, windows=K,
        violations=int(np.count_nonzero(rmse > sc.rmse_limit * (1 + 1e-9))),
        worst_rmse_over_limit=float(rmse.max() / sc.rmse_limit) if K else 0.0,
        mean_omega=float(np.nanmean(om)) if np.isfinite(om).any() else 0.0, server=server,
    )
