"""The rig's settings: one frozen value, defined once, that every part of the loop reads.

A training rig is described by a handful of quantities that the session, the scenario, the
environment, the rig profile, the safety layers, the station (C) and the server must agree on:
the sample period, the decision window, the expert's RMSE threshold ε, the instructor's cap ζ,
the rate limit of Eq. (6), the command-continuity contract, the consoles' workspace box and the
decision and server time-outs.  :class:`Settings` holds them, in SI units, with the paper's
values as defaults; each of those configurations *embeds* one (``cfg.settings``) instead of
copying its fields, and reads them through it (``cfg.dt`` is ``cfg.settings.dt``).  Units are
converted once, at the edges: the command line and the rig file.

The C core keeps the same defaults in one table (``dt_rt_settings_defaults`` in
``station/src/dualtrain_rt.c``); a test holds the two equal, and HELLO carries the whole block
from the station to the server (:mod:`live.protocol`), which compares it with its rig.
"""

from __future__ import annotations

import functools
import inspect
import math
from dataclasses import MISSING, dataclass, field, fields, is_dataclass, replace

from .continuity import ContinuityConfig

__all__ = ["Settings", "SettingsError", "SETTING_RANGES", "DEFAULT_SETTINGS", "embeds_settings", "embeds_part",
           "tighter_rmse_limit", "samples_per_window"]


