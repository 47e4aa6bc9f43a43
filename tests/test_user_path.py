"""The new user's path, one test per defect the rig-profile issue listed (the rest live beside their module):

* a short recording or a watchdog stop ends regulate cleanly, truncated — test_env's
  ``test_a_recording_shorter_than_the_run_ends_it_truncated_and_regulate_reports_the_windows_it_had``;
* robot-base coordinates, the workspace box, a 500 Hz station — below, and test_live_server's
  ``test_a_station_whose_rate_disagrees_with_the_rig_is_refused_and_said_so_and_500_hz_gets_1_s_windows``;
* units, planar files, ``time``, column maps — below, and test_own_recordings;
* the reward's unit and penalty — below, and test_cli's ``test_the_reward_settings_are_flags_and_are_recorded``;
* one command-line grammar — below;
* user errors, exit codes, SIGTERM, a closed pipe — test_cli and test_live_cli (named after each);
* docs that run — test_docs, and below for what they cite;
* ``--version``, JSON summaries, the tensorboard extra — test_cli.
"""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from dualtrain.cli import build_parser, main
from shared_control import argtypes as A

ROOT = Path(__file__).resolve().parent.parent


def _recording(tmp_path, offset=(0.0, 0.0, 0.0), n=4000):
    t = np.arange(n) * 1e-3
    e = np.stack([0.05 * np.sin(t), 0.03 * np.cos(t), 0 * t], 1) + np.asarray(offset)
    tr = e + 0.002 * np.stack([np.sin(3.1 * t), np.cos(1.7 * t), 0 * t], 1)
    p = tmp_path / "rec.csv"
    rows = "\n".join(",".join(f"{v:.7g}" for v in r) for r in np.column_stack([t, e, tr]))
    p.write_text("# units: m\nt,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z\n" + rows + "\n")
    return p


