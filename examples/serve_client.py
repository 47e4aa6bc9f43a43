"""A station for ``dualtrain serve`` in Python: replay a scenario's two consoles at 1 kHz, print what comes back.

Start the server first (another terminal), then this client::

    dualtrain serve --port 47000
    python examples/serve_client.py --port 47000 --seconds 5

Each tick sends the expert's and the trainee's sample (``rl.protocol``) and
waits for both commands; a command that has not arrived within 5 ms counts as
lost.  For the full loopback load test with injected loss and jitter, see
``rl.loadtest.run_loadtest`` (``python bench/bench_server.py``).
"""

from __future__ import annotations

import argparse
import socket
import time

import numpy as np

from rl import protocol as P
from shared_control import get_scenario

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("--host", default="127.0.0.1")
parser.add_argument("--port", type=int, default=47000)
parser.add_argument("--scenario", default="I-1", help="whose consoles to replay (default I-1)")
parser.add_argument("--seconds", type=float, default=5.0)
args = parser.parse_args()

tr = get_scenario(args.scenario).generate()
ticks = min(int(args.seconds * 1000), tr.t.size)
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
sock.settimeout(0.005)
server = (args.host, args.port)
rtt, omega, lost, flags = [], [], 0, {"trainee fallback": 0, "expert hold": 0, "stopped": 0}
t0 = time.perf_counter() + 0.1
for k in range(ticks):
    while time.perf_counter() < t0 + k * 1e-3:  # the station's 1 kHz clock
        pass
    sent = time.perf_counter()
    sock.sendto(P.pack_sample(P.EXPERT, k, float(tr.t[k]), tr.expert[k]), server)
    sock.sendto(P.pack_sample(P.TRAINEE, k, float(tr.t[k]), tr.trainee[k]), server)
    for _ in range(2):
        try:
            cmd = P.unpack_command(sock.recv(128))
        except (TimeoutError, P.ProtocolError):
            lost += 1
            continue
        rtt.append((time.perf_counter() - sent) * 1e3)
        omega.append(cmd.omega)
        flags["trainee fallback"] += bool(cmd.flags & P.FLAG_TRAINEE_FALLBACK)
        flags["expert hold"] += bool(cmd.flags & P.FLAG_EXPERT_HOLD)
        flags["stopped"] += bool(cmd.flags & P.FLAG_STOPPED)
    if k == 0:
        t0 = time.perf_counter() - 1e-3  # the server homes the slave on the first command; start the clock after

r = np.array(rtt[2:])  # tick 0 includes the homing
print(f"{len(rtt)} commands, {lost} lost; round trip p50 {np.percentile(r, 50):.3f} ms, "
      f"p99 {np.percentile(r, 99):.3f} ms, max {r.max():.3f} ms")
print(f"mean ω {np.mean(omega):.3f}; flags: " + ", ".join(f"{v} {k}" for k, v in flags.items()))
