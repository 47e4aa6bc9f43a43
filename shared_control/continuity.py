"""Command continuity (bumpless authority transfer): the fused command X_R never jumps.

Every change of the trainee's authority moves the command by
:math:`\\Delta\\omega\\,(X_T - X_E)`, so a change made in one sample is a jump
of the robot.  The loop therefore changes ω only within the **continuity
contract**, per sample of period dt:

.. math::

    \\lVert X_R(t) - X_R(t-dt) \\rVert \\le \\lVert X_{ref}(t) - X_{ref}(t-dt) \\rVert + v_{max}\\,dt
    \\qquad \\text{(velocity)}

    \\lVert \\delta(t) - \\delta(t-dt) \\rVert \\le a_{max}\\,dt^2, \\quad
    \\delta(t) = (\\omega_t - \\omega_{t-1})\\,D_t \\qquad \\text{(acceleration of the authority's share)}

with D = X_T − X_E the deviation the command is fused with.  It holds **by
construction** given two screened bounds on the trainee (:class:`DeviationScreen`):
the per-sample step ``‖D_t − D_{t−1}‖ ≤ s dt`` (s = ``step_max``) and the
slow growth ``‖D_j‖ ≤ ‖D_i‖ + b + g (j − i) dt`` (g = ``d_rate_max``,
b = ``d_band``).  Proof of the velocity part: with E = X_E − X_ref,

.. math::

    X_R - X_{ref} = E + \\omega D, \\quad
    \\lVert \\Delta X_R \\rVert \\le \\lVert \\Delta X_{ref} \\rVert + \\lVert \\Delta E \\rVert
      + \\omega_{t-1} \\lVert \\Delta D_t \\rVert + |\\Delta \\omega_t| \\lVert D_t \\rVert
      \\le \\lVert \\Delta X_{ref} \\rVert + \\lVert \\Delta E \\rVert + s\\,dt + (v_{max} - s)\\,dt,

because :func:`step_authority` keeps ``|Δω_t| ‖D_t‖ ≤ (v_max − s) dt``; ΔE = 0
against the expert (against a desired trajectory it is the expert's own drift).
The acceleration part: ``δ_t − δ_{t−1} = Δ²ω_t D_t + Δω_{t−1} ΔD_t``, and the
step keeps ``|Δ²ω_t| ‖D_t‖ ≤ a dt²/2`` and ``|Δω| ≤ a dt / (2 s)``, so the sum is
≤ a dt².  The budget guard's reserve for a ramp-down is :func:`rampdown_bound`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

import rtcore as _rt
from rtcore import ffi as _ffi
from rtcore import lib as _lib

__all__ = ["ContinuityConfig", "CONTRACT_RANGES", "require_positive", "step_authority", "c_contract",
           "rampdown_bound", "rampdown_spend", "rampdown_plan", "screen_clean", "DeviationScreen", "command_steps",
           "takeover_time"]

CONTRACT_RANGES: dict[str, tuple[float, float, str]] = {
    "v_max": (1e-6, 100.0, "m/s"),
    "a_max": (1e-6, 1e6, "m/s²"),
    "step_max": (1e-6, 100.0, "m/s"),
    "d_rate_max": (1e-6, 100.0, "m/s"),
    "d_band": (0.0, 1.0, "m"),
    "bridge_samples": (0, 10**6, "samples"),
}
"""The closed range of each field of the contract (the station's flags and the server's HELLO check use them)."""


@dataclass(frozen=True)
class ContinuityConfig:
    """The command-continuity contract of a rig and the trainee bounds it rests on."""

    v_max: float = 0.25
    """Largest speed of the command beyond the reference's own (m/s); ISO 10218-1's reduced speed."""
    a_max: float = 10.0
    """Largest acceleration of the authority's share of the command (m/s²)."""
    step_max: float = 0.15
    """Largest per-sample speed of the deviation X_T − X_E accepted (m/s); a faster step is screened."""
    d_rate_max: float = 0.075
    """Largest sustained growth rate of ‖X_T − X_E‖ beyond the noise band (m/s); faster growth is screened.

    0.075 accepts every sample of the paper's seven trainees (III-1's deviation grows at up to 8.8 cm/s over
    10 ms; at 0.05 it was screened from its 57th window on)."""
    d_band: float = 5e-4
    """Noise band on ‖X_T − X_E‖ above its rate-limited envelope (m)."""
    bridge_samples: int = 5
    """Consecutive screened trainee samples bridged by holding the deviation before the authority decays."""

    def __post_init__(self) -> None:
        require_positive(self, ("v_max", "a_max", "step_max", "d_rate_max"), "ContinuityConfig")
        for name, (lo, hi, unit) in CONTRACT_RANGES.items():
            v = getattr(self, name)
            if isinstance(v, (int, float)) and not isinstance(v, bool) and not lo <= v <= hi:
                raise ValueError(f"ContinuityConfig.{name} must lie in [{lo:g}, {hi:g}] {unit}, got {v!r}")
        if not self.step_max < self.v_max:
            raise ValueError(f"ContinuityConfig.step_max ({self.step_max} m/s) must be below v_max "
                             f"({self.v_max} m/s): the authority needs the difference to move")
        if not (math.isfinite(self.d_band) and self.d_band >= 0):
            raise ValueError(f"ContinuityConfig.d_band must be a finite number >= 0 (m), got {self.d_band!r}")
        if int(self.bridge_samples) != self.bridge_samples or self.bridge_samples < 0:
            raise ValueError(f"ContinuityConfig.bridge_samples must be an integer >= 0, got {self.bridge_samples!r}")

    @property
    def authority_speed(self) -> float:
        """v_max − step_max: the share of the speed limit left to authority changes (m/s)."""
        return self.v_max - self.step_max