class SettingsError(ValueError):
    """A setting out of its range; ``field`` names it."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name} {message}")
        self.field = field_name
        self.reason = message


SETTING_RANGES: dict[str, tuple[float, float, str]] = {
    "dt": (1e-5, 1.0, "s"),
    "window": (1e-4, 1000.0, "s"),
    "rmse_limit": (1e-7, 1.0, "m"),
    "max_authority": (0.0, 1.0, ""),
    "rate_limit": (1e-3, 1e3, "1/s"),
    "workspace": (1e-4, 10.0, "m"),
    "decision_timeout": (0.0, 1000.0, "s"),
    "server_timeout": (1e-2, 3600.0, "s"),
}
"""The closed range each scalar setting must lie in, and its unit (the C station's flags and the server's
HELLO check use the same numbers; ``workspace`` is per half-width).  ε is further required to be > 0."""


def samples_per_window(window: float, dt: float) -> int:
    """M, the samples of a decision window of ``window`` s at a sample period ``dt`` s (rounded): the one formula."""
    return int(round(window / dt))


def _in_range(name: str, v) -> None:
    lo, hi, unit = SETTING_RANGES[name]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and lo <= v <= hi):
        raise SettingsError(name, f"must be a number in [{lo:g}, {hi:g}]{' ' + unit if unit else ''}, got {v!r}")


@dataclass(frozen=True)
class Settings:
    """What a rig and its task fix for the whole loop (SI units; the defaults are the paper's rig)."""

    dt: float = 1e-3
    """Sample period of the consoles and the loop (s): the paper's 1 kHz."""
    window: float = 1.0
    """Decision window (s): one agent decision per window (the paper's 1 s)."""
    rmse_limit: float = 0.002
    """ε, the expert's RMSE threshold on each window's deviation (m); the paper's 0.2 cm of scenario I."""
    max_authority: float = 1.0
    """ζ, the instructor's cap on the trainee's authority (Eq. 6)."""
    rate_limit: float = 1.0
    """Largest increase of the authority per second (1/s): a full handover takes at least 1 s."""
    continuity: ContinuityConfig = field(default_factory=ContinuityConfig)
    """The command-continuity contract (how fast ω may move the command) and the trainee bounds it rests on."""
    workspace: tuple[float, float, float] = (0.12, 0.12, 0.12)
    """Half-widths of the consoles' workspace box around their origin (m); a sample outside it is unusable."""
    decision_timeout: float = 0.1
    """No decision this long into a window: the station applies the expert alone for the rest of it (s)."""
    server_timeout: float = 5.0
    """No authentic datagram from the server this long: the station goes expert-only to the end (s)."""

    def __post_init__(self) -> None:
        for name in ("dt", "window", "rmse_limit", "max_authority", "rate_limit", "decision_timeout",
                     "server_timeout"):
            _in_range(name, getattr(self, name))
        if not self.rmse_limit > 0:
            raise SettingsError("rmse_limit", f"must be > 0 (m), got {self.rmse_limit!r}")
        if not isinstance(self.continuity, ContinuityConfig):
            raise SettingsError("continuity", f"must be a ContinuityConfig, got {type(self.continuity).__name__}")
        ws = tuple(self.workspace) if isinstance(self.workspace, (list, tuple)) else ()
        if len(ws) != 3:
            raise SettingsError("workspace", f"must be three half-widths (m), got {self.workspace!r}")
        for w in ws:
            _in_range("workspace", w)
        object.__setattr__(self, "workspace", tuple(float(w) for w in ws))
        if not self.window >= self.dt:
            raise SettingsError("window", f"must hold at least one sample period dt = {self.dt:g} s, "
                                          f"got {self.window:g} s")
        if not self.window / self.dt <= 10**6:
            raise SettingsError("window", f"holds at most 10^6 samples of dt, got {self.window / self.dt:.3g}")

    @functools.cached_property
    def window_samples(self) -> int:
        """M, the samples of one decision window: the window over the sample period, rounded (computed once: the
        settings are frozen, and the loop reads it several times a window)."""
        return samples_per_window(self.window, self.dt)

    @property
    def rate_hz(self) -> float:
        """The sample rate (Hz)."""
        return 1.0 / self.dt

    def differences(self, other: Settings, rel_tol: float = 1e-6, skip: tuple[str, ...] = ()) -> list[str]:
        """The settings in which ``other`` differs from these, each named with both values (empty: they agree).

        Numbers agree within a relative ``rel_tol`` (they travel as doubles); the contract and the box field by
        field; ``skip`` names settings left free (e.g. ``("rmse_limit",)`` for a rig that leaves ε to the task).
        """
        out = []
        for name, mine, theirs in _flat(self, other):
            if name in skip:
                continue
            if not math.isclose(mine, theirs, rel_tol=rel_tol, abs_tol=0.0):
                out.append(f"{name} {theirs:.6g} (here {mine:.6g})")
        return out


DEFAULT_SETTINGS = Settings()
"""The paper's rig (every default), frozen: what a setting defaults to wherever one is not given."""


def _flat(a: Settings, b: Settings):
    """(name, a's value, b's value) for every number of the block, the contract and the box expanded."""
    for f in fields(Settings):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if f.name == "continuity":
            for g in fields(ContinuityConfig):
                yield f"continuity.{g.name}", float(getattr(va, g.name)), float(getattr(vb, g.name))
        elif f.name == "workspace":
            for k, axis in enumerate("xyz"):
                yield f"workspace.{axis}", va[k], vb[k]
        else:
            yield f.name, float(va), float(vb)


def tighter_rmse_limit(own: float | None, session: float, owner: str) -> float:
    """The ε a safety layer applies: the session's, or the layer's own when that is tighter.

    A layer may tighten ε, never loosen it: an own ε above the session's is refused naming the layer.
    """
    if own is None:
        return session
    if own > session * (1 + 1e-12):
        raise ValueError(f"{owner}.rmse_limit {own:g} m would loosen the session's ε {session:g} m: a safety layer "
                         "may only tighten ε (give it no ε to use the session's)")
    return float(own)


def embeds_settings(*names: str):
    """Class decorator for a frozen dataclass with a ``settings: Settings`` field.

    Each of ``names`` (fields of :class:`Settings`) becomes a read-only attribute of the class
    (``cfg.dt`` is ``cfg.settings.dt``) and a keyword of its constructor and of
    :func:`dataclasses.replace`, applied over ``settings`` (the configs took these as their own fields
    before they embedded the block; the keywords keep that code working).  A bad value is refused
    naming the class and the field.
    """
    allowed = {f.name for f in fields(Settings)}
    unknown = set(names) - allowed
    if unknown:
        raise TypeError(f"not settings: {', '.join(sorted(unknown))}")

    def wrap(cls):
        init = cls.__init__
        sig = inspect.signature(init)
        own = {f.name: f for f in fields(cls)}
        if "settings" not in own:
            raise TypeError(f"{cls.__name__} has no settings field to embed the block in")

        def base(bound) -> Settings | None:
            if "settings" in bound.arguments:
                return bound.arguments["settings"]
            f = own["settings"]
            return f.default_factory() if f.default_factory is not MISSING else f.default

        @functools.wraps(init)
        def __init__(self, *args, **kwargs):
            given = {k: kwargs.pop(k) for k in names if k in kwargs}
            if given:
                bound = sig.bind_partial(self, *args, **kwargs)
                start = base(bound)
                if start is None:
                    start = cls.settings_base(bound.arguments) if hasattr(cls, "settings_base") else Settings()
                try:
                    bound.arguments["settings"] = replace(start, **given)
                except SettingsError as exc:
                    raise ValueError(f"{cls.__name__}.{exc.field} {exc.reason}") from None
                args, kwargs = bound.args[1:], bound.kwargs
            init(self, *args, **kwargs)

        def resolved(self) -> Settings:
            s = self.settings
            if s is None:  # a config whose settings default to another object's (an env's: its scenario's)
                s = cls.settings_base({f.name: getattr(self, f.name) for f in fields(cls)})
            return s

        cls.__init__ = __init__
        cls.resolved_settings = property(resolved, doc="The settings in force: ``settings``, or what its None stands "
                                                       "for.")
        for n in names:
            setattr(cls, n, property(lambda self, n=n: getattr(resolved(self), n),
                                     doc=f"The settings' ``{n}`` (:attr:`Settings.{n}`)."))
        return cls

    return wrap


def _with(obj, path: list[str], value):
    """``obj`` with the field at ``path`` (names, outermost first) replaced by ``value``."""
    head = path[0]
    return replace(obj, **{head: value if len(path) == 1 else _with(getattr(obj, head), path[1:], value)})


def _at(obj, path: list[str]):
    for name in path:
        obj = getattr(obj, name)
    return obj


def embeds_part(part: str, names: dict[str, str]):
    """Class decorator for a frozen dataclass whose field ``part`` holds a frozen dataclass of settings.

    Each key of ``names`` becomes a keyword of the constructor and of :func:`dataclasses.replace`, applied over
    the part at the path its value names (``"length_unit"``, or dotted into a nested part:
    ``"population.omega_range"``), and a read-only attribute reading it back.  The names a config took as its
    own fields before it was split into parts keep working this way, as :func:`embeds_settings` keeps the
    settings block's.  Stacked over :func:`embeds_settings` (outermost last), each takes its own keywords.
    """

    def wrap(cls):
        init = cls.__init__
        order = [f.name for f in fields(cls) if f.init]
        if part not in order:
            raise TypeError(f"{cls.__name__} has no field {part!r} to embed")
        spec = next(f for f in fields(cls) if f.name == part)
        index = order.index(part)

        @functools.wraps(init)
        def __init__(self, *args, **kwargs):
            given = {k: kwargs.pop(k) for k in names if k in kwargs}
            if given:
                positional = len(args) > index
                if part in kwargs:
                    base = kwargs[part]
                elif positional:
                    base = args[index]
                else:
                    base = spec.default_factory() if spec.default_factory is not MISSING else spec.default
                if not is_dataclass(base):
                    raise ValueError(f"{cls.__name__}.{part} must be a {spec.type} to set "
                                     f"{', '.join(sorted(given))} in, got {base!r}")
                for k, v in given.items():
                    base = _with(base, names[k].split("."), v)
                if positional:
                    args = args[:index] + (base,) + args[index + 1:]
                else:
                    kwargs[part] = base
            init(self, *args, **kwargs)

        cls.__init__ = __init__
        for k, path in names.items():
            steps = path.split(".")
            setattr(cls, k, property(lambda self, p=steps: _at(getattr(self, part), p), doc=f"``{part}.{path}``."))
        return cls

    return wrap

