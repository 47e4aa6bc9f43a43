"""Benchmark: the 1 kHz live path — per-sample tick and decision tick latencies of the session loop.

A scenario I-1 session runs sample by sample through ``TrainingSession.tick``
with everything a live station runs: the input watchdog, both online Kalman
filters and the skill, the authority ramp, the budget guard, fusion (Eq. 1),
the Pinocchio iiwa's IK step and the per-sample log.  Decisions (the DDPG actor
and the QP filter) are taken in idle time right after each window closes, as
``dualtrain serve`` does, and timed on their own.  The cyclic collector is kept
off the deadline with ``realtime_section`` (``gc.freeze`` after warm-up).

The compiled core alone (``station/``: ``dt_rt_tick``, timed in C over 10⁶ ticks on the thread's CPU
clock and the wall clock, by ``station/bench/bench_core.c``; a tick's own cost is the least of its
timings: three back to back from the same state and, for a tick still over 3 µs, five more at the
end of the run, because on this VM the host's interrupts are charged to the thread's CPU clock)
and the session's tick without a slave model (Kalman and skill in Python, the per-sample safety in
the core) are timed beside it.

Run:  python bench/bench_realtime.py [--json FILE] [--quick]
"""

from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from common import bench_main

from rl import DDPG, DDPGConfig
from safety import default_layers
from shared_control import get_scenario
from shared_control.devices import LiveConsole
from shared_control.realtime import TickTimer, realtime_section
from shared_control.robot import SlaveRobot
from shared_control.session import SessionConfig, TrainingSession
from shared_control.settings import DEFAULT_SETTINGS

DEADLINE_US = DEFAULT_SETTINGS.dt * 1e6  # one sample period (1 ms at the paper's 1 kHz)
ROOT = Path(__file__).resolve().parent.parent


def core_tick(ticks: int, reproject: bool = True) -> dict:
    """The C core's tick, timed in C (``station/bench/bench_core.c``, built here with the system compiler), with or
    without the filter's re-projection inside the window (timed apart, in the period's idle time)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("bench_realtime needs a C compiler (cc or gcc) for the core's benchmark")
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(tmp) / "bench_core"
        subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", "-I", str(ROOT / "station/include"),
                        str(ROOT / "station/src/dualtrain_rt.c"), str(ROOT / "station/src/dualtrain_proto.c"),
                        str(ROOT / "station/bench/bench_core.c"),
                        "-lm", "-o", str(exe)], check=True, capture_output=True)
        out = subprocess.run([str(exe), str(ticks), str(int(reproject))], check=True, capture_output=True,
                             text=True, timeout=300)
    return json.loads(out.stdout)


def station_loop(seconds: float) -> dict:
    """``dualtrain-station``'s 1 kHz period on this machine (synthetic consoles, a constant decision), with and
    without ``--rt`` (SCHED_FIFO and mlockall, skipped with a note when not permitted)."""
    from live.station import run_station

    out = {}
    for label, extra in (("plain", []), ("rt", ["--rt"])):
        rc, summary, err = run_station(["--omega", "0.8", "--seconds", str(seconds), *extra],
                                       timeout=seconds * 3 + 30)
        if rc != 0 or summary is None:
            raise RuntimeError(f"dualtrain-station failed: {err}")
        out[label] = {"p50_us": summary["period_late_p50_us"], "p99_us": summary["period_late_p99_us"],
                      "max_us": summary["period_late_max_us"], "over_1ms": summary["periods_over_1ms"],
                      "ticks": summary["ticks"], "note": err.strip()}
    return out


def session_tick(ticks: int) -> dict:
    """``TrainingSession.tick`` with the full safety stack and no slave model, and with the Pinocchio slave."""
    out = {}
    for label, slave in (("no_slave", False), ("iiwa", True)):
        sess, tr = live_session(record=False, slave=slave)
        t, XE, XT = tr.t, np.asarray(tr.expert), np.asarray(tr.trainee)
        sess.prepare()
        for k in range(2000):
            sess.tick(t[k], XE[k], t[k], XT[k])
            if sess.decision_pending:
                sess.decide()
        timer = TickTimer(ticks, DEADLINE_US)
        clock = time.perf_counter_ns
        with realtime_section():
            for i in range(ticks):
                k = (2000 + i) % t.size
                t0 = clock()
                sess.tick(t[k], XE[k], t[k], XT[k])
                timer.add(clock() - t0)
                if sess.decision_pending:
                    sess.decide()
        out[label] = timer.summary()
    return out


def live_session(name: str = "I-1", policy=None, record: bool = True, slave: bool = True
                 ) -> tuple[TrainingSession, object]:
    """A session as ``dualtrain serve`` runs it, and the scenario's data to push through it."""
    sc = get_scenario(name)
    tr = sc.generate()
    cfg = SessionConfig(rmse_limit=sc.rmse_limit, dt=sc.dt, window=sc.window, max_authority=sc.max_authority)
    policy = policy or DDPG(config=DDPGConfig(seed=0)).numpy_policy()
    sess = TrainingSession(cfg, LiveConsole("expert"), LiveConsole("trainee"), policy=policy,
                           safety=default_layers(sc.rmse_limit, sc.max_authority),
                           slave=SlaveRobot() if slave else None, record=record)
    return sess, tr


