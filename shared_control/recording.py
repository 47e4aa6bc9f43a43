"""Recorded sessions: load, save and resample expert/trainee (and desired) trajectories.

A session file holds time and the xyz positions of both consoles, plus an
optional desired trajectory:

* **CSV** — optional comment lines first, e.g. ``# units: mm``; then a header
  ``t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z`` and, if
  present, ``desired_x,desired_y,desired_z``.  Time is in seconds.
* **NPZ** — arrays ``t`` (N,), ``expert`` (N, 3), ``trainee`` (N, 3),
  optionally ``desired`` (N, 3), and ``units`` (a string).

Positions are converted to metres on load.  A trainee (or desired) row that is
NaN in all three coordinates is a **missing sample** (:attr:`Session.missing`;
the session loop bridges it); any other non-finite value is refused.  A file is
refused with an error that names the problem (non-monotonic or duplicate time,
non-finite values, wrong shape or dtype, missing or repeated column, unknown or
contradictory unit, an NPZ that would decompress beyond its limits); nothing is
half-loaded.  Resampling bridges gaps of at most ``max_gap`` (0.1 s) and refuses
longer ones, and never creates more than :data:`MAX_RESAMPLED` samples.
"""

from __future__ import annotations

import io
import os
import re
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

__all__ = ["Session", "SessionError", "UNITS", "parse_column_map", "MAX_GAP_S", "MAX_LINE_BYTES", "MAX_RATE_HZ",
           "MAX_RESAMPLED", "MAX_RESAMPLED_BYTES", "MAX_CSV_BYTES", "load_session", "save_session", "resample",
           "recording_files"]

UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
_COLUMNS = ("t", *(f"{p}_{a}" for p in ("expert", "trainee", "desired") for a in "xyz"))
MAX_LINE_BYTES = 1 << 20
"""Longest line of a CSV recording (bytes); a longer one is refused."""
_LINE_BREAK = re.compile("\r\n|\r|\n")  # a CSV's line breaks (the station's reader splits the same)
_BLANK = " \t\n\r\v\f"  # the blanks stripped around a line and a field (the station's too)
_CONTROL = re.compile("[\x00-\x08\x0e-\x1f\x7f]")  # control characters no number holds
MAX_GAP_S = 0.1
"""Longest gap in time that :func:`resample` bridges by interpolation by default (s)."""
MAX_RATE_HZ = 100_000.0
"""Highest resampling rate (Hz)."""
MAX_RESAMPLED = 50_000_000
"""Most samples :func:`resample` creates (about 14 hours at 1 kHz; the station's replay streams them)."""
MAX_RESAMPLED_BYTES = 1 << 30
"""Most bytes of arrays :func:`resample` allocates (1 GiB: 3.7 hours of a 1 kHz recording with a desired path),
checked before it allocates any; its peak is about twice that."""
MAX_CSV_BYTES = 256 << 20
"""Largest CSV recording read (256 MiB, about 40 minutes at 1 kHz; reading peaks at about 8× the file); a longer
recording is read from NPZ (:func:`save_session`), which costs what its arrays do."""
_AXES = ("x", "y", "z")


class SessionError(ValueError):
    """A session file or array that cannot be used, with the reason."""


@dataclass(frozen=True)
class Session:
    """Time-aligned console trajectories, positions in metres.

    Attributes
    ----------
    t : ndarray (N,)
        Strictly increasing time (s).
    expert, trainee : ndarray (N, 3)
    desired : ndarray (N, 3) or None
    """

    t: np.ndarray
    expert: np.ndarray
    trainee: np.ndarray
    desired: np.ndarray | None = None

    def __post_init__(self) -> None:
        _validate(self.t, self.expert, self.trainee, self.desired, source="session")

    @property
    def missing(self) -> np.ndarray:
        """Mask (N,) of the trainee's missing samples (rows of NaN)."""
        return np.isnan(self.trainee).all(axis=1)

    @property
    def dt(self) -> float:
        """Median sample interval (s)."""
        return float(np.median(np.diff(self.t)))

    @property
    def duration(self) -> float:
        """t[-1] − t[0] (s)."""
        return float(self.t[-1] - self.t[0])

    @property
    def is_uniform(self) -> bool:
        """Whether every interval is within 1 % of the median."""
        d = np.diff(self.t)
        return bool(np.all(np.abs(d - self.dt) <= 0.01 * self.dt))


