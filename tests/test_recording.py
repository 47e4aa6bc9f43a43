import numpy as np
import pytest

from shared_control import Session, SessionError, load_session, resample, save_session


def _session(n=500, desired=True):
    t = np.arange(n) * 1e-3
    e = np.stack([np.sin(t), np.cos(t), t], 1) * 0.05
    tr = e + 0.001
    return Session(t=t, expert=e, trainee=tr, desired=e * 0.9 if desired else None)


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
@pytest.mark.parametrize("units", ["m", "cm", "mm"])
def test_round_trip(tmp_path, suffix, units):
    s = _session()
    p = save_session(s, tmp_path / f"rec{suffix}", units=units)
    back = load_session(p)
    assert np.allclose(back.t, s.t)
    assert np.allclose(back.expert, s.expert, rtol=1e-9, atol=1e-12)
    assert np.allclose(back.trainee, s.trainee, rtol=1e-9, atol=1e-12)
    assert np.allclose(back.desired, s.desired, rtol=1e-9, atol=1e-12)


def test_without_desired(tmp_path):
    p = save_session(_session(desired=False), tmp_path / "a.csv")
    assert load_session(p).desired is None


def test_never_overwrites_without_asking(tmp_path):
    p = save_session(_session(), tmp_path / "a.npz")
    before = p.read_bytes()
    with pytest.raises(FileExistsError, match="overwrite=True"):
        save_session(_session(200), p)
    assert p.read_bytes() == before
    save_session(_session(200), p, overwrite=True)
    assert load_session(p).t.size == 200


