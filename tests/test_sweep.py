"""Sweeps: the grammar of seeds and grids, and a sweep interrupted and resumed gives the table of one
uninterrupted run (Ray Tune's sweep: test_ray_engine)."""

import json
import signal
import subprocess
import sys
import time

import pytest

from dualtrain.sweep import SweepConfig, Trial, parse_grid, parse_seeds, trials_of

TINY = ["--cases", "I-1", "--episodes", "2", "--steps", "3", "--runs", "1", "--regulate-steps", "3", "--no-select",
        "--no-progress"]


def _records(folder):
    recs = json.loads((folder / "sweep.json").read_text())["trials"]
    return [{k: v for k, v in r.items() if k != "seconds"} for r in recs]  # all but the wall time


def test_seeds_and_grids_are_parsed_or_refused_naming_the_flag():
    assert parse_seeds("0-3,7,2") == [0, 1, 2, 3, 7] and parse_seeds("5") == [5]
    assert parse_grid(["penalty=1,2,3", "episodes=200,300"]) == {"penalty": [1.0, 2.0, 3.0], "episodes": [200, 300]}
    for bad, words in (("3-1", "must run upwards"), ("a", "not a seed"), ("-2", "not a seed")):
        with pytest.raises(ValueError, match=words):
            parse_seeds(bad)
    for bad, words in ((["lr=1"], "NAME one of"), (["penalty=x"], "must be a number"), (["episodes=1.5"],
                       "an integer"), (["penalty=0"], "> 0"), (["penalty=1", "penalty=2"], "twice")):
        with pytest.raises(ValueError, match=words):
            parse_grid(bad)
    cfg = SweepConfig(cases=("I-1",))
    grid = trials_of([0, 1], {"penalty": [1.0, 2.0], "episodes": [5]}, cfg)
    assert [t.key for t in grid] == ["seed=0,episodes=5,penalty=1", "seed=1,episodes=5,penalty=1",
                                     "seed=0,episodes=5,penalty=2", "seed=1,episodes=5,penalty=2"]
    picks = trials_of([0], {"penalty": [1.0, 2.0, 3.0]}, cfg, samples=5, sample_seed=3)
    assert len(picks) == 5 and picks == trials_of([0], {"penalty": [1.0, 2.0, 3.0]}, cfg, samples=5, sample_seed=3)
    assert Trial(0, (("penalty", 2.0),), cfg).key == "seed=0,penalty=2"


def test_a_sweep_interrupted_and_resumed_gives_the_same_table_as_one_run(tmp_path):
    from dualtrain.cli import main

    argv = ["sweep", "--seeds", "0-1", "--grid", "penalty=3", *TINY, "--workers", "1"]
    cut = tmp_path / "cut"
    proc = subprocess.Popen([sys.executable, "-m", "dualtrain", *argv, "--out", str(cut)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list((cut / "trials").glob("*.json"))) < 1 and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)  # no chance to tidy up
    proc.wait()
    kept = sorted(p.name for p in (cut / "trials").glob("*.json"))
    assert 1 <= len(kept) <= 2 and not (cut / "sweep.md").exists()
    assert main([*argv, "--out", str(cut)]) == 2  # an earlier sweep's trials are never replaced silently
    before = {p: (cut / "trials" / p).stat().st_mtime_ns for p in kept}
    assert main([*argv, "--out", str(cut), "--resume"]) == 0
    assert {p: (cut / "trials" / p).stat().st_mtime_ns for p in kept} == before  # the finished ones not rerun
    whole = tmp_path / "whole"
    assert main([*argv, "--out", str(whole)]) == 0
    assert _records(cut) == _records(whole) and len(_records(whole)) == 2
    table = (whole / "sweep.md").read_text()
    assert "| penalty=3 | " in table and "seed 1" in table and (whole / "sweep.png").stat().st_size > 0
    # each record's signed error, and its distance from what the trial's own reward (penalty 3) pays most for
    from rl import optimal_engagement, reward_optimal_engagement
    from rl.reproduce import GENERALIST_LENGTH_UNIT, GENERALIST_VIOLATION_EXCESS
    from rl.reward import RewardConfig

    own = reward_optimal_engagement("I-1", RewardConfig(violation_penalty=3.0, length_unit=GENERALIST_LENGTH_UNIT,
                                                        violation_excess=GENERALIST_VIOLATION_EXCESS))
    for r in _records(whole):  # one run per case: its decision is ω* plus its signed error
        assert r["errors"]["I-1"] == pytest.approx(abs(r["biases"]["I-1"]), abs=1e-12)
        decision = optimal_engagement("I-1") + r["biases"]["I-1"]
        assert r["reward_errors"]["I-1"] == pytest.approx(abs(decision - own), abs=1e-9)
    assert "| penalty=3 | mean signed ω − ω* | " in table and "worst abs(ω − the reward's optimum)" in table
    assert main([*argv, "--out", str(tmp_path / "empty"), "--resume"]) == 2  # nothing to resume


