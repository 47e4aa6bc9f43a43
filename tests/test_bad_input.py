"""Careless and hostile session files: each defect of the bad-input review, and a fuzz of both loaders.

Every refusal is a :class:`SessionError` (a ValueError) that names the problem; nothing else escapes,
memory stays bounded, and nothing recorded is invented or filled in.
"""

import struct
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from shared_control import Session, SessionError, load_session, resample, save_session
from shared_control.recording import MAX_RESAMPLED
from shared_control.safe_npz import MAX_RATIO

HEADER = "t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z"


def _csv(tmp_path, text, name="s.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _session(n=200):
    t = np.arange(n) * 1e-3
    e = np.stack([np.sin(t), np.cos(t), t], 1) * 0.05
    return Session(t=t, expert=e, trainee=e + 0.001)


def test_a_10000_s_gap_in_four_rows_is_refused_instead_of_resampled_into_10_million_samples(tmp_path):
    rows = "\n".join(f"{t},0,0,0,0.001,0,0" for t in (0.0, 0.001, 10_000.0, 10_000.001))
    p = _csv(tmp_path, f"{HEADER}\n{rows}\n")
    s = load_session(p)  # loading alone is fine: the gap is the recording's
    with pytest.raises(SessionError, match="gap of 10000 s after sample 1 .counting from 0; t = 0.001 s.*max_gap"):
        resample(s, 1000.0)
    with pytest.raises(SessionError, match="gap"):
        load_session(p, rate_hz=1000.0)
    with pytest.raises(SessionError, match=f"more than {MAX_RESAMPLED}"):
        resample(s, 10_000.0, max_gap=1e5)  # raising max_gap knowingly still meets the sample bound
    with pytest.raises(ValueError, match="rate_hz"):
        resample(s, float("nan"))


def test_short_gaps_are_bridged_and_missing_trainee_samples_stay_missing_through_resampling():
    s = _session(100)
    tr = s.trainee.copy()
    tr[40] = np.nan
    t = s.t.copy()
    t[60:] += 0.0005  # a half-sample gap: non-uniform, bridged
    r = resample(Session(t=t, expert=s.expert, trainee=tr), 1000.0)
    miss = np.flatnonzero(np.isnan(r.trainee).all(axis=1))
    assert miss.tolist() == [40] and np.isfinite(r.expert).all()  # the grid meets the samples: only 40 is missing
    r7 = resample(Session(t=t, expert=s.expert, trainee=tr), 700.0)  # between samples: interpolated from 40 or not
    miss7 = np.isnan(r7.trainee).all(axis=1)
    near = (r7.t > t[39]) & (r7.t < t[41])
    assert np.array_equal(miss7, near) and near.sum() >= 1
    assert np.isfinite(np.delete(r.trainee, miss, axis=0)).all()


def test_a_session_with_missing_trainee_samples_is_saved_with_them_missing_not_filled_with_the_experts(tmp_path):
    from shared_control import ArrayDevice, SessionConfig, TrainingSession

    s = _session(3000)
    tr = s.trainee.copy()
    tr[100] = np.nan
    tr[200, 1] = np.inf  # one bad coordinate: the whole sample is unusable
    sess = TrainingSession(SessionConfig(rmse_limit=0.002), ArrayDevice(s.expert), ArrayDevice(tr),
                           policy=lambda obs: 1.0)
    sess.run(3)
    back = load_session(sess.save(tmp_path / "served.csv"))
    assert back.missing.sum() == 2 and back.missing[100] and back.missing[200]
    ok = ~back.missing
    assert np.allclose(back.trainee[ok], s.trainee[ok]) and not np.any(back.trainee[ok] == back.expert[ok])


@pytest.mark.parametrize("dtype, word", [(np.complex128, "complex"), (np.bool_, "bool"),
                                         ("datetime64[ms]", "datetime")])
def test_npz_arrays_that_are_not_real_numbers_are_refused_naming_the_dtype(tmp_path, dtype, word):
    s = _session()
    arrays = {"t": s.t, "expert": s.expert, "trainee": s.trainee}
    key = "t" if word == "datetime" else "trainee"
    arrays[key] = (np.arange(s.t.size).astype(dtype) if word == "datetime" else arrays[key].astype(dtype))
    np.savez(tmp_path / "x.npz", **arrays)
    with pytest.raises(SessionError, match=f"dtype.*{word}|{word}.*dtype"):
        load_session(tmp_path / "x.npz")


def _bomb(path, nbytes):
    """An NPZ whose one member is a float64 .npy of ``nbytes`` zeros, written in chunks (no big allocation)."""
    from numpy.lib import format as npy

    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf, zf.open("t.npy", "w", force_zip64=True) as fh:
        npy.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (nbytes // 8,)})
        chunk = bytes(1 << 22)
        for _ in range(nbytes // len(chunk)):
            fh.write(chunk)


def test_an_npz_zip_bomb_is_refused_from_its_directory_before_it_is_decompressed(tmp_path):
    _bomb(tmp_path / "bomb.npz", 400 << 20)  # 400 MB of zeros in well under 1 MB
    size = (tmp_path / "bomb.npz").stat().st_size
    assert (400 << 20) > MAX_RATIO * size
    code = ("import resource\nresource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))\n"
            "from shared_control import load_session, SessionError\n"
            f"try:\n    load_session({str(tmp_path / 'bomb.npz')!r})\n"
            "except SessionError as e:\n    print('refused:', e)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "refused:" in r.stdout and "times its size" in r.stdout, r.stderr[-2000:]


def test_an_npy_header_that_declares_more_data_than_its_member_holds_is_refused_before_allocating(tmp_path):
    from numpy.lib import format as npy

    with zipfile.ZipFile(tmp_path / "lie.npz", "w") as zf, zf.open("t.npy", "w") as fh:
        npy.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (10**12,)})
        fh.write(bytes(64))
    with pytest.raises(SessionError, match="declares 8000000000000 bytes"):
        load_session(tmp_path / "lie.npz")


def test_two_different_units_lines_are_refused_instead_of_the_last_one_winning(tmp_path):
    p = _csv(tmp_path, f"# units: mm\n# units: m\n{HEADER}\n0,1,2,3,1,2,3\n0.001,1,2,3,1,2,3\n")
    with pytest.raises(SessionError, match="declares units twice"):
        load_session(p)
    same = _csv(tmp_path, f"# units: mm\n# units: mm\n{HEADER}\n0,1,2,3,1,2,3\n0.001,1,2,3,1,2,3\n", "same.csv")
    assert load_session(same).expert[0, 0] == pytest.approx(1e-3)


def test_a_utf8_byte_order_mark_is_not_part_of_the_first_column_name(tmp_path):
    p = tmp_path / "bom.csv"
    p.write_bytes(b"\xef\xbb\xbf" + f"{HEADER}\n0,1,2,3,1,2,3\n0.001,1,2,3,1,2,3\n".encode())
    assert load_session(p).t.size == 2


def test_a_repeated_t_column_is_refused_naming_it(tmp_path):
    p = _csv(tmp_path, f"{HEADER},t\n0,1,2,3,1,2,3,5\n0.001,1,2,3,1,2,3,6\n")
    with pytest.raises(SessionError, match="column.s. t appear more than once"):
        load_session(p)


def test_a_directory_an_unreadable_file_or_binary_junk_is_a_clear_error(tmp_path):
    (tmp_path / "d.csv").mkdir()
    with pytest.raises(SessionError, match="not a file"):
        load_session(tmp_path / "d.csv")
    junk = tmp_path / "j.csv"
    junk.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(SessionError, match="UTF-8"):
        load_session(junk)


def test_a_partly_non_finite_trainee_row_is_refused_and_a_nan_row_is_a_missing_sample(tmp_path):
    p = _csv(tmp_path, f"{HEADER}\n0,1,2,3,1,2,3\n0.001,1,2,3,nan,2,3\n0.002,1,2,3,1,2,3\n")
    with pytest.raises(SessionError, match="non-finite values .first at line 3 of the file. .a missing sample"):
        load_session(p)
    q = _csv(tmp_path, f"{HEADER}\n0,1,2,3,1,2,3\n0.001,1,2,3,nan,nan,nan\n0.002,1,2,3,1,2,3\n", "q.csv")
    assert load_session(q).missing.tolist() == [False, True, False]
    r = _csv(tmp_path, f"{HEADER}\n0,1,2,3,1,2,3\n0.001,nan,nan,nan,1,2,3\n", "r.csv")
    with pytest.raises(SessionError, match="expert has non-finite"):
        load_session(r)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=400))
