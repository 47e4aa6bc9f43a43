"""A rig profile: one file (``rig.toml``) that says how a training rig samples, measures and limits.

Read with the standard library's :mod:`tomllib`; ``dualtrain rig init rig.toml`` writes a commented
one.  ``assess``, ``train`` and ``regulate`` take ``--rig FILE``; a flag given on the command line
overrides the profile, and every summary they write records the profile it used.  The defaults are
the built-in cases' (the paper's rig: Omega.3-class consoles at 1 kHz, 1 s windows), read from
:class:`~shared_control.settings.Settings`; the tables are ``[rig]`` (name, rate_hz, units, window_s,
slave), ``[safety]`` (rmse_limit_cm, max_authority, rate_limit, workspace_m, decision_timeout_s,
server_timeout_s), ``[continuity]`` (the contract's fields) and ``[reward]`` (length_unit_m,
violation_penalty, violation_excess); :data:`RIG_TEMPLATE` is the commented whole.

An unknown table or key is refused naming the allowed ones, and each value is checked by the
component it configures (a bad one names its field and range).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from .continuity import ContinuityConfig
from .contracts import VIOLATION_EXCESS
from .settings import Settings, SettingsError, embeds_settings

__all__ = ["RigProfile", "RigError", "load_rig", "write_rig_template", "RIG_TEMPLATE"]

MAX_RIG_BYTES = 64 * 1024
"""A rig profile larger than this is refused before it is parsed."""


class RigError(ValueError):
    """A rig profile that cannot be used, with the reason (the file, the table, the key)."""


@embeds_settings("dt", "window", "max_authority", "rate_limit", "continuity", "workspace")
@dataclass(frozen=True)
class RigProfile:
    """What a rig profile sets: its name, units and slave, its reward, and its :class:`Settings` (SI units).

    ``settings`` is the block the session, the station and the server share; ``fixes_rmse_limit`` says
    whether the profile sets ε (else each task, a built-in case or a drawn trainee, keeps its own).
    The file's own units (Hz, cm) are converted at the edge, by :func:`load_rig`.
    """

    name: str = "built-in"
    """A name for the rig, recorded with every output."""
    units: str | None = None
    """Units of recordings that declare none ("m", "cm", "mm"); None: they must declare them (or be plainly m)."""
    slave: str = "none"
    """The slave in the loop: "none", "linear" or "pinocchio"."""
    settings: Settings = field(default_factory=Settings)
    """The rig's settings: sample period, window, ε, ζ, rate limit, continuity contract, workspace, time-outs."""
    fixes_rmse_limit: bool = False
    """The profile sets ε (``settings.rmse_limit``); False: each task keeps its own."""
    length_unit_m: float = 0.01
    """Δ's length unit in the reward, Eq. (8) (m)."""
    violation_penalty: float = 20.0
    """Reward penalty per unit of excess over ε (measured as ``violation_excess`` says)."""
    violation_excess: str = "relative"
    """How the reward measures a window's excess: "relative" to ε (the paper's), in "authority" (the authority
    above the window's bound, the same price for every trainee's windows: the generalist's), or against the
    "session"'s ω* (a simulated trainee's)."""

    def __post_init__(self) -> None:
        if self.units not in (None, "m", "cm", "mm"):
            raise RigError(f"rig profile: units must be 'm', 'cm' or 'mm', got {self.units!r}")
        if self.slave not in ("none", "linear", "pinocchio"):
            raise RigError(f"rig profile: slave must be 'none', 'linear' or 'pinocchio', got {self.slave!r}")
        if not isinstance(self.settings, Settings):
            raise RigError(f"rig profile: settings must be a Settings, got {type(self.settings).__name__}")
        u = self.length_unit_m
        if isinstance(u, bool) or not (isinstance(u, (int, float)) and math.isfinite(u) and 0 < u <= 10):
            raise RigError(f"rig profile: length_unit_m must be a length in (0, 10] m, got {u!r}")
        v = self.violation_penalty
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= 1e6):
            raise RigError(f"rig profile: violation_penalty must lie in [0, 1e6], got {v!r}")
        if self.violation_excess not in VIOLATION_EXCESS:
            raise RigError(f"rig profile: violation_excess must be one of {', '.join(VIOLATION_EXCESS)}, got "
                           f"{self.violation_excess!r}")

    @property
    def rate_hz(self) -> float:
        """The consoles' sample rate (Hz); recordings are resampled to it."""
        return 1.0 / self.settings.dt

    @property
    def window_s(self) -> float:
        """Decision window (s)."""
        return self.settings.window

    @property
    def rmse_limit_cm(self) -> float | None:
        """ε in cm when the profile sets it; None: each task's own."""
        return self.settings.rmse_limit * 100.0 if self.fixes_rmse_limit else None

    @property
    def rmse_limit(self) -> float | None:
        """ε in m when the profile sets it; None: each task's own."""
        return self.settings.rmse_limit if self.fixes_rmse_limit else None

    @property
    def workspace_m(self) -> tuple[float, float, float]:
        """Half-widths of the console workspace box around its origin (m)."""
        return self.settings.workspace

    def for_task(self, rmse_limit: float, max_authority: float | None = None) -> Settings:
        """The settings a session of a task with ε ``rmse_limit`` (m) runs at: the rig's, with the task's ε unless
        the profile fixes one (and ζ when given)."""
        over = {} if self.fixes_rmse_limit else {"rmse_limit": float(rmse_limit)}
        if max_authority is not None:
            over["max_authority"] = float(max_authority)
        return replace(self.settings, **over)

    def as_dict(self) -> dict:
        """The profile as plain data, in the file's units (what outputs record)."""
        s = self.settings
        return {"name": self.name, "rate_hz": self.rate_hz, "units": self.units, "window_s": s.window,
                "slave": self.slave, "rmse_limit_cm": self.rmse_limit_cm, "max_authority": s.max_authority,
                "rate_limit": s.rate_limit, "workspace_m": list(s.workspace),
                "decision_timeout_s": s.decision_timeout, "server_timeout_s": s.server_timeout,
                "continuity": {f.name: getattr(s.continuity, f.name) for f in fields(ContinuityConfig)},
                "length_unit_m": self.length_unit_m, "violation_penalty": self.violation_penalty,
                "violation_excess": self.violation_excess}


