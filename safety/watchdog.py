"""The input watchdog: no bad console sample reaches the robot.

Checks each sample of both consoles:

* **non-finite** — NaN or ±inf in time or position;
* **out of order** — a time stamp earlier than the last accepted one;
* **stale** — no fresh sample (a strictly newer time stamp) for longer than
  ``stale_timeout``; a console that repeats its last sample is stale;
* **time jump** — a time stamp more than ``max_gap`` ahead of the previous one;
* **out of workspace** — a position outside the console's workspace box;
* **position jump** — a move from the last accepted position faster than
  ``max_speed`` over the time since it (a glitch: no hand moves a console
  6 cm in a millisecond).

A bad *trainee* sample is screened: the session holds the trainee's last
usable deviation and, after ``ContinuityConfig.bridge_samples`` bad samples in
a row, ramps ω down within the command-continuity contract (never a step).
Every bad sample is an event in the log.  A bad *expert* sample makes the
session hold the last safe command and stop cleanly with the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from rtcore import as_doubles, ffi, lib
from shared_control.core import event_message
from shared_control.settings import DEFAULT_SETTINGS

__all__ = ["WatchdogConfig", "InputWatchdog"]


@dataclass(frozen=True)
class WatchdogConfig:
    """Thresholds of the input watchdog."""

    dt: float | None = None
    """Nominal sample interval (s); None: the session's (or the paper's rig's when the watchdog is used on its
    own)."""
    stale_timeout: float = 0.005
    """Longest time without a fresh sample before the console is stale (s)."""
    max_gap: float = 0.05
    """Largest forward jump of a time stamp accepted (s)."""
    workspace: tuple[float, float, float] | None = None
    """Half-widths of the console workspace box around its origin (m); None: the session's settings' box
    (Omega.3 reaches about ±0.08 m)."""
    max_speed: float = 2.0
    """Fastest console motion accepted between two accepted samples (m/s); human hands peak near 1.5 m/s."""

    def __post_init__(self) -> None:
        dt = DEFAULT_SETTINGS.dt if self.dt is None else self.dt
        if not (dt > 0 and self.stale_timeout >= dt and self.max_gap > dt):
            raise ValueError("WatchdogConfig needs dt > 0, stale_timeout >= dt and max_gap > dt (s)")
        if not (self.max_speed > 0 and math.isfinite(self.max_speed)):
            raise ValueError(f"WatchdogConfig.max_speed must be a positive speed in m/s, got {self.max_speed!r}")
        ws = self.workspace
        if ws is not None and (len(ws) != 3 or not all(w > 0 and math.isfinite(w) for w in ws)):
            raise ValueError("WatchdogConfig.workspace must be three positive half-widths (m)")

    def for_session(self, settings) -> WatchdogConfig:
        """These thresholds at a session's settings: its sample period and, unless this config has its own, its
        workspace box (the timeouts at least one and two sample periods)."""
        return replace(self, dt=settings.dt, stale_timeout=max(self.stale_timeout, settings.dt),
                       max_gap=max(self.max_gap, 2.0 * settings.dt),
                       workspace=settings.workspace if self.workspace is None else self.workspace)


def _message(name: str, code: int, info, x, cfg: WatchdogConfig) -> str:
    box = DEFAULT_SETTINGS.workspace if cfg.workspace is None else cfg.workspace
    return event_message(name, code, info, x, box, cfg.max_speed)


class InputWatchdog:
    """The input watchdog: a rule of the real-time core (:class:`~shared_control.contracts.CoreRule`).

    In a session its rules run in the session's core (``dt_rt_watch_one``, C, on every sample of both
    consoles): :meth:`attach` switches them on there at the session's sample period and workspace box.
    On its own, :meth:`screen` and :meth:`screen_one` run the same rules on the watchdog's own state.

    Parameters
    ----------
    config : WatchdogConfig, optional
    """

    def __init__(self, config: WatchdogConfig | None = None) -> None:
        self.config = config or WatchdogConfig()
        self._core = None
        self._own = (ffi.new("dt_rt_console *"), ffi.new("dt_rt_console *"), ffi.new("dt_rt_watch_config *"))
        self._expert, self._trainee, self._cfg = self._own
        self._write_config(self.config.for_session(DEFAULT_SETTINGS) if self.config.dt is None else self.config)
        self._info = ffi.new("double[2]")
        self.reset()

    def _write_config(self, cfg: WatchdogConfig) -> None:
        c = self._cfg
        c.dt, c.stale_timeout, c.max_gap, c.max_speed = cfg.dt, cfg.stale_timeout, cfg.max_gap, cfg.max_speed
        c.workspace = list(DEFAULT_SETTINGS.workspace if cfg.workspace is None else cfg.workspace)
        self._active = cfg

    def attach(self, core) -> None:
        """Run as a rule of a session's core (:class:`~shared_control.core.SessionCore`), at the session's sample
        period and workspace box (unless this watchdog has a box of its own); its state is the core's from now on."""
        cfg = self.config.for_session(core.config.settings)
        core.attach_watchdog(cfg.stale_timeout, cfg.max_gap, cfg.max_speed, cfg.workspace)
        self._expert, self._trainee, self._cfg = core.consoles()
        self._active = cfg
        self.config = cfg
        self._core = core  # (keeps the core's memory alive while its consoles are read through this layer)
        self.reset()

    def reset(self) -> None:
        """Forget both consoles' last samples (a new session starts)."""
        for con in (self._expert, self._trainee):
            con.last_t = -math.inf
            con.last_fresh_tick = con.last_x_tick = 0
            con.has_last_x = 0
            con.last_x = [0.0, 0.0, 0.0]
        self.tick = 0
        self.events = 0

    def _check(self, con, t: np.ndarray, x: np.ndarray, name: str) -> tuple[np.ndarray, list[str]]:
        """The core's rules over one console's block (``dt_rt_watch_rows``, C): usable mask and events."""
        n = t.shape[0]
        t = np.ascontiguousarray(t, dtype=np.float64)
        x = np.ascontiguousarray(x, dtype=np.float64).reshape(n, 3)
        codes, info = np.empty(n, dtype=np.intc), np.empty((n, 2))
        lib.dt_rt_watch_rows(con, self._cfg, n, as_doubles(t), as_doubles(x), self.tick,
                             ffi.cast("int *", ffi.from_buffer(codes)), as_doubles(info))
        ok = codes == lib.DT_RT_OK
        events = [_message(name, int(codes[j]), info[j], x[j], self._active) for j in np.flatnonzero(~ok).tolist()]
        return ok, events

    def screen(self, t_expert: np.ndarray, x_expert: np.ndarray, t_trainee: np.ndarray, x_trainee: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Masks of usable expert and trainee samples, and the events raised (the core's rules, C)."""
        ok_e, ev_e = self._check(self._expert, np.asarray(t_expert, float), np.asarray(x_expert, float), "expert")
        ok_t, ev_t = self._check(self._trainee, np.asarray(t_trainee, float), np.asarray(x_trainee, float), "trainee")
        self.tick += len(t_expert)
        self.events += len(ev_e) + len(ev_t)
        return ok_e, ok_t, ev_e + ev_t

    def screen_one(self, t_expert: float, x_expert: np.ndarray, t_trainee: float, x_trainee: np.ndarray
                   ) -> tuple[bool, bool, list[str]]:
        """:meth:`screen` for one sample of each console (the core's rules, C)."""
        events = []
        oks = []
        for con, t, x, name in ((self._expert, t_expert, x_expert, "expert"),
                                (self._trainee, t_trainee, x_trainee, "trainee")):
            x = np.ascontiguousarray(x, dtype=np.float64)
            code = lib.dt_rt_watch_one(con, self._cfg, float(t), as_doubles(x), self.tick, self._info)
            oks.append(code == lib.DT_RT_OK)
            if code != lib.DT_RT_OK:
                events.append(_message(name, code, self._info, x, self._active))
        self.tick += 1
        self.events += len(events)
        return oks[0], oks[1], events
