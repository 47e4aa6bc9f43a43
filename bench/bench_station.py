"""Benchmark: dualtrain-station and the window-rate server (protocol v4) on loopback, under faults.

Synthetic consoles at 1 kHz, a constant ω̂ = 0.8 behind the server's predictive filter:
a lossless session, the same with 5 % loss and up to 0.5 ms jitter each way (a relay), the same under a
10 kHz flood of forged decisions from the server's own address, and a session whose server (its own
process) is stopped for 3 s mid-session.

Run:  python bench/bench_station.py [--json FILE] [--quick]
"""

from __future__ import annotations

from common import bench_main
from loopback import decided_session, paused_server_session


def run(quick: bool = False) -> dict:
    secs = 10.0 if quick else 60.0
    clean = decided_session(secs, seed=0)
    lossy = decided_session(secs, loss=0.05, jitter=0.0005, seed=0)
    flood = decided_session(min(secs, 10.0), seed=0, flood_hz=10_000.0)
    paused = paused_server_session(9.0, 3.0, 3.0)
    return {
        "seconds": secs, "clean": clean, "loss5": lossy, "flood": flood, "paused": paused,
        "decision_latency_p99_ms": clean["decision_latency_p99_ms"],
        "lossy_mean_omega_gap": abs(clean["mean_omega"] - lossy["mean_omega"]),
        "paused_server_violations": paused["violations"],
        "forged_packets_accepted": flood["forged_accepted"],
        "station_server_cpu_share": clean["server"]["decide_seconds"] / secs,
    }


def report(f: dict) -> None:
    c, lo, fl, p = f["clean"], f["loss5"], f["flood"], f["paused"]
    print(f"lossless {f['seconds']:.0f} s: mean ω {c['mean_omega']:.3f}, violations {c['violations']}, decisions "
          f"applied {c['decisions_applied']}, decision latency p99 {c['decision_latency_p99_ms']:.1f} ms "
          f"(target <= 20 ms), station period p99 {c['period_late_p99_us']} µs, max {c['period_late_max_us']:.0f} µs")
    print(f"5 % loss + 0.5 ms jitter: mean ω {lo['mean_omega']:.3f} (gap {f['lossy_mean_omega_gap']:.3f}, target "
          f"<= 0.05), violations {lo['violations']}, dropped by the relay {lo['relay_dropped']}")
    print(f"forged flood ({fl['forged_sent']} datagrams): accepted {fl['forged_accepted']} (target 0), dropped "
          f"{fl['dropped']}, mean ω {fl['mean_omega']:.3f}, violations {fl['violations']}")
    print(f"server paused 3 s: violations {p['violations']}, decision timeouts {p['decision_timeouts']}, decisions "
          f"applied {p['decisions_applied']}, periods over 1 ms {p['periods_over_1ms']}")
    print(f"server decision CPU: {100 * f['station_server_cpu_share']:.2f} % of the session (target <= 10 %)")


if __name__ == "__main__":
    bench_main(__doc__, run, report)
