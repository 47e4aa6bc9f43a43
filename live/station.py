"""Build and run ``dualtrain-station``, the C program that runs the 1 kHz loop on the real-time core.

The program is compiled from ``station/`` with the system's C compiler (C99, ``-O2 -Wall -Wextra
-Werror``) into ``station/build/``, again whenever a source is newer than the binary; ``./run.sh``
builds it at set-up and ``dualtrain station`` runs it (``--build`` only builds it).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

__all__ = ["STATION_SOURCES", "StationBuildError", "station_binary", "build_station", "run_station", "settings_args"]

ROOT = Path(__file__).resolve().parent.parent
STATION = ROOT / "station"
STATION_SOURCES = [STATION / "src" / f"{name}.c" for name in ("dualtrain_rt", "dualtrain_proto", "station_devices",
                                                                  "station_replay", "station_main")]
HEADERS = [STATION / "include" / f"{name}.h" for name in ("dualtrain_rt", "dualtrain_proto", "dualtrain_station")]
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-ffp-contract=off"]


class StationBuildError(RuntimeError):
    """The station program could not be built (no compiler, or the sources do not compile)."""


def station_binary() -> Path:
    """Where the built program lives."""
    return STATION / "build" / "dualtrain-station"


def build_station(force: bool = False) -> Path:
    """Compile the station program if it is missing or older than a source; returns its path."""
    exe = station_binary()
    if not STATION_SOURCES[0].exists():
        raise StationBuildError(f"the station's sources are not here ({STATION}); build it from a source checkout")
    newest = max(p.stat().st_mtime for p in STATION_SOURCES + HEADERS)
    if not force and exe.exists() and exe.stat().st_mtime >= newest:
        return exe
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise StationBuildError("no C compiler found (cc or gcc; set CC): install gcc to build dualtrain-station")
    exe.parent.mkdir(exist_ok=True)
    tmp = exe.with_suffix(".tmp")
    res = subprocess.run([cc, *CFLAGS, "-I", str(STATION / "include"), *map(str, STATION_SOURCES), "-lm",
                          "-o", str(tmp)], capture_output=True, text=True)
    if res.returncode != 0:
        raise StationBuildError(f"{cc} failed to build dualtrain-station:\n{res.stderr.strip()}")
    tmp.replace(exe)  # atomically: a running station keeps its old binary
    return exe


def settings_args(settings, rmse_limit: bool = True) -> list[str]:
    """The program's flags for a settings block (:class:`~shared_control.settings.Settings`), every setting given,
    each value written exactly (``repr``); ``rmse_limit=False`` leaves ``--eps`` out (a rig that leaves ε to the
    task).  Flags given after these win (the program takes the last of each)."""
    s, c = settings, settings.continuity
    out = ["--dt", repr(s.dt), "--window", repr(s.window), "--zeta", repr(s.max_authority), "--rate-limit",
           repr(s.rate_limit), "--v-max", repr(c.v_max), "--a-max", repr(c.a_max), "--step-max", repr(c.step_max),
           "--d-rate-max", repr(c.d_rate_max), "--d-band", repr(c.d_band), "--bridge-samples", str(c.bridge_samples),
           "--workspace", ",".join(repr(w) for w in s.workspace), "--decision-timeout", repr(s.decision_timeout),
           "--server-timeout", repr(s.server_timeout)]
    return out + (["--eps", repr(s.rmse_limit)] if rmse_limit else [])


def run_station(args: list[str], *, timeout: float | None = None) -> tuple[int, dict | None, str]:
    """Run the program with ``args``; returns ``(exit status, its JSON summary or None, its stderr)``."""
    exe = build_station()
    res = subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=timeout)
    summary = None
    for line in reversed(res.stdout.splitlines()):
        if line.startswith("{"):
            summary = json.loads(line)
            break
    return res.returncode, summary, res.stderr
