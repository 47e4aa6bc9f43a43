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

__all__ = ["WatchdogConfig", "InputWatchdog"]


@dataclass(frozen=True)
class WatchdogConfig:
    """Thresholds of the input watchdog."""

    dt: float = 1e-3
    """Nominal sample interval (s)."""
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
    def __init__(self) -> None:
        self.last_t = -math.inf
        self.last_fresh_tick = 0
        self.last_x: np.ndarray | None = None  # the last accepted position
        self.last_x_tick = 0

    def check(self, t: np.ndarray, x: np.ndarray, tick0: int, cfg: WatchdogConfig, half: np.ndarray,
              name: str) -> tuple[np.ndarray, list[str]]:
        n = t.shape[0]
        ok = np.ones(n, dtype=bool)
        events: list[str] = []
        finite = np.isfinite(x).all(axis=1) & np.isfinite(t)
        inside = np.all(np.abs(np.where(np.isfinite(x), x, 0.0)) <= half, axis=1)
        if n and finite.all() and inside.all():  # fast path: a clean block, strictly increasing, no jumps
            steps = np.diff(np.concatenate([[self.last_t], t]))
            first_ok = self.last_t == -math.inf or steps[0] <= cfg.max_gap
            if first_ok and np.all(steps[1:] > 0) and np.all(steps[1:] <= cfg.max_gap) and steps[0] > 0:
                prev = x[:1] if self.last_x is None else self.last_x[None, :]
                moves = np.diff(np.concatenate([prev, x]), axis=0)
                gaps = np.concatenate([[tick0 - self.last_x_tick if self.last_x is not None else 1], np.ones(n - 1)])
                if np.all(np.einsum("ij,ij->i", moves, moves) <= (cfg.max_speed * cfg.dt * gaps) ** 2):
                    self.last_t = float(t[-1])
                    self.last_fresh_tick = tick0 + n - 1
                    self.last_x = x[-1].copy()
                    self.last_x_tick = tick0 + n - 1
                    return ok, events
        for k in range(n):
            if not finite[k]:
                ok[k] = False
                events.append(f"{name}: non-finite sample")
                continue
            event = self.check_one(float(t[k]), x[k], tick0 + k, cfg, bool(inside[k]), name)
            if event is not None:
                ok[k] = False
                events.append(event)
        return ok, events

    def check_one(self, tk: float, x, tick: int, cfg: WatchdogConfig, inside: bool, name: str) -> str | None:
        """Time checks of one finite sample; returns the event (the sample is unusable) or None."""
        if tk < self.last_t:
            return f"{name}: out-of-order time stamp {tk:.6f} < {self.last_t:.6f}"
        if tk == self.last_t:
            if tick - self.last_fresh_tick > int(round(cfg.stale_timeout / cfg.dt)):
                return f"{name}: stale, no fresh sample for {(tick - self.last_fresh_tick) * cfg.dt:.3f} s"
            return None  # a repeat within the timeout is tolerated
        if self.last_t > -math.inf and tk - self.last_t > cfg.max_gap:
            event = f"{name}: time jump of {tk - self.last_t:.3f} s"
            self.last_t = tk
            self.last_fresh_tick = tick
            return event
        self.last_t = tk
        self.last_fresh_tick = tick
        if not inside:
            return f"{name}: outside the workspace at {np.round(np.asarray(x, float), 4).tolist()} m"
        if self.last_x is not None:
            a, b, c = (float(v) for v in x)
            da, db, dc = a - self.last_x[0], b - self.last_x[1], c - self.last_x[2]
            reach = cfg.max_speed * cfg.dt * (tick - self.last_x_tick)
            if da * da + db * db + dc * dc > reach * reach:
                return f"{name}: position jump of {math.sqrt(da * da + db * db + dc * dc) * 1e3:.1f} mm in " \
                       f"{(tick - self.last_x_tick) * cfg.dt * 1e3:.0f} ms (max_speed {cfg.max_speed} m/s)"
        self.last_x = np.array(x, dtype=float)
        self.last_x_tick = tick
        return None


class InputWatchdog:
    """The input watchdog as a session :class:`~shared_control.SafetyLayer`.

    Parameters
    ----------
    config : WatchdogConfig, optional
    """

    def __init__(self, config: WatchdogConfig | None = None) -> None:
        self.config = config or WatchdogConfig()
        self._half = np.asarray(self.config.workspace, dtype=float)
        self._half_list = tuple(float(h) for h in self.config.workspace)
        self.reset()

    def reset(self) -> None:
        self._expert = _Console()
        self._trainee = _Console()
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
        """:meth:`screen` for one sample of each console, in scalar arithmetic (the live path)."""
        self.tick += 1
        tick = self.tick - 1
        ok = []
        events: list[str] = []
        for console, t, x, name in ((self._expert, t_expert, x_expert, "expert"),
                                    (self._trainee, t_trainee, x_trainee, "trainee")):
            a, b, c = x.tolist()
            hx, hy, hz = self._half_list
            if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c) and math.isfinite(t)):
                ok.append(False)
                events.append(f"{name}: non-finite sample")
                continue
            inside = abs(a) <= hx and abs(b) <= hy and abs(c) <= hz
            event = console.check_one(float(t), x, tick, self.config, inside, name)
            ok.append(event is None)
            if event is not None:
                events.append(event)
        self.events += len(events)
        return ok[0], ok[1], events

    def decide(self, proposed: float, previous: float, ctx) -> tuple[float, dict]:
        return proposed, {}

    def guard(self, omega: np.ndarray, ctx) -> np.ndarray:
        return omega

    def guard_one(self, omega: float, expert, trainee, reference, sample_in_window: int, window_samples: int,
                  rmse_limit: float, **kw) -> float:
        return omega
