"""Real-time discipline for the 1 kHz live path: preallocated logs, the collector off the deadline, tick timing.

The per-sample path of :class:`~shared_control.session.TrainingSession`
(:meth:`~shared_control.session.TrainingSession.tick`) works on a handful of
preallocated arrays and Python floats; what it records goes into a
:class:`SampleLog` of preallocated chunks, so a tick never grows a list of
arrays.  Around a live run, :func:`realtime_section` collects garbage once,
freezes everything that survives (``gc.freeze``: the long-lived objects of the
models and the solver never get scanned again) and keeps the cyclic collector
off until the section ends; the loop may call :func:`collect_young` in idle time.
:class:`TickTimer` keeps tick latencies in a preallocated array and summarises
them as percentiles and a histogram.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from .settings import DEFAULT_SETTINGS

__all__ = ["SampleLog", "TickTimer", "realtime_section", "collect_young"]


class SampleLog:
    """Per-sample columns stored in preallocated chunks.

    Parameters
    ----------
    widths : dict of str to int
        Column name → values per sample (0 for a scalar column).
    chunk : int
        Rows per chunk; a new chunk is allocated only when one fills up.
    """

    def __init__(self, widths: dict[str, int], chunk: int = 8192) -> None:
        if chunk < 1:
            raise ValueError(f"SampleLog.chunk must be >= 1, got {chunk!r}")
        self.widths = dict(widths)
        self.chunk = int(chunk)
        self.clear()

    def clear(self) -> None:
        """Forget every row."""
        self._done: list[dict[str, np.ndarray]] = []
        self._cur = self._new_chunk()
        self._row = 0

    def _new_chunk(self) -> dict[str, np.ndarray]:
        return {k: np.empty((self.chunk, w) if w else self.chunk) for k, w in self.widths.items()}

    def __len__(self) -> int:
        return len(self._done) * self.chunk + self._row

    def row(self) -> dict[str, np.ndarray]:
        """The next row's slots: write each column in place (``slots[k][i] = ...``) then call :meth:`commit`.

        Returns the current chunk; the row index is :attr:`index`.
        """
        return self._cur

    @property
    def index(self) -> int:
        """Row index inside the current chunk for the next :meth:`commit`."""
        return self._row

    def commit(self) -> None:
        """Close the row just written."""
        self._row += 1
        if self._row == self.chunk:
            self._done.append(self._cur)
            self._cur = self._new_chunk()
            self._row = 0

    def extend(self, values: dict[str, np.ndarray]) -> None:
        """Append a block of rows (every column, the same number of rows)."""
        n = len(next(iter(values.values())))
        i = 0
        while i < n:
            take = min(n - i, self.chunk - self._row)
            r = self._row
            for k, v in values.items():
                self._cur[k][r : r + take] = v[i : i + take]
            self._row += take - 1
            i += take
            self.commit()

    def columns(self) -> dict[str, np.ndarray]:
        """Every column as one array (copied)."""
        out = {}
        for k, w in self.widths.items():
            parts = [c[k] for c in self._done] + [self._cur[k][: self._row]]
            out[k] = np.concatenate(parts) if parts else np.empty((0, w) if w else 0)
        return out


class TickTimer:
    """Latencies of up to ``capacity`` ticks, kept in a preallocated array (ns).

    Use :meth:`start`/:meth:`stop` around each tick, or :meth:`add` a measured
    duration; the summary gives p50/p99/max and the deadline misses.
    """

    def __init__(self, capacity: int = 100_000, deadline_us: float = DEFAULT_SETTINGS.dt * 1e6) -> None:
        if capacity < 1:
            raise ValueError(f"TickTimer.capacity must be >= 1, got {capacity!r}")
        self._ns = np.zeros(int(capacity), dtype=np.int64)
        self.deadline_us = float(deadline_us)
        self.n = 0
        self._t0 = 0

    def start(self) -> None:
        """Mark the start of a tick."""
        self._t0 = time.perf_counter_ns()

    def stop(self) -> None:
        """Mark its end and record the tick's duration."""
        self.add(time.perf_counter_ns() - self._t0)

    def add(self, ns: int) -> None:
        """Record one tick of ``ns`` nanoseconds (ignored once full)."""
        if self.n < self._ns.shape[0]:
            self._ns[self.n] = ns
            self.n += 1

    @property
    def us(self) -> np.ndarray:
        """The recorded latencies in microseconds."""
        return self._ns[: self.n] / 1e3

    def summary(self) -> dict[str, float]:
        """``count, p50_us, p90_us, p99_us, p999_us, max_us, mean_us, deadline_misses``."""
        us = self.us
        if not us.size:
            return {"count": 0}
        p50, p90, p99, p999 = np.percentile(us, [50, 90, 99, 99.9])
        return {"count": int(us.size), "p50_us": float(p50), "p90_us": float(p90), "p99_us": float(p99),
                "p999_us": float(p999), "max_us": float(us.max()), "mean_us": float(us.mean()),
                "deadline_misses": int(np.count_nonzero(us > self.deadline_us))}

    def histogram(self, edges_us: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Counts per latency bin; log-spaced edges from 1 µs to 10 ms by default."""
        edges = np.geomspace(1.0, 1e4, 41) if edges_us is None else np.asarray(edges_us, float)
        counts, _ = np.histogram(np.clip(self.us, edges[0], edges[-1]), bins=edges)
        return counts, edges


@contextmanager
def realtime_section(freeze: bool = True) -> Iterator[None]:
    """Keep the cyclic garbage collector off the deadline for the duration of the block.

    Collects once, moves every surviving object to the permanent generation
    (``gc.freeze``) and disables automatic collection; restores both on exit.
    The hot path allocates only short-lived, acyclic temporaries, which
    reference counting frees at once, so nothing accumulates.
    """
    was_enabled = gc.isenabled()
    gc.collect()
    if freeze:
        gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        if freeze:
            gc.unfreeze()
        if was_enabled:
            gc.enable()


def collect_young() -> int:
    """Collect the youngest generation only (tens of µs); for a live loop's idle time."""
    return gc.collect(0)
