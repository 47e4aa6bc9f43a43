"""Benchmark: the safety filter against a one-shot qpsolvers call on the same QP, for N = 1 (the exact
closed form, and the persistent warm OSQP workspace) and N = 25 (the workspace), and the budget guard's cost.

Run:  python bench/bench_safety.py [--json FILE] [--quick]
"""

from __future__ import annotations

import time

import numpy as np
from common import bench_main

from safety import FilterConfig, RmseBudgetGuard, SafetyFilter, deviation_coefficients, feasible_interval
from shared_control import BlockContext
from shared_control.settings import DEFAULT_SETTINGS

EPS = 0.002


def problems(n: int, horizon: int, seed: int = 0, M: int = DEFAULT_SETTINGS.window_samples):
    """Forecasts whose proposals need the solver (not the pass-through)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        XE = rng.normal(size=(horizon * M, 3)) * 0.01
        XT = XE + rng.normal(size=(horizon * M, 3)) * rng.uniform(0.002, 0.006)
        prev = float(rng.uniform(0.3, 1.0))
        p = float(rng.uniform(0.7, 1.0))
        cfg = FilterConfig(rmse_limit=EPS, horizon=horizon, rate_limit=0.3)
        coefs = deviation_coefficients(XE, XT, None, horizon, cfg.margin)
        lo, hi, _ = feasible_interval(coefs, EPS, 1.0, 0.3, prev)
        if lo <= hi and not (lo <= p <= hi):
            out.append((p, prev, XE, XT))
    return out


def time_filter(horizon: int, solver: str, probs, closed_form: bool = True) -> np.ndarray:
    f = SafetyFilter(EPS, rate_limit=0.3, horizon=horizon, solver=solver, closed_form=closed_form)
    f.filter(*probs[0])  # set up the workspace
    times = np.empty(len(probs))
    for i, pr in enumerate(probs):
        times[i] = f.filter(*pr).solve_time_s
    return times


def guard_us(samples: int, per_sample: bool) -> float:
    rng = np.random.default_rng(1)
    M = DEFAULT_SETTINGS.window_samples
    XE = rng.normal(size=(samples, 3)) * 0.01
    XT = XE + rng.normal(size=(samples, 3)) * 0.003
    w = np.ones(samples)
    g = RmseBudgetGuard()
    step = 1 if per_sample else M
    t0 = time.perf_counter()
    if per_sample:  # the loop's one-sample path: the core's rule (C) through guard_one
        w_prev = s_prev = 0.0
        for k in range(samples):
            out = g.guard_one(1.0, XE[k], XT[k], XE[k], k % M, M, EPS, omega_prev=w_prev, speed_prev=s_prev)
            w_prev, s_prev = out, out - w_prev
        return (time.perf_counter() - t0) / samples * 1e6
    for k in range(0, samples, step):
        sl = slice(k, k + step)
        g.guard(w[sl], BlockContext(t=None, expert=XE[sl], trainee=XT[sl], reference=XE[sl],
                                    sample_in_window=k % M, window_samples=M, rmse_limit=EPS))
    return (time.perf_counter() - t0) / samples * 1e6


def run(quick: bool = False) -> dict:
    import qpsolvers

    other = next((s for s in ("clarabel", "daqp") if s in qpsolvers.available_solvers), None)
    r: dict = {}
    for N in (1, 25):
        probs = problems(100 if quick else 400, N, seed=N)
        osqp_t = time_filter(N, "osqp", probs)
        r[f"filter_N{N}_p50_us"] = float(np.percentile(osqp_t, 50) * 1e6)
        r[f"filter_N{N}_p99_us"] = float(np.percentile(osqp_t, 99) * 1e6)
        if other:
            one = time_filter(N, other, probs[: len(probs) // 2], closed_form=False)  # a real one-shot QP call
            r[f"one_shot_{other}_N{N}_p50_us"] = float(np.percentile(one, 50) * 1e6)
            r[f"filter_speedup_vs_one_shot_N{N}"] = float(np.percentile(one, 50) / np.percentile(osqp_t, 50))
        if N == 1:  # the default N = 1 path is the closed form; the OSQP workspace on the same problems
            ws = time_filter(N, "osqp", probs, closed_form=False)
            r["filter_N1_osqp_p50_us"] = float(np.percentile(ws, 50) * 1e6)
            r["filter_N1_osqp_p99_us"] = float(np.percentile(ws, 99) * 1e6)
    r["one_shot_solver"] = other
    r["filter_speedup_vs_one_shot"] = r.get("filter_speedup_vs_one_shot_N25")
    r["guard_block_us_per_sample"] = guard_us(20_000 if quick else 100_000, per_sample=False)
    r["guard_per_sample_call_us"] = guard_us(5_000 if quick else 20_000, per_sample=True)
    return r


def report(r: dict) -> None:
    for N in (1, 25):
        line = (f"filter N={N:2d}: OSQP warm workspace p50 {r[f'filter_N{N}_p50_us']:7.1f} us  "
                f"p99 {r[f'filter_N{N}_p99_us']:7.1f} us")
        name = r["one_shot_solver"]
        if name:
            one = r[f"one_shot_{name}_N{N}_p50_us"]
            line += f"   one-shot {name} p50 {one:8.1f} us   speed-up {r[f'filter_speedup_vs_one_shot_N{N}']:.1f}x"
        print(line)
    print(f"filter N= 1 through the OSQP workspace (closed_form=False): p50 {r['filter_N1_osqp_p50_us']:.1f} us  "
          f"p99 {r['filter_N1_osqp_p99_us']:.1f} us")
    print(f"guard: {r['guard_block_us_per_sample']:.3f} us per sample in 1 s blocks, "
          f"{r['guard_per_sample_call_us']:.2f} us per one-sample call")


if __name__ == "__main__":
    bench_main(__doc__, run, report)