def require_positive(obj, names, owner: str, error=ValueError) -> None:
    """Refuse (``error``) the first of ``obj``'s fields ``names`` that is not a finite number > 0, naming it."""
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise error(f"{owner}.{name} must be a finite number > 0, got {v!r}")


def step_authority(omega: float, speed: float, target: float, d: float, dt: float, cfg: ContinuityConfig,
                   rate_limit: float) -> tuple[float, float]:
    """One sample of ω towards ``target`` within the continuity contract; returns ``(ω_t, Δω_t)``.

    ``speed`` is the previous sample's Δω.  The speed towards the target rises by at most α per sample,
    never exceeds the velocity cap (and ``rate_limit·dt`` when rising: Eq. (6)'s rate limit), and brakes
    (along the curve of a deceleration α/2) so that it is back to ≤ α when the target is reached:

    .. math:: |\\Delta\\omega| \\le \\min\\Big(\\frac{(v_{max} - s)\\,dt}{\\lVert D\\rVert}, \\frac{a\\,dt}{2 s}\\Big),
              \\quad |\\Delta^2\\omega| \\le \\alpha = \\frac{a\\,dt^2}{2\\lVert D\\rVert}

    The one implementation is the real-time core's (``dt_rt_step_authority``, C).
    """
    delta = _ffi.new("double *")
    w = _lib.dt_rt_step_authority(omega, speed, target, d, dt, c_contract(cfg), rate_limit, delta)
    return w, delta[0]


@functools.lru_cache(maxsize=64)
def c_contract(cfg: ContinuityConfig):
    """The core's ``dt_rt_contract *`` for a (frozen) configuration, built once per configuration."""
    return _rt.contract(cfg)


def rampdown_bound(omega: float, speed: float, d: float, dt: float, cfg: ContinuityConfig
                   ) -> tuple[float, float, float]:
    """Worst case of a ramp-down of ω to 0 started now: ``(T, d̂_0, d̂_1)``, samples and deviation coefficients.

    For any trainee path within the screened bounds, :func:`step_authority` takes ω from ``omega``
    (moving at ``speed``) to 0 within T samples, and the deviation at the j-th of them obeys
    ``‖D_j‖ ≤ d̂_0 + d̂_1 j`` with ``d̂_0 = d + b``, ``d̂_1 = g dt``.  T is a super-solution of
    ``T = N(d̂(T))``: with d̂ = d + b + g T dt the caps are at least

    .. math:: V = \\min\\Big(\\frac{(v-s)dt}{\\hat d}, \\frac{a dt}{2s}\\Big), \\quad
              \\alpha = \\frac{a dt^2}{2 \\hat d}, \\quad
              N = \\frac{u}{\\alpha} + 1 + \\begin{cases} \\sqrt{6L/\\alpha} & L \\le 1.5 V^2/\\alpha \\\\
                  L/V + 1.5 V/\\alpha & \\text{else} \\end{cases} + 3

    (L: ω plus the overshoot while a rising speed u is braked), and N is increasing in d̂, so
    the least fixed point, the true bound, lies below any T with N(T) ≤ T.  ``T = inf`` when no
    such T was found (the offset cannot be brought down against the growth).  The core's rule
    (``dt_rt_rampdown_bound``, C).
    """
    T, d0, g = _ffi.new("double *"), _ffi.new("double *"), _ffi.new("double *")
    _lib.dt_rt_rampdown_bound(float(omega), float(speed), float(d), float(dt), c_contract(cfg), T, d0, g)
    return T[0], d0[0], g[0]


