import json

import pytest

from rl.cli import main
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
    res = run_campaign(["I-1"], quick=True, faults=["none", "lunge"], policies=["always_max"], workers=1,
                       progress=False)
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
