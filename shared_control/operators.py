"""Synthetic operators: a minimum-jerk expert on a task library and a skill-parameterised trainee.

The paper's trajectories are not published, so the scenarios use synthetic
consoles.  The expert moves smoothly — minimum-jerk timing along each task
segment.  The trainee follows the expert with the deficits the paper
describes (longer, less smooth, redundant movements), built from documented
skill factors.  ``calibrate_trainee`` tunes them to a target skill Φ_Δ and a
target deviation RMSE(X_T − X_E), measured through the estimation pipeline.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

import rtcore as _rt
from rtcore import lib as _lib

from .settings import DEFAULT_SETTINGS
from .skill import assess_skill

__all__ = [
    "band_limited_noise",
    "mix_deviations",
    "min_jerk",
    "Segment",
    "TASKS",
    "EXTRA_TASKS",
    "ALL_TASKS",
    "task_segments",
    "expert_trajectory",
    "TraineeFactors",
    "trainee_deviations",
    "Calibration",
    "calibrate_trainee",
    "LearningModel",
    "rmse",
    "equalize_rms",
    "equalizing_gain",
]

Curve = Callable[[np.ndarray], np.ndarray]  # u in [0, 1] (N,) -> positions (N, 3)


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk time scaling 10s³ − 15s⁴ + 6s⁵ on s ∈ [0, 1] (clipped outside)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def rmse(a: np.ndarray, b: np.ndarray) -> float:
    """Root mean square of ‖a − b‖ over samples."""
    d = np.asarray(a) - np.asarray(b)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1))))


@dataclass(frozen=True)
class Segment:
    """One stroke of a task: a curve traversed with minimum-jerk timing, then a pause."""

    curve: Curve
    duration: float
    pause: float = 0.0


def _line(a, b) -> Curve:
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return lambda u: a + u[:, None] * (b - a)


def _circle(radius: float, turns: float = 1.0, z: float = 0.0) -> Curve:
    def c(u):
        th = 2 * np.pi * turns * u
        return np.stack([radius * np.sin(th), radius * (1 - np.cos(th)) - radius, z + 0 * u], axis=1)

    return c


def _eight(a: float, b: float) -> Curve:
    def c(u):
        th = 2 * np.pi * u
        return np.stack([a * np.sin(th), b * np.sin(2 * th) / 2, 0.005 * np.sin(th)], axis=1)

    return c


def _polyline(points, closed=False) -> list[Curve]:
    pts = [np.asarray(p, dtype=float) for p in points]
    if closed:
        pts.append(pts[0])
    return [_line(p, q) for p, q in zip(pts[:-1], pts[1:])]


def task_segments(task: str) -> list[Segment]:
    """The segments of a library task, positions in the console frame (m), one cycle."""
    if task == "reach_and_place":
        home, pick, place = (0.0, 0.0, 0.0), (0.06, 0.03, -0.04), (-0.05, 0.04, -0.04)
        lift = (0.0, 0.035, 0.0)
        pts = [home, pick, np.add(pick, (0, 0, 0.03)), np.add(lift, (0, 0, 0.0)), place, home]
        durations, pauses = (1.4, 0.6, 1.2, 1.2, 1.4), (0.4, 0.1, 0.0, 0.4, 0.5)
        return [Segment(c, d, p) for c, d, p in zip(_polyline(pts), durations, pauses)]
    if task == "circle":
        return [Segment(_circle(0.04), 4.0, 0.3)]
    if task == "figure_eight":
        return [Segment(_eight(0.05, 0.05), 6.0, 0.3)]
    if task == "corridor":  # restricted range (scenario II): an S through a 2 cm wide corridor, there and back
        pts = [(-0.06, 0.0, 0.0), (-0.03, 0.0, 0.0), (0.0, 0.02, 0.0), (0.03, 0.02, 0.0), (0.06, 0.0, 0.0)]
        fwd = _polyline(pts)
        back = _polyline(pts[::-1])
        return [Segment(c, 1.1, 0.05) for c in fwd] + [Segment(c, 1.1, 0.05) for c in back]
    if task == "peg_in_hole":
        above, hole, bottom = (0.03, 0.02, 0.03), (0.03, 0.02, 0.0), (0.03, 0.02, -0.025)
        start = (-0.04, -0.02, 0.03)
        pts = [start, above, hole, bottom, hole, above, start]
        durations, pauses = (1.6, 0.8, 1.5, 1.0, 0.8, 1.6), (0.2, 0.3, 0.3, 0.2, 0.1, 0.4)
        return [Segment(c, d, p) for c, d, p in zip(_polyline(pts), durations, pauses)]
    if task == "strokes":  # planar strokes, as in handwriting: short straight strokes in changing directions
        pts = [(0.0, 0.0, 0.0), (0.04, 0.0, 0.0), (0.02, 0.035, 0.0), (-0.03, 0.01, 0.0), (0.01, -0.04, 0.0),
               (-0.05, -0.02, 0.0), (0.0, 0.0, 0.0)]
        durations, pauses = (0.7, 0.8, 0.9, 0.9, 1.0, 0.9), (0.15, 0.1, 0.2, 0.1, 0.15, 0.3)
        return [Segment(c, d, p) for c, d, p in zip(_polyline(pts), durations, pauses)]
    if task == "reach_3d":  # reaches from a home point to targets at different heights, and back
        home = (0.0, 0.0, 0.0)
        targets = [(0.06, 0.03, 0.05), (-0.05, 0.05, -0.04), (0.03, -0.06, 0.02), (-0.04, -0.03, 0.06)]
        segs = []
        for tgt in targets:
            segs += [Segment(_line(home, tgt), 1.3, 0.3), Segment(_line(tgt, home), 1.1, 0.4)]
        return segs
    raise ValueError(f"unknown task {task!r}; choose one of {', '.join(ALL_TASKS)}")


TASKS = ("reach_and_place", "circle", "figure_eight", "corridor", "peg_in_hole")
"""The tasks of the paper's cases and of the generalist's training population."""
EXTRA_TASKS = ("strokes", "reach_3d")
"""Tasks beyond the paper's: planar strokes and 3-D reaches (the non-stationary trainees' held-out tasks)."""
ALL_TASKS = TASKS + EXTRA_TASKS
"""Every task of the library."""


def expert_trajectory(task: str, duration: float, dt: float = DEFAULT_SETTINGS.dt, seed: int = 0) -> np.ndarray:
    """The expert's positions (N, 3), N = round(duration/dt): the task's cycle repeated.

    Each stroke follows its curve with minimum-jerk timing (zero velocity and
    acceleration at both ends); the seed varies stroke durations by ±10 %.
    """
    if not (duration > 0 and dt > 0):
        raise ValueError("duration and dt must be > 0 (s)")
    rng = np.random.default_rng(seed)
    n = int(round(duration / dt))
    out = np.empty((n, 3))
    segs = task_segments(task)
    i = 0
    start = segs[0].curve(np.zeros(1))[0]
    k = 0
    while i < n:
        seg = segs[k % len(segs)]
        k += 1
        d = seg.duration * rng.uniform(0.9, 1.1)
        m = max(int(round(d / dt)), 2)
        u = min_jerk(np.arange(1, m + 1) / m)
        pts = seg.curve(u)
        take = min(m, n - i)
        out[i : i + take] = pts[:take]
        i += take
        p = max(int(round(seg.pause * rng.uniform(0.8, 1.2) / dt)), 0)
        take = min(p, n - i)
        out[i : i + take] = pts[-1]
        i += take
    # the cycle closes on itself, so the first sample (before any stroke) is the start point
    out[0] = start if n > 1 and np.allclose(out[1], start, atol=1e-3) else out[0]
    return out


@dataclass(frozen=True)
class TraineeFactors:
    """Skill factors of the synthetic trainee (their *shape*; the overall size is calibrated).

    The smooth part of the deviation ``D_s`` is lag, overshoot and wandering;
    the rough part ``D_r`` is corrective sub-movements and tremor.
    """

    reaction_lag: float = 0.12
    """Delay of the trainee behind the expert (s)."""
    overshoot_damping: float = 0.55
    """Damping ratio of the trainee's following dynamics (< 1 overshoots)."""
    follow_bandwidth_hz: float = 2.0
    """Natural frequency of the following dynamics (Hz)."""
    wander_bandwidth_hz: float = 0.25
    """Bandwidth of the slow wandering that lengthens the path (Hz)."""
    wander_weight: float = 3.0
    """Weight of wandering relative to lag and overshoot in D_s (RMS ratio)."""
    submovement_rate_hz: float = 1.5
    """Mean rate of corrective sub-movements (1/s)."""
    submovement_duration: float = 0.25
    """Duration of one corrective sub-movement, out and back (s)."""
    tremor_hz: tuple[float, float] = (8.0, 12.0)
    """Range of the physiological tremor frequency (Hz)."""
    tremor_weight: float = 0.15
    """RMS of tremor relative to sub-movements in D_r."""
    sensor_noise: float = 1e-5
    """Console position noise σ added to both operators (m)."""


