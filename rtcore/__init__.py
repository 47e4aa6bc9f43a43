"""The compiled real-time core (``station/``, C99), loaded through its cffi binding ``_dualtrain_rt``: the lowest
layer, which ``shared_control``, ``safety`` and ``live`` import and which imports none of them.

The one-sample safety arithmetic of the loop (watchdog rules, the deviation screen, the authority's
steps within the continuity contract, the budget guard, fusion) has exactly one implementation, in C;
the session's tick, the guard's and watchdog's one-sample paths and the authority all call it, and
the station program links the same object code.  The block (numpy) forms stay in Python for
training.  There is no silent fallback: a missing or stale build is an import error that says how
to rebuild.

Attributes
----------
ffi, lib
    The cffi objects: ``lib.dt_rt_*`` functions, ``ffi.new("dt_rt_guard *")`` and so on.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

__all__ = ["ffi", "lib", "contract", "as_doubles", "EVENT_NAMES", "check_build"]

_ROOT = Path(__file__).resolve().parent.parent
_REBUILD = "rebuild it with `pip install -e .` (or `./run.sh test`, which does)"

try:
    from _dualtrain_rt import ffi, lib
except ImportError as exc:  # pragma: no cover - exercised only on a broken install
    raise ImportError(f"the compiled real-time core (_dualtrain_rt) is missing: {_REBUILD}") from exc


def check_build(files, built: str, what: str, folder: str) -> None:
    """Refuse a compiled extension built from other sources than ``files`` (in that order): an ImportError that
    says how to rebuild.  ``built`` is the SHA-256 the extension carries; nothing is checked when the sources are
    absent (an installed copy has nothing to compare with)."""
    if not all(f.exists() for f in files):
        return
    h = hashlib.sha256()
    for f in files:
        h.update(f.read_bytes())
    if built != h.hexdigest():
        raise ImportError(f"the compiled {what} is older than {folder} (built from {built[:12]}, sources are "
                          f"{h.hexdigest()[:12]}): {_REBUILD}")


def _check_build() -> None:
    # the order of station/build_core.py's source_hash: the headers, then the sources
    names = ("dualtrain_rt", "dualtrain_proto", "dualtrain_skill", "dualtrain_signal")
    files = [_ROOT / "station" / "include" / f"{name}.h" for name in names]
    files += [_ROOT / "station" / "src" / f"{name}.c" for name in names]
    check_build(files, ffi.string(lib.dt_rt_source_hash()).decode(), "real-time core", "station/")


_check_build()

EVENT_NAMES = {
    lib.DT_RT_NONFINITE: "non-finite sample",
    lib.DT_RT_OUT_OF_ORDER: "out-of-order time stamp",
    lib.DT_RT_STALE: "stale",
    lib.DT_RT_TIME_JUMP: "time jump",
    lib.DT_RT_OUTSIDE: "outside the workspace",
    lib.DT_RT_POSITION_JUMP: "position jump",
}
"""Watchdog event codes of the core and their names."""


def contract(cfg) -> object:
    """A ``dt_rt_contract *`` holding a :class:`~shared_control.continuity.ContinuityConfig`."""
    c = ffi.new("dt_rt_contract *")
    c.v_max, c.a_max, c.step_max = cfg.v_max, cfg.a_max, cfg.step_max
    c.d_rate_max, c.d_band, c.bridge_samples = cfg.d_rate_max, cfg.d_band, int(cfg.bridge_samples)
    return c


def as_doubles(a: np.ndarray):
    """A ``double *`` view of a C-contiguous float64 array (no copy)."""
    return ffi.cast("double *", ffi.from_buffer(a))
