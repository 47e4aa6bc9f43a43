"""Station and server sessions under faults, over loopback: the harness the fault tests and ``bench_station.py`` run
(``bench/`` on the import path, as the tests' ``conftest.py`` puts it).

* :func:`decided_session`: a station against the window-rate server (in a thread), optionally through a
  lossy, jittery relay and under a flood of forged decisions from the server's own address;
* :func:`paused_server_session`: the server in its own process, stopped (``SIGSTOP``) for a while
  mid-session and continued.

Each returns the station's JSON summary with the server's side added; bounded in time, loopback only.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from lossy_relay import LossyRelay

from live import protocol
from live.server import DecisionServer, default_filter
from live.station import build_station, run_station

__all__ = ["decided_session", "paused_server_session"]


def _run_station(args: list[str], timeout: float) -> dict:
    rc, summary, err = run_station(args, timeout=timeout)
    if rc != 0 or summary is None:
        raise RuntimeError(f"dualtrain-station failed ({rc}): {err.strip()}")
    return summary


def decided_session(seconds: float = 10.0, *, loss: float = 0.0, jitter: float = 0.0, seed: int = 0,
                    action: float = 0.8, flood_hz: float = 0.0, key_dir: str | None = None,
                    pace: str = "realtime") -> dict:
    """A synthetic station session decided by the server; ``flood_hz`` forged decisions a second meanwhile;
    ``pace`` the station's (``"lockstep"``: unpaced, each window waiting for its decision)."""
    from shared_control import ConstantPolicy

    with tempfile.TemporaryDirectory(dir=key_dir) as tmp:
        key = protocol.new_key()
        key_file = protocol.write_key(Path(tmp) / "session.key", key)
        srv = DecisionServer(key, ConstantPolicy(action), make_filter=default_filter)
        srv.warm_up()  # as serve does (a lockstep station would otherwise outrun the first HELLO's imports)
        th = threading.Thread(target=srv.serve, kwargs={"timeout": seconds + 30, "idle_timeout": 5}, daemon=True)
        th.start()
        stop, sent = threading.Event(), [0]

        def flood() -> None:  # the right format under the long-term key (which tags nothing), under the session's
            while srv._peer is None and not stop.is_set():  # own key for another session id, truncated: all from
                stop.wait(0.01)  # the server's socket
            sess = srv.stats.session or 0
            bad = [protocol.seal(protocol.Decision(1, 1.0, 1.0, 1.0, 10**9), sess, 2**64 - 1, key),
                   protocol.seal(protocol.Decision(1, 1.0, 1.0, 1.0, 10**9), sess ^ 1, 7, srv._down)]
            bad.append(bad[0][:-3])
            period, t_next = 1.0 / flood_hz, time.monotonic()
            while not stop.is_set():
                srv.sock.sendto(bad[sent[0] % 3], srv._peer)
                sent[0] += 1
                t_next += period
                stop.wait(max(0.0, t_next - time.monotonic()))

        attacker = threading.Thread(target=flood, daemon=True) if flood_hz > 0 else None
        if attacker:
            attacker.start()
        try:
            with LossyRelay(srv.address, loss=loss, jitter=jitter, seed=seed) as relay:
                host, port = relay.address
                out = _run_station(["--server", f"{host}:{port}", "--key", str(key_file), "--seconds", str(seconds),
                                    "--seed", str(seed), "--pace", pace], timeout=seconds * 3 + 30)
                out["relay_dropped"] = dict(relay.dropped)
                stop.set()  # the flood ends before the relay drains and closes
        finally:
            stop.set()
            if attacker:
                attacker.join(5)
            th.join(10)
            srv.close()
    st = srv.stats
    out["server"] = {"telemetry": st.telemetry, "decisions_sent": st.decisions_sent, "resends": st.resends,
                     "acks": st.acks, "dropped": st.dropped, "decide_seconds": st.decide_seconds}
    out["forged_sent"] = sent[0]
    # every decision the station opened was one the server sealed: anything beyond its copies came from elsewhere
    out["forged_accepted"] = max(0, out["decisions"] - (st.decisions_sent + st.resends))
    return out


def paused_server_session(seconds: float = 9.0, pause_at: float = 3.0, pause_s: float = 3.0,
                          log: str | None = None) -> dict:
    """The server in its own process (``dualtrain serve``), stopped for ``pause_s`` mid-session."""
    with tempfile.TemporaryDirectory() as tmp:
        key_file = protocol.write_key(Path(tmp) / "session.key")
        proc = subprocess.Popen([sys.executable, "-m", "dualtrain.cli", "serve",
                                 "--key", str(key_file), "--port", "0", "--constant", "0.8", "--idle-timeout", "30",
                                 "--duration", str(seconds + 30)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = proc.stdout.readline()
            if "udp://" not in line:
                raise RuntimeError(f"the server did not start: {line}{proc.stderr.read()}")
            addr = line.split("udp://")[1].split(";")[0]
            args = ["--server", addr, "--key", str(key_file), "--seconds", str(seconds)] + (["--log", log] if log
                                                                                             else [])
            st = subprocess.Popen([str(build_station()), *args], stdout=subprocess.PIPE, text=True)
            time.sleep(pause_at)
            proc.send_signal(signal.SIGSTOP)
            time.sleep(pause_s)
            proc.send_signal(signal.SIGCONT)
            out, _ = st.communicate(timeout=seconds * 3 + 30)
        finally:
            proc.kill()
            proc.wait(10)
    if st.returncode != 0:
        raise RuntimeError(f"dualtrain-station failed ({st.returncode})")
    return json.loads(out.strip().splitlines()[-1])