def test_fuzz_the_csv_loader_returns_a_session_or_refuses(tmp_path, blob):
    p = tmp_path / "f.csv"
    p.write_bytes(blob)
    try:
        s = load_session(p)
    except SessionError:
        return
    assert isinstance(s, Session) and np.isfinite(s.expert).all()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data())
def test_fuzz_mutations_of_valid_files_load_or_are_refused_never_another_exception(tmp_path, data):
    suffix = data.draw(st.sampled_from([".csv", ".npz"]))
    good = save_session(_session(20), tmp_path / f"g{suffix}", units="mm", overwrite=True)
    raw = bytearray(good.read_bytes())
    for _ in range(data.draw(st.integers(1, 6))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(1, len(raw)))
    p = tmp_path / f"m{suffix}"
    p.write_bytes(bytes(raw[:cut]))
    try:
        s = load_session(p)
    except SessionError:
        return
    assert isinstance(s, Session) and np.isfinite(s.expert).all() and np.isfinite(s.t).all()
    assert np.all(np.diff(s.t) > 0)


def test_fuzz_npz_headers_with_arbitrary_shapes_never_allocate_what_they_declare(tmp_path):
    from numpy.lib import format as npy

    rng = np.random.default_rng(0)
    refused = 0
    for _ in range(50):
        shape = tuple(int(x) for x in rng.integers(0, 10**6, size=rng.integers(0, 4)))
        with zipfile.ZipFile(tmp_path / "h.npz", "w") as zf:
            with zf.open("t.npy", "w") as fh:
                npy.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": shape})
                fh.write(struct.pack("<d", 1.0) * 4)
        try:
            load_session(tmp_path / "h.npz")
        except SessionError:
            refused += 1
    assert refused == 50  # no t/expert/trainee set, or a size that does not fit: each one refused, none allocated