def _rows_rms(x: np.ndarray) -> float:
    # the RMS of the rows' norms in one pass; einsum, not BLAS (vdot), whose sum depends on its thread count
    return math.sqrt(float(np.einsum("ij,ij->", x, x)) / x.shape[0])


def _unit_rms(x: np.ndarray) -> np.ndarray:
    r = _rows_rms(x)
    return x / r if r > 0 else x


def trainee_deviations(
    expert: np.ndarray, dt: float, factors: TraineeFactors = TraineeFactors(), seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """The two unit-RMS deviation shapes (smooth ``D_s``, rough ``D_r``), each (N, 3).

    ``D_s``: the expert seen through the trainee's reaction lag and
    second-order following dynamics, minus the expert, plus band-limited
    wandering.  ``D_r``: minimum-jerk out-and-back corrective sub-movements at
    Poisson times, plus 8–12 Hz tremor with slowly varying amplitude.
    """
    from scipy.signal import lfilter

    rng = np.random.default_rng(seed)
    n = expert.shape[0]
    t = np.arange(n) * dt
    f = factors
    # -- smooth: lag + overshooting follower + wandering
    lag = int(round(f.reaction_lag / dt))
    lagged = np.vstack([np.repeat(expert[:1], lag, axis=0), expert[: n - lag]]) if lag else expert.copy()
    wn = 2 * np.pi * f.follow_bandwidth_hz
    zeta = f.overshoot_damping
    # discretised follower: x'' = wn²(u − x) − 2ζwn x'  (semi-implicit Euler as a 2nd-order IIR)
    a1 = 2 - 2 * zeta * wn * dt - wn**2 * dt**2
    a2 = -(1 - 2 * zeta * wn * dt)
    b0 = wn**2 * dt**2
    followed = lfilter([b0], [1.0, -a1, -a2], lagged - lagged[0], axis=0) + lagged[0]
    follow_dev = followed - expert
    wander = band_limited_noise(rng, n, 3, f.wander_bandwidth_hz, dt)
    D_s = _unit_rms(follow_dev) + f.wander_weight * _unit_rms(wander)
    # -- rough: corrective sub-movements + tremor
    sub = np.zeros((n, 3))
    m = max(int(round(f.submovement_duration / dt)), 4)
    bump = np.sin(np.pi * min_jerk(np.linspace(0, 1, m)))[:, None]  # out and back, smooth at the ends
    count = rng.poisson(f.submovement_rate_hz * n * dt)
    for start in rng.integers(0, max(n - m, 1), size=count):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        sub[start : start + m] += bump[: n - start] * direction * rng.uniform(0.5, 1.5)
    freq = rng.uniform(*f.tremor_hz)
    envelope = 1.0 + 0.5 * band_limited_noise(rng, n, 1, 0.2, dt)[:, 0]
    phase = rng.uniform(0, 2 * np.pi, 3)
    tremor = envelope[:, None] * np.sin(2 * np.pi * freq * t[:, None] + phase)
    D_r = _unit_rms(sub) + f.tremor_weight * _unit_rms(tremor)
    return _unit_rms(D_s), _unit_rms(D_r)


def white_noise(rng: np.random.Generator, sigma: float, shape: tuple[int, ...]) -> np.ndarray:
    """Independent normal noise of standard deviation ``sigma`` (m): ``rng.normal(0.0, sigma, shape)`` bit for
    bit (numpy draws that as 0 + σ·z from the same normals), without its per-sample loc and scale (a fifth of
    the time for the 1.2 million normals of a 200 s trainee)."""
    if not sigma >= 0.0:
        raise ValueError(f"sigma (the sensor noise) must be >= 0 (m), got {sigma!r}")
    z = rng.standard_normal(shape)
    z *= sigma
    if sigma == 0.0:
        z[...] = 0.0  # rng.normal's 0 + 0·z is +0.0 where 0·z may be −0.0
    return z


def band_limited_noise(rng: np.random.Generator, n: int, d: int, bandwidth_hz: float, dt: float) -> np.ndarray:
    """Zero-phase low-passed white noise (n, d), unit variance, without filter edge transients."""
    from scipy.signal import butter, sosfiltfilt

    pad = int(round(5.0 / (bandwidth_hz * dt)))  # five time constants on each side, cropped
    sos = butter(2, bandwidth_hz, fs=1.0 / dt, output="sos")
    x = sosfiltfilt(sos, rng.normal(size=(n + 2 * pad, d)), axis=0)[pad : pad + n]
    return x / x.std()


def mix_deviations(D_s: np.ndarray, D_r: np.ndarray, theta: float, equalize: int | None = None) -> np.ndarray:
    """The trainee's deviation shape cos θ·D_s + sin θ·D_r at unit RMS (θ: the roughness of the mix), each
    window's RMS equalized first when ``equalize`` (the window length in samples) is given.

    Shapes of (N, 3) rows are mixed and equalized in one C pass (``dt_sig_mix``), equal to the bit to
    :func:`mix_deviations_reference`, the numpy form; the tests hold them equal.
    """
    a, b = _rows(D_s), _rows(D_r)
    if a is None or b is None or a.shape != b.shape or (equalize is not None and int(equalize) < 1):
        return mix_deviations_reference(D_s, D_r, theta, equalize)
    n = a.shape[0]
    x, gain, scratch = np.empty((n, 3)), np.empty(n), np.empty(2 * n)
    _lib.dt_sig_mix(n, _rt.as_doubles(a), _rt.as_doubles(b), math.cos(theta), math.sin(theta),
                    0 if equalize is None else int(equalize), _rt.as_doubles(x), _rt.as_doubles(gain),
                    _rt.as_doubles(scratch))
    return _unit_rms_in_place(x)


def mix_deviations_reference(D_s: np.ndarray, D_r: np.ndarray, theta: float, equalize: int | None = None) -> np.ndarray:
    """:func:`mix_deviations` in numpy: the reference of its C pass (any number of columns)."""
    x = np.multiply(D_s, math.cos(theta))  # in place from here on: the same operations, without the temporaries
    x += np.multiply(D_r, math.sin(theta))
    if equalize is not None:
        g = equalizing_gain_reference(x, equalize)[:, None]
        x = x * g if x.dtype != g.dtype else np.multiply(x, g, out=x)  # (float32 shapes come back as float64)
    return _unit_rms_in_place(x)


def _unit_rms_in_place(x: np.ndarray) -> np.ndarray:
    r = _rows_rms(x)  # _unit_rms without a copy
    if r > 0:
        x /= r
    return x


def equalize_rms(x: np.ndarray, window: int) -> np.ndarray:
    """Scale a deviation signal (N, 3) by a slowly varying gain so its RMS over any ``window`` samples is ≈ 1.

    A stationary trainee's error level does not swing from one second to the
    next; raw band-limited signals do (their 1 s RMS varies by ±50 %).  The
    gain is the inverse of the centred sliding RMS, smoothed over the same
    window, so it varies slowly and adds almost no jerk.
    """
    return x * equalizing_gain(x, window)[:, None]


def equalizing_gain(x: np.ndarray, window: int) -> np.ndarray:
    """The slowly varying gain (N,) of :func:`equalize_rms`.

    Two passes of: the inverse of the centred RMS over half a window, smoothed
    over a quarter window.  Afterwards the RMS of any window of ``window``
    samples lies within a few per cent of the others (5th percentile ≈ 0.96 of
    the largest on the library's tasks).  Rows of three coordinates take the C
    pass (``dt_sig_equalizing_gain``), equal to the bit to
    :func:`equalizing_gain_reference`.
    """
    rows = _rows(x, (1, 2, 3))
    if rows is None or int(window) < 1:
        return equalizing_gain_reference(x, window)
    n = rows.shape[0]
    gain, scratch = np.empty(n), np.empty(2 * n)
    _lib.dt_sig_equalizing_gain(n, rows.shape[1], _rt.as_doubles(rows), int(window), _rt.as_doubles(gain),
                                _rt.as_doubles(scratch))
    return gain


def equalizing_gain_reference(x: np.ndarray, window: int) -> np.ndarray:
    """:func:`equalizing_gain` in numpy and scipy: the reference of its C pass (any number of columns)."""
    from scipy.ndimage import uniform_filter1d

    q = np.einsum("ij,ij->i", x, x)  # ‖x_n‖²; the scaled signal's is gain²·q, so each pass is on (N,) vectors
    half, quarter = max(window // 2, 1), max(window // 4, 1)
    ms, scratch = np.empty(q.shape), np.empty(q.shape)  # float64 whatever x is
    gain = None  # the first pass's gain is 1, where gain·gain·q is q and gain·g is g to the bit
    for _ in range(2):
        src = q if gain is None else np.multiply(np.multiply(gain, gain, out=scratch), q, out=scratch)
        uniform_filter1d(src, size=half, mode="nearest", output=ms)
        np.divide(1.0, np.sqrt(np.maximum(ms, 1e-300, out=ms), out=ms), out=ms)  # the inverse RMS
        if gain is None:
            gain = uniform_filter1d(ms, size=quarter, mode="nearest")
        else:
            gain *= uniform_filter1d(ms, size=quarter, mode="nearest", output=scratch)
    return gain


def _rows(x, dims: tuple[int, ...] = (3,)) -> np.ndarray | None:
    """``x`` if it is C-contiguous float64 rows (N ≥ 1, d), d one of ``dims``, for the C passes, or None where they
    do not apply."""
    if not isinstance(x, np.ndarray) or x.ndim != 2 or x.shape[1] not in dims or x.shape[0] < 1 \
            or x.dtype != np.float64 or not x.flags.c_contiguous:
        return None  # (einsum sums another layout's rows in another order: those take the reference)
    return x


@dataclass(frozen=True)
class Calibration:
    """Result of :func:`calibrate_trainee`.

    The trainee is ``X_T = X_E + scale · unit(cos θ · D_s + sin θ · D_r) + noise``.
    """

    theta: float
    scale: float
    skill: float
    deviation: float
    trainee: np.ndarray


def calibrate_trainee(
    expert: np.ndarray,
    target_skill: float,
    target_deviation: float,
    dt: float = DEFAULT_SETTINGS.dt,
    factors: TraineeFactors = TraineeFactors(),
    seed: int = 0,
    noisy_expert: np.ndarray | None = None,
    scale_rule: Callable[[np.ndarray], float] | None = None,
    equalize: int | None = None,
    project: np.ndarray | None = None,
) -> Calibration:
    """A synthetic trainee with skill Φ_Δ ≈ ``target_skill`` (±0.01) and RMSE(X_T − X_E) ≈ ``target_deviation``.

    The deviation's size is exact by construction (the scale); the mix angle θ
    between the smooth and the rough deviation is found by root finding on the
    skill measured with :func:`shared_control.assess_skill` (Kalman filter and
    RTS smoother, as everywhere else).

    Parameters
    ----------
    expert : ndarray (N, 3)
        The expert's noise-free positions (m).
    target_skill : float in (0, 1)
    target_deviation : float > 0
        RMSE of X_T − X_E (m).
    dt : float
    factors : TraineeFactors
    seed : int
    noisy_expert : ndarray (N, 3), optional
        The expert as the console measures it (with noise); default: ``expert``
        plus ``factors.sensor_noise``.
    scale_rule : callable, optional
        Maps the unit-RMS deviation shape (N, 3) to the scale to apply; the
        default, ``target_deviation``, makes RMSE(X_T − X_E) equal the target.
        The scenarios use it to size the deviation by its worst window instead.
    equalize : int, optional
        Make the deviation's RMS nearly the same in every run of this many
        samples (:func:`equalize_rms`): a trainee whose error level is stationary.
    project : ndarray (3, 3), optional
        Linear map applied to the deviation shapes first (e.g. onto the task plane).

    Returns
    -------
    Calibration

    Raises
    ------
    ValueError
        If the target skill cannot be reached at that deviation (the message gives the reachable range).
    """
    from scipy.optimize import brentq

    if not (0.0 < target_skill < 1.0):
        raise ValueError(f"target_skill must lie in (0, 1), got {target_skill!r}")
    if not (target_deviation > 0 and math.isfinite(target_deviation)):
        raise ValueError(f"target_deviation must be a finite number > 0 (m), got {target_deviation!r}")
    rng = np.random.default_rng(seed + 7919)
    if noisy_expert is None:
        noisy_expert = expert + white_noise(rng, factors.sensor_noise, expert.shape)
    noise_t = white_noise(rng, factors.sensor_noise, expert.shape)
    D_s, D_r = trainee_deviations(expert, dt, factors, seed)
    if project is not None:
        D_s, D_r = D_s @ np.asarray(project).T, D_r @ np.asarray(project).T

    def build(theta: float) -> np.ndarray:
        shape = mix_deviations(D_s, D_r, theta, equalize)
        scale = target_deviation if scale_rule is None else scale_rule(shape)
        return expert + scale * shape + noise_t

    def skill(theta: float) -> float:
        return assess_skill(noisy_expert, build(theta), dt).phi

    lo, hi = 0.0, math.pi / 2
    s_lo, s_hi = skill(lo), skill(hi)
    if not (s_hi - 1e-9 <= target_skill <= s_lo + 1e-9):
        raise ValueError(
            f"target skill {target_skill:.3f} is not reachable at deviation {target_deviation * 100:.3f} cm "
            f"with these factors: reachable range [{s_hi:.3f}, {s_lo:.3f}]"
        )
    if abs(s_lo - target_skill) <= 1e-3:
        theta = lo
    elif abs(s_hi - target_skill) <= 1e-3:
        theta = hi
    else:
        theta = brentq(lambda th: skill(th) - target_skill, lo, hi, xtol=1e-5)
    trainee = build(theta)
    scale = target_deviation if scale_rule is None else scale_rule(mix_deviations(D_s, D_r, theta, equalize))
    return Calibration(theta=float(theta), scale=float(scale), skill=skill(theta),
                       deviation=rmse(trainee, noisy_expert), trainee=trainee)


@dataclass(frozen=True)
class LearningModel:
    """A *model* of a trainee who learns by practising under authority (not a validated theory).

    The latent skill σ ∈ [0, 1] grows in proportion to the authority ω the
    trainee is given and to the gap left:

    .. math:: \\dot\\sigma = \\eta\\, \\omega\\, (1 - \\sigma)

    and the trainee's deviation shrinks with the gap:
    ``X_T = X_E + d_0 · (1 − σ)/(1 − σ_0) · unit(cos θ(σ) D_s + sin θ(σ) D_r)`` with
    ``θ(σ) = θ_0 (1 − σ)/(1 − σ_0)``: both the size of the errors and their
    roughness fade as practice accumulates.  σ_0 is the latent skill at the
    start; at σ = σ_0 the trainee equals the calibrated stationary one.
    """

    learning_rate: float = 0.01
    """η: relative skill gain per second at full authority (1/s)."""
    initial_skill: float = 0.5
    """σ_0, the latent skill at the start, in [0, 1)."""

    def __post_init__(self) -> None:
        if not (self.learning_rate >= 0 and math.isfinite(self.learning_rate)):
            raise ValueError(f"LearningModel.learning_rate must be finite and >= 0 (1/s), got {self.learning_rate!r}")
        if not (0.0 <= self.initial_skill < 1.0):
            raise ValueError(f"LearningModel.initial_skill must lie in [0, 1), got {self.initial_skill!r}")

    def advance(self, sigma: float, omega: np.ndarray, dt: float) -> np.ndarray:
        """Latent skill after each sample of applied authority ``omega`` (n,), exact per-sample solution."""
        # dσ/dt = η ω (1 − σ)  ⇒  1 − σ_k = (1 − σ_0) exp(−η Σ ω dt)
        return 1.0 - (1.0 - sigma) * np.exp(-self.learning_rate * dt * np.cumsum(omega))

    def gap(self, sigma: np.ndarray | float) -> np.ndarray | float:
        """(1 − σ)/(1 − σ_0): 1 at the start, 0 when fully skilled."""
        return (1.0 - np.asarray(sigma)) / (1.0 - self.initial_skill)
