"""The execution seam: both engines give the same cells' results in the cells' order; a worker killed
mid-run (by its process id) loses nothing and duplicates nothing; bad settings are refused by name."""

import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

from shared_control.executor import EngineConfig, EngineError, batches, run_cells

ray = pytest.importorskip("ray", reason="the ray engine needs the cluster extra (./run.sh installs it for tests)")


@pytest.fixture(scope="module")
def cluster():
    """One local Ray cluster of 2 CPUs for this module's Ray cells (the engine uses a running one as it is)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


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


@pytest.mark.parametrize("engine", ["local", "ray"])
def test_a_worker_killed_mid_run_has_its_cells_run_again_none_lost_and_none_duplicated(tmp_path, engine, request):
    if engine == "ray":
        request.getfixturevalue("cluster")
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import tests/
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


def test_a_small_campaign_gives_identical_cells_on_one_local_worker_two_processes_and_ray(cluster):
    from safety.validation import run_campaign

    kw = dict(scenarios=["I-2"], quick=True, faults=["none", "dropped_samples"], policies=["always_max"],
              progress=False)
    one = run_campaign(**kw, engine=EngineConfig(workers=1))
    two = run_campaign(**kw, engine=EngineConfig(workers=2, batch=1))
    on_ray = run_campaign(**kw, engine=EngineConfig("ray", workers=2, batch=1))
    assert len(one) == 4 and one == two == on_ray  # every field of every cell
    assert [(r["fault"], r["filtered"]) for r in on_ray] == [("none", False), ("none", True),
                                                              ("dropped_samples", False), ("dropped_samples", True)]


def test_a_cell_that_raises_stops_the_run_with_its_error_and_ray_missing_is_named(monkeypatch):
    with pytest.raises(ZeroDivisionError):
        run_cells(lambda c: 1 / c, [1, 0, 2], EngineConfig(workers=1), progress=False)
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(EngineError, match=r"pip install -e \.\[cluster\]"):
        run_cells(abs, [1], EngineConfig("ray"), progress=False)