def test_robot_base_coordinates_are_refused_naming_the_workspace_box_which_a_flag_or_the_rig_changes(tmp_path,
                                                                                                      capsys):
    from rl.env import EngagementEnv

    rec = _recording(tmp_path, offset=(0.45, 0.0, 0.30))  # the station sends robot-base coordinates
    env = EngagementEnv(trainee=str(rec), rmse_limit=0.003, episode_windows=3)
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.array([0.5], np.float32))
    assert terminated and "outside the workspace" in info["stop_reason"] and "the box is ±[0.12, 0.12, 0.12] m" in \
        info["stop_reason"]
    assert A.workspace("0.6") == (0.6, 0.6, 0.6) and A.workspace("0.6,0.2,0.5") == (0.6, 0.2, 0.5)
    out = tmp_path / "agent"
    assert main(["train", "--trainee", str(rec), "--rmse-limit", "0.3", "--workspace", "0.6", "--episodes", "1",
                 "--steps", "3", "--out", str(out), "--no-progress", "--safety", "--json"]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["workspace_m"] == [0.6, 0.6, 0.6] and s["steps"] == 3 and s["safety"] is True  # ran to the end
    for bad in ("0", "0.1,0.2", "x"):
        with pytest.raises(SystemExit):
            main(["train", "--workspace", bad])
    assert "--workspace" in capsys.readouterr().err


def test_units_the_missing_epsilon_error_and_the_noise_are_in_the_units_the_user_typed(tmp_path, capsys):
    rec = _recording(tmp_path)
    assert main(["train", "--trainee", str(rec), "--out", str(tmp_path / "a"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--rmse-limit in cm" in err and "(m)" not in err.split("--rmse-limit")[1]
    assert A.length("10um") == pytest.approx(1e-5) and A.length("0.01mm") == pytest.approx(1e-5)
    assert A.length("1e-3cm") == pytest.approx(1e-5) and A.length("1e-5") == 1e-5
    assert main(["assess", str(rec), "--noise", "0.05mm", "--json-file", str(tmp_path / "a.json")]) == 0
    assert "position noise σ 0.05 mm" in capsys.readouterr().out
    assert json.loads((tmp_path / "a.json").read_text())["position_noise_m"] == pytest.approx(5e-5)
    with pytest.raises(SystemExit):
        main(["assess", str(rec), "--noise", "-1mm"])
    assert "argument --noise" in capsys.readouterr().err


def test_the_reward_unit_and_penalty_are_the_same_in_the_code_the_rig_and_the_docs():
    from rl.env import EnvConfig
    from rl.reproduce import GENERALIST_LENGTH_UNIT, GENERALIST_VIOLATION_PENALTY
    from shared_control.rig import RigProfile

    cfg, rig = EnvConfig(), RigProfile()
    assert (cfg.reward_length_unit, cfg.violation_penalty) == (rig.length_unit_m, rig.violation_penalty) == (0.01, 20)
    doc = (ROOT / "docs" / "equations.md").read_text()
    assert f"penalty {GENERALIST_VIOLATION_PENALTY:g} and Δ in dm" in doc and GENERALIST_LENGTH_UNIT == 0.1
    helps = {a.dest: a.help for a in build_parser()._subparsers._group_actions[0].choices["train"]._actions}
    assert ("else 20; 4 for the distribution trainee, whose excess is the authority above the session's ω*"
            in helps["violation_penalty"])
    assert "0.1 = dm for the distribution trainee" in helps["reward_unit"]


def test_one_grammar_force_choice_names_and_safety_switches_are_the_same_on_every_command():
    from shared_control.rig import RigProfile

    subs = build_parser()._subparsers._group_actions[0].choices
    writers = ["assess", "validate", "train", "regulate", "reproduce", "serve", "keygen", "rig"]
    for name in writers:  # every command that writes files replaces them only with --force
        opts = {o for a in subs[name]._actions for o in a.option_strings}
        assert "--force" in opts, name
    slaves = {name: next(a.choices for a in subs[name]._actions if "--slave" in a.option_strings)
              for name in ("train", "regulate")}
    assert all(list(c) == ["none", "linear", "pinocchio"] for c in slaves.values())
    with pytest.raises(Exception, match="slave must be 'none', 'linear' or 'pinocchio'"):
        RigProfile(slave="iiwa")
    for name, default in (("train", False), ("regulate", True)):  # the same switch, its default stated
        act = next(a for a in subs[name]._actions if "--safety" in a.option_strings)
        assert "--no-safety" in act.option_strings and act.default is default and "default" in act.help
    commands = ("assess", "validate", "train", "regulate", "reproduce", "serve")
    json_flags = {n: next((a for a in subs[n]._actions if "--json" in a.option_strings), None) for n in commands}
    assert [n for n, a in json_flags.items() if a is None] == []
    # one grammar: --json takes no value and prints the summary as stdout's last line
    assert {n: a.nargs for n, a in json_flags.items()} == {n: 0 for n in commands}


def test_the_docs_cite_only_files_in_the_repository():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    sources = [p for d in ("estimation", "shared_control", "safety", "rl", "live", "dualtrain", "examples", "bench")
               for p in sorted((ROOT / d).rglob("*.py"))]
    outside = [str(p.relative_to(ROOT)) for p in pages + sources
               if re.search(r"DESIGN\.md|\.\./shared|engagement-regulation-paper", p.read_text())]
    assert outside == []
    links = 0
    for page in pages:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" in target or target.startswith("mailto:"):
                continue
            links += 1
            assert (page.parent / target).exists(), f"{page.name} links to {target}, which is not in the repository"
    assert links >= 10 and len(pages) >= 8


def test_run_sh_runs_in_the_callers_folder_with_the_repositorys_environment(tmp_path):
    """``/path/to/run.sh assess lab.csv`` from the user's own folder reads their file and writes there."""
    import os
    import subprocess

    rec = _recording(tmp_path)
    (tmp_path / "lab.csv").write_text(rec.read_text())
    env = {k: v for k, v in os.environ.items() if k != "DUALTRAIN_VENV"}
    venv = Path(os.environ.get("VIRTUAL_ENV") or Path(os.sys.executable).parent.parent)
    env["DUALTRAIN_VENV"] = str(venv)  # the environment running these tests (set up already: no install)
    res = subprocess.run([str(ROOT / "run.sh"), "assess", "lab.csv", "--json"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout.strip().splitlines()[-1])["command"] == "assess"
    helped = subprocess.run([str(ROOT / "run.sh"), "--help"], cwd=tmp_path, env=env, capture_output=True,
                            text=True, timeout=120)
    assert helped.returncode == 0 and "run.sh test" in helped.stdout


def test_every_importable_folder_of_the_packages_is_declared_so_setup_prints_no_package_warnings():
    """setuptools warns "Package 'live.static' is absent" for a data folder with an importable name that the
    ``packages`` list lacks: every such folder under the packages is declared, and its data files with it."""
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    declared = set(cfg["packages"])
    found = []
    for top in [p for p in declared if "." not in p]:
        for d in [ROOT / top, *sorted(p for p in (ROOT / top).rglob("*") if p.is_dir())]:
            rel = d.relative_to(ROOT)
            if all(part.isidentifier() for part in rel.parts) and "__pycache__" not in rel.parts and any(
                    f.is_file() for f in d.iterdir()):
                found.append(".".join(rel.parts))
    assert "live.static" in found and sorted(set(found) - declared) == []
    assert cfg["package-data"]["live.static"]
