"""Running many independent cells (campaign cells, training trials, per-case agents) on an engine.

One seam, two engines:

* ``local`` (the default): a pool of processes on this machine (or this process alone with one worker);
  nothing beyond the standard library.
* ``ray``: tasks on a Ray cluster: one started on the fly on this machine, the running one (``auto``), or a
  remote one (``ray://host:10001``).  Needs the ``cluster`` extra (``pip install -e .[cluster]``).

Cells are grouped into batches, one batch per task, so that a task's overhead stays small beside its work;
results come back in completion order (a progress bar counts them) and are returned in the cells' order.
A cell's result depends on the cell alone (each cell carries its own seed), never on the worker or the
engine that ran it.  A worker that dies (killed, out of memory) loses only its batch: the batch is run again,
up to ``max_retries`` times, and its cells are neither lost nor returned twice.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from shared_control import argtypes

__all__ = ["ENGINES", "EngineConfig", "EngineError", "run_cells", "iter_cells", "batches", "add_engine_args",
           "engine_from_args"]

ENGINES = ("local", "ray")
"""The engines a campaign or sweep can run on."""


class EngineError(RuntimeError):
    """An engine that cannot run the cells (Ray missing, a cluster out of reach, retries spent)."""


@dataclass(frozen=True)
class EngineConfig:
    """Where and how cells run."""

    engine: str = "local"
    """``local`` (processes on this machine) or ``ray`` (tasks on a Ray cluster)."""
    workers: int | None = None
    """Parallel workers: processes (local) or CPUs of the cluster started on the fly (ray); default: the cores."""
    address: str | None = None
    """Ray only: ``auto`` (the running cluster), ``ray://host:10001``, or None (start one here on the fly)."""
    batch: int | None = None
    """Cells per task (default: enough for about four tasks per worker)."""
    max_retries: int = 3
    """How many times a batch is run again after its worker died."""

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise ValueError(f"EngineConfig.engine must be one of {', '.join(ENGINES)}, got {self.engine!r}")
        for name in ("workers", "batch"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or v < 1):
                raise ValueError(f"EngineConfig.{name} must be an integer >= 1, got {v!r}")
        if not isinstance(self.max_retries, int) or self.max_retries < 0:
            raise ValueError(f"EngineConfig.max_retries must be an integer >= 0, got {self.max_retries!r}")
        if self.address is not None and self.engine != "ray":
            raise ValueError("EngineConfig.address is for the ray engine (--engine ray --address ADDR)")

    @property
    def n_workers(self) -> int:
        """The workers the cells are spread over."""
        return self.workers or min(os.cpu_count() or 1, 8)


def batches(n: int, workers: int, batch: int | None = None) -> list[range]:
    """Split ``n`` cells into contiguous batches: ``batch`` cells each, or about four batches per worker."""
    size = batch or max(1, math.ceil(n / (4 * max(1, workers))))
    return [range(i, min(n, i + size)) for i in range(0, n, size)]


def _run_batch(fn: Callable[[Any], Any], cells: list) -> list:
    return [fn(c) for c in cells]