def _csv(tmp_path, rows, header="t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z", pre=""):
    p = tmp_path / "x.csv"
    p.write_text(pre + header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return p


def test_csv_units_declared_or_given(tmp_path):
    rows = [[0.0, 1, 2, 3, 4, 5, 6], [0.001, 1, 2, 3, 4, 5, 6]]
    p = _csv(tmp_path, rows, pre="# units: mm\n")
    assert load_session(p).expert[0, 0] == pytest.approx(1e-3)
    p = _csv(tmp_path, rows)
    assert load_session(p, units="cm").expert[0, 0] == pytest.approx(1e-2)
    p = _csv(tmp_path, rows, pre="# units: mm\n")
    with pytest.raises(SessionError, match="declares units 'mm' but 'cm'"):
        load_session(p, units="cm")


@pytest.mark.parametrize(
    "rows, match",
    [
        ([[0.0, 1, 2, 3, 4, 5, 6], [0.0, 1, 2, 3, 4, 5, 6]], "duplicate time stamp at line 3 of the file"),
        ([[0.0, 1, 2, 3, 4, 5, 6], [0.002, 1, 2, 3, 4, 5, 6], [0.001, 1, 2, 3, 4, 5, 6]],
         "not increasing at line 4 of the file"),
        ([[0.0, 1, 2, 3, 4, 5, 6], [0.001, 1, "nan", 3, 4, 5, 6]],
         "expert has non-finite values .first at line 3 of the file"),
        ([[0.0, 1, 2, 3, 4, 5, 6]], "at least 2 samples"),
    ],
)
def test_csv_refusals(tmp_path, rows, match):
    with pytest.raises(SessionError, match=match):
        load_session(_csv(tmp_path, rows))


def test_a_refusal_names_the_line_of_the_file_counting_comments_and_blank_lines(tmp_path):
    rows = [[0.0, 1, 2, 3, 4, 5, 6], [0.001, 1, 2, 3, 4, 5, 6], [0.002, 1, 2, 3, 4, 5, 6], [0.002, 1, 2, 3, 4, 5, 6]]
    p = _csv(tmp_path, rows, pre="# units: mm\n# recorded on rig B\n\n")
    lines = p.read_text().splitlines()
    assert lines[7].startswith("0.002") and lines[7] == lines[6]  # line 8 of the file repeats line 7's time
    with pytest.raises(SessionError, match="duplicate time stamp at line 8 of the file"):
        load_session(p)


def test_csv_missing_column_and_unknown_unit(tmp_path):
    header = "t,expert_x,expert_y,expert_z,trainee_x,trainee_y"
    p = _csv(tmp_path, [[0.0, 1, 2, 3, 4, 5], [0.001, 1, 2, 3, 4, 5]], header=header)
    with pytest.raises(SessionError, match="missing column.*trainee_z"):
        load_session(p)
    p = _csv(tmp_path, [[0.0, 1, 2, 3, 4, 5, 6], [0.001, 1, 2, 3, 4, 5, 6]], pre="# units: furlong\n")
    with pytest.raises(SessionError, match="unknown unit 'furlong'; allowed: m, cm, mm"):
        load_session(p)


def test_npz_wrong_shape_and_missing_array(tmp_path):
    p = tmp_path / "bad.npz"
    np.savez(p, t=np.arange(5.0), expert=np.zeros((5, 2)), trainee=np.zeros((5, 3)))
    with pytest.raises(SessionError, match=r"expert must have shape \(5, 3\), got \(5, 2\)"):
        load_session(p)
    np.savez(p, t=np.arange(5.0), expert=np.zeros((5, 3)))
    with pytest.raises(SessionError, match="missing array 'trainee'"):
        load_session(p)


def test_corrupt_npz_and_unknown_suffix(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"not a zip file")
    with pytest.raises(SessionError, match="not a readable NPZ"):
        load_session(p)
    q = tmp_path / "x.txt"
    q.write_text("t\n")
    with pytest.raises(SessionError, match="unknown file type"):
        load_session(q)
    with pytest.raises(FileNotFoundError):
        load_session(tmp_path / "none.csv")


def test_resample():
    t = np.array([0.0, 0.001, 0.0025, 0.004])
    e = np.column_stack([t, 2 * t, 3 * t])
    s = Session(t=t, expert=e, trainee=e, desired=None)
    assert not s.is_uniform
    r = resample(s, 1000.0)
    assert r.is_uniform and r.t.size == 5
    assert np.allclose(r.expert[:, 1], 2 * r.t)
    with pytest.raises(ValueError, match="rate_hz"):
        resample(s, 0.0)


def test_resampling_a_small_file_at_100_khz_is_refused_by_its_memory_before_allocating(tmp_path):
    # finding: a 179 KB CSV at --rate 100000 peaked at 4.4 GB before it was refused
    import subprocess
    import sys

    rows = ["t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z"]
    rows += [f"{0.09 * k:.2f},0.01,0.02,0.03,0.011,0.021,0.031" for k in range(2500)]  # 225 s, gaps 0.09 s
    path = tmp_path / "long.csv"
    path.write_text("\n".join(rows) + "\n")
    code = ("from shared_control.recording import load_session, SessionError\n"
            f"try:\n    load_session({str(path)!r}, units='m', rate_hz=100000.0)\n"
            "except SessionError as e:\n    print('refused:', e)\n"
            "print('peak', [int(x.split()[1]) for x in open('/proc/self/status') if x.startswith('VmHWM')][0])\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "refused:" in res.stdout and "MiB of arrays" in res.stdout, res.stdout + res.stderr
    peak_mb = int(res.stdout.split("peak")[1]) / 1024  # this process's own high-water mark (not the parent's)
    assert peak_mb < 600, peak_mb  # the interpreter and numpy: what was allocated for the refusal is nothing


def test_a_csv_recording_beyond_its_cap_is_refused_before_it_is_read(tmp_path):
    # finding: a 95 MB CSV peaked at 869 MB; the cap bounds what one file can cost
    from shared_control import recording

    path = tmp_path / "big.csv"
    with open(path, "wb") as fh:
        fh.truncate(recording.MAX_CSV_BYTES + 1)  # sparse: nothing is written to disk
    with pytest.raises(recording.SessionError, match="NPZ"):
        recording.load_session(path)


def test_a_rigs_units_apply_to_recordings_that_declare_none_and_never_contradict_one_that_does(tmp_path):
    # finding: rig.toml's units refused a recording that declares another unit, although the docs say it applies
    # to those that declare none
    body = "t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z\n0,10,20,30,11,21,31\n0.001,10,20,30,12,22,32\n"
    declared, bare = tmp_path / "declared.csv", tmp_path / "bare.csv"
    declared.write_text("# units: mm\n" + body)
    bare.write_text(body)
    a = load_session(declared, default_units="cm")  # the file's own mm hold
    b = load_session(bare, default_units="cm")  # the default for a file that declares none
    assert a.expert[0, 0] == pytest.approx(0.010) and b.expert[0, 0] == pytest.approx(0.10)
    with pytest.raises(SessionError, match="declares units 'mm' but 'cm' was requested"):
        load_session(declared, units="cm")  # an explicit unit must agree
    with pytest.raises(SessionError, match="default_units"):
        load_session(bare, default_units="inch")


def test_a_header_of_40_000_columns_is_refused_in_linear_time(tmp_path):
    # finding: the duplicate-column check was quadratic (40k columns in a 350 KB file: 48 s)
    import time

    names = [f"c{k}" for k in range(40_000)] + ["c7"]
    path = tmp_path / "wide.csv"
    path.write_text(",".join(names) + "\n" + ",".join("0" for _ in names) + "\n")
    t0 = time.perf_counter()
    with pytest.raises(SessionError, match="c7 appear more than once"):
        load_session(path)
    assert time.perf_counter() - t0 < 2.0
