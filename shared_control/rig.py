"""A rig profile: one file (``rig.toml``) that says how a training rig samples, measures and limits.

Read with the standard library's :mod:`tomllib`; ``dualtrain rig init rig.toml`` writes a commented
one.  ``assess``, ``train`` and ``regulate`` take ``--rig FILE``; a flag given on the command line
overrides the profile, and every summary they write records the profile it used.  The defaults are
the built-in cases' (the paper's rig: Omega.3-class consoles at 1 kHz, 1 s windows)::

    [rig]
    name = "our lab's Omega.3 pair"
    rate_hz = 1000.0            # the consoles' sample rate (Hz)
    units = "mm"                # of recordings that declare none: "m", "cm" or "mm"
    window_s = 1.0              # decision window (s)
    slave = "none"              # "none", "linear" or "pinocchio" (the iiwa)

    [safety]
    rmse_limit_cm = 0.3         # ε, the expert's RMSE threshold (cm); omit for a built-in case's
    rate_limit = 1.0            # largest increase of ω per second (1/s)
    workspace_m = [0.12, 0.12, 0.12]   # half-widths of the console workspace box (m)

    [continuity]                # the command-continuity contract (shared_control.continuity)
    v_max = 0.25
    a_max = 10.0

    [reward]
    length_unit_m = 0.01        # Δ's unit in Eq. (8)
    violation_penalty = 20.0

An unknown table or key is refused naming the allowed ones, and each value is checked by the
component it configures (a bad one names its field and range).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from .continuity import ContinuityConfig, require_positive

__all__ = ["RigProfile", "RigError", "load_rig", "write_rig_template", "RIG_TEMPLATE"]


class RigError(ValueError):
    """A rig profile that cannot be used, with the reason (the file, the table, the key)."""


@dataclass(frozen=True)
class RigProfile:
    """What a rig profile sets; the defaults are the built-in cases' rig."""

    name: str = "built-in"
    """A name for the rig, recorded with every output."""
    rate_hz: float = 1000.0
    """The consoles' sample rate (Hz); recordings are resampled to it."""
    units: str | None = None
    """Units of recordings that declare none ("m", "cm", "mm"); None: they must declare them (or be plainly m)."""
    window_s: float = 1.0
    """Decision window (s)."""
    slave: str = "none"
    """The slave in the loop: "none", "linear" or "pinocchio"."""
    rmse_limit_cm: float | None = None
    """ε (cm); None: the built-in case's."""
    rate_limit: float = 1.0
    """Largest increase of ω per second (1/s)."""
    workspace_m: tuple[float, float, float] = (0.12, 0.12, 0.12)
    """Half-widths of the console workspace box around its origin (m)."""
    continuity: ContinuityConfig = field(default_factory=ContinuityConfig)
    """The command-continuity contract."""
    length_unit_m: float = 0.01
    """Δ's length unit in the reward, Eq. (8) (m)."""
    violation_penalty: float = 20.0
    """Reward penalty per unit of relative excess over ε."""

    def __post_init__(self) -> None:
        require_positive(self, ("rate_hz", "window_s", "rate_limit", "length_unit_m"), "RigProfile", RigError)
        if self.window_s * self.rate_hz < 1:
            raise RigError(f"rig profile: window_s ({self.window_s}) must hold at least one sample at "
                           f"{self.rate_hz} Hz")
        if self.units not in (None, "m", "cm", "mm"):
            raise RigError(f"rig profile: units must be 'm', 'cm' or 'mm', got {self.units!r}")
        if self.slave not in ("none", "linear", "pinocchio"):
            raise RigError(f"rig profile: slave must be 'none', 'linear' or 'pinocchio', got {self.slave!r}")
        eps = self.rmse_limit_cm
        if eps is not None and not (isinstance(eps, (int, float)) and math.isfinite(eps) and 0 < eps < 100):
            raise RigError(f"rig profile: rmse_limit_cm must lie in (0, 100) cm, got {eps!r}")
        ws = self.workspace_m
        if not (len(ws) == 3 and all(isinstance(w, (int, float)) and math.isfinite(w) and w > 0 for w in ws)):
            raise RigError(f"rig profile: workspace_m must be three half-widths > 0 (m), got {ws!r}")
        if not (isinstance(self.violation_penalty, (int, float)) and self.violation_penalty >= 0):
            raise RigError(f"rig profile: violation_penalty must be >= 0, got {self.violation_penalty!r}")

    @property
    def dt(self) -> float:
        """The sample period (s)."""
        return 1.0 / self.rate_hz

    def as_dict(self) -> dict:
        """The profile as plain data (what outputs record)."""
        d = asdict(self)
        d["workspace_m"] = list(self.workspace_m)
        return d


