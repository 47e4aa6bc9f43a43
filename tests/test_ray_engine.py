"""The Ray engine on one local cluster of 2 CPUs shared by this module: campaign cells identical to the
local engine's, a Ray worker killed mid-run (by its process id) loses and duplicates nothing, and a sweep on
Ray Tune gives the local engine's records trial for trial."""

import sys
from functools import partial

import pytest
from test_executor import killed_worker_run

from dualtrain.executor import EngineConfig, run_cells

ray = pytest.importorskip("ray", reason="the ray engine needs the cluster extra (./run.sh installs it for tests)")

pytestmark = pytest.mark.xdist_group("ray")  # one worker starts the module's cluster, and runs its tests


@pytest.fixture(scope="module")
def cluster():
    """One local Ray cluster of 2 CPUs for this module's Ray cells (the engine uses a running one as it is)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def test_a_small_campaign_gives_identical_cells_on_one_local_worker_two_processes_and_ray(cluster):
    from safety.validation import run_campaign

    kw = dict(scenarios=["I-2"], quick=True, faults=["none", "dropped_samples"], policies=["always_max"],
              progress=False)
    def on(cfg):
        return partial(run_cells, config=cfg, progress=False)

    one = run_campaign(**kw, runner=on(EngineConfig(workers=1)))
    two = run_campaign(**kw, runner=on(EngineConfig(workers=2, batch=1)))
    on_ray = run_campaign(**kw, runner=on(EngineConfig("ray", workers=2, batch=1)))
    assert len(one) == 4 and one == two == on_ray  # every field of every cell
    assert [(r["fault"], r["filtered"]) for r in on_ray] == [("none", False), ("none", True),
                                                              ("dropped_samples", False), ("dropped_samples", True)]


def test_a_sweep_on_ray_tune_gives_the_local_engines_records_trial_for_trial(tmp_path, cluster):
    pytest.importorskip("ray.tune", reason="the ray engine needs the cluster extra")
    from dualtrain.sweep import SweepConfig, run_sweep, trials_of

    cfg = SweepConfig(cases=("I-1",), episodes=2, steps=3, runs=1, regulate_steps=3, select=False)
    trials = trials_of([0, 1], {}, cfg)
    local = run_sweep(trials, tmp_path / "local", EngineConfig(workers=1), progress=False)
    on_tune = run_sweep(trials, tmp_path / "ray", EngineConfig("ray", workers=2), progress=False)
    assert len(on_tune) == 2 and [r["key"] for r in on_tune] == [t.key for t in trials]
    assert [{k: v for k, v in r.items() if k != "seconds"} for r in on_tune] == [
        {k: v for k, v in r.items() if k != "seconds"} for r in local]
    assert (tmp_path / "ray" / "tune" / "sweep").is_dir()  # Tune's experiment state, which --resume restores


def test_a_ray_worker_killed_mid_run_has_its_cells_run_again_none_lost_and_none_duplicated(tmp_path, cluster):
    ray.cloudpickle.register_pickle_by_value(sys.modules["test_executor"])  # the workers cannot import tests/
    killed_worker_run(tmp_path, "ray")
