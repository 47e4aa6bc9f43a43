"""dualtrain.heldout: the engagement targets per seed, against hand-made records."""

from dualtrain.heldout import targets_table

BASE = {"constant ζ": {"efficiency": 0.975, "cuts": 1000, "decision_variability": 0.0},
        "previous window": {"efficiency": 0.865, "cuts": 580, "decision_variability": 0.234}}


def _rec(seed, eta, cuts, var, over=0):
    return {"seed": seed, "heldout_efficiency": eta, "heldout_cuts": cuts, "heldout_variability": var,
            "heldout_violations": over}


def test_a_seed_meets_the_targets_only_when_all_four_hold():
    records = [_rec(0, 0.966, 500, 0.234),  # all four, each at its edge
               _rec(1, 0.964, 400, 0.1),  # η 0.011 short
               _rec(2, 0.97, 501, 0.1),  # one cut too many
               _rec(3, 0.97, 400, 0.235),  # swings more than the rule
               _rec(4, 0.97, 400, 0.1, over=1),  # a window over ε
               {"seed": 5, "heldout_efficiency": None, "heldout_cuts": None, "heldout_variability": None}]
    lines = targets_table(records, BASE)
    rows = [ln for ln in lines if ln.startswith("| ") and ln[2].isdigit()]
    assert [r.rsplit("|", 2)[-2].strip() for r in rows] == ["yes", "no", "no", "no", "no"]  # seed 5 not scored
    assert "all four met on 1 of 5 seeds" in lines[0]
    assert "| 0 | 0.966 | -0.009 | 500 (50%) | 0.234 | 0 | yes |" in rows