def _sample(i: int) -> str:
    return f"sample {i} (counting from 0)"


def _validate(t, expert, trainee, desired, source: str, where=_sample) -> None:
    """Refuse what a session cannot be; ``where(i)`` names sample ``i`` (a CSV: its line of the file)."""
    t = np.asarray(t)
    if t.dtype.kind not in "fiu":
        raise SessionError(f"{source}: time has dtype {t.dtype}; it must be real numbers in seconds")
    if t.ndim != 1 or t.size < 2:
        raise SessionError(f"{source}: time must be a 1-D array of at least 2 samples, got shape {t.shape}")
    if not np.isfinite(t).all():
        first = int(np.flatnonzero(~np.isfinite(t))[0])
        raise SessionError(f"{source}: time has non-finite values (first at {where(first)})")
    d = np.diff(t)
    if np.any(d == 0):
        raise SessionError(f"{source}: duplicate time stamp at {where(int(np.flatnonzero(d == 0)[0]) + 1)}")
    if np.any(d < 0):
        raise SessionError(f"{source}: time is not increasing at {where(int(np.flatnonzero(d < 0)[0]) + 1)}")
    for name, arr in (("expert", expert), ("trainee", trainee), ("desired", desired)):
        if arr is None:
            continue
        arr = np.asarray(arr)
        if arr.shape != (t.size, 3):
            raise SessionError(f"{source}: {name} must have shape ({t.size}, 3), got {arr.shape}")
        if arr.dtype.kind not in "fiu":
            raise SessionError(f"{source}: {name} has dtype {arr.dtype}; positions must be real numbers")
        bad = ~np.isfinite(arr).all(axis=1)
        if name != "expert":  # a row of NaN is a missing sample; anything else non-finite is not
            bad &= ~np.isnan(arr).all(axis=1)
        if bad.any():
            hint = "" if name == "expert" else " (a missing sample is NaN in all three coordinates)"
            raise SessionError(f"{source}: {name} has non-finite values (first at {where(int(np.flatnonzero(bad)[0]))})"
                               + hint)


def _scale(units: str, source: str) -> float:
    if units not in UNITS:
        raise SessionError(f"{source}: unknown unit {_shown(units)}; allowed: {', '.join(UNITS)}")
    return UNITS[units]


