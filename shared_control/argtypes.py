"""Support for the project's command lines: value types that refuse a bad value naming the allowed
range, and the check of a command's outputs before it runs.

The types are argparse ``type=`` converters, so that ``--runs -2``, ``--rmse-limit 0`` or ``--duration
nan`` end with ``dualtrain train: error: argument --runs: ...`` and exit status 2 before anything runs,
never a traceback and never a silent default.  :func:`check_outputs` is called by every command before
it starts work: an existing output is never replaced without ``--force``, and an output that cannot be
written (its folder is a file, or not writable) is reported before a session runs, not after it.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

__all__ = ["count", "positive_count", "seconds", "positive", "non_negative", "unit_interval", "port", "check_outputs"]


def _number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return v


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def count(text: str) -> int:
    """An integer ≥ 0 (a seed)."""
    v = _integer(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {v}")
    return v


def positive_count(text: str) -> int:
    """An integer ≥ 1 (episodes, runs, steps, workers)."""
    v = _integer(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {v}")
    return v


def positive(text: str) -> float:
    """A finite number > 0 (a limit in cm, a rate in Hz, a noise level)."""
    v = _number(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


seconds = positive
"""A duration: a finite number of seconds > 0."""


def non_negative(text: str) -> float:
    """A finite number ≥ 0 (a penalty)."""
    v = _number(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def unit_interval(text: str) -> float:
    """A number in [0, 1] (an authority, an action)."""
    v = _number(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1], got {text}")
    return v


def port(text: str) -> int:
    """A UDP port in [0, 65535] (0: any free port)."""
    v = _integer(text)
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port in [0, 65535], got {v}")
    return v


def check_outputs(paths, force: bool) -> str | None:
    """Why the files ``paths`` cannot be written now (None when they can): one exists and ``force`` is not
    set, or its folder is a file or is not writable."""
    for p in map(Path, paths):
        if p.is_dir():
            return f"{p} is a folder, not a file it can write"
        if p.exists() and not force:
            return f"{p} exists; use --force to replace it"
        folder = p.parent
        while not folder.exists() and folder != folder.parent:
            folder = folder.parent
        if not folder.is_dir():
            return f"cannot write {p}: {folder} is a file, not a folder"
        if not os.access(folder, os.W_OK | os.X_OK):
            return f"cannot write {p}: {folder} is not writable"
    return None
