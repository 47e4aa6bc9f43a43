"""Benchmark: the execution seam's engines side by side in one run, on a 100-cell validation campaign
(five cases × five faults × two policies × with and without the layers, 30 s per cell) and on empty
cells (the per-cell overhead of each engine, with one cell per task and with batching).

Run:  python bench/bench_engines.py [--json FILE] [--quick]
"""

from __future__ import annotations

import os
import time

from common import bench_main

from safety.validation import _cells, _run_one
from shared_control import get_scenario
from shared_control.executor import EngineConfig, run_cells

CASES = ["I-1", "I-2", "II-1", "II-2", "III-1"]
FAULTS = ["none", "nan_burst", "dropped_samples", "lunge", "error_10x_windows"]
POLICIES = ["always_max", "random"]


def _noop(cell):
    return cell


def _campaign(n_cases: int) -> list:
    return _cells(CASES[:n_cases], POLICIES, FAULTS, 30.0, 0)


def _timed(cells, cfg: EngineConfig, fn=_run_one) -> tuple[float, list]:
    t0 = time.perf_counter()
    out = run_cells(fn, cells, cfg, progress=False)
    return time.perf_counter() - t0, out


def run(quick: bool = False) -> dict:
    import ray

    cells = _campaign(2 if quick else 5)
    for name in CASES:  # every engine starts from generated cases: the parent's cache reaches forked
        get_scenario(name).generate()  # processes; Ray's workers generate their own (in their time)
    local1, ref = _timed(cells, EngineConfig(workers=1))
    local2, out2 = _timed(cells, EngineConfig(workers=2))
    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    ray_start = time.perf_counter() - t0
    try:
        ray2, out_ray = _timed(cells, EngineConfig("ray", workers=2))
        ray2_again, _ = _timed(cells, EngineConfig("ray", workers=2))  # workers warm: cases generated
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
    assert out2 == ref and out_ray == ref, "an engine changed a cell's result"
    per_cell = local1 / len(cells)
    return {
        "cells": len(cells), "cpus": os.cpu_count(), "cell_seconds": per_cell,
        "local_1_worker_s": local1, "local_2_processes_s": local2, "ray_2_workers_s": ray2,
        "ray_2_workers_warm_s": ray2_again, "ray_start_s": ray_start,
        "ray_speedup_vs_one_local": local1 / ray2, "ray_warm_speedup_vs_one_local": local1 / ray2_again,
        "ray_over_local_2": ray2 / local2, "ray_warm_over_local_2": ray2_again / local2,
        "identical_results": True, "empty_cells": n_empty, **overhead,
        "ray_batched_overhead_share": overhead["ray_batched_us_per_cell"] * 1e-6 / per_cell,
    }


def report(r: dict) -> None:
    print(f"{r['cells']} campaign cells ({r['cell_seconds']:.2f} s each on one worker), {r['cpus']} CPUs:")
    print(f"  local, 1 worker     {r['local_1_worker_s']:7.1f} s")
    print(f"  local, 2 processes  {r['local_2_processes_s']:7.1f} s")
    print(f"  ray, 2 workers      {r['ray_2_workers_s']:7.1f} s  ({r['ray_speedup_vs_one_local']:.2f}× one local "
          f"worker, {r['ray_over_local_2']:.2f}× the 2-process time; warm workers {r['ray_2_workers_warm_s']:.1f} s)")
    print(f"  ray start {r['ray_start_s']:.1f} s; results identical on every engine: {r['identical_results']}")
    print(f"per-cell overhead on {r['empty_cells']} empty cells (µs): local {r['local_per_task_us_per_cell']:.0f} "
          f"per task / {r['local_batched_us_per_cell']:.0f} batched; ray {r['ray_per_task_us_per_cell']:.0f} "
          f"/ {r['ray_batched_us_per_cell']:.0f}")


if __name__ == "__main__":
    bench_main(__doc__, run, report)
