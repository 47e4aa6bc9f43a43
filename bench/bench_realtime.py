"""Benchmark: the 1 kHz live path — per-sample tick and decision tick latencies of the session loop.

A scenario I-1 session runs sample by sample through ``TrainingSession.tick``
with everything a live station runs: the input watchdog, both online Kalman
filters and the skill, the authority ramp, the budget guard, fusion (Eq. 1),
the Pinocchio iiwa's IK step and the per-sample log.  Decisions (the DDPG actor
and the QP filter) are taken in idle time right after each window closes, as
``dualtrain serve`` does, and timed on their own.  The cyclic collector is kept
off the deadline with ``realtime_section`` (``gc.freeze`` after warm-up).

Run:  python bench/bench_realtime.py [--json FILE] [--quick]
"""

from __future__ import annotations

import time

import numpy as np
from common import bench_main

from rl import DDPG, DDPGConfig
from safety import default_layers
from shared_control import get_scenario
from shared_control.devices import LiveConsole
from shared_control.realtime import TickTimer, realtime_section
from shared_control.robot import SlaveRobot
from shared_control.session import SessionConfig, TrainingSession

DEADLINE_US = 1000.0  # one sample period at 1 kHz


def live_session(name: str = "I-1", policy=None, record: bool = True) -> tuple[TrainingSession, object]:
    """A session as ``dualtrain serve`` runs it, and the scenario's data to push through it."""
    sc = get_scenario(name)
    tr = sc.generate()
    cfg = SessionConfig(rmse_limit=sc.rmse_limit, dt=sc.dt, window=sc.window, max_authority=sc.max_authority)
    policy = policy or DDPG(config=DDPGConfig(seed=0)).numpy_policy()
    sess = TrainingSession(cfg, LiveConsole("expert"), LiveConsole("trainee"), policy=policy,
                           safety=default_layers(sc.rmse_limit, sc.max_authority), slave=SlaveRobot(), record=record)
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
    return {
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
          f"max {f['tick_max_us']:.1f} µs   (targets: p99 <= 100 µs, max <= 1000 µs)")
    print(f"  deadline misses (> {DEADLINE_US:.0f} µs): {f['deadline_misses']}")
    print(f"decision tick (DDPG actor + QP filter), {f['decisions']} decisions: p50 {f['decision_p50_us']:.1f} µs   "
          f"p99 {f['decision_p99_us']:.1f} µs   max {f['decision_max_us']:.1f} µs   (target p99 <= 300 µs)")
    edges, counts = f["histogram_edges_us"], f["histogram_counts"]
    print("histogram (µs: ticks):", ", ".join(f"{edges[i]:.0f}-{edges[i + 1]:.0f}: {c}"
                                             for i, c in enumerate(counts) if c))
    print(f"window violations: {f['violations']}")


if __name__ == "__main__":
    bench_main(__doc__, run, report)
