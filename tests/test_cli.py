import json
import subprocess
import sys

import numpy as np
import pytest

from dualtrain.cli import build_parser, main
from shared_control import Session, save_session


def _record(tmp_path):
    t = np.arange(3000) * 1e-3
    e = np.stack([0.05 * np.sin(2 * np.pi * 0.5 * t), 0.03 * np.cos(2 * np.pi * 0.5 * t), 0 * t], 1)
    tr = e + 0.003 * np.stack([np.sin(2 * np.pi * 1.7 * t), 0 * t, np.sin(2 * np.pi * 0.8 * t)], 1)
    return save_session(Session(t=t, expert=e, trainee=tr), tmp_path / "rec.csv", units="mm")


def test_help_explains_every_subcommand(capsys):
    parser = build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args(["--help"])
    out = capsys.readouterr().out
    assert "assess" in out
    with pytest.raises(SystemExit):
        parser.parse_args(["assess", "--help"])
    out = capsys.readouterr().out
    assert "Eq. 5" in out and "--plot" in out


def test_assess_prints_skill_and_writes_files(tmp_path, capsys):
    rec = _record(tmp_path)
    png = tmp_path / "fig.png"
    js = tmp_path / "a.json"
    assert main(["assess", str(rec), "--plot", str(png), "--json-file", str(js)]) == 0
    out = capsys.readouterr().out
    assert "Φ_Δ" in out and "SPARC" in out and "LDLJ" in out
    assert png.stat().st_size > 10_000
    report = json.loads(js.read_text())
    assert 0 < report["phi"] < 1
    assert report["phi"] == pytest.approx(report["phi_path"] * report["phi_jerk"])
    # outputs are not replaced without --force
    assert main(["assess", str(rec), "--json-file", str(js)]) == 2
    assert main(["assess", str(rec), "--json-file", str(js), "--force"]) == 0


