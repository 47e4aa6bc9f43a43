"""A live session on one machine: the C station runs the 1 kHz loop, the window-rate server decides.

The two parties of protocol v4, over loopback:

* ``dualtrain-station`` (C, built on first use) reads both consoles (here a synthetic trainee whose
  deviation is ``--deviation`` m rms), screens them, ramps the authority, guards the window's RMSE
  budget and fuses the command, 1 000 times a second; it streams telemetry and applies one decision
  per window;
* the server (:class:`live.server.DecisionServer`, in a thread here) assesses the trainee's skill from
  the telemetry and, at each window's end, sends the next window's ω target: the policy's ω̂ (a
  constant, or an agent checkpoint with ``--agent``) behind the predictive filter.

Both read the same long-term key; a handshake gives the session its own keys.  Run::

    python examples/live_session.py --seconds 5
    python examples/live_session.py --agent results/agent_generalist --deviation 0.001

On a rig, run the two as separate programs (docs/station.md):
``dualtrain serve --key K --agent A`` and ``dualtrain station -- --server HOST:PORT --key K ...``.
"""

import argparse
import csv
import tempfile
import threading
from pathlib import Path

from live import protocol
from live.server import DecisionServer, default_filter
from live.station import run_station
from shared_control import ConstantPolicy

parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
parser.add_argument("--seconds", type=float, default=5.0, help="session length (default 5)")
parser.add_argument("--deviation", type=float, default=0.0015, help="the synthetic trainee's rms deviation, m")
parser.add_argument("--eps", type=float, default=0.002, help="ε, the RMSE limit (m; default 0.002)")
parser.add_argument("--constant", type=float, default=0.8, help="a constant ω̂ (default 0.8)")
parser.add_argument("--agent", help="a DDPG checkpoint, or an ensemble's folder (the main job's "
                                     "results/agent_generalist), instead of the constant")
args = parser.parse_args()

if args.agent:
    from rl.training import load_policy

    policy = load_policy(args.agent).numpy_policy()  # a checkpoint, or an ensemble's folder (the main job's)
else:
    policy = ConstantPolicy(args.constant)

with tempfile.TemporaryDirectory() as tmp:
    key_file = protocol.write_key(Path(tmp) / "session.key")  # `dualtrain keygen FILE` on a rig
    server = DecisionServer(protocol.read_key(key_file), policy, make_filter=default_filter,
                            log=Path(tmp) / "decisions.csv")
    thread = threading.Thread(target=server.serve, kwargs={"timeout": args.seconds + 30, "idle_timeout": 5})
    thread.start()
    host, port = server.address
    rc, summary, err = run_station(["--server", f"{host}:{port}", "--key", str(key_file),
                                    "--seconds", str(args.seconds), "--deviation", str(args.deviation),
                                    "--eps", str(args.eps), "--log", str(Path(tmp) / "station.csv")],
                                   timeout=args.seconds * 3 + 30)
    thread.join(10)
    server.close()
    with open(Path(tmp) / "decisions.csv", newline="") as f:
        decisions = list(csv.DictReader(f))
if rc != 0:
    raise SystemExit(f"the station failed: {err}")

print(f"station: {summary['ticks']} ticks, {summary['windows']} windows, {summary['violations']} violations, "
      f"mean ω {summary['mean_omega']:.3f}")
print(f"  decisions applied {summary['decisions_applied']}, decision time-outs {summary['decision_timeouts']}, "
      f"latency p99 {summary['decision_latency_p99_ms']:.2f} ms, period lateness p99 "
      f"{summary['period_late_p99_us']:.0f} µs")
st = server.stats
print(f"server: {st.telemetry} telemetry datagrams, {st.decisions_sent} decisions, {st.resends} re-sent, "
      f"{sum(st.dropped.values())} dropped")
print("window  Φ_Δ    ω      Δ/ε    ω target   (observed before the decision)")
for row in decisions:
    print(f"{int(row['window']):6d}  {float(row['phi']):.3f}  {float(row['omega']):.3f}  "
          f"{float(row['delta_over_eps']):.3f}  {float(row['omega_target']):.3f}")
