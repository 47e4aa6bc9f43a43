"""The execution seam on the local engine: results in the cells' order; a worker killed mid-run (by its
process id) loses nothing and duplicates nothing; bad settings are refused by name (the Ray engine's
tests, on one shared cluster: test_ray_engine)."""

import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

from dualtrain.executor import EngineConfig, EngineError, batches, run_cells


def _slow_square(cell):
    k, logdir = cell
    Path(logdir, f"{k}-{os.getpid()}-{time.monotonic_ns()}").touch()  # who ran it, when
    time.sleep(0.15)
    return k * k


def _kill_first_worker(logdir: Path, killed: list) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        runs = sorted(logdir.iterdir())
        if runs:
            pid = int(runs[0].name.split("-")[1])
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
            return
        time.sleep(0.01)


def test_batches_cover_every_cell_once_and_bad_settings_are_refused_by_name():
    for n, workers, batch in ((0, 2, None), (1, 4, None), (100, 2, None), (100, 2, 7), (9, 8, None)):
        parts = batches(n, workers, batch)
        assert [i for p in parts for i in p] == list(range(n))
        assert n == 0 or len(parts) <= max(4 * workers, -(-n // (batch or 1)))
    assert len(batches(100, 2)) == 8  # about four batches per worker
    for kw, field in (({"engine": "spark"}, "engine"), ({"workers": 0}, "workers"), ({"batch": -1}, "batch"),
                      ({"max_retries": -1}, "max_retries"), ({"address": "auto"}, "address")):
        with pytest.raises(ValueError, match=f"EngineConfig.{field}"):
            EngineConfig(**kw)


def killed_worker_run(tmp_path, engine: str) -> None:
    """Run 12 slow cells in batches of 3 on two workers, SIGKILL the first worker that starts one, and check
    that every cell's result came back once, in order, and that the killed worker's cells ran again."""
    cells = [(k, str(tmp_path)) for k in range(12)]
    killed: list[int] = []
    killer = threading.Thread(target=_kill_first_worker, args=(tmp_path, killed))
    killer.start()
    streamed = []
    out = run_cells(_slow_square, cells, EngineConfig(engine, workers=2, batch=3), progress=False,
                    on_result=lambda i, r: streamed.append(i))
    killer.join()
    assert out == [k * k for k in range(12)] and sorted(streamed) == list(range(12))  # each once, in order
    runs = [p.name.split("-") for p in tmp_path.iterdir()]
    assert len(killed) == 1 and killed[0] in {int(r[1]) for r in runs}
    again = {r[0] for r in runs if sum(q[0] == r[0] for q in runs) > 1}
    assert again, "the killed worker's cells were not run again"


def test_a_local_worker_killed_mid_run_has_its_cells_run_again_none_lost_and_none_duplicated(tmp_path):
    killed_worker_run(tmp_path, "local")


def test_a_cell_that_raises_stops_the_run_with_its_error_and_ray_missing_is_named(monkeypatch):
    with pytest.raises(ZeroDivisionError):
        run_cells(lambda c: 1 / c, [1, 0, 2], EngineConfig(workers=1), progress=False)
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(EngineError, match=r"pip install -e \.\[cluster\]"):
        run_cells(abs, [1], EngineConfig("ray"), progress=False)