def rampdown_spend(omega: float, speed: float, d: float, n: float, dt: float, cfg: ContinuityConfig
                   ) -> tuple[float, float]:
    """Upper bound of Σ ‖ω_j D_j‖² over the first min(n, T) samples of a ramp-down started now, and T.

    ``ω_j ≤ ω + overshoot`` and ``‖D_j‖ ≤ d̂_0 + d̂_1 j`` give
    ``Σ_{j=1}^{k} ω̄² (d̂_0 + d̂_1 j)²`` in closed form (k = min(n, T)).  The core's (``dt_rt_rampdown_spend``).
    """
    T = _ffi.new("double *")
    spend = _lib.dt_rt_rampdown_spend(float(omega), float(speed), float(d), float(n), float(dt), c_contract(cfg), T)
    return spend, T[0]


def rampdown_plan(omega: float, speed: float, d: float, n: float, dt: float, cfg: ContinuityConfig
                  ) -> tuple[float, float, float, float]:
    """The planned ramp-down from ``(omega, speed)`` at deviation ``d``: ``(length, in_window, total, d_hat)``.

    ω is stepped to 0 by :func:`step_authority`'s rule at the constant worst-case deviation
    ``d̂ = d + b + g T`` (T from :func:`rampdown_bound`).  The caps at d̂ are the tightest of any deviation
    ≤ d̂, so the ramp keeps the contract whatever the trainee does within the screened bounds, and its
    spend is at most

    .. math:: \\sum_{j=1}^{L} \\omega_j^2 (d + b + g\\,j\\,dt)^2

    with ω_j the planned values, not their starting value: a third or so of :func:`rampdown_spend`'s bound
    for a straight descent.  ``in_window`` sums the first ``min(n, L)`` samples, ``total`` all ``L``; a
    ramp longer than ``DT_RT_PLAN_MAX`` (512) samples gets :func:`rampdown_spend`'s bound (constant time).
    The core's rule (``dt_rt_rampdown_plan``, C), which the budget guard's reserve is.
    """
    a, b, c = _ffi.new("double *"), _ffi.new("double *"), _ffi.new("double *")
    length = _lib.dt_rt_rampdown_plan(float(omega), float(speed), float(d), float(n), float(dt), c_contract(cfg),
                                      a, b, c)
    return length, a[0], b[0], c[0]


def screen_clean(deviation: np.ndarray, dt: float, cfg: ContinuityConfig) -> bool:
    """Whether the deviation screen accepts every sample of the path ``deviation`` (n, 3) from a fresh start, the
    authority away from rest: a trainee the rig takes without bridging (``dt_rt_screen_clean``, C)."""
    D = np.ascontiguousarray(deviation, dtype=np.float64)
    n = D.shape[0]
    return _lib.dt_rt_screen_clean(c_contract(cfg), float(dt), n, _rt.as_doubles(D)) == n


