"""Recordings as users have them: undeclared units (refused when ambiguous), planar (2-D) files, their own
column names, a `time` header; through the loader and the command line."""

import numpy as np
import pytest

from dualtrain.cli import main
from shared_control import SessionError, load_session


def _write(tmp_path, header, rows, name="r.csv", units=None):
    p = tmp_path / name
    text = (f"# units: {units}\n" if units else "") + header + "\n" + "\n".join(",".join(f"{v:.6g}" for v in r)
                                                                              for r in rows) + "\n"
    p.write_text(text)
    return p


def _strokes(n=3000, scale=1.0):
    t = np.arange(n) / 500.0  # 500 Hz
    e = np.stack([np.sin(t), np.cos(t)], 1) * 0.05 * scale  # ±5 cm, planar
    tr = e + 0.002 * scale * np.stack([np.sin(3.1 * t), np.cos(1.7 * t)], 1)
    return t, e, tr


def test_a_mm_recording_without_a_units_line_is_refused_naming_the_plausible_units(tmp_path):
    t, e, tr = _strokes(scale=1000.0)  # numbers in mm
    rows = np.column_stack([t, e, np.zeros(len(t)), tr, np.zeros(len(t))])
    p = _write(tmp_path, "t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z", rows)
    with pytest.raises(SessionError, match="no units declared.*could be cm or mm"):
        load_session(p)  # once read as metres: a path of hundreds of metres
    s = load_session(p, units="mm")
    assert np.ptp(s.expert[:, 0]) == pytest.approx(0.1, rel=1e-3)
    rows_m = rows.copy()  # the same recording in metres
    rows_m[:, 1:] /= 1000.0
    ok = _write(tmp_path, "t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z", rows_m, "metres.csv")
    assert np.ptp(load_session(ok).expert[:, 0]) == pytest.approx(0.1, rel=1e-3)  # only metres is plausible


def test_a_planar_recording_with_its_own_column_names_and_a_time_header_loads_with_z_zero(tmp_path):
    t, e, tr = _strokes()
    p = _write(tmp_path, "time,ex,ey,tx,ty", np.column_stack([t, e, tr]), units="m")
    cols = {"expert_x": "ex", "expert_y": "ey", "trainee_x": "tx", "trainee_y": "ty"}
    s = load_session(p, columns=cols)
    assert s.expert.shape == (3000, 3) and np.all(s.expert[:, 2] == 0) and s.dt == pytest.approx(1 / 500)
    with pytest.raises(SessionError, match="missing column.*map yours"):
        load_session(p)
    with pytest.raises(SessionError, match="'bogus' is not one of"):
        load_session(p, columns={"bogus": "ex"})
    np.savez(tmp_path / "planar.npz", t=t, expert=e, trainee=tr, units=np.array("m"))
    assert np.all(load_session(tmp_path / "planar.npz").trainee[:, 2] == 0)


def test_the_users_own_500_hz_mm_recording_through_assess_and_train_on_the_command_line(tmp_path, capsys):
    t, e, tr = _strokes(n=6000, scale=1000.0)
    p = _write(tmp_path, "time,ex,ey,tx,ty", np.column_stack([t, e, tr]))
    cols = "expert_x=ex,expert_y=ey,trainee_x=tx,trainee_y=ty"
    assert main(["assess", str(p), "--columns", cols]) == 2
    assert "could be cm or mm" in capsys.readouterr().err
    assert main(["assess", str(p), "--columns", cols, "--units", "mm", "--json-file", str(tmp_path / "a.json")]) == 0
    assert "500 Hz" in capsys.readouterr().out
    out = tmp_path / "agent"
    assert main(["train", "--trainee", str(p), "--columns", cols, "--units", "mm", "--rmse-limit", "0.3",
                 "--episodes", "1", "--steps", "3", "--out", str(out), "--no-progress"]) == 0
    assert (out / "agent.safetensors").exists()


def test_a_folder_of_recordings_is_one_dataset_with_some_held_out(tmp_path):
    from rl.env import EngagementEnv
    from shared_control import build_session, get_scenario

    folder = tmp_path / "lab"
    folder.mkdir()
    for k in range(4):  # four sessions of different trainees
        s = build_session(get_scenario(["I-1", "I-2", "II-1", "II-2"][k]), policy=lambda o: 0.5)
        s.run(windows=3)
        s.save(folder / f"s{k}.npz")
    (folder / "notes.txt").write_text("not a recording")
    train = EngagementEnv(trainee=str(folder), rmse_limit=0.002, episode_windows=3, holdout=0.25)
    hold = EngagementEnv(trainee=str(folder), rmse_limit=0.002, episode_windows=3, holdout=0.25, split="holdout")
    assert [p.rsplit("/", 1)[1] for p in train.recording_files] == ["s0.npz", "s1.npz", "s2.npz"]
    assert [p.rsplit("/", 1)[1] for p in hold.recording_files] == ["s3.npz"]
    seen = set()
    for seed in range(12):
        train.reset(seed=seed)
        seen.add(float(train.session.trainee.x[0, 0]))
    assert len(seen) == 3  # episodes draw from every training recording, never the held-out one
    hold.reset(seed=0)
    assert float(hold.session.trainee.x[0, 0]) not in seen
    with pytest.raises(ValueError, match="none for split"):
        EngagementEnv(trainee=str(folder), rmse_limit=0.002, holdout=0.1, split="holdout")  # 0 of 4 held out
    out = tmp_path / "agent"
    assert main(["train", "--trainee", str(folder), "--holdout", "0.25", "--rmse-limit", "0.2", "--episodes", "2",
                 "--steps", "3", "--out", str(out), "--no-progress"]) == 0
    assert main(["regulate", str(out / "agent.safetensors"), "--trainee", str(folder), "--holdout", "0.25",
                 "--split", "holdout", "--rmse-limit", "0.2", "--runs", "1", "--steps", "3",
                 "--out", str(tmp_path / "reg")]) == 0
