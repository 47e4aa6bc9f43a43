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
from dataclasses import dataclass

import numpy as np

from shared_control.rtcore import as_doubles, ffi, lib

__all__ = ["WatchdogConfig", "InputWatchdog"]


@dataclass(frozen=True)
class WatchdogConfig:
    """Thresholds of the input watchdog."""

    dt: float = 1e-3
    """Nominal sample interval (s) when the watchdog is used on its own; in a session, the session's
    (:meth:`InputWatchdog.bind`)."""
    stale_timeout: float = 0.005
    """Longest time without a fresh sample before the console is stale (s)."""
    max_gap: float = 0.05
    """Largest forward jump of a time stamp accepted (s)."""
    workspace: tuple[float, float, float] = (0.12, 0.12, 0.12)
    """Half-widths of the console workspace box around its origin (m); Omega.3 reaches about ±0.08 m."""
    max_speed: float = 2.0
    """Fastest console motion accepted between two accepted samples (m/s); human hands peak near 1.5 m/s."""

    def __post_init__(self) -> None:
        if not (self.dt > 0 and self.stale_timeout >= self.dt and self.max_gap > self.dt):
            raise ValueError("WatchdogConfig needs dt > 0, stale_timeout >= dt and max_gap > dt (s)")
        if not (self.max_speed > 0 and math.isfinite(self.max_speed)):
            raise ValueError(f"WatchdogConfig.max_speed must be a positive speed in m/s, got {self.max_speed!r}")
        if len(self.workspace) != 3 or not all(w > 0 and math.isfinite(w) for w in self.workspace):
            raise ValueError("WatchdogConfig.workspace must be three positive half-widths (m)")


class _Console:
    """One console's watchdog state, held in the real-time core's ``dt_rt_console`` (shared with the C rules)."""

    def __init__(self, cfg: WatchdogConfig) -> None:
        self._c = ffi.new("dt_rt_console *")
        self._c.last_t = -math.inf
        self._cfg = ffi.new("dt_rt_watch_config *")
        self._cfg.dt, self._cfg.stale_timeout, self._cfg.max_gap = cfg.dt, cfg.stale_timeout, cfg.max_gap
        self._cfg.max_speed = cfg.max_speed
        self._cfg.workspace = list(cfg.workspace)
        self._info = ffi.new("double[2]")
        self._x = np.frombuffer(ffi.buffer(self._c.last_x), dtype=np.float64)

    @property
    def last_t(self) -> float:
        return self._c.last_t

    def check(self, t: np.ndarray, x: np.ndarray, tick0: int, cfg: WatchdogConfig, half: np.ndarray,
              name: str) -> tuple[np.ndarray, list[str]]:
        """The rules over a block: vectorised when the block is clean, else the core's rule per sample."""
        n = t.shape[0]
        ok = np.ones(n, dtype=bool)
        events: list[str] = []
        c = self._c
        finite = np.isfinite(x).all(axis=1) & np.isfinite(t)
        inside = np.all(np.abs(np.where(np.isfinite(x), x, 0.0)) <= half, axis=1)
        if n and finite.all() and inside.all():  # fast path: a clean block, strictly increasing, no jumps
            steps = np.diff(np.concatenate([[c.last_t], t]))
            first_ok = c.last_t == -math.inf or steps[0] <= cfg.max_gap
            if first_ok and np.all(steps[1:] > 0) and np.all(steps[1:] <= cfg.max_gap) and steps[0] > 0:
                prev = x[:1] if not c.has_last_x else self._x[None, :]
                moves = np.diff(np.concatenate([prev, x]), axis=0)
                gaps = np.concatenate([[tick0 - c.last_x_tick if c.has_last_x else 1], np.ones(n - 1)])
                if np.all(np.einsum("ij,ij->i", moves, moves) <= (cfg.max_speed * cfg.dt * gaps) ** 2):
                    c.last_t = float(t[-1])
                    c.last_fresh_tick = tick0 + n - 1
                    self._x[:] = x[-1]
                    c.has_last_x = 1
                    c.last_x_tick = tick0 + n - 1
                    return ok, events
        for k in range(n):
            event = self.check_one(float(t[k]), np.ascontiguousarray(x[k], dtype=np.float64), tick0 + k, name)
            if event is not None:
                ok[k] = False
                events.append(event)
        return ok, events

    def check_one(self, tk: float, x: np.ndarray, tick: int, name: str) -> str | None:
        """The core's rules (``dt_rt_watch_one``, C) on one sample; returns the event (unusable) or None."""
        if not (isinstance(x, np.ndarray) and x.dtype == np.float64 and x.flags.c_contiguous):
            x = np.ascontiguousarray(x, dtype=np.float64)
        last_t = self._c.last_t
        code = lib.dt_rt_watch_one(self._c, self._cfg, tk, as_doubles(x), tick, self._info)
        if code == lib.DT_RT_OK:
            return None
        a, b = self._info[0], self._info[1]
        if code == lib.DT_RT_NONFINITE:
            return f"{name}: non-finite sample"
        if code == lib.DT_RT_OUT_OF_ORDER:
            return f"{name}: out-of-order time stamp {tk:.6f} < {last_t:.6f}"
        if code == lib.DT_RT_STALE:
            return f"{name}: stale, no fresh sample for {a:.3f} s"
        if code == lib.DT_RT_TIME_JUMP:
            return f"{name}: time jump of {a:.3f} s"
        if code == lib.DT_RT_OUTSIDE:
            box = [round(float(self._cfg.workspace[k]), 4) for k in range(3)]
            return (f"{name}: outside the workspace at {np.round(np.asarray(x, float), 4).tolist()} m (the box is "
                    f"±{box} m around the console's origin: WatchdogConfig.workspace)")
        return f"{name}: position jump of {a * 1e3:.1f} mm in {b * 1e3:.0f} ms (max_speed {self._cfg.max_speed} m/s)"