class DeviationScreen:
    """Screens the trainee's deviation D = X_T − X_E against the continuity bounds and bridges gaps.

    A usable trainee sample is accepted when its deviation is within ``step_max·dt`` of the
    deviation used at the last sample and its norm within ``d_band`` above the envelope
    ``h_t = min(h_{t−1} + g dt, ‖D_t‖)`` (which rises at most at g = ``d_rate_max``); while
    the authority is 0 and at rest, and at the session's very first sample, any usable sample
    is accepted (the offset is then 0, or there is no earlier command to jump from).  A first
    sample that is unusable starts the held deviation at 0, like any later bridged one.  A rejected
    or unusable sample is **bridged**: the last used deviation is held, so the command keeps its
    offset from the expert.  After ``bridge_samples``
    consecutive bridged samples the session's authority decays to 0 within the contract
    (:attr:`faulted`); the first accepted sample clears the fault.

    The used deviations obey both bounds by construction: the step between them is 0
    (held) or ≤ s dt (accepted), and every accepted norm is ≤ ``h_{t−1} + g dt + b``.
    """

    def __init__(self, config: ContinuityConfig, dt: float, state=None) -> None:
        self.config = config
        self.dt = float(dt)
        # the state lives in the core's struct: its own, or a core's (``state``, a ``dt_rt_screen *``)
        self._c = _ffi.new("dt_rt_screen *") if state is None else state
        self._changed = _ffi.new("int *")
        self.d = np.frombuffer(_ffi.buffer(self._c.d), dtype=np.float64)  # the deviation used at the last sample
        self.reset()

    def reset(self) -> None:
        """Start afresh: no deviation held, the envelope at rest, no fault."""
        self.d[:] = 0.0
        self.h = 0.0
        self.bridged = 0
        self.faulted = False
        self.started = False

    h = property(lambda self: self._c.h, lambda self, v: setattr(self._c, "h", v),
                 doc="The rate-limited envelope of ‖D‖ (m).")
    bridged = property(lambda self: self._c.bridged, lambda self, v: setattr(self._c, "bridged", int(v)),
                       doc="Consecutive samples bridged so far.")
    faulted = property(lambda self: bool(self._c.faulted), lambda self, v: setattr(self._c, "faulted", int(v)),
                       doc="Bridging ran out: the authority decays to 0 until a sample is accepted.")
    started = property(lambda self: bool(self._c.started), lambda self, v: setattr(self._c, "started", int(v)),
                       doc="A deviation has been accepted since the reset.")

    def one(self, dev: np.ndarray, usable: bool, at_rest: bool) -> tuple[bool, bool]:
        """Screen one sample's deviation (3,); returns ``(accepted, fault_changed)``; :attr:`d` is the one to use.

        The one-sample rule is the real-time core's (``dt_rt_screen_one``, C).
        """
        ok = _lib.dt_rt_screen_one(self._c, c_contract(self.config), self.dt, _rt.as_doubles(dev), bool(usable),
                                   bool(at_rest), self._changed)
        return bool(ok), bool(self._changed[0])


def command_steps(fused: np.ndarray, reference: np.ndarray, dt: float, cfg: ContinuityConfig) -> dict:
    """Measure a command against the velocity part of the contract: largest step and its ratio.

    Returns ``max_step`` (m per sample), ``max_ratio`` (max of ‖ΔX_R‖ / (‖ΔX_ref‖ + v_max dt)) and
    ``breaches`` (samples with a ratio above 1 + 1e-9).
    """
    X = np.asarray(fused, dtype=float)
    R = np.asarray(reference, dtype=float)
    if X.shape[0] < 2:
        return {"max_step": 0.0, "max_ratio": 0.0, "breaches": 0}
    sx = np.sqrt(np.einsum("ij,ij->i", np.diff(X, axis=0), np.diff(X, axis=0)))
    sr = np.sqrt(np.einsum("ij,ij->i", np.diff(R, axis=0), np.diff(R, axis=0)))
    ok = np.isfinite(sx) & np.isfinite(sr)
    if not ok.any():
        return {"max_step": 0.0, "max_ratio": 0.0, "breaches": 0}
    ratio = sx[ok] / (sr[ok] + cfg.v_max * dt)
    return {"max_step": float(sx[ok].max()), "max_ratio": float(ratio.max()),
            "breaches": int(np.count_nonzero(ratio > 1.0 + 1e-9))}


def takeover_time(omega: float, d: float, dt: float, cfg: ContinuityConfig, limit_s: float = 60.0) -> float:
    """Seconds the expert's takeover takes from authority ``omega`` at rest to 0 at a constant deviation ``d`` (m).

    "As fast as the contract allows": :func:`step_authority` run to its target 0; ``inf`` beyond ``limit_s``.
    """
    w, v = float(omega), 0.0
    for k in range(int(limit_s / dt)):
        if w == 0.0 and v == 0.0:
            return k * dt
        w, v = step_authority(w, v, 0.0, d, dt, cfg, math.inf)
    return math.inf
