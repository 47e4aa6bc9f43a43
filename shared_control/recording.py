"""Recorded sessions: load, save and resample expert/trainee (and desired) trajectories.

A session file holds time and the xyz positions of both consoles, plus an
optional desired trajectory:

* **CSV** — optional comment lines first, e.g. ``# units: mm``; then a header
  ``t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z`` and, if
  present, ``desired_x,desired_y,desired_z``.  Time is in seconds.
* **NPZ** — arrays ``t`` (N,), ``expert`` (N, 3), ``trainee`` (N, 3),
  optionally ``desired`` (N, 3), and ``units`` (a string).

Positions are converted to metres on load.  A file is refused with an error
that names the problem (non-monotonic or duplicate time, non-finite values,
wrong shape, missing column, unknown unit); nothing is half-loaded.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

__all__ = ["Session", "SessionError", "UNITS", "load_session", "save_session", "resample"]

UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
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


def _validate(t, expert, trainee, desired, source: str) -> None:
    t = np.asarray(t)
    if t.ndim != 1 or t.size < 2:
        raise SessionError(f"{source}: time must be a 1-D array of at least 2 samples, got shape {t.shape}")
    if not np.isfinite(t).all():
        first = int(np.flatnonzero(~np.isfinite(t))[0])
        raise SessionError(f"{source}: time has non-finite values (first at row {first})")
    d = np.diff(t)
    if np.any(d == 0):
        raise SessionError(f"{source}: duplicate time stamp at row {int(np.flatnonzero(d == 0)[0]) + 1}")
    if np.any(d < 0):
        raise SessionError(f"{source}: time is not increasing at row {int(np.flatnonzero(d < 0)[0]) + 1}")
    for name, arr in (("expert", expert), ("trainee", trainee), ("desired", desired)):
        if arr is None:
            continue
        arr = np.asarray(arr)
        if arr.shape != (t.size, 3):
            raise SessionError(f"{source}: {name} must have shape ({t.size}, 3), got {arr.shape}")
        bad = ~np.isfinite(arr).all(axis=1)
        if bad.any():
            raise SessionError(f"{source}: {name} has non-finite values (first at row {int(np.flatnonzero(bad)[0])})")


def _scale(units: str, source: str) -> float:
    if units not in UNITS:
        raise SessionError(f"{source}: unknown unit {units!r}; allowed: {', '.join(UNITS)}")
    return UNITS[units]


def _read_csv(path: Path, units: str | None) -> Session:
    text = path.read_text()
    declared = None
    body = []
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("#"):
            key, _, value = s[1:].partition(":")
            if key.strip().lower() == "units":
                declared = value.strip()
            continue
        if s:
            body.append(s)
    if not body:
        raise SessionError(f"{path}: no header or data")
    header = [h.strip() for h in body[0].split(",")]
    try:
        data = np.loadtxt(io.StringIO("\n".join(body[1:])), delimiter=",", ndmin=2)
    except ValueError as exc:
        raise SessionError(f"{path}: unreadable numbers ({exc})") from None
    if data.shape[1] != len(header):
        raise SessionError(f"{path}: header has {len(header)} columns, data rows have {data.shape[1]}")
    col = {h: i for i, h in enumerate(header)}

    def block(prefix: str, required: bool) -> np.ndarray | None:
        names = [f"{prefix}_{a}" for a in _AXES]
        missing = [n for n in names if n not in col]
        if missing:
            if not required and len(missing) == 3:
                return None
            raise SessionError(f"{path}: missing column(s) {', '.join(missing)}")
        return data[:, [col[n] for n in names]]

    if "t" not in col:
        raise SessionError(f"{path}: missing column t (time, s)")
    return _build(str(path), data[:, col["t"]], block("expert", True), block("trainee", True),
                  block("desired", False), units, declared)


def _build(source, t, expert, trainee, desired, units, declared) -> Session:
    if units is not None and declared is not None and units != declared:
        raise SessionError(f"{source}: file declares units {declared!r} but {units!r} was requested")
    scale = _scale(units or declared or "m", source)
    _validate(t, expert, trainee, desired, source)
    return Session(
        t=np.asarray(t, dtype=float),
        expert=np.asarray(expert, dtype=float) * scale,
        trainee=np.asarray(trainee, dtype=float) * scale,
        desired=None if desired is None else np.asarray(desired, dtype=float) * scale,
    )


def load_session(path: str | os.PathLike, units: str | None = None, rate_hz: float | None = None) -> Session:
    """Load a recorded session from CSV or NPZ.

    Parameters
    ----------
    path : path-like
        ``.csv`` or ``.npz`` file.
    units : {"m", "cm", "mm"}, optional
        Unit of the positions in the file, if the file does not declare it
        (an explicit value must agree with a declared one).  Default metres.
    rate_hz : float, optional
        Resample onto a uniform grid at this rate (see :func:`resample`).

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
    if not path.exists():
        raise FileNotFoundError(f"no session file at {path}")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        session = _read_csv(path, units)
    elif suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (ValueError, OSError) as exc:
            raise SessionError(f"{path}: not a readable NPZ file ({exc})") from None
        for key in ("t", "expert", "trainee"):
            if key not in arrays:
                raise SessionError(f"{path}: missing array {key!r}")
        declared = str(arrays["units"]) if "units" in arrays else None
        session = _build(str(path), arrays["t"], arrays["expert"], arrays["trainee"],
                         arrays.get("desired"), units, declared)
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


def resample(session: Session, rate_hz: float) -> Session:
    """Linearly interpolate a session onto a uniform grid at ``rate_hz``.

    The grid starts at ``t[0]`` and covers the recording.
    """
    if not (isinstance(rate_hz, (int, float)) and np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a positive finite rate (Hz), got {rate_hz!r}")
    n = int(np.floor(session.duration * rate_hz + 1e-9)) + 1
    t = session.t[0] + np.arange(n) / rate_hz

    def interp(x: np.ndarray | None) -> np.ndarray | None:
        if x is None:
            return None
        return np.column_stack([np.interp(t, session.t, x[:, k]) for k in range(x.shape[1])])

    return replace(session, t=t, expert=interp(session.expert), trainee=interp(session.trainee),
                   desired=interp(session.desired))
