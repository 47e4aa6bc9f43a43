"""Values in the user's units and what each command writes: types that refuse a bad value naming the allowed
range, and the check of a command's outputs before it runs.

The command line itself is the application's (:mod:`dualtrain.cli`); this module holds what it and the
live path share with the programs and tests that check them (a length such as ``10um``, a workspace box, the
output names).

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

__all__ = ["count", "positive_count", "seconds", "positive", "non_negative", "unit_interval", "port", "workspace",
           "length", "check_outputs", "summary_json", "COMMAND_OUTPUTS", "DEFAULT_OUT", "outputs", "writes"]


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


def _ranged(parse, ok, what: str, doc: str):
    """A converter: ``parse`` the text, then refuse a value for which ``ok`` is false ("must be ``what``")."""

    def convert(text: str):
        v = parse(text)
        if not ok(v):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return v

    convert.__doc__ = doc
    return convert


count = _ranged(_integer, lambda v: v >= 0, "an integer >= 0", "An integer ≥ 0 (a seed).")
positive_count = _ranged(_integer, lambda v: v >= 1, "an integer >= 1",
                         "An integer ≥ 1 (episodes, runs, steps, workers).")
positive = _ranged(_number, lambda v: v > 0, "a finite number > 0",
                   "A finite number > 0 (a limit in cm, a rate in Hz, a noise level).")
seconds = positive
"""A duration: a finite number of seconds > 0."""
non_negative = _ranged(_number, lambda v: v >= 0, "a finite number >= 0", "A finite number ≥ 0 (a penalty).")
unit_interval = _ranged(_number, lambda v: 0.0 <= v <= 1.0, "a number in [0, 1]",
                        "A number in [0, 1] (an authority, an action).")
members = _ranged(_integer, lambda v: 1 <= v <= 16, "an integer in [1, 16]",
                  "Generalists trained together, 1 to 16 (``rl.reproduce.MAX_TOGETHER``).")
port = _ranged(_integer, lambda v: 0 <= v <= 65535, "a port in [0, 65535]",
               "A UDP port in [0, 65535] (0: any free port).")


_LENGTH_UNITS = {"um": 1e-6, "µm": 1e-6, "mm": 1e-3, "cm": 1e-2, "m": 1.0}


def length(text: str) -> float:
    """A length > 0 with an optional unit (``10um``, ``0.01mm``, ``1e-3cm``, ``1e-5m``); a bare number is metres."""
    t = text.strip()
    for unit in sorted(_LENGTH_UNITS, key=len, reverse=True):
        if t.endswith(unit) and t[: -len(unit)].strip():
            v = _number(t[: -len(unit)].strip()) * _LENGTH_UNITS[unit]
            break
    else:
        v = _number(t)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be a length > 0 (e.g. 10um, 0.01mm; a bare number is m), got {text}")
    return v


def workspace(text: str) -> tuple[float, float, float]:
    """The consoles' workspace box: one half-width for all three axes or three ``X,Y,Z`` (m, each > 0)."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (1, 3):
        raise argparse.ArgumentTypeError(f"must be one half-width or three X,Y,Z (m), got {text}")
    v = [_number(p) for p in parts]
    if not all(0 < w <= 10 for w in v):
        raise argparse.ArgumentTypeError(f"each half-width must lie in (0, 10] m, got {text}")
    return (v[0],) * 3 if len(v) == 1 else (v[0], v[1], v[2])


#: What each command writes into its output folder (``--out DIR``): glob patterns relative to DIR.  The commands
#: check the fixed names before they start (:func:`outputs`); a test holds the docs to these (a path in the docs
#: that no command writes fails it) and the commands' runs to them (each file written matches one).
COMMAND_OUTPUTS: dict[str, tuple[str, ...]] = {
    "train": ("agent.safetensors", "training.csv", "training.png", "summary.json"),
    "regulate": ("regulation.csv", "regulation.png", "summary.json"),
    "validate": ("validation.json", "validation.md", "validation.png"),
    "serve": ("server.json", "decisions.csv", "controls.csv"),
    "sweep": ("sweep.md", "sweep.csv", "sweep.json", "sweep.png", "trials/*.json", "tune/**"),
    "reproduce": ("results.json", "results.md", "agent_*.safetensors", "agent_generalist/ensemble.json",
                  "training_*.csv", "figures/*.png", "across_seeds/sweep.*", "across_seeds/trials/*.json",
                  "across_seeds/tune/**"),
}
#: Each command's output folder when ``--out`` is not given.
DEFAULT_OUT = {"train": "out/agent", "regulate": "out/regulate", "validate": "out/validation", "sweep": "out/sweep",
               "reproduce": "results"}


def outputs(command: str, out) -> list[Path]:
    """The fixed files ``command`` writes in the folder ``out`` (its patterns without a wildcard)."""
    return [Path(out) / p for p in COMMAND_OUTPUTS[command] if "*" not in p]


def writes(command: str, relative: str) -> bool:
    """Whether ``command`` writes the path ``relative`` (to its output folder)."""
    from fnmatch import fnmatchcase

    return any(fnmatchcase(relative, p) for p in COMMAND_OUTPUTS[command])  # (fnmatch's * spans folders too)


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


def _finite(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def summary_json(obj, indent: int | None = None) -> str:
    """A command's summary as JSON text, a non-finite number anywhere in it written as ``null`` (JSON has no NaN,
    and a reader such as ``jq`` or JavaScript's ``JSON.parse`` refuses one)."""
    import json

    return json.dumps(_finite(obj), indent=indent, allow_nan=False)
