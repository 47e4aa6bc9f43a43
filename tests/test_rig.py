"""Rig profiles: the template is the built-in rig, bad files are refused naming the table and key, and a
user's 500 Hz mm rig runs assess → train → regulate → validate from its profile, flags overriding it."""

import json

import pytest

from dualtrain.cli import main
from rl.ddpg import DDPG
from shared_control.continuity import ContinuityConfig
from shared_control.rig import RIG_TEMPLATE, RigError, RigProfile, load_rig, write_rig_template


def test_the_template_is_the_built_in_rig_and_is_never_replaced_without_force(tmp_path):
    p = write_rig_template(tmp_path / "rig.toml")
    rig = load_rig(p)
    assert rig == RigProfile(name="my rig") and rig.continuity == ContinuityConfig() and rig.dt == 1e-3
    p.write_text("[rig]\nname = 'mine'\n")
    with pytest.raises(FileExistsError):
        write_rig_template(p)
    assert load_rig(p).name == "mine" and "rate_hz" in RIG_TEMPLATE


@pytest.mark.parametrize("text, words", [
    ("[rigg]\nrate_hz = 1\n", "unknown table.*rigg"),
    ("[rig]\nrate = 500\n", "unknown key.*rate in \\[rig\\].*rate_hz"),
    ("[rig]\nrate_hz = 0\n", "rate_hz must be a finite number > 0"),
    ("[rig]\nunits = 'inch'\n", "units must be"),
    ("[safety]\nrmse_limit_cm = -1\n", "rmse_limit_cm"),
    ("[safety]\nworkspace_m = [0.1, 0.1]\n", "workspace_m"),
    ("[continuity]\nv_max = -1\n", "ContinuityConfig.v_max"),
    ("[continuity]\nvmax = 1\n", "unknown key.*vmax.*\\[continuity\\]"),
    ("[reward]\nviolation_excess = 'absolute'\n", "\\[reward\\] violation_excess must be one of relative, authority"),
    ("[reward]\nviolation_excess = 1\n", "violation_excess must be one of relative, authority, session, got 1"),
    ("not toml at all [", "not a readable TOML"),
    # findings of the hostile-input review: a boolean taken as 1 Hz, values like 1e300, a file nested 5 000 deep
    ("[rig]\nrate_hz = true\n", "rate_hz must be a finite number > 0, got True"),
    ("[rig]\nrate_hz = 1e300\n", "rate_hz"),
    ("[rig]\nwindow_s = 1e300\n", "window_s"),
    ("[safety]\nrmse_limit_cm = 1e300\n", "rmse_limit"),
    ("a = " + "[" * 5000 + "]" * 5000 + "\n", "not a readable TOML"),
    ("[rig]\nname = 'x'\nb = " + "{x = " * 3000 + "1" + "}" * 3000 + "\n", "not a readable TOML"),
])
def test_a_bad_profile_is_refused_naming_the_table_and_key(tmp_path, text, words):
    p = tmp_path / "rig.toml"
    p.write_text(text)
    with pytest.raises(RigError, match=words):
        load_rig(p)


def test_a_500_hz_mm_rig_runs_assess_train_regulate_and_validate_from_its_profile(tmp_path, capsys):
    import numpy as np

    n = 6000
    t = np.arange(n) / 500.0
    e = np.stack([np.sin(t), np.cos(t), 0 * t], 1) * 50.0  # mm
    tr = e + 2.0 * np.stack([np.sin(3.1 * t), np.cos(1.7 * t), 0 * t], 1)
    rec = tmp_path / "rec.csv"
    rows = "\n".join(",".join(f"{v:.6g}" for v in r) for r in np.column_stack([t, e, tr]))
    rec.write_text("t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z\n" + rows + "\n")
    rig = tmp_path / "rig.toml"
    rig.write_text('[rig]\nname = "lab"\nrate_hz = 500.0\nunits = "mm"\n[safety]\nrmse_limit_cm = 0.3\n'
                   '[reward]\nviolation_penalty = 5.0\n')
    assert main(["assess", str(rec), "--rig", str(rig), "--json-file", str(tmp_path / "a.json")]) == 0
    report = json.loads((tmp_path / "a.json").read_text())
    assert report["rate_hz"] == pytest.approx(500.0) and report["rig"]["name"] == "lab"
    out = tmp_path / "agent"
    assert main(["train", "--trainee", str(rec), "--rig", str(rig), "--episodes", "1", "--steps", "3", "--out",
                 str(out), "--no-progress"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["dt"] == pytest.approx(1 / 500) and s["rmse_limit_m"] == pytest.approx(0.003)
    assert s["rig"]["units"] == "mm"
    assert json.loads(DDPG.load(out / "agent.safetensors").metadata["rig"])["rate_hz"] == 500.0
    reg = tmp_path / "reg"
    assert main(["regulate", str(out / "agent.safetensors"), "--trainee", str(rec), "--rig", str(rig),
                 "--rmse-limit", "0.4", "--runs", "1", "--steps", "3", "--out", str(reg)]) == 0  # the flag wins
    r = json.loads((reg / "summary.json").read_text())
    assert r["rig"]["rmse_limit_cm"] == 0.3 and r["rmse_limit_m"] == pytest.approx(0.004) and len(r["per_run"]) == 1
    val = tmp_path / "val"
    capsys.readouterr()
    assert main(["validate", "--recordings", str(rec), "--rig", str(rig), "--faults", "none,lunge", "--policies",
                 "always_max", "--agent", str(out / "agent.safetensors"), "--out", str(val), "--no-progress",
                 "--json"]) == 0
    v = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert v["cells"] == 8 and v["filtered_violations"] == 0 and v["rig"]["rate_hz"] == 500.0
    cells = json.loads((val / "validation.json").read_text())["cells"]
    assert {c["scenario"] for c in cells} == {"rec.csv"} and all(c["samples"] == n for c in cells)
    assert {c["windows"] for c in cells} == {12}  # 12 s at the rig's 1 s window
    capsys.readouterr()
    assert main(["train", "--rig", str(tmp_path / "none.toml"), "--out", str(tmp_path / "x")]) == 2
    assert "no rig profile" in capsys.readouterr().err


def test_a_rigs_reward_prices_the_excess_as_its_profile_says(tmp_path):
    """``[reward] violation_excess``: the environment ``train --rig`` builds takes it, a flag wins, and the
    profile's allowed values are the reward's."""
    from dualtrain.cli import build_parser
    from dualtrain.cli_agent import _env_from_args
    from rl.reward import VIOLATION_EXCESS
    from shared_control.contracts import VIOLATION_EXCESS as SHARED

    assert VIOLATION_EXCESS is SHARED  # one source, below both the rig and the reward
    p = tmp_path / "rig.toml"
    p.write_text("[reward]\nviolation_penalty = 4\nviolation_excess = 'authority'\n")
    rig = load_rig(p)
    assert (rig.violation_penalty, rig.violation_excess) == (4.0, "authority")
    assert rig.as_dict()["violation_excess"] == "authority" and load_rig(write_rig_template(tmp_path / "t.toml")
                                                                        ).violation_excess == "relative"
    parser = build_parser()
    for extra, want in (([], "authority"), (["--violation-excess", "relative"], "relative")):
        args = parser.parse_args(["train", "--rig", str(p), "--scenario", "I-1", "--out", str(tmp_path / "o"),
                                  *extra])
        reward = _env_from_args(args, safety=False).config.reward
        assert (reward.violation_excess, reward.violation_penalty) == (want, 4.0)