# table → {key in the file: (how it reads, the Settings field or the profile's field it sets)}
_TABLES = {
    "rig": ("name", "rate_hz", "units", "window_s", "slave"),
    "safety": ("rmse_limit_cm", "max_authority", "rate_limit", "workspace_m", "decision_timeout_s",
               "server_timeout_s"),
    "reward": ("length_unit_m", "violation_penalty", "violation_excess"),
}
_SETTING_OF = {"rate_hz": "dt", "window_s": "window", "rmse_limit_cm": "rmse_limit", "max_authority": "max_authority",
               "rate_limit": "rate_limit", "workspace_m": "workspace", "decision_timeout_s": "decision_timeout",
               "server_timeout_s": "server_timeout"}
"""The file's key of each setting (the conversion at the edge: Hz → s, cm → m)."""


def _number(where: str, v, positive: bool = True) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (positive and v <= 0):
        raise RigError(f"{where} must be a finite number{' > 0' if positive else ''}, got {v!r}")
    return float(v)


def load_rig(path: str | Path) -> RigProfile:
    """Read and check a rig profile (TOML); a bad file is refused naming the table and key.

    Only a regular file of at most :data:`MAX_RIG_BYTES` is read.  Rates in Hz and ε in cm are converted to
    the settings' SI units here, once.
    """
    path = Path(path)
    if not path.is_file():
        raise RigError(f"no rig profile at {path}")
    if path.stat().st_size > MAX_RIG_BYTES:
        raise RigError(f"{path}: larger than {MAX_RIG_BYTES // 1024} KiB, not a rig profile")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise RigError(f"{path}: not a readable TOML file ({type(exc).__name__}: {str(exc)[:200]})") from None
    allowed = set(_TABLES) | {"continuity"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise RigError(f"{path}: unknown table(s) {', '.join(unknown)}; a rig profile has {', '.join(sorted(allowed))}")
    file: dict = {}
    for table, keys in _TABLES.items():
        body = raw.get(table, {})
        if not isinstance(body, dict):
            raise RigError(f"{path}: [{table}] must be a table")
        bad = sorted(set(body) - set(keys))
        if bad:
            raise RigError(f"{path}: unknown key(s) {', '.join(bad)} in [{table}]; allowed: {', '.join(keys)}")
        file.update({k: (table, v) for k, v in body.items()})
    cont = raw.get("continuity", {})
    names = {f.name for f in fields(ContinuityConfig)}
    bad = sorted(set(cont) - names) if isinstance(cont, dict) else ["(not a table)"]
    if bad:
        raise RigError(f"{path}: unknown key(s) {', '.join(bad)} in [continuity]; allowed: {', '.join(sorted(names))}")
    try:
        return _profile(path, file, cont)
    except RigError as exc:
        raise RigError(f"{path}: {exc}") from None
    except (ValueError, TypeError) as exc:
        raise RigError(f"{path}: {exc}") from None


def _profile(path: Path, file: dict, cont: dict) -> RigProfile:
    """The profile of a parsed file: ``file`` maps each key to (its table, its value)."""
    over: dict = {}
    for key, setting in _SETTING_OF.items():
        if key not in file:
            continue
        table, v = file[key]
        where = f"[{table}] {key}"
        if key == "workspace_m":
            if not (isinstance(v, list) and len(v) == 3):
                raise RigError(f"{where} must be three half-widths (m), got {v!r}")
            over[setting] = tuple(_number(where, w) for w in v)
        elif key == "rate_hz":
            over[setting] = 1.0 / _number(where, v)
        elif key == "rmse_limit_cm":
            eps = _number(where, v)
            if not eps < 100:
                raise RigError(f"{where} must lie in (0, 100) cm, got {v!r}")
            over[setting] = eps / 100.0
        else:
            over[setting] = _number(where, v, positive=key not in ("max_authority", "decision_timeout_s"))
    for k, v in cont.items():
        if k == "bridge_samples":
            if isinstance(v, bool) or not isinstance(v, int):
                raise RigError(f"[continuity] bridge_samples must be an integer, got {v!r}")
        else:
            _number(f"[continuity] {k}", v, positive=False)
    over["continuity"] = ContinuityConfig(**cont)
    try:
        settings = Settings(**over)
    except SettingsError as exc:
        key = next(k for k, f in _SETTING_OF.items() if f == exc.field)
        table = next(t for t, keys in _TABLES.items() if key in keys)
        shown = {"rate_hz": "1 / rate_hz", "rmse_limit_cm": "rmse_limit_cm / 100"}.get(key, key)
        raise RigError(f"[{table}] {key}: {shown} {exc.reason}") from None
    kw = {k: file[k][1] for k in ("name", "units", "slave", "length_unit_m", "violation_penalty", "violation_excess")
          if k in file}
    if "name" in kw and not isinstance(kw["name"], str):
        raise RigError(f"[rig] name must be a string, got {kw['name']!r}")
    if "violation_excess" in kw and kw["violation_excess"] not in VIOLATION_EXCESS:
        raise RigError(f"[reward] violation_excess must be one of {', '.join(VIOLATION_EXCESS)}, got "
                       f"{kw['violation_excess']!r}")
    return RigProfile(settings=settings, fixes_rmse_limit="rmse_limit_cm" in file, **kw)


def _template() -> str:
    """The commented template, its values the built-in rig's (read from :class:`Settings`)."""
    s, c, r = Settings(), ContinuityConfig(), RigProfile()
    ws = ", ".join(f"{w:g}" for w in s.workspace)
    return f'''# dualtrain rig profile: how this rig samples, measures and limits (read by --rig FILE).
# Every key is optional; the defaults are the built-in cases' rig. A flag on the command line wins.

[rig]
name = "my rig"
rate_hz = {1.0 / s.dt:.1f}            # the consoles' sample rate (Hz); recordings are resampled to it
# units = "mm"              # units of recordings that declare none: "m", "cm" or "mm"
window_s = {s.window:.1f}              # decision window (s): the agent decides once per window
slave = "{r.slave}"              # "none" (X_out = X_R), "linear" (a fitted model) or "pinocchio" (the iiwa)

[safety]
# rmse_limit_cm = 0.3       # ε, the expert's RMSE threshold (cm); omit to keep each task's own
max_authority = {s.max_authority:.1f}         # ζ, the instructor's cap on the trainee's authority
rate_limit = {s.rate_limit:.1f}            # largest increase of the trainee's authority per second (1/s)
workspace_m = [{ws}]   # half-widths of the console workspace box (m); samples outside stop the session
decision_timeout_s = {s.decision_timeout:g}    # no decision this long into a window: the expert alone for its rest
server_timeout_s = {s.server_timeout:.1f}      # the server silent this long (s): the station goes expert-only

[continuity]                # the command-continuity contract: how fast authority may change the command
v_max = {c.v_max:g}                # m/s, beyond the reference's own motion
a_max = {c.a_max:.1f}                # m/s², the change of the command's step
step_max = {c.step_max:g}             # m/s, fastest accepted step of the trainee's deviation
d_rate_max = {c.d_rate_max:g}          # m/s, fastest accepted sustained growth of the deviation
d_band = {c.d_band:.4f}             # m, noise band on the deviation
bridge_samples = {c.bridge_samples}          # screened samples bridged before the authority decays

[reward]
length_unit_m = {r.length_unit_m:g}        # Δ's unit in the reward, Eq. (8): the paper's cm
violation_penalty = {r.violation_penalty:.1f}    # per unit of excess over ε
violation_excess = "{r.violation_excess}"  # "relative" to ε (the paper's), "authority" or "session" (above ω*)
'''


RIG_TEMPLATE = _template()
"""The commented rig profile that ``dualtrain rig init`` writes: every key, at the built-in rig's values."""


def write_rig_template(path: str | Path, force: bool = False) -> Path:
    """Write the commented template (:data:`RIG_TEMPLATE`); an existing file is kept unless ``force``."""
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"{path} exists; use --force to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(RIG_TEMPLATE)
    return path