def _read_csv(path: Path, units: str | None, columns: dict[str, str] | None, default_units: str | None = None
              ) -> Session:
    size = path.stat().st_size
    if size > MAX_CSV_BYTES:
        raise SessionError(f"{path}: {size} bytes; a CSV recording is read up to {MAX_CSV_BYTES} bytes (about 40 "
                           "minutes at 1 kHz): save a longer one as NPZ (shared_control.save_session)")
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark is not part of the first column's name
    except UnicodeDecodeError as exc:
        raise SessionError(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    nul = text.find("\x00")
    if nul >= 0:
        line = len(_LINE_BREAK.findall(text, 0, nul)) + 1
        raise SessionError(f"{path}: line {line} of the file holds a NUL byte (a damaged or binary file)")
    declared = None
    body, lines = [], []  # the header and data rows, and their line numbers in the file (1-based)
    for lineno, line in enumerate(_LINE_BREAK.split(text), 1):
        if len(line) > MAX_LINE_BYTES // 4 and len(line.encode()) > MAX_LINE_BYTES:
            raise SessionError(f"{path}: line {lineno} is longer than {MAX_LINE_BYTES} bytes")
        s = line.strip(_BLANK)
        if s.startswith("#"):
            key, _, value = s[1:].partition(":")
            if key.strip(_BLANK).lower() == "units":
                if declared is not None and value.strip(_BLANK) != declared:
                    raise SessionError(f"{path}: the file declares units twice ({_shown(declared)}, then "
                                       f"{_shown(value.strip(_BLANK))})")
                declared = value.strip(_BLANK)
            continue
        if s:
            body.append(s)
            lines.append(lineno)
    if not body:
        raise SessionError(f"{path}: no header or data")
    header = [h.strip(_BLANK) for h in body[0].split(",")]
    twice = sorted(h for h, n in Counter(header).items() if n > 1)  # linear in the header's length
    if twice:
        names = ", ".join(twice[:10]) + (", ..." if len(twice) > 10 else "")
        raise SessionError(f"{path}: column(s) {names} appear more than once in the header")
    if len(body) < 2:
        raise SessionError(f"{path}: a header but no data rows")
    rows = "\n".join(body[1:])
    if not rows.isascii() or _CONTROL.search(rows):  # what only a slow reader can say (and the station's refuses)
        raise SessionError(_row_error(path, body, lines, len(header)) or f"{path}: unreadable characters")
    try:
        data = np.loadtxt(io.StringIO(rows), delimiter=",", ndmin=2, comments=None)
    except ValueError as exc:
        raise SessionError(_row_error(path, body, lines, len(header)) or f"{path}: unreadable numbers ({exc})") \
            from None
    if data.shape[1] != len(header):
        raise SessionError(_row_error(path, body, lines, len(header)))
    col = {h: i for i, h in enumerate(header)}
    for ours, theirs in (columns or {}).items():  # the user's names for our columns
        if ours not in _COLUMNS:
            raise SessionError(f"column map: {ours!r} is not one of {', '.join(_COLUMNS)}")
        if theirs not in col:
            raise SessionError(f"{path}: column map names {theirs!r} for {ours}, but the header has "
                               f"{', '.join(header[:10])}")
        col[ours] = col[theirs]
    if "t" not in col and "time" in col:
        col["t"] = col["time"]
    planar = not any(f"{p}_z" in col for p in ("expert", "trainee", "desired"))

    def block(prefix: str, required: bool) -> np.ndarray | None:
        names = [f"{prefix}_{a}" for a in (_AXES[:2] if planar else _AXES)]
        missing = [n for n in names if n not in col]
        if missing:
            if not required and len(missing) == len(names):
                return None
            raise SessionError(f"{path}: missing column(s) {', '.join(missing)}; the header has "
                               f"{', '.join(header[:10])} (map yours with columns=, --columns on the command line)")
        xyz = data[:, [col[n] for n in names]]
        return np.column_stack([xyz, np.zeros(len(xyz))]) if planar else xyz  # a planar recording: z = 0

    if "t" not in col:
        raise SessionError(f"{path}: missing column t (time, s); the header has {', '.join(header[:10])}")
    return _build(str(path), data[:, col["t"]], block("expert", True), block("trainee", True),
                  block("desired", False), units or (None if declared else default_units), declared,
                  lambda i: f"line {lines[i + 1]} of the file")


def _shown(text: str, most: int = 40) -> str:
    """A piece of the file as a refusal quotes it: its first ``most`` characters, as Python writes a string."""
    return repr(text if len(text) <= most else text[:most] + "...")


def _row_error(path: Path, body: list[str], lines: list[int], columns: int) -> str | None:
    """The first data row that is not ``columns`` numbers, said by its line of the file (the slow path, taken only
    once the fast reader failed)."""
    for row, lineno in zip(body[1:], lines[1:]):
        fields = row.split(",")
        if len(fields) != columns:
            return f"{path}: line {lineno} of the file has {len(fields)} values, the header {columns} columns"
        for k, field in enumerate(fields, 1):
            text = field.strip(_BLANK)
            try:
                if "_" in text or not text.isascii() or _CONTROL.search(text):  # float() reads 1_000 and
                    raise ValueError(text)  # Unicode spaces; a CSV reader (the station's) does not
                float(text)
            except ValueError:
                return f"{path}: line {lineno} of the file, column {k}: {_shown(text)} is not a number"
    return None


def parse_column_map(text: str | None) -> dict[str, str] | None:
    """``"t=time,expert_x=ex"`` → ``{"t": "time", "expert_x": "ex"}`` (the ``columns`` of :func:`load_session`)."""
    if not text:
        return None
    out = {}
    for item in text.split(","):
        ours, eq, theirs = item.partition("=")
        ours, theirs = ours.strip(_BLANK), theirs.strip(_BLANK)
        if not eq or not ours or not theirs:
            raise SessionError(f"column map: {item!r} is not NAME=COLUMN (e.g. t=time,expert_x=ex)")
        if ours not in _COLUMNS:
            raise SessionError(f"column map: {ours!r} is not one of {', '.join(_COLUMNS)}")
        out[ours] = theirs  # a name given twice: the last one holds
    return out


def _plausible_units(arrays) -> tuple[list[str], float]:
    """The units in which the recording's extent (the largest peak-to-peak of any coordinate) is a hand's
    motion, 5 mm to 2 m; and that extent in the file's numbers."""
    ptp = 0.0
    for a in arrays:
        if a is not None:
            a = np.asarray(a, dtype=float)
            fin = np.isfinite(a).all(axis=1)
            if fin.any():
                ptp = max(ptp, float(np.ptp(a[fin], axis=0).max()))
    return [u for u, k in UNITS.items() if 5e-3 <= ptp * k <= 2.0], ptp


def _build(source, t, expert, trainee, desired, units, declared, where=_sample) -> Session:
    if units is not None and declared is not None and units != declared:
        raise SessionError(f"{source}: file declares units {declared!r} but {units!r} was requested")
    _validate(t, expert, trainee, desired, source, where)
    if units is None and declared is None:  # undeclared: metres only when nothing else is plausible
        plausible, extent = _plausible_units((expert, trainee, desired))
        if extent > 0 and plausible != ["m"]:
            which = (f"it could be {' or '.join(plausible)}" if plausible else "no unit makes it a hand's motion")
            raise SessionError(f"{source}: no units declared and the positions span {extent:.4g} (in the file's "
                               f"numbers): {which}; declare them with a '# units: mm' line or pass units= "
                               "(--units on the command line)")
    scale = _scale(units or declared or "m", source)
    return Session(
        t=np.asarray(t, dtype=float),
        expert=np.asarray(expert, dtype=float) * scale,
        trainee=np.asarray(trainee, dtype=float) * scale,
        desired=None if desired is None else np.asarray(desired, dtype=float) * scale,
    )


def load_session(path: str | os.PathLike, units: str | None = None, rate_hz: float | None = None,
                 columns: dict[str, str] | None = None, default_units: str | None = None) -> Session:
    """Load a recorded session from CSV or NPZ.

    Parameters
    ----------
    path : path-like
        ``.csv`` or ``.npz`` file.
    units : {"m", "cm", "mm"}, optional
        Unit of the positions in the file, if the file does not declare it
        (an explicit value must agree with a declared one).  Undeclared and
        not given, positions are read as metres only when no other unit makes
        their extent a hand's motion (5 mm to 2 m); otherwise the file is
        refused, naming the plausible units.
    columns : dict, optional
        CSV only: the file's names for our columns, e.g. ``{"t": "time", "expert_x": "ex"}``.  A header
        ``time`` is read as ``t``; a recording without any ``*_z`` column is planar (z = 0).
    rate_hz : float, optional
        Resample onto a uniform grid at this rate (see :func:`resample`).
    default_units : {"m", "cm", "mm"}, optional
        The unit of a file that declares none (a rig's, ``--units``); unlike ``units`` it never contradicts a
        file's own ``# units:`` line.

    Returns
    -------
    Session, positions in metres.

    Raises
    ------
    SessionError
        Naming the problem; the file is never partly loaded.
    FileNotFoundError
    """
    path = Path(path)
    if default_units is not None and default_units not in UNITS:
        raise SessionError(f"default_units must be one of {', '.join(UNITS)}, got {default_units!r}")
    if not path.exists():
        raise FileNotFoundError(f"no session file at {path}")
    if not path.is_file():
        raise SessionError(f"{path}: not a file (a directory or a device)")
    if not os.access(path, os.R_OK):
        raise SessionError(f"{path}: not readable (permission denied)")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        session = _read_csv(path, units, columns, default_units)
    elif suffix == ".npz":
        from .safe_npz import NpzError, read_npz

        try:
            arrays = read_npz(path)
        except NpzError as exc:
            raise SessionError(str(exc)) from None
        for key in ("t", "expert", "trainee"):
            if key not in arrays:
                raise SessionError(f"{path}: missing array {key!r}")
        declared = None
        if "units" in arrays:
            u = arrays["units"]
            if u.dtype.kind not in "US" or u.shape != ():
                raise SessionError(f"{path}: array 'units' must be one string (e.g. 'mm'), got dtype {u.dtype} "
                                   f"and shape {u.shape}")
            declared = str(u)
        present = [arrays[k] for k in ("expert", "trainee", "desired") if k in arrays]
        if all(a.ndim == 2 and a.shape[1] == 2 and a.dtype.kind in "fiu" for a in present):  # planar: z = 0
            for key in ("expert", "trainee", "desired"):
                if key in arrays:
                    arrays[key] = np.column_stack([arrays[key], np.zeros(arrays[key].shape[0])])
        session = _build(str(path), arrays["t"], arrays["expert"], arrays["trainee"],
                         arrays.get("desired"), units or (None if declared else default_units), declared)
    else:
        raise SessionError(f"{path}: unknown file type {suffix!r}; use .csv or .npz")
    return resample(session, rate_hz) if rate_hz is not None else session


def save_session(
    session: Session, path: str | os.PathLike, units: str = "m", *, overwrite: bool = False
) -> Path:
    """Write a session as CSV or NPZ (by the file's suffix).

    Parameters
    ----------
    session : Session
    path : path-like
        ``.csv`` or ``.npz``.
    units : {"m", "cm", "mm"}
        Unit written to the file (declared in it).
    overwrite : bool
        An existing file is never replaced unless this is True.

    Returns
    -------
    Path written.
    """
    path = Path(path)
    scale = _scale(units, str(path))
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
    suffix = path.suffix.lower()
    arrays = {"t": session.t, "expert": session.expert / scale, "trainee": session.trainee / scale}
    if session.desired is not None:
        arrays["desired"] = session.desired / scale
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    if suffix == ".npz":
        with open(tmp, "wb") as fh:
            np.savez(fh, units=np.array(units), **arrays)
    elif suffix == ".csv":
        cols = ["t"] + [f"{p}_{a}" for p in arrays if p != "t" for a in _AXES]
        data = np.column_stack([arrays["t"]] + [arrays[p] for p in arrays if p != "t"])
        with open(tmp, "w") as fh:
            fh.write(f"# units: {units}\n# dualtrain recorded session; t in seconds\n")
            np.savetxt(fh, data, delimiter=",", header=",".join(cols), comments="", fmt="%.10g")
    else:
        raise SessionError(f"{path}: unknown file type {suffix!r}; use .csv or .npz")
    os.replace(tmp, path)  # atomic: a reader never sees a half-written file
    return path


def resample(session: Session, rate_hz: float, max_gap: float = MAX_GAP_S) -> Session:
    """Linearly interpolate a session onto a uniform grid at ``rate_hz``.

    The grid starts at ``t[0]`` and covers the recording.  A gap in time longer than ``max_gap``
    seconds is refused (a recording with pauses should be split, or ``max_gap`` raised knowingly),
    so that a few rows never become millions of invented samples.  A grid point next to a missing
    trainee sample is missing too (NaN), never interpolated from it.

    Raises
    ------
    ValueError
        ``rate_hz`` not in (0, MAX_RATE_HZ] or ``max_gap`` not > 0.
    SessionError
        A gap longer than ``max_gap``, or more than :data:`MAX_RESAMPLED` samples.
    """
    if not (isinstance(rate_hz, (int, float)) and np.isfinite(rate_hz) and 0 < rate_hz <= MAX_RATE_HZ):
        raise ValueError(f"rate_hz must be a rate in (0, {MAX_RATE_HZ:g}] Hz, got {rate_hz!r}")
    if not (isinstance(max_gap, (int, float)) and max_gap > 0):
        raise ValueError(f"max_gap must be > 0 (s), got {max_gap!r}")
    gaps = np.diff(session.t)
    worst = int(np.argmax(gaps))
    if gaps[worst] > max_gap:
        raise SessionError(f"the recording has a gap of {gaps[worst]:.6g} s after sample {worst} (counting from 0; t = "
                           f"{session.t[worst]:.6g} s), longer than max_gap = {max_gap:g} s that resampling bridges; "
                           "split the recording there or raise max_gap")
    n = int(np.floor(session.duration * rate_hz + 1e-9)) + 1
    if n > MAX_RESAMPLED:
        raise SessionError(f"resampling {session.duration:.6g} s at {rate_hz:g} Hz gives {n} samples, more than "
                           f"{MAX_RESAMPLED}")
    per_sample = 8 * (1 + sum(x.shape[1] for x in (session.expert, session.trainee, session.desired) if x is not None))
    if n * per_sample > MAX_RESAMPLED_BYTES:
        raise SessionError(f"resampling {session.duration:.6g} s at {rate_hz:g} Hz gives {n} samples, "
                           f"{n * per_sample / 2**20:.0f} MiB of arrays, more than {MAX_RESAMPLED_BYTES // 2**20} MiB")
    if n < 2:
        raise SessionError(f"the recording lasts {session.duration:.6g} s: less than two samples at {rate_hz:g} Hz")
    t = session.t[0] + np.arange(n) / rate_hz

    def interp(x: np.ndarray | None, name: str) -> np.ndarray | None:
        if x is None:
            return None
        miss = np.isnan(x).all(axis=1)
        if not miss.any():
            return np.column_stack([np.interp(t, session.t, x[:, k]) for k in range(x.shape[1])])
        ok = ~miss
        if not ok.any():
            raise SessionError(f"the recording's {name} has no usable sample (every row is NaN)")
        y = np.column_stack([np.interp(t, session.t[ok], x[ok, k]) for k in range(x.shape[1])])
        lo = np.clip(np.searchsorted(session.t, t, side="right") - 1, 0, session.t.size - 1)
        hi = np.minimum(lo + 1, session.t.size - 1)
        exact = session.t[lo] == t
        y[miss[lo] | (miss[hi] & ~exact)] = np.nan
        return y

    return replace(session, t=t, expert=interp(session.expert, "expert"), trainee=interp(session.trainee, "trainee"),
                   desired=interp(session.desired, "desired"))


def recording_files(folder: str | os.PathLike, holdout: float = 0.0, split: str = "train") -> list[Path]:
    """The recordings (``.csv``, ``.npz``) of a folder, sorted by name, as one dataset with a held-out share.

    Parameters
    ----------
    folder : path-like
    holdout : float in [0, 1)
        The share of the recordings held out: the last ones by name (rounded to a whole number of files).
    split : {"train", "holdout"}
        Which part to return.

    Raises
    ------
    SessionError
        When the chosen part is empty (naming how many files the folder has and how many are held out).
    """
    if not (0.0 <= holdout < 1.0) or split not in ("train", "holdout"):
        raise SessionError(f"holdout must lie in [0, 1) and split be 'train' or 'holdout', got {holdout!r}, "
                           f"{split!r}")
    where = Path(folder)
    files = sorted(p for p in where.iterdir() if p.suffix.lower() in (".csv", ".npz") and p.is_file())
    held = int(round(holdout * len(files)))
    chosen = files[len(files) - held:] if split == "holdout" else files[: len(files) - held]
    if not chosen:
        raise SessionError(f"the folder {where} has {len(files)} recordings (.csv, .npz), {held} held out: "
                           f"none for split {split!r}")
    return chosen
