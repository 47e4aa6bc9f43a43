"""Benchmark: offline estimation of the paper's episode (200 s at 1 kHz, 3-D) and the online update.

Compares the vectorised steady-state filter + RTS smoother with filterpy's
KalmanFilter/rts_smoother loop in the same run (filterpy on a stated fraction
of the episode, extrapolated linearly: its cost is per sample), and times
``KinematicKF.update`` per 3-D sample (time-varying and steady-state gain).

Run:  python bench/bench_estimation.py [--json FILE] [--quick]
"""

from __future__ import annotations

import time

import numpy as np
from common import bench_main

from estimation import KinematicKF, estimate_kinematics
from shared_control.settings import DEFAULT_SETTINGS

DT = DEFAULT_SETTINGS.dt


def episode(n: int, seed: int = 0) -> np.ndarray:
    t = np.arange(n) * DT
    rng = np.random.default_rng(seed)
    X = np.stack([0.05 * np.sin(2 * np.pi * 0.3 * t), 0.03 * np.cos(2 * np.pi * 0.2 * t), 0.01 * np.sin(t)], 1)
    return X + rng.normal(0.0, 1e-5, X.shape)


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def run(quick: bool = False) -> dict:
    n = 200_000
    X = episode(n)
    estimate_kinematics(X[:1000], DT)  # build the model (dlqe) and warm caches
    steady = best_of(lambda: estimate_kinematics(X, DT), 3 if quick else 7)
    n_ref = 10_000 if quick else 40_000
    ref = best_of(lambda: estimate_kinematics(X[:n_ref], DT, method="filterpy"), 1)
    ref_full = ref * n / n_ref
    a = estimate_kinematics(X[:n_ref], DT)
    b = estimate_kinematics(X[:n_ref], DT, method="filterpy")
    mid = slice(2000, n_ref - 2000)
    agree = float(np.abs(a.jerk[mid] - b.jerk[mid]).max() / np.abs(b.jerk[mid]).max())
    m = 20_000 if quick else 100_000
    online = {}
    for steady_gain in (False, True):
        kf = KinematicKF(DT, steady=steady_gain)
        samples = X[:m]
        t0 = time.perf_counter()
        for z in samples:
            kf.update(z)
        online["steady" if steady_gain else "time_varying"] = (time.perf_counter() - t0) / m * 1e6
    return {
        "estimation_offline_ms": steady * 1e3,
        "estimation_filterpy_ms": ref_full * 1e3,
        "estimation_filterpy_measured_samples": n_ref,
        "estimation_speedup_vs_filterpy": ref_full / steady,
        "estimation_jerk_rel_diff_vs_filterpy": agree,
        "kf_update_us": online["time_varying"],
        "kf_update_steady_us": online["steady"],
    }


def report(r: dict) -> None:
    print("offline estimation, 200 s x 1 kHz x 3 axes (filter + RTS smoother)")
    print(f"  steady-state, vectorised   {r['estimation_offline_ms']:9.1f} ms")
    print(f"  filterpy loop              {r['estimation_filterpy_ms']:9.1f} ms "
          f"(measured on {r['estimation_filterpy_measured_samples']} samples, scaled)")
    print(f"  speed-up                   {r['estimation_speedup_vs_filterpy']:9.1f} x")
    print(f"  max rel. jerk difference   {r['estimation_jerk_rel_diff_vs_filterpy']:9.2e} (after burn-in)")
    print("online KinematicKF.update, one 3-D sample")
    print(f"  time-varying gain          {r['kf_update_us']:9.2f} us")
    print(f"  steady-state gain          {r['kf_update_steady_us']:9.2f} us")


if __name__ == "__main__":
    bench_main(__doc__, run, report)
