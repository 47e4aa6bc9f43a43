"""Benchmark: the execution seam's engines side by side in one run, on a 100-cell validation campaign
(five cases × five faults × two policies × with and without the layers, 60 s per cell) and on empty
cells (the per-cell overhead of each engine, with one cell per task and with batching).

Each worker calibrates a case's trainee the first time it runs one of its cells (about 3 s a case), so
every engine is timed twice: *cold* (no process holds a case yet) and *warm* (the workers hold the cases
they ran before: the local pool's processes fork from a parent that holds them all, Ray's workers keep
what they calibrated in the cold run).

Run:  python bench/bench_engines.py [--json FILE] [--quick]
"""

from __future__ import annotations

import os
import time

from common import bench_main

from dualtrain.executor import EngineConfig, run_cells
from safety.validation import _cells, _run_one

CASES = ["I-1", "I-2", "II-1", "II-2", "III-1"]
FAULTS = ["none", "nan_burst", "dropped_samples", "lunge", "error_10x_windows"]
POLICIES = ["always_max", "random"]


def _noop(cell):
    return cell


def _campaign(n_cases: int, duration: float) -> list:
    return _cells(CASES[:n_cases], POLICIES, FAULTS, duration, 0)


def _timed(cells, cfg: EngineConfig, fn=_run_one) -> tuple[float, list]:
    t0 = time.perf_counter()
    out = run_cells(fn, cells, cfg, progress=False)
    return time.perf_counter() - t0, out


def run(quick: bool = False) -> dict:
    import ray

    cells = _campaign(2 if quick else 5, 30.0 if quick else 60.0)
    t = {}
    t["local_2_cold"], ref = _timed(cells, EngineConfig(workers=2))  # the parent holds no case: each child
    t["local_1_cold"], out1 = _timed(cells, EngineConfig(workers=1))  # calibrates its own; this one all five
    t["local_2_warm"], out2 = _timed(cells, EngineConfig(workers=2))  # forked from a parent that holds them
    t["local_1_warm"], _ = _timed(cells, EngineConfig(workers=1))
    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    ray_start = time.perf_counter() - t0
    try:
        t["ray_2_cold"], out_ray = _timed(cells, EngineConfig("ray", workers=2))
        t["ray_2_warm"], _ = _timed(cells, EngineConfig("ray", workers=2))
        n_empty = 500 if quick else 2000
        empty = list(range(n_empty))
        overhead = {}
        for engine in ("local", "ray"):
            for label, batch in (("per_task", 1), ("batched", None)):
                wall, got = _timed(empty, EngineConfig(engine, workers=2, batch=batch), fn=_noop)
                assert got == empty
                overhead[f"{engine}_{label}_us_per_cell"] = 1e6 * wall / n_empty
    finally:
        ray.shutdown()
    assert out1 == ref and out2 == ref and out_ray == ref, "an engine changed a cell's result"
    per_cell = t["local_1_cold"] / len(cells)
    return {
        "cells": len(cells), "cell_duration_s": cells[0].duration, "cpus": os.cpu_count(), "cell_seconds": per_cell,
        **{f"{k}_s": v for k, v in t.items()}, "ray_start_s": ray_start,
        "ray_cold_speedup_vs_one_local": t["local_1_cold"] / t["ray_2_cold"],
        "ray_warm_speedup_vs_one_local": t["local_1_warm"] / t["ray_2_warm"],
        "ray_cold_over_local_2_cold": t["ray_2_cold"] / t["local_2_cold"],
        "ray_warm_over_local_2_warm": t["ray_2_warm"] / t["local_2_warm"],
        "local_2_cold_speedup_vs_one_local": t["local_1_cold"] / t["local_2_cold"],
        "identical_results": True, "empty_cells": n_empty, **overhead,
        "ray_batched_overhead_share": overhead["ray_batched_us_per_cell"] * 1e-6 / per_cell,
        "ray_per_task_overhead_share": overhead["ray_per_task_us_per_cell"] * 1e-6 / per_cell,
    }


def report(r: dict) -> None:
    print(f"{r['cells']} campaign cells of {r['cell_duration_s']:.0f} s ({r['cell_seconds']:.2f} s each on one "
          f"worker, calibration included), {r['cpus']} CPUs:")
    print(f"  local, 1 worker           {r['local_1_cold_s']:7.1f} s cold, {r['local_1_warm_s']:.1f} s warm")
    print(f"  local, 2 processes        {r['local_2_cold_s']:7.1f} s cold, {r['local_2_warm_s']:.1f} s warm")
    print(f"  ray, 2 workers            {r['ray_2_cold_s']:7.1f} s cold, {r['ray_2_warm_s']:.1f} s warm "
          f"(start {r['ray_start_s']:.1f} s)")
    print(f"  ray: {r['ray_warm_speedup_vs_one_local']:.2f}× one local worker warm "
          f"({r['ray_cold_speedup_vs_one_local']:.2f}× cold); its time / the 2 processes' "
          f"{r['ray_warm_over_local_2_warm']:.2f} warm "
          f"({r['ray_cold_over_local_2_cold']:.2f} cold)")
    print(f"  results identical on every engine: {r['identical_results']}")
    print(f"per-cell overhead on {r['empty_cells']} empty cells (µs): local {r['local_per_task_us_per_cell']:.0f} "
          f"per task / {r['local_batched_us_per_cell']:.0f} batched; ray {r['ray_per_task_us_per_cell']:.0f} "
          f"/ {r['ray_batched_us_per_cell']:.0f} ({100 * r['ray_batched_overhead_share']:.3f} % of a cell batched, "
          f"{100 * r['ray_per_task_overhead_share']:.2f} % one cell per task)")


if __name__ == "__main__":
    bench_main(__doc__, run, report)
