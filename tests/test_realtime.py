import gc

import numpy as np
import pytest

from safety import default_layers
from shared_control.devices import LiveConsole
from shared_control.realtime import SampleLog, TickTimer, collect_young, realtime_section
from shared_control.robot import LinearSlaveModel
from shared_control.scenarios import get_scenario
from shared_control.session import ArrayDevice, ConstantPolicy, SessionConfig, TrainingSession


def _faulty(name, n=4000, expert_fault=None):
    sc = get_scenario(name)
    tr = sc.generate()
    XE, XT = np.array(tr.expert[:n]), np.array(tr.trainee[:n])
    XT[500:510] = np.nan  # dropped trainee samples
    XT[1200] = [0.5, 0.0, 0.0]  # outside the console workspace
    t = np.arange(n) * sc.dt
    tt = t.copy()
    tt[2100:2103] = tt[2099]  # a trainee console repeating itself (within the stale timeout)
    tt[2600:2612] = tt[2599]  # ... and beyond it
    if expert_fault is not None:
        XE[expert_fault] = np.nan
    return sc, tr, XE, XT, t, tt


def _build(sc, tr, XE, XT, t, tt, n, action=1.0):
    cfg = SessionConfig(rmse_limit=sc.rmse_limit, reference="desired" if sc.reference == "desired" else "expert",
                        max_authority=sc.max_authority)
    desired = ArrayDevice(tr.desired[:n]) if tr.desired is not None else None
    return TrainingSession(cfg, ArrayDevice(XE, t=t), ArrayDevice(XT, t=tt), desired=desired,
                           policy=ConstantPolicy(action), slave=LinearSlaveModel(0.2),
                           safety=default_layers(sc.rmse_limit, sc.max_authority))


@pytest.mark.parametrize("name", ["I-1", "III-2"])
def test_per_sample_path_equals_blocks_with_faults_and_every_layer(name):
    n = 4000
    data = _faulty(name, n)
    a, b = _build(*data, n), _build(*data, n)
    ra, rb = a.run(), b.run(block=1)
    la, lb = a.log(), b.log()
    for key in ("fused", "output", "omega", "phi", "error"):
        assert np.allclose(la[key], lb[key], rtol=0, atol=1e-9), key
    assert np.array_equal(np.isnan(la["trainee"]), np.isnan(lb["trainee"]))
    assert len(ra) == len(rb) == 4
    for x, y in zip(ra, rb):
        assert abs(x.delta - y.delta) < 1e-9 and x.trainee_faults == y.trainee_faults
        assert x.guard_samples == y.guard_samples and x.omega_target == pytest.approx(y.omega_target, abs=1e-9)
    assert sorted(e for _, e in a.events) == sorted(e for _, e in b.events)  # a block tags its start sample
    assert sum(r.trainee_faults for r in rb) >= 10 + 1 + 6
    assert all(r.delta <= data[0].rmse_limit * (1 + 1e-9) for r in rb if name == "I-1")


def test_an_unusable_expert_sample_stops_the_per_sample_path_like_a_block():
    n = 3000
    data = _faulty("I-1", n, expert_fault=1700)
    a, b = _build(*data, n), _build(*data, n)
    a.run()
    b.run(block=1)
    assert a.stopped and b.stopped and a.stop_reason == b.stop_reason
    assert len(a.log()["t"]) == len(b.log()["t"]) == 1700
    assert np.allclose(a.log()["fused"], b.log()["fused"], atol=1e-9)


def test_pushed_samples_equal_device_reads_and_decide_early_changes_nothing():
    n = 3000
    sc, tr, XE, XT, t, tt = _faulty("I-1", n)
    a = _build(sc, tr, XE, XT, t, tt, n)
    a.run(block=1)
    cfg = a.config
    live = TrainingSession(cfg, LiveConsole("expert"), LiveConsole("trainee"), policy=ConstantPolicy(1.0),
                           slave=LinearSlaveModel(0.2), safety=default_layers(sc.rmse_limit, sc.max_authority))
    cmds = []
    for k in range(n):
        cmds.append(live.tick(t[k], XE[k], tt[k], XT[k]))
        if live.decision_pending:
            assert live.decide()  # what a live loop does in idle time
            assert not live.decide()
    assert np.allclose(np.array(cmds), a.log()["fused"], atol=1e-9)
    assert [w.omega_target for w in live.windows] == pytest.approx([w.omega_target for w in a.windows], abs=1e-12)
    with pytest.raises(RuntimeError, match="live console"):
        live.expert.read(1)


def test_sample_log_chunks_rows_and_blocks():
    log = SampleLog({"t": 0, "x": 3}, chunk=4)
    for i in range(6):
        row = log.row()
        row["t"][log.index] = i
        row["x"][log.index] = [i, i, i]
        log.commit()
    log.extend({"t": np.arange(6, 15.0), "x": np.repeat(np.arange(6, 15.0)[:, None], 3, axis=1)})
    cols = log.columns()
    assert len(log) == 15 and np.array_equal(cols["t"], np.arange(15.0))
    assert np.array_equal(cols["x"][:, 2], np.arange(15.0))
    log.clear()
    assert len(log) == 0 and log.columns()["x"].shape == (0, 3)
    with pytest.raises(ValueError, match="chunk"):
        SampleLog({"t": 0}, chunk=0)


def test_tick_timer_summary_and_histogram():
    tt = TickTimer(capacity=5, deadline_us=100)
    for ns in (10_000, 20_000, 30_000, 200_000, 50_000, 60_000):
        tt.add(ns)
    s = tt.summary()
    assert s["count"] == 5 and s["max_us"] == 200 and s["deadline_misses"] == 1 and s["p50_us"] == 30
    counts, edges = tt.histogram()
    assert counts.sum() == 5 and edges[0] == 1.0
    assert TickTimer().summary() == {"count": 0}


def test_realtime_section_restores_the_collector():
    assert gc.isenabled()
    with realtime_section():
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        collect_young()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_the_loop_keeps_the_last_windows_deviation_for_the_filter():
    n = 4000
    for block in (None, 1):
        s = _build(*_faulty("I-1", n), n)
        s.run(windows=2, block=block)
        lb = s.look_back
        D = lb.trainee - lb.expert
        assert np.allclose(lb.deviation_sq, np.einsum("ij,ij->i", D, D), rtol=1e-12, atol=0) and np.ptp(D) > 0