_ANY = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10))


@settings(max_examples=150, deadline=None)
@given(_ANY, _ANY, _ANY, _ANY, _ANY, _ANY)
@example(1.0, 0.0, 0.0, 0.0, float("inf"), 0.0)  # found in CI: the filter took an infinite rate limit
def test_public_configs_refuse_a_bad_number_or_hold_only_finite_ranged_values(eps, dt, window, zeta, rate, w0):
    import math

    from safety import RmseBudgetGuard, SafetyFilter
    from shared_control import SessionConfig

    def finite(*v) -> bool:
        return all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)

    # what the documented ranges demand, written here apart from the classes' own checks: for the guard the
    # whole rule (ε finite and > 0), for the others conditions every accepted value must meet
    guard_ok = finite(eps) and eps > 0
    filter_may = finite(eps) and eps > 0 and 0 <= zeta <= 1 and finite(rate) and rate > 0
    session_may = (finite(eps, dt, window, zeta, rate, w0) and eps > 0 and 0 < dt <= window and 0 <= zeta <= 1
                   and rate > 0)
    outcomes = []
    for name, make, allowed, check in (
        ("session", lambda: SessionConfig(rmse_limit=eps, dt=dt, window=window, max_authority=zeta, rate_limit=rate,
                                          initial_omega=w0), session_may,
         lambda c: (c.rmse_limit, c.dt, c.window, c.max_authority, c.rate_limit) == (eps, dt, window, zeta, rate)),
        ("filter", lambda: SafetyFilter(eps, zeta, rate), filter_may,
         lambda f: (f.config.rmse_limit, f.config.max_authority, f.config.rate_limit) == (eps, zeta, rate)),
        ("guard", lambda: RmseBudgetGuard(eps), guard_ok, lambda g: g.rmse_limit == eps),
    ):
        try:
            obj = make()
        except ValueError as exc:
            assert str(exc)  # a message, naming the field
            outcomes.append((name, False))
            continue
        assert allowed, f"{name} accepted a value outside its documented range: {(eps, dt, window, zeta, rate, w0)}"
        assert check(obj)  # and holds exactly the values given
        outcomes.append((name, True))
    assert len(outcomes) == 3 and dict(outcomes)["guard"] == guard_ok  # the guard: built exactly when ε is valid


@settings(max_examples=60, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True))
def test_a_session_never_starts_from_a_non_finite_or_out_of_range_authority(w0):
    from shared_control import ArrayDevice, SessionConfig, TrainingSession

    s = TrainingSession(SessionConfig(rmse_limit=0.002), ArrayDevice(np.zeros((50, 3))),
                        ArrayDevice(np.zeros((50, 3)) + 0.001), policy=lambda obs: 1.0)
    try:
        s.reset(initial_omega=w0)
    except ValueError as exc:
        assert not np.isfinite(w0) and "finite" in str(exc)
        return
    s.run(1)
    assert 0.0 <= s.authority.omega <= 1.0 and np.isfinite(s.log()["fused"]).all()
