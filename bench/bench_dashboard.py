"""Benchmark: the instructor's dashboard on a loopback session, against the same session without it, in one
run: the latency from a sample's arrival at the server to its frame drawn in the page (Chromium, through
Playwright), the server's CPU with and without the dashboard, the station's period lateness with and without
it, and the page's JavaScript heap over the session.  The station runs with ``--rt`` (SCHED_FIFO where
permitted), as on a rig: here the browser shares the station's two cores, where an instructor's browser
would run on another machine.

Run:  python bench/bench_dashboard.py [--json FILE] [--quick]
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from common import bench_main

from live import protocol
from live.controls import InstructorControls, new_token
from live.dashboard import Dashboard, DashboardHub
from live.server import DecisionServer, default_filter
from live.station import run_station
from shared_control import ConstantPolicy


def _session(seconds: float, dashboard: bool, folder: Path) -> dict:
    key_file = protocol.write_key(folder / f"k{int(dashboard)}.key")
    key = protocol.read_key(key_file)
    hub = controls = dash = None
    if dashboard:
        hub, controls = DashboardHub(), InstructorControls(new_token())
        dash = Dashboard(hub, controls).start()
    srv = DecisionServer(key, ConstantPolicy(0.8), make_filter=default_filter, hub=hub, controls=controls)
    th = threading.Thread(target=srv.serve, kwargs={"timeout": seconds + 60, "idle_timeout": 10}, daemon=True)
    host, port = srv.address
    out: dict = {}
    page = pw = chromium = None
    if dashboard:
        from playwright.sync_api import sync_playwright

        pw = sync_playwright().start()
        chromium = pw.chromium.launch(executable_path=shutil.which("chromium"),
                                      args=["--no-sandbox", "--disable-gpu", "--enable-precise-memory-info"])
        page = chromium.new_page(viewport={"width": 1280, "height": 900})
        page.goto(dash.url)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    th.start()
    rc, summary, err = run_station(["--server", f"{host}:{port}", "--key", str(key_file), "--seconds", str(seconds),
                                    "--deviation", "0.001", "--rt"], timeout=seconds + 60)  # as on a rig
    th.join(15)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    if dashboard:
        lat = np.asarray(page.evaluate("window.dashLatency"), dtype=float)
        out.update(latency_p50_ms=float(np.percentile(lat, 50)), latency_p99_ms=float(np.percentile(lat, 99)),
                   latency_max_ms=float(lat.max()), frames=int(page.evaluate("window.dashFrames")),
                   heap_mb=float(page.evaluate("performance.memory.usedJSHeapSize")) / 2**20)
        chromium.close()
        pw.stop()
        dash.stop()
    srv.close()
    if rc != 0:
        raise RuntimeError(f"the station failed: {err[-500:]}")
    return {**out, "cpu_share": cpu / wall, "period_late_p99_us": summary["period_late_p99_us"],
            "decisions_applied": summary["decisions_applied"]}


def run(quick: bool = False) -> dict:
    """Measure in a fresh interpreter, as ``dualtrain serve`` runs: not in a process that holds every earlier
    benchmark's objects (their garbage collection would be charged to the dashboard)."""
    code = f"import json, bench_dashboard as b; print(json.dumps(b.measure(quick={quick!r})))"
    res = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parent, capture_output=True,
                         text=True, timeout=600)
    if res.returncode != 0:
        raise RuntimeError(f"bench_dashboard failed: {res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def measure(quick: bool = False) -> dict:
    """The figures of :func:`run`, in this process."""
    seconds = 8.0 if quick else 20.0
    with tempfile.TemporaryDirectory() as tmp:
        bare = _session(seconds, False, Path(tmp))
        shown = _session(seconds, True, Path(tmp))
    return {"seconds": seconds, "batch_ms": 10.0, "arrival_to_pixels_p50_ms": shown["latency_p50_ms"],
            "arrival_to_pixels_p99_ms": shown["latency_p99_ms"], "arrival_to_pixels_max_ms": shown["latency_max_ms"],
            "tick_to_pixels_p99_bound_ms": shown["latency_p99_ms"] + 10.0, "frames_per_s": shown["frames"] / seconds,
            "server_cpu_share_bare": bare["cpu_share"], "server_cpu_share_dashboard": shown["cpu_share"],
            "dashboard_cpu_share": shown["cpu_share"] - bare["cpu_share"],
            "station_period_late_p99_us_bare": bare["period_late_p99_us"],
            "station_period_late_p99_us_dashboard": shown["period_late_p99_us"], "page_heap_mb": shown["heap_mb"],
            "decisions_applied": [bare["decisions_applied"], shown["decisions_applied"]]}


def report(r: dict) -> None:
    rows = [
        ("arrival → pixels p50 / p99 / max (ms)", f"{r['arrival_to_pixels_p50_ms']:.1f} / "
         f"{r['arrival_to_pixels_p99_ms']:.1f} / {r['arrival_to_pixels_max_ms']:.1f}"),
        (f"tick → pixels p99, with the {r['batch_ms']:.0f} ms batch (ms)", f"≤ {r['tick_to_pixels_p99_bound_ms']:.1f}"),
        ("frames drawn per second", f"{r['frames_per_s']:.1f}"),
        ("server CPU bare / with the dashboard (%)",
         f"{100 * r['server_cpu_share_bare']:.2f} / {100 * r['server_cpu_share_dashboard']:.2f}"),
        ("station period lateness p99 bare / with (µs)",
         f"{r['station_period_late_p99_us_bare']} / {r['station_period_late_p99_us_dashboard']}"),
        ("page JavaScript heap at the end (MB)", f"{r['page_heap_mb']:.1f}"),
    ]
    print(f"a {r['seconds']:.0f} s loopback session, with and without the dashboard open in Chromium:")
    for label, value in rows:
        print(f"  {label:48s} {value}")


if __name__ == "__main__":
    bench_main(__doc__, run, report)