_TABLES = {  # table → {key in the file: field of RigProfile}
    "rig": {"name": "name", "rate_hz": "rate_hz", "units": "units", "window_s": "window_s", "slave": "slave"},
    "safety": {"rmse_limit_cm": "rmse_limit_cm", "rate_limit": "rate_limit", "workspace_m": "workspace_m"},
    "reward": {"length_unit_m": "length_unit_m", "violation_penalty": "violation_penalty"},
}


def load_rig(path: str | Path) -> RigProfile:
    """Read and check a rig profile (TOML); a bad file is refused naming the table and key."""
    path = Path(path)
    if not path.is_file():
        raise RigError(f"no rig profile at {path}")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RigError(f"{path}: not a readable TOML file ({exc})") from None
    allowed = set(_TABLES) | {"continuity"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise RigError(f"{path}: unknown table(s) {', '.join(unknown)}; a rig profile has {', '.join(sorted(allowed))}")
    kw: dict = {}
    for table, keys in _TABLES.items():
        body = raw.get(table, {})
        if not isinstance(body, dict):
            raise RigError(f"{path}: [{table}] must be a table")
        bad = sorted(set(body) - set(keys))
        if bad:
            raise RigError(f"{path}: unknown key(s) {', '.join(bad)} in [{table}]; allowed: {', '.join(keys)}")
        kw.update({keys[k]: v for k, v in body.items()})
    if "workspace_m" in kw:
        kw["workspace_m"] = tuple(kw["workspace_m"]) if isinstance(kw["workspace_m"], list) else kw["workspace_m"]
    cont = raw.get("continuity", {})
    names = {f.name for f in fields(ContinuityConfig)}
    bad = sorted(set(cont) - names) if isinstance(cont, dict) else ["(not a table)"]
    if bad:
        raise RigError(f"{path}: unknown key(s) {', '.join(bad)} in [continuity]; allowed: {', '.join(sorted(names))}")
    try:
        kw["continuity"] = ContinuityConfig(**cont)
        return RigProfile(**kw)
    except RigError as exc:
        raise RigError(f"{path}: {exc}") from None
    except (ValueError, TypeError) as exc:
        raise RigError(f"{path}: {exc}") from None


RIG_TEMPLATE = '''# dualtrain rig profile: how this rig samples, measures and limits (read by --rig FILE).
# Every key is optional; the defaults are the built-in cases' rig. A flag on the command line wins.

[rig]
name = "my rig"
rate_hz = 1000.0            # the consoles' sample rate (Hz); recordings are resampled to it
# units = "mm"              # units of recordings that declare none: "m", "cm" or "mm"
window_s = 1.0              # decision window (s): the agent decides once per window
slave = "none"              # "none" (X_out = X_R), "linear" (a fitted model) or "pinocchio" (the iiwa)

[safety]
# rmse_limit_cm = 0.3       # ε, the expert's RMSE threshold (cm); a recorded trainee needs one
rate_limit = 1.0            # largest increase of the trainee's authority per second (1/s)
workspace_m = [0.12, 0.12, 0.12]   # half-widths of the console workspace box (m); samples outside stop the session

[continuity]                # the command-continuity contract: how fast authority may change the command
v_max = 0.25                # m/s, beyond the reference's own motion
a_max = 10.0                # m/s², the change of the command's step
step_max = 0.15             # m/s, fastest accepted step of the trainee's deviation
d_rate_max = 0.075          # m/s, fastest accepted sustained growth of the deviation
d_band = 0.0005             # m, noise band on the deviation
bridge_samples = 5          # screened samples bridged before the authority decays

[reward]
length_unit_m = 0.01        # Δ's unit in the reward, Eq. (8): the paper's cm
violation_penalty = 20.0    # per unit of relative excess over ε
'''


def write_rig_template(path: str | Path, force: bool = False) -> Path:
    """Write the commented template (:data:`RIG_TEMPLATE`); an existing file is kept unless ``force``."""
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists; use --force to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(RIG_TEMPLATE)
    return path