def run(quick: bool = False) -> dict:
    ticks = 20_000 if quick else 100_000
    sess, tr = live_session()
    n_data = tr.t.size
    t, XE, XT = tr.t, np.asarray(tr.expert), np.asarray(tr.trainee)
    sess.prepare()
    warm = 2000
    for k in range(warm):  # warm-up: first decisions set up the OSQP workspace, the IK settles
        sess.tick(t[k], XE[k], t[k], XT[k])
        if sess.decision_pending:
            sess.decide()
    sample = TickTimer(ticks, DEADLINE_US)
    decision = TickTimer(ticks // 100 + 10, DEADLINE_US)
    clock = time.perf_counter_ns
    with realtime_section():
        for i in range(ticks):
            k = (warm + i) % n_data
            t0 = clock()
            sess.tick(t[k], XE[k], t[k], XT[k])
            sample.add(clock() - t0)
            if sess.decision_pending:
                t0 = clock()
                sess.decide()
                decision.add(clock() - t0)
            if sess.stopped:
                raise RuntimeError(f"the session stopped: {sess.stop_reason}")
    s, d = sample.summary(), decision.summary()
    counts, edges = sample.histogram()
    core = core_tick(100_000 if quick else 1_000_000)
    plain = core_tick(100_000 if quick else 1_000_000, reproject=False)
    bare = session_tick(ticks // 2)
    station = station_loop(5.0 if quick else 30.0)
    return {
        "station_period_p99_jitter_us": station["plain"]["p99_us"], "station_period_max_us": station["plain"]["max_us"],
        "station_periods_over_1ms": station["plain"]["over_1ms"], "station_ticks": station["plain"]["ticks"],
        "station_period_p50_us": station["plain"]["p50_us"], "station_rt_p99_jitter_us": station["rt"]["p99_us"],
        "station_rt_max_us": station["rt"]["max_us"], "station_rt_over_1ms": station["rt"]["over_1ms"],
        "station_rt_note": station["rt"]["note"], "seal_telemetry_us": core["seal_telemetry_us"],
        "core_ticks": core["ticks"], "core_tick_p50_us": core["own_p50_us"], "core_tick_p99_us": core["own_p99_us"],
        "core_tick_max_cpu_us": core["own_max_us"], "core_tick_max_us": core["wall_max_us"],
        "core_tick_single_p99_us": core["cpu_p99_us"], "core_tick_single_max_cpu_us": core["cpu_max_us"],
        "core_ticks_retimed": core["retimed"],
        "core_tick_plain_p50_us": plain["own_p50_us"], "core_tick_plain_p99_us": plain["own_p99_us"],
        "reprojections": core["reprojections"], "reproject_p50_us": core["reproject_p50_us"],
        "reproject_p99_us": core["reproject_p99_us"], "reproject_max_us": core["reproject_max_us"],
        "core_tick_wall_p99_us": core["wall_p99_us"], "core_clock_overhead_cpu_us": core["clock_overhead_cpu_us"],
        "session_tick_p99_us": bare["no_slave"]["p99_us"], "session_tick_p50_us": bare["no_slave"]["p50_us"],
        "session_tick_max_us": bare["no_slave"]["max_us"], "session_tick_iiwa_p99_us": bare["iiwa"]["p99_us"],
        "ticks": ticks,
        "tick_p50_us": s["p50_us"], "tick_p99_us": s["p99_us"], "tick_p999_us": s["p999_us"],
        "tick_max_us": s["max_us"], "tick_mean_us": s["mean_us"], "deadline_misses": s["deadline_misses"],
        "decisions": d["count"], "decision_p50_us": d["p50_us"], "decision_p99_us": d["p99_us"],
        "decision_max_us": d["max_us"],
        "histogram_edges_us": edges.tolist(), "histogram_counts": counts.tolist(),
        "violations": int(sum(w.violation for w in sess.windows)),
    }


def report(f: dict) -> None:
    print(f"per-sample tick over {f['ticks']} ticks (watchdog, 2 Kalman updates, skill, guard, fusion, iiwa IK, log):")
    print(f"  p50 {f['tick_p50_us']:.1f} µs   p99 {f['tick_p99_us']:.1f} µs   p99.9 {f['tick_p999_us']:.1f} µs   "
          f"max {f['tick_max_us']:.1f} µs   (targets: p99 <= 100 µs, max <= {DEADLINE_US:.0f} µs)")
    print(f"  deadline misses (> {DEADLINE_US:.0f} µs): {f['deadline_misses']}")
    print(f"decision tick (DDPG actor + QP filter), {f['decisions']} decisions: p50 {f['decision_p50_us']:.1f} µs   "
          f"p99 {f['decision_p99_us']:.1f} µs   max {f['decision_max_us']:.1f} µs   (target p99 <= 300 µs)")
    edges, counts = f["histogram_edges_us"], f["histogram_counts"]
    print("histogram (µs: ticks):", ", ".join(f"{edges[i]:.0f}-{edges[i + 1]:.0f}: {c}"
                                             for i, c in enumerate(counts) if c))
    print(f"window violations: {f['violations']}")
    print(f"core tick (C, {f['core_ticks']} ticks, thread CPU time, each tick's own cost): p50 "
          f"{f['core_tick_p50_us']:.2f} µs   p99 {f['core_tick_p99_us']:.2f} µs   "
          f"max {f['core_tick_max_cpu_us']:.1f} µs   (targets p99 <= 2, max <= 20 µs; single timings p99 "
          f"{f['core_tick_single_p99_us']:.2f} µs, max "
          f"{f['core_tick_single_max_cpu_us']:.1f} µs CPU, {f['core_tick_max_us']:.1f} µs wall; clock cost "
          f"{f['core_clock_overhead_cpu_us']:.2f} µs)")
    print(f"  without the filter's re-projection: p50 {f['core_tick_plain_p50_us']:.2f} µs   p99 "
          f"{f['core_tick_plain_p99_us']:.2f} µs; the re-projection itself ({f['reprojections']}, in the period's "
          f"idle time): p50 {f['reproject_p50_us']:.2f} µs   p99 {f['reproject_p99_us']:.2f} µs   "
          f"max {f['reproject_max_us']:.1f} µs")
    print(f"dualtrain-station period ({f['station_ticks']} ticks), lateness p50 / p99 / max: "
          f"{f['station_period_p50_us']} / {f['station_period_p99_jitter_us']} / {f['station_period_max_us']:.0f} µs, "
          f"{f['station_periods_over_1ms']} periods over 1 ms (target p99 <= 50 µs); with --rt p99 "
          f"{f['station_rt_p99_jitter_us']} µs, max {f['station_rt_max_us']:.0f} µs {f['station_rt_note']}")
    print(f"sealing a full telemetry datagram (HMAC-SHA256, 1 KB): {f['seal_telemetry_us']:.1f} µs")
    print(f"session tick without a slave model: p50 {f['session_tick_p50_us']:.1f} µs   p99 "
          f"{f['session_tick_p99_us']:.1f} µs   (target p99 <= 40 µs); with the iiwa slave p99 "
          f"{f['session_tick_iiwa_p99_us']:.1f} µs")


if __name__ == "__main__":
    bench_main(__doc__, run, report)