def test_assess_refuses_bad_file(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,expert_x\n0,1\n")
    assert main(["assess", str(bad)]) == 2
    assert "missing column" in capsys.readouterr().err


def test_console_script_runs():
    r = subprocess.run([sys.executable, "-m", "dualtrain", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "dualtrain" in r.stdout


@pytest.mark.parametrize("argv, flag, words", [
    (["regulate", "x.safetensors", "--initial-omega", "nan"], "--initial-omega", "finite"),
    (["regulate", "x.safetensors", "--runs", "-2"], "--runs", ">= 1"),
    (["regulate", "x.safetensors", "--steps", "0"], "--steps", ">= 1"),
    (["regulate", "x.safetensors", "--rmse-limit", "0"], "--rmse-limit", "> 0"),
    (["train", "--episodes", "0"], "--episodes", ">= 1"),
    (["validate", "--seed", "-1"], "--seed", ">= 0"),
    (["assess", "f.csv", "--rate", "inf"], "--rate", "finite"),
])
def test_bad_numbers_are_refused_before_anything_runs_naming_the_flag_and_range(argv, flag, words, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and f"argument {flag}" in err and words in err and "Traceback" not in err


def test_no_command_replaces_an_output_without_force(tmp_path, capsys):
    rec = _record(tmp_path)
    (tmp_path / "fig.png").write_bytes(b"mine")
    assert main(["assess", str(rec), "--plot", str(tmp_path / "fig")]) == 2  # matplotlib would write fig.png
    assert "fig.png exists" in capsys.readouterr().err and (tmp_path / "fig.png").read_bytes() == b"mine"
    for cmd, name in (("train", "training.csv"), ("regulate", "regulation.png"), ("validate", "validation.md")):
        out = tmp_path / cmd
        out.mkdir()
        (out / name).write_text("mine")
        argv = [cmd, "--out", str(out)] + (["x.safetensors"] if cmd == "regulate" else [])
        assert main(argv) == 2, cmd
        assert f"{name} exists; use --force" in capsys.readouterr().err and (out / name).read_text() == "mine"
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    assert main(["train", "--out", str(blocker / "sub")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


def test_version_and_a_misspelt_trainee_get_clear_answers(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.startswith("dualtrain ")
    import dualtrain

    assert dualtrain.__version__ != ""
    assert main(["train", "--trainee", "stationery", "--episodes", "1", "--out", str(tmp_path)]) == 2
    assert "did you mean 'stationary'?" in capsys.readouterr().err
    assert main(["train", "--trainee", "nofile.csv", "--out", str(tmp_path)]) == 2
    assert "recorded session file" in capsys.readouterr().err


def test_validate_exits_1_when_a_filtered_window_broke_the_limit(tmp_path, monkeypatch, capsys):
    import safety.validation as V

    cell = {"filtered": True, "violations": 2, "worst_rmse_over_limit": 1.2, "nan_commands": 0,
            "infeasible_windows": 0}
    monkeypatch.setattr(V, "run_campaign", lambda *a, **k: [cell, dict(cell, filtered=False)])
    monkeypatch.setattr(V, "write_report", lambda results, out, overwrite, meta: {})
    assert main(["validate", "--quick", "--out", str(tmp_path)]) == 1
    assert "2 windows broke ε" in capsys.readouterr().err
    monkeypatch.setattr(V, "run_campaign", lambda *a, **k: [dict(cell, violations=0), dict(cell, filtered=False)])
    assert main(["validate", "--quick", "--out", str(tmp_path / "b")]) == 0


def test_assess_into_a_closed_pipe_stops_quietly(tmp_path):
    rec = _record(tmp_path)
    r = subprocess.run(f"{sys.executable} -m dualtrain assess {rec} | head -c 10", shell=True, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr


def test_train_and_regulate_write_json_summaries_that_match_their_runs(tmp_path, capsys):
    out = tmp_path / "agent"
    assert main(["train", "--scenario", "I-2", "--episodes", "2", "--steps", "4", "--out", str(out), "--json",
                 "--no-progress"]) == 0
    line = capsys.readouterr().out.strip().splitlines()
    s = json.loads(next(x for x in line if x.startswith("{")))
    assert s == json.loads((out / "summary.json").read_text())
    assert s["episodes"] == 2 and s["steps"] == 4 and 0 < s["omega_star"] <= 1
    reg = tmp_path / "reg"
    assert main(["regulate", str(out / "agent.safetensors"), "--scenario", "I-2", "--runs", "3", "--steps", "6",
                 "--out", str(reg), "--json"]) == 0
    text = capsys.readouterr().out
    r = json.loads(next(x for x in text.splitlines() if x.startswith("{")))
    assert r == json.loads((reg / "summary.json").read_text()) and len(r["per_run"]) == 3
    rows = (reg / "regulation.csv").read_text().splitlines()[1:]
    assert sum(p["windows"] for p in r["per_run"]) == len(rows) == 18
    assert r["decision_mean"] == pytest.approx(np.mean([p["decision"] for p in r["per_run"]]))
    assert "within a run" in text and r["feedback"] == "decision"
    from shared_control.argtypes import COMMAND_OUTPUTS, writes

    for cmd, folder in (("train", out), ("regulate", reg)):  # what ran wrote what the registry (and the docs) say
        written = sorted(str(f.relative_to(folder)) for f in folder.rglob("*") if f.is_file())
        assert written == sorted(COMMAND_OUTPUTS[cmd]) and all(writes(cmd, w) for w in written)
    assert main(["regulate", str(out / "agent.safetensors"), "--scenario", "I-2", "--runs", "1", "--steps", "4",
                 "--out", str(reg), "--force", "--feedback", "applied", "--json"]) == 0
    assert json.loads((reg / "summary.json").read_text())["feedback"] == "applied"


def test_the_reward_settings_are_flags_and_are_recorded(tmp_path, capsys):
    out = tmp_path / "agent"
    assert main(["train", "--scenario", "I-2", "--episodes", "1", "--steps", "3", "--out", str(out), "--no-progress",
                 "--violation-penalty", "5", "--reward-unit", "0.1"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["violation_penalty"] == 5.0 and s["reward_length_unit_m"] == 0.1
    with pytest.raises(SystemExit):
        main(["train", "--violation-penalty", "-1"])
    assert "argument --violation-penalty: must be a finite number >= 0" in capsys.readouterr().err


def test_assess_noise_is_the_filters_measurement_noise_and_changes_the_jerk_it_sees(tmp_path, capsys):
    """``--noise`` was cancelled by the filter's tuning (Φ_ν the same for 1 µm and 1 mm); it is the measurement
    noise R now, with the motion's model set by ``--bandwidth``: a noisier console is smoothed more, so the
    jerk the filter sees falls, and the corner it prints is bandwidth·(10 µm/σ)^(1/4)."""
    rng = np.random.default_rng(0)
    t = np.arange(4000) * 1e-3
    e = np.stack([0.05 * np.sin(2 * np.pi * 0.5 * t), 0.03 * np.cos(2 * np.pi * 0.5 * t), 0 * t], 1)
    tr = e + 0.003 * np.stack([np.sin(2 * np.pi * 1.7 * t), 0 * t, np.sin(2 * np.pi * 0.8 * t)], 1)
    tr = tr + 2e-5 * rng.standard_normal(tr.shape)  # a console's noise on the trainee
    rec = save_session(Session(t=t, expert=e, trainee=tr), tmp_path / "noisy.csv", units="mm")
    seen = {}
    for noise in ("1um", "10um", "1mm"):
        assert main(["assess", str(rec), "--noise", noise, "--json"]) == 0
        seen[noise] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    jerk = {k: v["trainee"]["cumulative_jerk"] for k, v in seen.items()}
    assert jerk["1um"] > 1.2 * jerk["10um"] > 1.2 * 1.2 * jerk["1mm"], jerk
    assert len({round(v["phi_jerk"], 4) for v in seen.values()}) == 3
    assert seen["1mm"]["filter_corner_hz"] == pytest.approx(8.0 * (1e-5 / 1e-3) ** 0.25)
    assert seen["10um"]["filter_corner_hz"] == pytest.approx(8.0)


def test_summaries_and_checkpoints_record_what_ran_on_a_recording(tmp_path, capsys):
    """A 6 s recording, asked for 10 windows: train and regulate record the 6 windows that ran, the file as the
    trainee (no built-in case), and the checkpoint says the same; the report does not call it case I-1."""
    from dualtrain.report import load_folder
    from rl.checkpoint import read_header

    t = np.arange(6000) * 1e-3
    e = np.stack([0.05 * np.sin(2 * np.pi * 0.5 * t), 0.03 * np.cos(2 * np.pi * 0.5 * t), 0 * t], 1)
    tr = e + 0.002 * np.stack([np.sin(2 * np.pi * 1.7 * t), 0 * t, np.sin(2 * np.pi * 0.8 * t)], 1)
    rec = save_session(Session(t=t, expert=e, trainee=tr), tmp_path / "lab.csv", units="mm")
    agent = tmp_path / "agent"
    assert main(["train", "--trainee", str(rec), "--rmse-limit", "0.3", "--episodes", "1", "--steps", "10",
                 "--out", str(agent), "--no-progress", "--json"]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (s["steps"], s["steps_requested"], s["scenario"], s["trainee_label"]) == (6, 10, None, "lab.csv")
    rows = (agent / "training.csv").read_text().splitlines()
    assert rows[1].split(",")[1] == "6"  # the episode's windows, not one more
    meta, _ = read_header(agent / "agent.safetensors")
    assert "scenario" not in meta and meta["trainee_label"] == "lab.csv" and json.loads(meta["rig"])["name"]
    reg = tmp_path / "reg"
    assert main(["regulate", str(agent / "agent.safetensors"), "--trainee", str(rec), "--rmse-limit", "0.3",
                 "--runs", "2", "--steps", "10", "--out", str(reg), "--json"]) == 0
    def strict(text):  # JSON has no NaN: a summary with one is unreadable to jq and JSON.parse
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in a JSON summary"))

    s = strict(capsys.readouterr().out.strip().splitlines()[-1])
    assert strict((reg / "summary.json").read_text()) == s
    assert (s["steps"], s["steps_requested"], s["truncated"], s["scenario"]) == (6, 10, True, None)
    assert [r["windows"] for r in s["per_run"]] == [6, 6]
    numbers = load_folder(reg).numbers
    assert numbers["trainee_label"] == "lab.csv" and "scenario" not in numbers and numbers["steps"] == 6


def test_a_wrong_flag_gets_the_commands_usage_and_help_gives_each_commands_own_default(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["assess", "x.csv", "--nonsense"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "usage: dualtrain assess" in err and "unrecognized arguments: --nonsense" in err
    subs = build_parser()._subparsers._group_actions[0].choices
    outs = {n: next(a for a in subs[n]._actions if "--out" in a.option_strings) for n in ("train", "regulate")}
    assert {n: (a.default, f"(default {a.default})" in a.help) for n, a in outs.items()} == {
        "train": ("out/agent", True), "regulate": ("out/regulate", True)}
    assert main(["train", "--trainee", "nothere.csv", "--rmse-limit", "0.2"]) == 2
    assert "no recorded session file at nothere.csv" in capsys.readouterr().err


def _interrupt(argv, ready, cwd, timeout=60):
    """Run ``dualtrain ARGV`` in its own process group, press Ctrl-C (SIGINT to the group) once ``ready(pid)``."""
    import os
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "dualtrain", *argv], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + timeout
    while not ready(proc.pid) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def test_ctrl_c_stops_a_long_command_in_one_line_and_keeps_its_partial_outputs_apart(tmp_path):
    """Ctrl-C in ``train``: exit 130, one line (no traceback), the half-written training.csv kept as
    training.partial.csv, so the next run is not refused; in ``validate`` (worker processes) the same."""
    from shared_control import argtypes as A

    out = tmp_path / "agent"
    csv_file = out / "training.csv"
    rc, _, err = _interrupt(["train", "--episodes", "500", "--steps", "20", "--out", str(out), "--no-progress"],
                            lambda _pid: csv_file.is_file() and len(csv_file.read_text().splitlines()) >= 3, tmp_path)
    assert rc == 130 and "Traceback" not in err and err.strip().splitlines()[-1].startswith("dualtrain train: "
                                                                                            "interrupted")
    assert not csv_file.exists() and (out / "training.partial.csv").is_file() and "training.partial.csv" in err
    assert A.check_outputs([csv_file, out / "agent.safetensors"], False) is None
    import time

    seen: list[float] = []
    t0 = time.monotonic()

    def workers_running(pid) -> bool:  # both worker processes started, and running cells for half a second
        try:
            kids = open(f"/proc/{pid}/task/{pid}/children").read().split()
        except FileNotFoundError:  # a kernel without the children list: the time its workers take to start
            return time.monotonic() - t0 > 6.0
        except OSError:
            return False
        if len(kids) >= 2 and not seen:
            seen.append(time.monotonic())
        return bool(seen) and time.monotonic() - seen[0] > 0.5

    val = tmp_path / "val"
    rc, _, err = _interrupt(["validate", "--quick", "--out", str(val), "--no-progress", "--workers", "2"],
                            workers_running, tmp_path)
    assert rc == 130 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_a_recording_at_another_rate_and_an_agent_trained_at_another_rate_are_said(tmp_path, capsys):
    """A 250 Hz recording at the built-in 1 kHz is resampled, and says so; at a 250 Hz rig it runs at its own rate,
    and an agent trained at 1 kHz is warned about; both are in summary.json."""
    from rl.ddpg import DDPG

    t = np.arange(0, 8, 0.004)
    e = np.stack([0.05 * np.sin(t), 0.03 * np.cos(t), 0 * t], 1)
    rec = save_session(Session(t=t, expert=e, trainee=e + 0.002 * np.stack([np.sin(3 * t), 0 * t, 0 * t], 1)),
                       tmp_path / "r250.csv", units="mm")
    agent = DDPG(3, 1).save(tmp_path / "a.safetensors")  # no rig recorded: the built-in 1 kHz
    rig = tmp_path / "rig.toml"
    rig.write_text("[rig]\nrate_hz = 250\n")
    base = ["regulate", str(agent), "--trainee", str(rec), "--rmse-limit", "0.3", "--runs", "1", "--steps", "3"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert "r250.csv was recorded at 250 Hz and runs resampled to 1000 Hz" in err and "warning" not in err
    assert main([*base, "--rig", str(rig), "--out", str(tmp_path / "b")]) == 0
    err = capsys.readouterr().err
    assert "the agent was trained at 1000 Hz and decides here at 250 Hz" in err and "resampled" not in err
    s = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert s["rate_hz"] == 250 and s["recording_rates_hz"] == [pytest.approx(250)] and len(s["notes"]) == 1


def test_a_summary_writes_a_non_finite_number_anywhere_in_it_as_null():
    from shared_control.argtypes import summary_json

    doc = {"a": float("nan"), "b": [1.0, float("inf"), {"c": -float("inf"), "d": 2}], "e": (float("nan"), "x")}
    text = summary_json(doc, indent=2)
    back = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} written"))
    assert back == {"a": None, "b": [1.0, None, {"c": None, "d": 2}], "e": [None, "x"]}
    assert json.loads(json.dumps(doc))["b"][0] == 1.0 and "NaN" in json.dumps(doc)  # the stdlib's default writes NaN


def test_train_and_regulate_refuse_an_existing_output_before_importing_torch(tmp_path):
    # the refusal comes before the seconds of torch's import and the environment's set-up, not after them
    for cmd, name in (("train", "training.csv"), ("regulate", "regulation.csv")):
        out = tmp_path / cmd
        out.mkdir()
        (out / name).write_text("mine")
        argv = [cmd, "--out", str(out)] + (["x.safetensors"] if cmd == "regulate" else [])
        code = (f"import sys\nfrom dualtrain.cli import main\nrc = main({argv!r})\n"
                "print(rc, 'torch' in sys.modules)")
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
        assert res.stdout.split() == ["2", "False"], (cmd, res.stdout, res.stderr)
        assert f"{name} exists; use --force" in res.stderr and (out / name).read_text() == "mine"


def test_the_command_line_starts_without_importing_torch_or_scipy():
    """``--help``, ``--version`` and a refused argument answer in a fraction of a second: the parser, and every
    module of the packages under the agent (the estimation, the session, the safety layers, the live path, the
    application's), import neither torch nor scipy; each is imported where a function first needs it. The two
    application modules that run an agent import ``rl`` (torch) by design."""
    code = ("import importlib, pkgutil, sys\n"
            "from dualtrain.cli import main\n"
            "try:\n    main(['--version'])\nexcept SystemExit:\n    pass\n"
            "names = []\n"
            "for pkg in ('estimation', 'shared_control', 'safety', 'live', 'dualtrain'):\n"
            "    for m in pkgutil.walk_packages(importlib.import_module(pkg).__path__, pkg + '.'):\n"
            "        if m.name not in ('dualtrain.heldout', 'dualtrain.reproduce', 'dualtrain.__main__'):\n"
            "            importlib.import_module(m.name)\n"
            "            names.append(m.name)\n"
            "print(len(names), sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'scipy'}))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    count, heavy = res.stdout.strip().splitlines()[-1].split(" ", 1)
    assert int(count) >= 45 and heavy == "[]", res.stdout  # every module imported, and none pulled either in


def test_the_command_line_runs_numpys_blas_on_one_thread_unless_told_otherwise():
    """OpenBLAS's spinning threads starve the worker processes on a small machine: the application asks for one
    (dualtrain/__init__.py), and a user's own OPENBLAS_NUM_THREADS is kept."""
    import os

    code = ("import dualtrain, ctypes, glob, os, numpy\n"
            "libs = glob.glob(os.path.join(os.path.dirname(numpy.__file__), os.pardir, 'numpy.libs', "
            "'libscipy_openblas64_*.so'))\n"
            "n = ctypes.CDLL(libs[0]).scipy_openblas_get_num_threads64_() if libs else None\n"
            "print(os.environ['OPENBLAS_NUM_THREADS'], n)")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    mine = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                          env={**env, "OPENBLAS_NUM_THREADS": "2"})
    assert mine.returncode == 0 and mine.stdout.split()[0] == "2", mine.stderr  # the user's own choice
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert res.returncode == 0, res.stderr
    setting, threads = res.stdout.split()
    assert setting == "1"
    if threads == "None":
        pytest.skip("this numpy has no scipy-openblas library to ask (the setting is checked above)")
    assert threads == "1"


def test_train_records_the_learning_step_that_ran(tmp_path):
    """(The default, compiled, step is what every other training test runs.)"""
    from rl.ddpg import DDPG

    out = tmp_path / "torch"
    assert main(["train", "--scenario", "II-2", "--episodes", "2", "--steps", "150", "--out", str(out),
                 "--learning-step", "torch", "--no-progress"]) == 0
    agent = DDPG.load(out / "agent.safetensors")
    assert agent.config.fused_step is False and not agent._fusable
    assert agent.learn_steps == 2 * 150 - agent.config.learning_starts + 1  # it learnt, with the step named


def test_a_bad_learning_step_is_refused_naming_the_flag(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--learning-step", "numpy"])
    assert exc.value.code == 2 and "--learning-step" in capsys.readouterr().err
