"""Benchmark: ``dualtrain serve`` on loopback at 1 kHz — round trip, lost commands and fallbacks.

Runs :func:`rl.loadtest.run_loadtest` twice on scenario I-1 (the server in its
own process with the Pinocchio iiwa, the full safety stack and a constant
ω̂ = 1 that keeps the filter and the guard busy): without injected loss, and
with 5 % of samples and 5 % of replies lost plus up to 0.5 ms of jitter.

Run:  python bench/bench_server.py [--json FILE] [--quick]
"""

from __future__ import annotations

from common import bench_main

from rl.loadtest import run_loadtest


def run(quick: bool = False) -> dict:
    secs = 3.0 if quick else 10.0
    clean = run_loadtest("I-1", seconds=secs, loss=0.0, jitter_ms=0.2, seed=0)
    lossy = run_loadtest("I-1", seconds=secs, loss=0.05, jitter_ms=0.5, seed=1)
    out = {"seconds": secs}
    for name, r in (("clean", clean), ("loss5", lossy)):
        d = r.as_dict()
        srv = d.pop("server")
        out[name] = d
        out[name]["server"] = {k: srv.get(k) for k in ("ticks", "trainee_fallbacks", "expert_holds", "late",
                                                       "duplicates", "out_of_order", "malformed", "violations",
                                                       "tick_us", "decision_us")}
    out["server_rtt_p50_ms"] = clean.rtt_p50_ms
    out["server_rtt_p99_ms"] = clean.rtt_p99_ms
    out["server_rtt_max_ms"] = clean.rtt_max_ms
    out["server_lost_commands"] = clean.lost_commands
    out["server_loss5_violations"] = lossy.violations
    out["server_loss5_unhandled"] = lossy.unhandled_affected
    return out


def report(f: dict) -> None:
    titles = (("clean", "no injected loss, jitter ≤ 0.2 ms"), ("loss5", "5 % loss each way, jitter ≤ 0.5 ms"))
    for name, title in titles:
        r = f[name]
        s = r["server"]
        print(f"{title}, {r['seconds']:.0f} s at 1 kHz (scenario {r['scenario']}):")
        print(f"  round trip p50 {r['rtt_p50_ms']:.3f} ms  p99 {r['rtt_p99_ms']:.3f} ms  max {r['rtt_max_ms']:.3f} ms")
        print(f"  samples sent {r['samples_sent']}, dropped {r['samples_dropped']}; replies received "
              f"{r['replies_received']}, dropped on the way back {r['replies_dropped']}; lost commands "
              f"{r['lost_commands']}")
        print(f"  server: {s['ticks']} ticks, {s['trainee_fallbacks']} trainee fallbacks, {s['expert_holds']} expert "
              f"holds, {s['late']} late, {s['out_of_order']} out of order; station: {r['held_ticks']} ticks held")
        print(f"  affected samples without their fallback flag: {r['unhandled_affected']}; windows {r['windows']}, "
              f"violations {r['violations']} (worst RMSE/ε {r['worst_rmse_over_limit']:.3f}), mean ω "
              f"{r['mean_omega']:.3f}")


if __name__ == "__main__":
    bench_main(__doc__, run, report)
