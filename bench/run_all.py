"""Run every benchmark and print the report; ``--write-docs`` replaces ``docs/benchmarks.md``.

``--json FILE`` also writes the figures as JSON.

Each benchmark runs in this process, one after another, so the ratios against
the peers (filterpy, qpsolvers' one-shot call, Stable-Baselines3) are measured
side by side on the same machine in the same run.  ``--quick`` (under 3
minutes) uses fewer samples and repeats; say which mode a table came from.

Run:  python bench/run_all.py [--quick] [--json FILE] [--out FILE | --write-docs]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from shared_control.settings import DEFAULT_SETTINGS  # noqa: E402

DEADLINE_US = DEFAULT_SETTINGS.dt * 1e6  # one sample period

BENCHES = ["bench_estimation", "bench_shared_control", "bench_safety", "bench_realtime", "bench_station",
           "bench_training", "bench_engines", "bench_dashboard"]
KEYS = {  # the machine-readable headline figures: name → (benchmark, key)
    "tick_p50_us": ("bench_realtime", "tick_p50_us"), "tick_p99_us": ("bench_realtime", "tick_p99_us"),
    "tick_max_us": ("bench_realtime", "tick_max_us"), "deadline_misses": ("bench_realtime", "deadline_misses"),
    "decision_p99_us": ("bench_realtime", "decision_p99_us"),
    "core_tick_p99_us": ("bench_realtime", "core_tick_p99_us"),
    "core_tick_max_cpu_us": ("bench_realtime", "core_tick_max_cpu_us"),
    "core_tick_max_us": ("bench_realtime", "core_tick_max_us"),
    "session_tick_p99_us": ("bench_realtime", "session_tick_p99_us"),
    "station_period_p99_jitter_us": ("bench_realtime", "station_period_p99_jitter_us"),
    "station_period_max_us": ("bench_realtime", "station_period_max_us"),
    "decision_latency_p99_ms": ("bench_station", "decision_latency_p99_ms"),
    "lossy_mean_omega_gap": ("bench_station", "lossy_mean_omega_gap"),
    "paused_server_violations": ("bench_station", "paused_server_violations"),
    "forged_packets_accepted": ("bench_station", "forged_packets_accepted"),
    "train_speedup_vs_sb3": ("bench_training", "train_speedup_vs_sb3"),
    "eight_seeds_step_over_one": ("bench_training", "eight_seeds_step_over_one"),
    "filter_speedup_vs_one_shot": ("bench_safety", "filter_speedup_vs_one_shot"),
    "estimation_speedup_vs_filterpy": ("bench_estimation", "estimation_speedup_vs_filterpy"),
    "ray_warm_speedup_vs_one_local": ("bench_engines", "ray_warm_speedup_vs_one_local"),
    "ray_warm_over_local_2_warm": ("bench_engines", "ray_warm_over_local_2_warm"),
    "ray_batched_us_per_cell": ("bench_engines", "ray_batched_us_per_cell"),
    "dashboard_tick_to_pixels_p99_ms": ("bench_dashboard", "tick_to_pixels_p99_bound_ms"),
    "dashboard_cpu_share": ("bench_dashboard", "dashboard_cpu_share"),
}
PACKAGES = ["numpy", "scipy", "filterpy", "control", "pin", "osqp", "qpsolvers", "clarabel", "torch",
            "stable-baselines3", "gymnasium"]


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), cpu)
    except OSError:
        pass
    mem = ""
    try:
        mem = f", {os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GiB"
    except (ValueError, OSError):
        pass
    vers = []
    for p in PACKAGES:
        try:
            vers.append(f"{p} {version(p)}")
        except PackageNotFoundError:
            pass
    return f"{os.cpu_count()} cores ({cpu}){mem}; Python {platform.python_version()}; " + ", ".join(vers)


def _f(v, digits: int = 3) -> str:
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def _row(name: str, value, target: str = "", ok: bool | None = None) -> str:
    verdict = "" if ok is None else (" met" if ok else " **missed**")
    return f"| {name} | {value} | {target}{verdict} |"


def markdown(r: dict, quick: bool, seconds: float) -> str:
    e, sc, sf, rt, sn, tr, en, db = (r[b] for b in BENCHES)
    mode = "quick mode (`--quick`: fewer samples and repeats)" if quick else "full mode"
    lines = [
        "# Benchmarks", "",
        "Written by `python bench/run_all.py --write-docs` (or `dualtrain bench --write-docs`); every figure "
        "below comes from one run, the peers measured side by side in the same process. Each "
        "`bench/bench_<name>.py` also runs alone (`--quick`, `--json FILE`).", "",
        f"- Machine: {machine()}",
        f"- Date: {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}; {mode}; the run took {seconds / 60:.1f} min.",
        "- A shared 2-core VM: timings vary by about ±30 % between runs; tails (p99, max) more.", "",
        "## Estimation (`bench_estimation.py`)", "",
        "The paper's episode: 200 s at 1 kHz in 3-D, constant-jerk filter + RTS smoother.", "",
        "| figure | value | target |", "|---|---|---|",
        _row("offline, steady-state vectorised", f"{e['estimation_offline_ms']:.1f} ms", "≤ 50 ms",
             e["estimation_offline_ms"] <= 50),
        _row("offline, filterpy `KalmanFilter` + `rts_smoother` loop", f"{e['estimation_filterpy_ms'] / 1e3:.1f} s "
             f"({e['estimation_filterpy_measured_samples']} samples measured, extrapolated)"),
        _row("speed-up vs filterpy", f"{e['estimation_speedup_vs_filterpy']:.0f}×", "≥ 50×",
             e["estimation_speedup_vs_filterpy"] >= 50),
        _row("online `KinematicKF.update`, time-varying / steady", f"{e['kf_update_us']:.1f} / "
             f"{e['kf_update_steady_us']:.1f} µs", "≤ 20 µs", e["kf_update_us"] <= 20), "",
        "## Dual-user system (`bench_shared_control.py`)", "",
        "| figure | value | target |", "|---|---|---|",
        _row("iiwa IK step (DLS, limits, `pin.integrate`), p50 / p99", f"{sc['ik_step_p50_us']:.1f} / "
             f"{sc['ik_step_p99_us']:.1f} µs", "≤ 30 µs", sc["ik_step_p50_us"] <= 30),
        _row("linear slave model vs Pinocchio slave, worst per-window relative Δ difference",
             f"{sc['linear_slave_worst_rel_delta_diff'] * 100:.3f} %", "≤ 10 %",
             sc["linear_slave_worst_rel_delta_diff"] <= 0.1),
        _row("one 1 s window of the session core, block mode, skill filters run",
             f"{sc['session_window_block_ms']:.2f} ms", "≤ 0.3 ms", sc["session_window_block_ms"] <= 0.3),
        _row("the same window in training (a replayed trainee's skill trace, no safety layers)",
             f"{tr['env_step_us'] / 1e3:.3f} ms", "≤ 0.3 ms", tr["env_step_us"] <= 300), "",
        "## Safety (`bench_safety.py`)", "",
        f"One-shot peer: qpsolvers with `{sf['one_shot_solver']}` on the same QPs (proposals that need the solver).",
        "For N = 1 the QP is one-dimensional and its exact solution is the clip to the feasible interval "
        "(`closed_form=True`, the default); the OSQP workspace path is timed too.", "",
        "| figure | value | target |", "|---|---|---|",
        _row("filter N = 1 (closed form), p50 / p99", f"{sf['filter_N1_p50_us']:.1f} / {sf['filter_N1_p99_us']:.1f} µs",
             "p99 ≤ 200 µs", sf["filter_N1_p99_us"] <= 200),
        _row("filter N = 1 through the OSQP workspace, p50 / p99",
             f"{sf['filter_N1_osqp_p50_us']:.1f} / {sf['filter_N1_osqp_p99_us']:.1f} µs"),
        _row("filter N = 25 (OSQP workspace), p50 / p99", f"{sf['filter_N25_p50_us']:.1f} / "
             f"{sf['filter_N25_p99_us']:.1f} µs", "p99 ≤ 200 µs", sf["filter_N25_p99_us"] <= 200),
        _row("speed-up vs one-shot call, N = 1 / N = 25", f"{sf.get('filter_speedup_vs_one_shot_N1', 0):.1f}× / "
             f"{sf.get('filter_speedup_vs_one_shot_N25', 0):.1f}×", "≥ 10×",
             (sf.get("filter_speedup_vs_one_shot") or 0) >= 10),
        _row("budget guard per sample: in 1 s blocks / one-sample call",
             f"{sf['guard_block_us_per_sample']:.3f} / {sf['guard_per_sample_call_us']:.2f} µs", "≤ 5 µs",
             sf["guard_per_sample_call_us"] <= 5), "",
        "## The 1 kHz live path (`bench_realtime.py`)", "",
        f"{rt['ticks']} ticks of `TrainingSession.tick` on scenario I-1: input watchdog, both Kalman updates, "
        "online skill, authority ramp, budget guard, fusion, the Pinocchio iiwa's IK step and the per-sample "
        "log, with the collector frozen (`realtime_section`). Decisions (numpy copy of the DDPG actor + QP "
        "filter) run in idle time after each window's last sample, as the server does.", "",
        "| figure | value | target |", "|---|---|---|",
        _row("per-sample tick p50 / p99 / p99.9", f"{rt['tick_p50_us']:.1f} / {rt['tick_p99_us']:.1f} / "
             f"{rt['tick_p999_us']:.1f} µs", "p99 ≤ 100 µs", rt["tick_p99_us"] <= 100),
        _row("per-sample tick max", f"{rt['tick_max_us']:.0f} µs", f"≤ {DEADLINE_US / 1e3:g} ms (one period)",
             rt["tick_max_us"] <= DEADLINE_US),
        _row(f"deadline misses (> {DEADLINE_US / 1e3:g} ms)", f"{rt['deadline_misses']}"),
        _row(f"decision tick ({rt['decisions']} decisions) p50 / p99 / max",
             f"{rt['decision_p50_us']:.0f} / {rt['decision_p99_us']:.0f} / {rt['decision_max_us']:.0f} µs",
             "p99 ≤ 300 µs", rt["decision_p99_us"] <= 300),
        _row("window violations", f"{rt['violations']}"),
        _row(f"core tick alone (C `dt_rt_tick`, {rt['core_ticks']} ticks, thread CPU time, each tick's own cost) "
             "p50 / p99",
             f"{rt['core_tick_p50_us']:.2f} / {rt['core_tick_p99_us']:.2f} µs", "p99 ≤ 2 µs",
             rt["core_tick_p99_us"] <= 2),
        _row("core tick without the filter's re-projection (the same run) p50 / p99",
             f"{rt['core_tick_plain_p50_us']:.2f} / {rt['core_tick_plain_p99_us']:.2f} µs"),
        _row(f"the filter's re-projection, in the period's idle time after the command ({rt['reprojections']}, "
             "every 10 samples) p50 / p99 / max",
             f"{rt['reproject_p50_us']:.2f} / {rt['reproject_p99_us']:.2f} / {rt['reproject_max_us']:.1f} µs",
             "max ≤ 100 µs", rt["reproject_max_us"] <= 100),
        _row("core tick max: its own cost (thread CPU time)", f"{rt['core_tick_max_cpu_us']:.1f} µs", "≤ 20 µs",
             rt["core_tick_max_cpu_us"] <= 20),
        _row("core tick, single timings: p99 / max CPU / max wall",
             f"{rt['core_tick_single_p99_us']:.2f} / {rt['core_tick_single_max_cpu_us']:.0f} / "
             f"{rt['core_tick_max_us']:.0f} µs ({rt['core_ticks_retimed']} ticks timed again)"),
        _row("session tick without a slave model p50 / p99 (with the iiwa slave: p99)",
             f"{rt['session_tick_p50_us']:.1f} / {rt['session_tick_p99_us']:.1f} µs "
             f"({rt['session_tick_iiwa_p99_us']:.1f} µs)", "p99 ≤ 40 µs", rt["session_tick_p99_us"] <= 40),
        _row(f"`dualtrain-station` period lateness ({rt['station_ticks']} ticks) p50 / p99 / max; periods over 1 ms",
             f"{rt['station_period_p50_us']} / {rt['station_period_p99_jitter_us']} / "
             f"{rt['station_period_max_us']:.0f} µs; {rt['station_periods_over_1ms']}", "p99 ≤ 50 µs",
             rt["station_period_p99_jitter_us"] <= 50),
        _row("the same with `--rt` (SCHED_FIFO, mlockall; refused without the privilege) p99 / max",
             f"{rt['station_rt_p99_jitter_us']} / {rt['station_rt_max_us']:.0f} µs"),
        _row("sealing a full telemetry datagram (HMAC-SHA256 of 1 KB, C)", f"{rt['seal_telemetry_us']:.1f} µs"), "",
        "The core's timings include the clock readings around each tick "
        f"({rt['core_clock_overhead_cpu_us']:.2f} µs for the CPU clock). A tick's own cost is the least of its "
        "timings: three back to back from the same saved state, and five more at the end of the run for a tick "
        "still over 3 µs. On this VM the host's interrupts are charged to the thread's CPU clock: the slowest "
        "single timings (150–280 µs) fall on different ticks in each run, and the same ticks replayed from "
        "their saved state take under 6 µs.", "",
        "Tick histogram (µs: ticks): " + ", ".join(
            f"{rt['histogram_edges_us'][i]:.0f}–{rt['histogram_edges_us'][i + 1]:.0f}: {c}"
            for i, c in enumerate(rt["histogram_counts"]) if c), "",
        "## Station and window-rate server, protocol v4 (`bench_station.py`)", "",
        f"`dualtrain-station` (synthetic consoles, 1 kHz) against the server (constant ω̂ = 0.8 behind its "
        f"predictive filter) on loopback, {sn['seconds']:.0f} s per run; loss and jitter through a relay; the "
        "flood from the server's own address; the paused server in its own process.", "",
        "| figure | value | target |", "|---|---|---|",
        _row("decision latency (window close → applied at the station) p99",
             f"{sn['decision_latency_p99_ms']:.1f} ms", "≤ 20 ms", sn["decision_latency_p99_ms"] <= 20),
        _row("mean ω lossless / 5 % loss + 0.5 ms jitter each way (gap)",
             f"{sn['clean']['mean_omega']:.3f} / {sn['loss5']['mean_omega']:.3f} ({sn['lossy_mean_omega_gap']:.3f})",
             "gap ≤ 0.05", sn["lossy_mean_omega_gap"] <= 0.05),
        _row("window violations lossless / lossy / flooded / paused server",
             f"{sn['clean']['violations']} / {sn['loss5']['violations']} / {sn['flood']['violations']} / "
             f"{sn['paused_server_violations']}", "0", sn["paused_server_violations"] == 0),
        _row(f"forged decisions accepted (of {sn['flood']['forged_sent']} sent at 10 kHz)",
             f"{sn['forged_packets_accepted']}", "0", sn["forged_packets_accepted"] == 0),
        _row("station period lateness p99 / max, lossless run",
             f"{sn['clean']['period_late_p99_us']} / {sn['clean']['period_late_max_us']:.0f} µs", "p99 ≤ 50 µs",
             sn["clean"]["period_late_p99_us"] <= 50),
        _row("server CPU for decisions, share of the session", f"{100 * sn['station_server_cpu_share']:.2f} %",
             "≤ 10 %", sn["station_server_cpu_share"] <= 0.10),
        _row("paused server (3 s): decision time-outs / decisions applied",
             f"{sn['paused']['decision_timeouts']} / {sn['paused']['decisions_applied']}"), "",
        "## Training (`bench_training.py`)", "",
        f"Our DDPG and Stable-Baselines3's DDPG at Table I settings on the same environment (case {tr['case']}), "
        f"{tr['measured_steps']} steps each, CPU. One seed, 8 seeds batched and 8 seeds overlapped are measured in "
        "turn, three rounds, each figure the median of its rounds (a slow spell of the VM falls on all three).", "",
        "| figure | value | target |", "|---|---|---|",
        _row("environment step alone (the least of three runs)", f"{tr['env_step_us']:.0f} µs"),
        _row("ours / SB3 steps per second", f"{tr['ours_steps_per_s']:.0f} / {tr['sb3_steps_per_s']:.0f}"),
        _row("the paper's 40 000 steps: ours / SB3", f"{tr['ours_40k_s']:.0f} s / {tr['sb3_40k_s']:.0f} s"),
        _row("speed-up vs SB3", f"{tr['train_speedup_vs_sb3']:.3f}×", "≥ 4×", tr["train_speedup_vs_sb3"] >= 4.0),
        _row("final \\|ω − ω*\\|: ours / SB3", f"{tr['ours_final_abs_error']:.3f} / {tr['sb3_final_abs_error']:.3f}"),
        _row("environment share of our training time (steps and resets)",
             f"{tr['env_share_of_training'] * 100:.1f} %", "≤ 10 %", tr["env_share_of_training"] <= 0.10),
        _row("… with the recording's one-off set-up: measured steps / the paper's 40 000 steps",
             f"{tr['env_share_measured_with_setup'] * 100:.1f} % / {tr['env_share_40k'] * 100:.1f} % "
             f"(set-up {tr['env_setup_s']:.2f} s)"),
    ]
    if "resets" in tr:
        lines.append(_row("on the generalist's distribution (default layers): environment share with / without "
                          "its resets", f"{tr['generalist_env_share'] * 100:.1f} % / "
                          f"{tr['generalist_env_share_without_resets'] * 100:.1f} % (resets "
                          f"{tr['generalist_reset_share'] * 100:.1f} %)", "≤ 10 %", tr["generalist_env_share"] <= 0.10))
        if tr["resets"]["pool_build_s"] >= 0.05:  # (0 where an earlier part of the run built it)
            lines.append(_row("the trainees' material pool, built once per process",
                              f"{tr['resets']['pool_build_s']:.2f} s"))
        for name, c in ((n, c) for n, c in tr["resets"].items() if isinstance(c, dict)):
            lines.append(_row(f"reset, {name} trainee: p50 / max ({c['resets']} after the process's first, "
                              f"{c['first_ms']:.0f} ms)", f"{c['p50_ms']:.1f} / {c['max_ms']:.1f} ms",
                              "p50 ≤ 50, max ≤ 200 ms", c["p50_ms"] <= 50.0 and c["max_ms"] <= 200.0))
    if "ours_bf16_steps_per_s" in tr:
        lines.append(_row("ours with bf16 autocast", f"{tr['ours_bf16_steps_per_s']:.0f} steps/s"))
    if "fused_learn_speedup" in tr:
        lines.append(_row("one seed's learning step: compiled (`rl.fused`, the default) / torch's closed-form step",
                          f"{tr['one_seed_learn_ms']:.2f} / {tr['one_seed_torch_learn_ms']:.2f} ms "
                          f"({tr['fused_learn_speedup']:.2f}× faster)"))
    if "eight_seeds_step_over_one" in tr:
        lines += [
            _row("8 seeds in one batched learning step (`rl.batched`) / one seed's step",
                 f"{tr['eight_seeds_learn_ms']:.2f} / {tr['one_seed_learn_ms']:.2f} ms "
                 f"({tr['eight_seeds_learn_over_one']:.2f}×)"),
            _row("8 seeds' whole training step (8 environment steps + the batched step) / one seed's",
                 f"{tr['eight_seeds_step_ms']:.2f} / {tr['one_seed_step_ms']:.2f} ms "
                 f"({tr['eight_seeds_step_over_one']:.2f}×; environments {tr['eight_seeds_env_share'] * 100:.0f} %)",
                 "≤ 3×", tr["eight_seeds_step_over_one"] <= 3.0),
            _row("throughput per agent, 8 batched seeds, against SB3's one", f"{tr['batched_per_agent_vs_sb3']:.1f}×",
                 "≥ 8×", tr["batched_per_agent_vs_sb3"] >= 8.0)]
    if tr.get("eight_seeds_overlapped_share"):
        lines += [
            _row("8 seeds' whole training step, each seed's update beside the next seeds' environment steps "
                 "(`train_batched`'s default) / one seed's",
                 f"{tr['eight_seeds_overlapped_step_ms']:.2f} / {tr['one_seed_step_ms']:.2f} ms "
                 f"({tr['eight_seeds_overlapped_step_over_one']:.2f}×; "
                 f"{tr['eight_seeds_overlapped_share'] * 100:.0f} % of the steps overlapped; "
                 f"{tr.get('eight_seeds_overlapped_taken_back', 0.0) * 100:.0f} % of the updates run by the stepping "
                 "thread at the step's end)",
                 "≤ 3×", tr["eight_seeds_overlapped_step_over_one"] <= 3.0),
            _row("throughput per agent, 8 seeds overlapped, against SB3's one",
                 f"{tr['overlapped_per_agent_vs_sb3']:.1f}×", "≥ 8×", tr["overlapped_per_agent_vs_sb3"] >= 8.0)]
    lines += [
        "", "## Engines (`bench_engines.py`)", "",
        f"A {en['cells']}-cell validation campaign ({en['cell_duration_s']:.0f} s per cell, "
        f"{en['cell_seconds']:.2f} s of work each on one worker) on each engine, in one run. *Cold*: no process "
        "holds a case yet, so each worker calibrates the trainee of every case it meets (about 3 s a case); "
        "*warm*: the workers hold them (the local pool forks from a parent that holds every case; Ray's "
        "workers keep what they calibrated in the cold run). Cell results identical on every engine: "
        f"{en['identical_results']}.", "",
        "| figure | value | target |", "|---|---|---|",
        _row("local 1 worker / 2 processes / Ray 2 workers, warm",
             f"{en['local_1_warm_s']:.1f} / {en['local_2_warm_s']:.1f} / {en['ray_2_warm_s']:.1f} s"),
        _row("the same, cold", f"{en['local_1_cold_s']:.1f} / {en['local_2_cold_s']:.1f} / {en['ray_2_cold_s']:.1f} s"),
        _row("Ray 2 workers against one local worker, warm (cold)",
             f"{en['ray_warm_speedup_vs_one_local']:.2f}× ({en['ray_cold_speedup_vs_one_local']:.2f}×)", "≥ 1.7×",
             en["ray_warm_speedup_vs_one_local"] >= 1.7),
        _row("Ray's time over the local 2 processes', warm (cold)",
             f"{en['ray_warm_over_local_2_warm']:.2f} ({en['ray_cold_over_local_2_cold']:.2f})", "≤ 1.10",
             en["ray_warm_over_local_2_warm"] <= 1.10),
        _row(f"per-cell overhead on {en['empty_cells']} empty cells, one cell per task: local / Ray",
             f"{en['local_per_task_us_per_cell']:.0f} / {en['ray_per_task_us_per_cell']:.0f} µs"),
        _row("… batched (about four tasks per worker): local / Ray",
             f"{en['local_batched_us_per_cell']:.0f} / {en['ray_batched_us_per_cell']:.0f} µs "
             f"({100 * en['ray_batched_overhead_share']:.3f} % of a cell)", "≤ 5 % of a cell",
             en["ray_batched_overhead_share"] <= 0.05),
        _row("Ray start (a local cluster on the fly)", f"{en['ray_start_s']:.1f} s"),
        "", "## The instructor's dashboard (`bench_dashboard.py`)", "",
        f"A {db['seconds']:.0f} s loopback session (the C station, the server with its filter) with the dashboard "
        "open in Chromium (Playwright), and the same session without the dashboard, in one run. The page stamps "
        "each frame's newest sample: its arrival at the server to the frame drawn; a sample waits at most one "
        f"telemetry batch ({db['batch_ms']:.0f} ms) at the station before it is sent.", "",
        "| figure | value | target |", "|---|---|---|",
        _row("arrival → pixels p50 / p99 / max", f"{db['arrival_to_pixels_p50_ms']:.1f} / "
             f"{db['arrival_to_pixels_p99_ms']:.1f} / {db['arrival_to_pixels_max_ms']:.1f} ms"),
        _row("tick → pixels p99 (with the batch)", f"≤ {db['tick_to_pixels_p99_bound_ms']:.1f} ms", "≤ 100 ms",
             db["tick_to_pixels_p99_bound_ms"] <= 100),
        _row("frames drawn per second", f"{db['frames_per_s']:.1f}", "≥ 20", db["frames_per_s"] >= 20),
        _row("server CPU bare / with the dashboard", f"{100 * db['server_cpu_share_bare']:.2f} % / "
             f"{100 * db['server_cpu_share_dashboard']:.2f} %"),
        _row("CPU the dashboard adds to the server", f"{100 * db['dashboard_cpu_share']:.2f} %", "≤ 5 %",
             db["dashboard_cpu_share"] <= 0.05),
        _row("station period lateness p99 bare / with the dashboard",
             f"{db['station_period_late_p99_us_bare']} / {db['station_period_late_p99_us_dashboard']} µs"),
        _row("page JavaScript heap at the session's end (bounded histories)", f"{db['page_heap_mb']:.1f} MB",
             "≤ 200 MB", db["page_heap_mb"] <= 200),
    ]
    return "\n".join(lines) + "\n"


def main() -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer samples and repeats (under 3 minutes)")
    parser.add_argument("--json", help="write the figures as JSON here")
    parser.add_argument("--out", help="write the markdown report here")
    parser.add_argument("--write-docs", action="store_true",
                        help="replace the committed docs/benchmarks.md with this run's report")
    args = parser.parse_args()
    if args.write_docs and args.out:
        parser.error("--write-docs writes docs/benchmarks.md; give --out or --write-docs, not both")
    t0 = time.perf_counter()
    results = {}
    for name in BENCHES:
        mod = import_module(name)
        print(f"== {name}", flush=True)
        t = time.perf_counter()
        results[name] = mod.run(quick=args.quick)
        mod.report(results[name])
        print(f"   ({time.perf_counter() - t:.0f} s)", flush=True)
    seconds = time.perf_counter() - t0
    headline = {k: results[b][key] for k, (b, key) in KEYS.items()}
    out = HERE.parent / "docs" / "benchmarks.md" if args.write_docs else (Path(args.out) if args.out else None)
    report = markdown(results, args.quick, seconds)
    if out is None:
        print(f"({seconds:.0f} s; the committed docs/benchmarks.md is unchanged: --write-docs replaces it, "
              f"--out FILE writes the report elsewhere)")
    else:
        out.write_text(report)
        print(f"wrote {out} ({seconds:.0f} s)")
    if args.json:
        Path(args.json).write_text(json.dumps({**headline, "quick": args.quick, "seconds": seconds,
                                               "benchmarks": results}, indent=2, default=float))
        print(f"wrote {args.json}")
    for k, v in headline.items():
        print(f"  {k}: {_f(v)}")
    return headline


if __name__ == "__main__":
    main()