class InputWatchdog:
    """The input watchdog as a session :class:`~shared_control.SafetyLayer`.

    Parameters
    ----------
    config : WatchdogConfig, optional
    """

    per_sample_guard = False
    """It screens samples but never bounds ω per sample (the loop skips its guard hooks)."""

    def __init__(self, config: WatchdogConfig | None = None) -> None:
        self.config = config or WatchdogConfig()
        self._half = np.asarray(self.config.workspace, dtype=float)
        self.reset()

    def bind(self, session_config) -> None:
        """Take the session's sample period: the session is the one source of dt (called when a session is built)."""
        if session_config.dt != self.config.dt:
            from dataclasses import replace

            self.config = replace(self.config, dt=session_config.dt,
                                  stale_timeout=max(self.config.stale_timeout, session_config.dt),
                                  max_gap=max(self.config.max_gap, 2.0 * session_config.dt))
            self.reset()

    def reset(self) -> None:
        """Forget both consoles' last samples (a new session starts)."""
        self._expert = _Console(self.config)
        self._trainee = _Console(self.config)
        self.tick = 0
        self.events = 0

    def screen(self, t_expert: np.ndarray, x_expert: np.ndarray, t_trainee: np.ndarray, x_trainee: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Masks of usable expert and trainee samples, and the events raised."""
        ok_e, ev_e = self._expert.check(np.asarray(t_expert, float), np.asarray(x_expert, float), self.tick,
                                        self.config, self._half, "expert")
        ok_t, ev_t = self._trainee.check(np.asarray(t_trainee, float), np.asarray(x_trainee, float), self.tick,
                                         self.config, self._half, "trainee")
        self.tick += len(t_expert)
        self.events += len(ev_e) + len(ev_t)
        return ok_e, ok_t, ev_e + ev_t

    def screen_one(self, t_expert: float, x_expert: np.ndarray, t_trainee: float, x_trainee: np.ndarray
                   ) -> tuple[bool, bool, list[str]]:
        """:meth:`screen` for one sample of each console (the core's rules, C; the live path)."""
        self.tick += 1
        tick = self.tick - 1
        ev_e = self._expert.check_one(float(t_expert), x_expert, tick, "expert")
        ev_t = self._trainee.check_one(float(t_trainee), x_trainee, tick, "trainee")
        events = [e for e in (ev_e, ev_t) if e is not None]
        self.events += len(events)
        return ev_e is None, ev_t is None, events

    def decide(self, proposed: float, previous: float, ctx) -> tuple[float, dict]:
        """No bound at decisions: the watchdog screens samples only."""
        return proposed, {}

    def guard(self, omega: np.ndarray, ctx) -> np.ndarray:
        """No per-sample guarding: ω returned unchanged."""
        return omega

    def guard_one(self, omega: float, expert, trainee, reference, sample_in_window: int, window_samples: int,
                  rmse_limit: float, **kw) -> float:
        """:meth:`guard` for one sample: ω unchanged."""
        return omega
