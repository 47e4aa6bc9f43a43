import json

import numpy as np
import pytest

from dualtrain.cli import main
from safety.validation import FAULTS, Cell, cvar, run_campaign, run_cell, write_report

KEYS = {"scenario", "fault", "policy", "filtered", "windows", "violations", "infeasible_windows",
        "worst_rmse_over_limit", "cvar90_rmse_over_limit", "interventions", "fallbacks", "watchdog_events",
        "nan_commands"}


def test_cvar():
    assert cvar([1, 2, 3, 4, 5, 6, 7, 8, 9, 10], 0.9) == 10
    assert cvar([1, 1, 1, 5], 0.5) == 3


@pytest.mark.parametrize("fault", FAULTS)
def test_every_fault_is_safe_with_the_layers_and_reproducible(fault):
    cell = Cell("II-2", fault, "always_max", True, 0, 12.0)
    a = run_cell(cell)
    assert KEYS <= set(a)
    assert a["violations"] == 0 and a["nan_commands"] == 0
    assert run_cell(cell) == a  # deterministic


def test_always_max_without_layers_violates():
    r = run_cell(Cell("II-2", "none", "always_max", False, 0, 12.0))
    assert r["violations"] > 0


def test_campaign_report_and_cli(tmp_path, capsys):
    res = run_campaign(["I-1"], quick=True, faults=["none", "lunge"], policies=["always_max"], progress=False)
    assert len(res) == 4
    paths = write_report(res, tmp_path)
    data = json.loads(paths["json"].read_text())
    assert len(data["cells"]) == 4 and KEYS <= set(data["cells"][0])
    assert paths["png"].stat().st_size > 10_000 and "| I-1 |" in paths["md"].read_text()
    with pytest.raises(FileExistsError):
        write_report(res, tmp_path)
    out = tmp_path / "cli"
    assert main(["validate", "--quick", "--scenarios", "I-1", "--faults", "none", "--policies", "random",
                 "--workers", "1", "--no-progress", "--out", str(out)]) == 0
    assert "0 violations" in capsys.readouterr().out
    assert main(["validate", "--scenarios", "IV-9", "--out", str(out)]) == 2


def _faulty_session(name, fault, seed=0, duration=24.0):
    from safety import default_layers
    from safety.fault_injection import FaultyDevice
    from safety.validation import _policy
    from shared_control import build_session, get_scenario

    sc = get_scenario(name)
    s = build_session(sc, seed=sc.seed + seed, policy=_policy("always_max", seed),
                      safety=default_layers(sc.rmse_limit, sc.max_authority), record=True)
    e = FaultyDevice(s.expert, fault, "expert", duration, sc.dt, seed)
    t = FaultyDevice(s.trainee, fault, "trainee", duration, sc.dt, seed, partner=e, window=sc.window,
                      rate=s.config.continuity.d_rate_max)
    s.expert, s.trainee = e, t
    return s, int(round(duration / sc.window))


def _seconds(fault: str) -> float:
    """Long enough for the fault to act: every fault strikes within 14 s but the expert's pause (20–24 s)."""
    return 24.0 if fault == "expert_pause" else 14.0


def _block_equals_one_sample_at_a_time(name, fault):
    logs = []
    for block in (None, 1):
        s, windows = _faulty_session(name, fault, duration=_seconds(fault))
        s.reset()
        s.run(windows=windows, block=block)
        logs.append((s.log(), s.windows, s.events))
    (a, wa, ea), (b, wb, eb) = logs
    assert a["omega"].size == b["omega"].size > 0
    # (1e-9: the decisions read the Kalman states, whose block and scalar forms differ by rounding)
    np.testing.assert_allclose(a["omega"], b["omega"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(a["fused"], b["fused"], rtol=0, atol=1e-9)
    assert [w.guard_samples for w in wa] == [w.guard_samples for w in wb]
    # the same events (a block stamps its watchdog events with the block's first sample)
    assert sorted(e for _, e in ea) == sorted(e for _, e in eb)
    return a["omega"].size


# Against a desired trajectory the reference path differs, not the trainee's: III-2 runs the faults that touch
# the reference or the expert's console, and those that stop or screen the trainee's (the rest take the same
# code as against the expert, which I-1 runs under every fault).
DESIRED_FAULTS = ("none", "nan_burst", "timestamp_jump", "lunge", "expert_pause")


@pytest.mark.parametrize("name, faults", [("I-1", FAULTS), ("III-2", DESIRED_FAULTS)])
def test_block_and_the_cores_per_sample_path_agree_under_every_fault(name, faults):
    """The session's block form (numpy) against its tick path (the C core), tick by tick, expert and desired."""
    samples = sum(_block_equals_one_sample_at_a_time(name, fault) for fault in faults)
    assert samples == sum(1000 * _seconds(f) for f in faults)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["I-2", "II-1", "II-2", "II-3", "III-1"])
def test_block_and_per_sample_agree_under_every_fault_in_the_other_cases(name):
    assert sum(_block_equals_one_sample_at_a_time(name, fault) for fault in FAULTS) == len(FAULTS) * 24000