def _worker_ignores_ctrl_c() -> None:
    """A worker leaves Ctrl-C (sent to the whole process group) to the parent, which stops it: no tracebacks."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _local(fn, cells: Sequence, parts: list[range], cfg: EngineConfig) -> Iterator[tuple[range, list]]:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    if cfg.n_workers <= 1:
        for part in parts:
            yield part, _run_batch(fn, [cells[i] for i in part])
        return
    todo, tries = list(parts), {p.start: 0 for p in parts}
    while todo:
        with ProcessPoolExecutor(max_workers=min(cfg.n_workers, len(todo)),
                                 initializer=_worker_ignores_ctrl_c) as pool:
            futures = {pool.submit(_run_batch, fn, [cells[i] for i in p]): p for p in todo}
            todo = []
            pending = set(futures)
            while pending:
                try:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                except KeyboardInterrupt:  # stop the workers now, not after their batches
                    for proc in list((getattr(pool, "_processes", None) or {}).values()):
                        proc.terminate()
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise
                for fut in done:
                    part = futures[fut]
                    try:
                        out = fut.result()
                    except BrokenProcessPool:  # a worker died: this batch (and the pool's others) run again
                        tries[part.start] += 1
                        if tries[part.start] > cfg.max_retries:
                            raise EngineError(f"cells {part.start}..{part.stop - 1}: their worker died "
                                              f"{tries[part.start]} times") from None
                        todo.append(part)
                        continue
                    yield part, out


def _ray(fn, cells: Sequence, parts: list[range], cfg: EngineConfig) -> Iterator[tuple[range, list]]:
    try:
        import ray
    except ImportError:
        raise EngineError("the ray engine needs Ray: pip install -e .[cluster] (or pip install 'ray[tune]')") from None
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=cfg.address, num_cpus=None if cfg.address else cfg.n_workers, include_dashboard=False,
                     log_to_driver=False, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise EngineError(f"cannot reach the Ray cluster at {cfg.address or '(local)'}: {exc}") from None
    try:
        task = ray.remote(max_retries=cfg.max_retries)(_run_batch)
        fn_ref = ray.put(fn)
        refs = {task.remote(fn_ref, [cells[i] for i in p]): p for p in parts}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    out = ray.get(ref)
                except ray.exceptions.WorkerCrashedError as exc:
                    raise EngineError(f"cells {refs[ref].start}..{refs[ref].stop - 1}: their worker died more "
                                      f"than {cfg.max_retries} times ({exc})") from None
                yield refs[ref], out
    finally:
        if started:
            ray.shutdown()


def iter_cells(fn: Callable[[Any], Any], cells: Sequence, config: EngineConfig | None = None
               ) -> Iterator[tuple[int, Any]]:
    """``(index, fn(cells[index]))`` for every cell, in completion order.

    ``fn`` must be picklable (a module-level function) for more than one worker; a cell raising stops the run
    with its exception.
    """
    cfg = config or EngineConfig()
    parts = batches(len(cells), cfg.n_workers, cfg.batch)
    run = _ray if cfg.engine == "ray" else _local
    for part, out in run(fn, cells, parts, cfg):
        yield from zip(part, out)


def run_cells(fn: Callable[[Any], Any], cells: Sequence, config: EngineConfig | None = None, *,
              progress: bool = True, desc: str = "cells", on_result: Callable[[int, Any], None] | None = None
              ) -> list:
    """``[fn(c) for c in cells]``, run on the configured engine; ``on_result(i, r)`` as each cell completes.

    Parameters
    ----------
    fn : callable
        Cell → result; picklable for more than one worker.
    cells : sequence
        The cells, each carrying what makes its result (its seed included).
    config : EngineConfig, optional
        The engine (the local one by default).
    progress : bool
        A progress bar over the cells, advanced in completion order.
    desc : str
        The bar's label.
    on_result : callable, optional
        Called in the calling process as each result arrives (to stream it to a file, say).

    Returns
    -------
    list
        The results in the cells' order: each exactly once, whatever retries there were.
    """
    from tqdm.auto import tqdm

    results: list = [None] * len(cells)
    got = [False] * len(cells)
    with tqdm(total=len(cells), desc=desc, disable=not progress, unit="cell") as bar:
        for i, r in iter_cells(fn, cells, config):
            if got[i]:  # a batch the engine ran twice: its first result stands
                continue
            results[i], got[i] = r, True
            if on_result is not None:
                on_result(i, r)
            bar.update(1)
    missing = got.count(False)
    if missing:
        raise EngineError(f"{missing} of {len(cells)} cells came back without a result")
    return results


def add_engine_args(p: argparse.ArgumentParser) -> None:
    """``--engine``, ``--address``, ``--workers`` and ``--batch``: where a command's independent cells run."""
    p.add_argument("--engine", choices=["local", "ray"], default="local",
                   help="local: processes on this machine (default); ray: tasks on a Ray cluster (the cluster extra)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="--engine ray: 'auto' (the running cluster) or ray://host:10001 (default: start one here)")
    p.add_argument("--workers", type=argtypes.positive_count, default=None,
                   help="parallel workers (default: the CPU count)")
    p.add_argument("--batch", type=argtypes.positive_count, default=None, metavar="N",
                   help="cells per task (default: about four tasks per worker)")


def engine_from_args(args: argparse.Namespace):
    """The :class:`EngineConfig` of :func:`add_engine_args`' flags."""
    if args.address and args.engine != "ray":
        raise ValueError("--address is for --engine ray")
    return EngineConfig(args.engine, workers=args.workers, address=args.address, batch=args.batch)
