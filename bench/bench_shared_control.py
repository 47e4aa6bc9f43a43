"""Benchmark: the slave's IK step, the linear slave model against the Pinocchio slave, and one
session window (1 s at 1 kHz) in block mode.

Run:  python bench/bench_shared_control.py [--json FILE] [--quick]
"""

from __future__ import annotations

import time

import numpy as np
from common import bench_main

from shared_control.robot import LinearSlaveModel, SlaveRobot
from shared_control.scenarios import SCENARIOS, get_scenario
from shared_control.session import ArrayDevice, ConstantPolicy, SessionConfig, TrainingSession


def ik_step_us(samples: int) -> tuple[float, float]:
    sc = get_scenario("I-1")
    X = np.asarray(sc.generate().expert[:samples])
    robot = SlaveRobot()
    times = np.empty(samples)
    for i in range(samples):
        t0 = time.perf_counter()
        robot.step(X[i])
        times[i] = time.perf_counter() - t0
    return float(np.median(times) * 1e6), float(np.percentile(times, 99) * 1e6)


def linear_vs_pinocchio(seconds: float, omega: float = 0.8) -> dict[str, float]:
    """Per-window deviation Δ through both slaves at a fixed ω; worst relative difference per scenario."""
    out = {}
    for name, sc in SCENARIOS.items():
        tr = sc.generate()
        n = int(seconds / sc.dt)
        deltas = []
        for slave in (SlaveRobot(), LinearSlaveModel(0.0)):
            ref = "desired" if sc.reference == "desired" else "expert"
            cfg = SessionConfig(rmse_limit=sc.rmse_limit, reference=ref, rate_limit=100.0, initial_omega=omega)
            desired = ArrayDevice(tr.desired[:n]) if tr.desired is not None else None
            s = TrainingSession(cfg, ArrayDevice(tr.expert[:n]), ArrayDevice(tr.trainee[:n]), desired=desired,
                                policy=ConstantPolicy(omega), slave=slave, record=False)
            deltas.append(np.array([w.delta for w in s.run()]))
        out[name] = float(np.max(np.abs(deltas[1] - deltas[0]) / deltas[0]))
    return out


def window_block_ms(windows: int) -> float:
    sc = get_scenario("I-1")
    tr = sc.generate()
    s = TrainingSession(SessionConfig(rmse_limit=sc.rmse_limit), ArrayDevice(tr.expert), ArrayDevice(tr.trainee),
                        policy=ConstantPolicy(0.8), slave=LinearSlaveModel(0.0), record=False)
    s.run(windows=3)
    t0 = time.perf_counter()
    s.run(windows=windows)
    return (time.perf_counter() - t0) / windows * 1e3


def run(quick: bool = False) -> dict:
    p50, p99 = ik_step_us(2000 if quick else 20000)
    lin = linear_vs_pinocchio(5.0 if quick else 20.0)
    return {
        "ik_step_p50_us": p50,
        "ik_step_p99_us": p99,
        "linear_slave_worst_rel_delta_diff": max(lin.values()),
        "linear_slave_rel_delta_diff_by_case": lin,
        "session_window_block_ms": window_block_ms(50 if quick else 190),
    }


def report(r: dict) -> None:
    print(f"IK step per sample              p50 {r['ik_step_p50_us']:7.1f} us   p99 {r['ik_step_p99_us']:7.1f} us")
    print("linear slave vs Pinocchio slave, worst per-window |ΔΔ|/Δ at ω = 0.8:")
    for k, v in r["linear_slave_rel_delta_diff_by_case"].items():
        print(f"  {k:6s} {v * 100:6.2f} %")
    print(f"session window, 1 s at 1 kHz, block mode (linear slave): {r['session_window_block_ms']:.3f} ms")


if __name__ == "__main__":
    bench_main(__doc__, run, report)