def test_a_corpus_sweep_trains_on_the_folder_and_scores_each_held_out_recording_against_its_own_optimum(tmp_path):
    import numpy as np

    from dualtrain.cli import main
    from shared_control import Session, save_session

    lab = tmp_path / "lab"
    lab.mkdir()
    t = np.arange(4000) * 1e-3
    for k in range(4):  # four trainees, each off the expert by their own amount
        e = np.stack([0.05 * np.sin(t), 0.03 * np.cos(t), 0 * t], 1)
        tr = e + 0.001 * (k + 1) * np.stack([np.sin(3.1 * t), np.cos(1.7 * t), 0 * t], 1)
        save_session(Session(t=t, expert=e, trainee=tr), lab / f"s{k}.npz", units="m")
    out = tmp_path / "sweep"
    argv = ["sweep", "--trainee", str(lab), "--holdout", "0.5", "--seeds", "0", "--episodes", "1", "--steps", "3",
            "--runs", "1", "--regulate-steps", "3", "--out", str(out), "--no-progress"]
    assert main(argv[:3] + argv[5:]) == 2  # a folder needs ε
    assert main([*argv, "--rmse-limit", "0.2"]) == 0
    (rec,) = json.loads((out / "sweep.json").read_text())["trials"]
    assert sorted(rec["errors"]) == ["s2.npz", "s3.npz"]  # the held-out half, by name
    assert all(0.0 <= e <= 1.0 for e in rec["errors"].values()) and rec["violations"] == 0
    assert {k: abs(v) for k, v in rec["biases"].items()} == pytest.approx(rec["errors"])  # one run each
    table = (out / "sweep.md").read_text()  # a recording has no reward optimum: only the signed row
    assert "| defaults | mean signed ω − ω* | " in table and "the reward's optimum) |" not in table


@pytest.mark.slow
def test_reproduce_writes_the_across_seeds_table_with_a_sweep(tmp_path, capsys):
    from dualtrain.cli import main

    assert main(["reproduce", "--cases", "I-1", "--episodes", "2", "--seeds", "2", "--out", str(tmp_path),
                 "--no-progress"]) == 0
    recs = json.loads((tmp_path / "across_seeds" / "sweep.json").read_text())["trials"]
    assert [r["seed"] for r in recs] == [0, 1] and all(set(r["errors"]) == {"I-1"} for r in recs)
    main_job = json.loads((tmp_path / "results.json").read_text())["cases"][0]
    assert recs[0]["worst_error"] == pytest.approx(main_job["agent_omega_error"])  # seed 0 is the main job's
    assert "| defaults | " in capsys.readouterr().out


def test_an_ensembles_trial_names_each_members_kept_episode(tmp_path):
    """A trial of ``--members K`` keeps one snapshot per member: its tables name each (episodes 2 and 1), and a
    one-agent trial's its one."""
    import csv

    from dualtrain.sweep import _record, write_tables

    recs = [_record(Trial(s), 2, {"I-1": 0.01 * (s + 1)}, 0, kept, 0.1, time.perf_counter(), biases={"I-1": 0.01},
                    reward_errors={"I-1": 0.0}) for s, kept in ((0, [2, 1]), (1, 2))]
    paths = write_tables(recs, tmp_path)
    rows = list(csv.DictReader(open(paths["csv"])))
    assert [r["selected_episode"] for r in rows] == ["2/1", "2"]
    table = paths["md"].read_text()
    assert "| 0 | 2/1 | " in table and "| 0 | 2 | " in table


def test_the_sweep_figure_wraps_a_long_recipe_title_inside_the_figure(tmp_path, monkeypatch):
    """A recipe's title (reproduce --seeds writes one of about 200 characters) is wrapped to the figure's width:
    every line of it drawn inside the figure, measured from the rendered text as the figure is saved."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from dualtrain.sweep import write_tables

    seen = []
    save = Figure.savefig

    def measuring(self, *a, **k):
        renderer = self.canvas.get_renderer()
        box = self.axes[0].title.get_window_extent(renderer)
        seen.append((box.x0, box.x1, self.bbox.width, self.axes[0].title.get_text().count("\n")))
        return save(self, *a, **k)

    monkeypatch.setattr(Figure, "savefig", measuring)
    records = [{"seed": s, "params": {}, "worst_error": 0.01 * (s + 1), "worst_case": "II-2", "mean_error": 0.005,
                "violations": 0, "selected_episode": 100, "errors": {"II-2": 0.01}, "seconds": 1.0}
               for s in range(3)]
    title = ("Across seeds (the generalist, 300 episodes; trained without the layers, the paper observation, the "
             "violation penalty 4 per unit of session excess, its snapshot chosen by nearness to ω*)")
    write_tables(records, tmp_path, title)
    ((x0, x1, width, breaks),) = seen
    assert breaks >= 2  # wrapped: the recipe over two lines or more, then the legend's line
    assert 0 <= x0 and x1 <= width
