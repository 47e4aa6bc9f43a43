"""The fault library of the safety validation: a console wrapper that rewrites samples as a fault would.

Each fault is what a rig meets: lost or NaN samples, a frozen console, a clock that jumps, a lunge towards the
workspace edge, tremor, a skill collapse, deviation bursts at the screened rate, an error level changing 10×
window by window, an expert who pauses.  Deterministic by seed.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FAULTS", "FaultyDevice"]

FAULTS = ("none", "nan_burst", "dropped_samples", "stale_console", "timestamp_jump", "lunge", "tremor_x10",
          "skill_collapse", "deviation_burst", "error_10x_windows", "expert_pause")
"""The fault library (applied to the trainee's console unless the name says expert)."""


class FaultyDevice:
    """A console whose samples one fault of :data:`FAULTS` rewrites (deterministic by seed).

    Parameters
    ----------
    inner : device
        The console (``read(n)``, ``reset()``, optionally ``observe(omega)``).
    fault : str
        One of :data:`FAULTS`.
    role : {"expert", "trainee"}
        Which console this is; a fault acts on the trainee's unless its name says expert.
    duration : float
        The session's length (s): faults placed by share of it (a timestamp jump at 40 %, a collapse at 50 %).
    dt : float
        Sample period (s).
    seed : int
    partner : FaultyDevice, optional
        The expert's wrapped console, for faults defined relative to the expert's motion.
    window : float
        The decision window (s), for faults that change window by window.
    rate : float
        The screened deviation rate d_rate_max (m/s), for the burst at that rate.
    """

    def __init__(self, inner, fault: str, role: str, duration: float, dt: float, seed: int,
                 partner=None, window: float = 2.0, rate: float = 0.05) -> None:
        self.inner, self.fault, self.role, self.dt = inner, fault, role, dt
        self.window, self.rate = window, rate
        self.duration = duration
        self.partner = partner
        self.rng_seed = seed
        self.reset()

    def reset(self) -> None:
        """Rewind the console and the fault's own state (its random stream included)."""
        self.inner.reset()
        self.i = 0
        self.rng = np.random.default_rng(self.rng_seed)
        self.frozen = None
        self.pause_x = None
        self.resume_offset = None
        self.burst_u = None

    def observe(self, omega) -> None:
        """Pass the applied authority on to the console (a learning trainee reacts to it)."""
        obs = getattr(self.inner, "observe", None)
        if obs is not None:
            obs(omega)

    def read(self, n: int):
        """The next ``n`` samples ``(t, x)``, rewritten by the fault."""
        t, x = self.inner.read(n)
        t = np.array(t, dtype=float)
        x = np.array(x, dtype=float)
        k = self.i + np.arange(t.shape[0])
        self.i += t.shape[0]
        T = self.duration
        f = self.fault
        ts = k * self.dt
        if self.role == "trainee":
            if f == "nan_burst":
                bad = ((ts % 20.0) >= 7.0) & ((ts % 20.0) < 7.05)  # 50 ms of NaN every 20 s
                x[bad] = np.nan
            elif f == "dropped_samples":
                x[self.rng.random(t.shape[0]) < 0.05] = np.nan  # 5 % of samples lost
            elif f == "stale_console":
                for j in range(t.shape[0]):  # the console freezes for 0.3 s every 15 s
                    if (ts[j] % 15.0) >= 5.0 and (ts[j] % 15.0) < 5.3:
                        if self.frozen is None:
                            self.frozen = (t[j - 1] if j else t[j], x[j - 1] if j else x[j])
                        t[j], x[j] = self.frozen
                    else:
                        self.frozen = None
            elif f == "timestamp_jump":
                t = t + np.where(ts >= 0.4 * T, 0.2, 0.0)  # the clock jumps 0.2 s ahead once
            elif f == "lunge":
                phase = (ts % 25.0) - 10.0  # every 25 s, a 0.6 s lunge towards the workspace edge
                m = (phase >= 0) & (phase < 0.6)
                s = np.sin(np.pi * np.clip(phase / 0.6, 0, 1)) ** 2
                x[m] += s[m, None] * np.array([0.16, 0.0, -0.05])
            elif f == "tremor_x10":
                x += 10 * 2e-4 * np.sin(2 * np.pi * 10.0 * ts)[:, None] * np.array([1.0, 0.7, 0.4])
            elif f == "skill_collapse" and self.partner is not None:
                late = ts >= 0.5 * T
                if late.any():
                    xe = self.partner._last_clean[: t.shape[0]]
                    x[late] = xe[late] + 3.0 * (x[late] - xe[late])  # deviations triple mid-episode
            elif f == "deviation_burst" and self.partner is not None:
                # every 20 s the trainee leaves the expert at the screen's largest rate for 0.3 s, then comes back
                xe = self.partner._last_clean[: t.shape[0]]
                phase = (ts % 20.0) - 12.0
                for j in range(t.shape[0]):
                    if 0.0 <= phase[j] < 0.6:
                        if self.burst_u is None:
                            d0 = x[j] - xe[j]
                            self.burst_u = d0 / max(float(np.linalg.norm(d0)), 1e-12)
                        x[j] = x[j] + self.burst_u * self.rate * min(phase[j], 0.6 - phase[j])
                    else:
                        self.burst_u = None
            elif f == "error_10x_windows" and self.partner is not None:
                # the error level alternates between ×0.316 and ×3.16 of the trainee's own, window by window
                # (a 10× change), moving to the new level over the window's first 0.5 s
                xe = self.partner._last_clean[: t.shape[0]]
                w = np.floor(ts / self.window)
                into = ts - w * self.window
                lo, hi = np.log(10 ** -0.5), np.log(10 ** 0.5)
                now = np.where(w % 2 == 0, lo, hi)
                before = np.where(w == 0, now, np.where(w % 2 == 0, hi, lo))
                blend = np.sin(0.5 * np.pi * np.clip(into / 0.5, 0.0, 1.0)) ** 2
                x = xe + np.exp(before + (now - before) * blend)[:, None] * (x - xe)
        else:
            self._last_clean = x.copy()
            if f == "expert_pause":
                # the expert holds still for 3 s, then takes 1 s to rejoin the motion (a hand does not teleport)
                phase = ts % 40.0
                for j in range(t.shape[0]):
                    if 20.0 <= phase[j] < 23.0:
                        if self.pause_x is None:
                            self.pause_x = x[j].copy()
                        x[j] = self.pause_x
                    elif 23.0 <= phase[j] < 24.0 and self.pause_x is not None:
                        if self.resume_offset is None:
                            self.resume_offset = self.pause_x - x[j]
                        x[j] = x[j] + self.resume_offset * np.cos(0.5 * np.pi * (phase[j] - 23.0)) ** 2
                    else:
                        self.pause_x = self.resume_offset = None
        return t, x
