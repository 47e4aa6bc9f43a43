"""Non-stationary trainees: an error level that changes while the session runs, as real people's does.

The paper's trainees are stationary: one error level for the whole session.  A real trainee's window
RMS deviation from the expert moves by an order of magnitude within minutes: harder segments of the
task, bursts of confusion, slow drift, fatigue, learning, a timing that lags the expert's.  Here a
trainee's deviation from the expert is

.. math::

    D(t) = X_T(t) - X_E(t) = \\varepsilon\\, \\ell(t)\\, S(t) \\; (+ \\text{sensor noise}),

with :math:`S` a deviation *shape* whose RMS is 1 in every window (the library's smooth lag, overshoot
and wander of :func:`~shared_control.operators.trainee_deviations`, window-equalized) and
:math:`\\ell(t)` a **level profile in units of ε** that each kind draws from its seed:

========== =============================================================================================
kind       level profile ℓ(t)
========== =============================================================================================
jumps      constant over runs of windows (mean run ``hold_windows``), each run's level log-uniform in
           [``level_min``, ``level_min``·``level_ratio``]: up to 30× from one window to the next
segments   grows with the expert's speed: the fast (harder) strokes are done worse
bursts     ``level`` with bursts of ``burst_gain``× lasting 0.5–2 s at Poisson times
drift      ``level`` times a slow random factor spanning ``drift_ratio`` (log-normal, ``drift_hz``)
fatigue    rises from ``level`` to ``fatigue_gain``·``level`` over the session
learning   falls from ``learning_gain``·``level`` to ``level`` (time constant ``learning_time``)
lagging    a timing error, not a level: the trainee replays the expert ``lag`` late, the lag varying
           slowly within ``lag_range``; D = X_E(t − τ(t)) − X_E(t) plus the shape at ``level_min``
========== =============================================================================================

Level changes are raised-cosine transitions over ``transition`` seconds, so the deviation grows no
faster than the rig's continuity screen accepts (a drawn trainee that the screen would bridge is drawn
again with the next sub-seed, as the training population's are).  Against a desired trajectory the
expert drifts off it normal to the task plane as in the paper's scenario III, and the trainee's errors
lie in the plane.

The per-window *clairvoyant bound* of such a trainee, min(ζ, ω_safe,k) with ω_safe,k the largest ω
keeping window k within ε, is what the engagement metrics compare an authority schedule with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from .continuity import ContinuityConfig
from .operators import (
    ALL_TASKS,
    TraineeFactors,
    band_limited_noise,
    equalize_rms,
    expert_trajectory,
    trainee_deviations,
    white_noise,
)
from .scenarios import PLANE, Scenario, TraineePopulation, _task_material, expert_drift, sensor_noise, window_rmse
from .settings import DEFAULT_SETTINGS, samples_per_window

__all__ = ["NONSTATIONARY_KINDS", "NonStationaryTrainee", "NonStationaryDraw", "heldout_trainees", "level_cap"]

NONSTATIONARY_KINDS = ("jumps", "segments", "bursts", "drift", "fatigue", "learning", "lagging")
"""The non-stationary trainee models."""


@dataclass(frozen=True)
class NonStationaryTrainee:
    """One non-stationary trainee model: its kind, task, threshold and the statistics of its level profile."""

    kind: str = "jumps"
    """One of ``NONSTATIONARY_KINDS``."""
    task: str = "strokes"
    """The expert's task (any of the library's, the paper's five or the planar strokes and 3-D reaches)."""
    rmse_limit: float = 0.002
    """ε (m); the paper's case I threshold, 0.2 cm."""
    reference: str = "expert"
    """"expert" (scenarios I and II) or "desired" (a desired trajectory, scenario III)."""
    duration: float = 200.0
    """Session length (s); the paper's 200 decisions of 1 s."""
    dt: float = DEFAULT_SETTINGS.dt
    """Sample interval (s): the paper's 1 kHz consoles."""
    window: float = DEFAULT_SETTINGS.window
    """Decision window (s)."""
    level: float = 1.0
    """Typical error level (window RMS of X_T − X_E in units of ε) of the segments, bursts, drift, fatigue and
    learning kinds."""
    level_min: float = 0.2
    """jumps: the smallest level (units of ε); lagging: the level of the shape added to the timing error."""
    level_ratio: float = 30.0
    """jumps: the largest level over the smallest."""
    hold_windows: float = 3.0
    """jumps: the mean number of windows one level holds (geometric)."""
    transition: float = 0.4
    """Length of a raised-cosine change of level (s)."""
    speed_gain: float = 3.0
    """segments: the level at the expert's 95th-percentile speed over the level at rest."""
    burst_gain: float = 6.0
    """bursts: a burst's level over the base level."""
    burst_rate: float = 1.0 / 15.0
    """bursts: mean bursts per second."""
    drift_ratio: float = 4.0
    """drift: the 95 % range of the slow factor (its 97.5th percentile over its 2.5th)."""
    drift_hz: float = 0.02
    """drift: bandwidth of the slow factor (Hz)."""
    fatigue_gain: float = 3.0
    """fatigue: the level at the end over the level at the start."""
    learning_gain: float = 4.0
    """learning: the level at the start over the level it settles at."""
    learning_time: float = 60.0
    """learning: time constant of the improvement (s)."""
    lag_range: tuple[float, float] = (0.02, 0.08)
    """lagging: the range of the trainee's lag behind the expert (s); the deviation of a lag τ is about τ times
    the expert's speed, so longer lags on these tasks grow faster than the rig's screen accepts."""
    max_deviation: float = 0.008
    """The largest level ε·ℓ (m, window RMS); the profile is capped there, and lower where the shape would move
    faster than half the default continuity screen's bounds (``step_max``, ``d_rate_max``) at that level."""
    growth_budget: float = 0.025
    """The largest growth rate of the deviation's norm that a change of level may add (m/s); a change is spread
    over as long as that needs (at least ``transition``)."""
    equalize: bool = False
    """Equalize the shape's RMS window by window (a steady shape, the level profile alone moving the error);
    off, the shape keeps the window-to-window swings of a raw deviation (about ±50 % in 1 s windows)."""
    roughness: float = 0.05
    """Mix angle θ (rad) of rough deviation (sub-movements, tremor) in the shape."""
    expert_fraction: float = Scenario.expert_fraction
    """Against a desired trajectory: the expert's drift off it, as a fraction of ε (as in scenario III)."""
    sensor_noise: float = TraineeFactors.sensor_noise
    """Console sensor noise σ on both consoles (m)."""
    seed: int = 0
    """Seed of the task timing, the shape and the level profile."""
    pooled: bool = False
    """A training draw: the expert's trajectory and the deviation shapes from the process's material pool (the
    trainee population's, four per task, chosen by the seed) and the sensor noise from its noise pool, so that
    a draw costs tens of milliseconds; the level profile, the mix, ε and the reference are the seed's as
    always.  Off (held-out and named models): the seed's own trajectory, shapes and noise."""

    def __post_init__(self) -> None:
        if self.kind not in NONSTATIONARY_KINDS:
            raise ValueError(f"NonStationaryTrainee.kind must be one of {', '.join(NONSTATIONARY_KINDS)}, "
                             f"got {self.kind!r}")
        if self.task not in ALL_TASKS:
            raise ValueError(f"NonStationaryTrainee.task must be one of {', '.join(ALL_TASKS)}, got {self.task!r}")
        if self.reference not in ("expert", "desired"):
            raise ValueError(f"NonStationaryTrainee.reference must be 'expert' or 'desired', got {self.reference!r}")
        for name in ("rmse_limit", "duration", "dt", "window", "level", "level_min", "transition",
                     "learning_time", "drift_hz", "max_deviation", "growth_budget"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"NonStationaryTrainee.{name} must be a finite number > 0, got {v!r}")
        for name in ("level_ratio", "speed_gain", "burst_gain", "drift_ratio", "fatigue_gain", "learning_gain",
                     "hold_windows"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 1):
                raise ValueError(f"NonStationaryTrainee.{name} must be a finite number >= 1, got {v!r}")
        lo, hi = self.lag_range
        if not (0 <= lo <= hi <= 2.0):
            raise ValueError(f"NonStationaryTrainee.lag_range must satisfy 0 <= low <= high <= 2 s, got "
                             f"{self.lag_range!r}")

    @property
    def window_samples(self) -> int:
        """Samples per decision window."""
        return samples_per_window(self.window, self.dt)

    def generate(self, accept=None, draws: int = 8) -> NonStationaryDraw:
        """The consoles of this trainee, deterministic in its seed.

        ``accept(expert, trainee)``, optional: a draw it refuses (e.g. the session's continuity screen would
        bridge it) is drawn again from the next sub-seed, up to ``draws`` times (the last one is kept).
        """
        for k in range(int(draws)):
            d = _generate(self, k)
            if accept is None or accept(d.expert, d.trainee):
                break
        return d


@dataclass(frozen=True)
class NonStationaryDraw:
    """The consoles of one non-stationary trainee and the level profile they were built from."""

    model: NonStationaryTrainee
    """The model drawn."""
    expert: np.ndarray
    """X_E (N, 3), with sensor noise (and its drift off X_D against a desired trajectory)."""
    trainee: np.ndarray
    """X_T (N, 3)."""
    desired: np.ndarray | None
    """X_D (N, 3), or None for the expert reference."""
    level: np.ndarray
    """ℓ(t) (N,): the level profile in units of ε (for lagging, the shape's level alone)."""
    subseed: int = 0
    """The redraw that was kept (0: the first)."""

    @property
    def rmse_limit(self) -> float:
        """ε (m)."""
        return self.model.rmse_limit

    def window_levels(self) -> np.ndarray:
        """The measured window RMS of X_T − X_E over ε, per window (K,)."""
        return window_rmse(self.trainee - self.expert, self.model.window_samples) / self.model.rmse_limit


_SHAPE_PEAK = 1.3
"""The largest norm of the unit-RMS deviation shape on the library's tasks (measured 1.07–1.30)."""


def _ramp(levels: np.ndarray, starts: np.ndarray, n: int, width: int, per_level: float = 0.0) -> np.ndarray:
    """A piecewise-constant profile (``levels[i]`` from sample ``starts[i]``) with raised-cosine changes.

    A change lasts ``width`` samples, or ``per_level``·|Δℓ| if longer (a raised cosine's steepest slope is
    π/2·Δℓ/width).
    """
    out = np.empty(n)
    for i, (lv, s) in enumerate(zip(levels, starts)):
        e = starts[i + 1] if i + 1 < len(starts) else n
        out[s:e] = lv
        w = max(width, int(math.ceil(per_level * abs(lv - levels[i - 1])))) if i else 0
        if i == 0 or w <= 1:
            continue
        a = max(s - w // 2, 0)
        b = min(a + w, n)
        u = 0.5 - 0.5 * np.cos(np.pi * np.arange(b - a) / (b - a))
        out[a:b] = levels[i - 1] + (lv - levels[i - 1]) * u
    return out


def level_cap(m: NonStationaryTrainee, shape: np.ndarray) -> float:
    """The largest level (units of ε) at which the unit-RMS ``shape`` moves at most half as fast as the default
    continuity screen accepts, per sample (``step_max``) and sustained over 50 ms (``d_rate_max``)."""
    screen = ContinuityConfig()
    dt, lag = m.dt, max(int(round(0.05 / m.dt)), 1)
    speed = float(np.sqrt(np.einsum("ij,ij->i", np.diff(shape, axis=0), np.diff(shape, axis=0))).max()) / dt
    norm = np.sqrt(np.einsum("ij,ij->i", shape, shape))
    growth = max(float((norm[lag:] - norm[:-lag]).max()) / (lag * dt), 1e-9)
    cap = min(m.max_deviation, 0.5 * screen.step_max / max(speed, 1e-9), 0.5 * screen.d_rate_max / growth)
    return cap / m.rmse_limit


def _level_profile(m: NonStationaryTrainee, rng: np.random.Generator, X: np.ndarray, top: float) -> np.ndarray:
    from scipy.ndimage import uniform_filter1d

    n, M, dt = X.shape[0], m.window_samples, m.dt
    width = max(int(round(m.transition / dt)), 1)
    per_level = math.pi / 2 * m.rmse_limit * _SHAPE_PEAK / (m.growth_budget * dt)  # samples per unit of Δℓ
    t = np.arange(n) * dt
    if m.kind == "jumps":  # runs of windows at log-uniform levels, the range moved down under the cap
        K = int(math.ceil(n / M))
        high = min(m.level_min * m.level_ratio, top)
        starts, levels, k = [], [], 0
        while k < K:
            starts.append(k * M)
            levels.append(high / m.level_ratio ** rng.uniform(0.0, 1.0))
            k += int(rng.geometric(1.0 / m.hold_windows))
        return _ramp(np.array(levels), np.array(starts), n, width, per_level)
    if m.kind == "segments":  # the error level follows the expert's speed (smoothed over a transition)
        v = np.linalg.norm(np.gradient(X, dt, axis=0), axis=1)
        v = uniform_filter1d(v, size=width, mode="nearest")
        fast = float(np.percentile(v, 95)) or 1.0
        return m.level * (1.0 + (m.speed_gain - 1.0) * np.minimum(v / fast, 1.5))
    if m.kind == "bursts":
        count = rng.poisson(m.burst_rate * n * dt)
        starts = np.sort(rng.integers(0, n, size=count))
        gain = np.zeros(n)
        for s in starts:
            length = int(round(rng.uniform(0.5, 2.0) / dt))
            w = max(width, int(math.ceil(per_level * m.level * (m.burst_gain - 1.0))))
            bump = _ramp(np.array([0.0, 1.0, 0.0]), np.array([0, w, w + length]), w * 2 + length, w)
            e = min(s + bump.size, n)
            gain[s:e] = np.maximum(gain[s:e], bump[: e - s])
        return m.level * (1.0 + (m.burst_gain - 1.0) * gain)
    if m.kind == "drift":  # log-normal slow factor: ±1.96 sd spans drift_ratio
        z = band_limited_noise(rng, n, 1, m.drift_hz, dt)[:, 0]
        return m.level * np.exp(z * math.log(m.drift_ratio) / (2 * 1.96))
    if m.kind == "fatigue":
        return m.level * m.fatigue_gain ** (t / t[-1])
    if m.kind == "learning":
        return m.level * (1.0 + (m.learning_gain - 1.0) * np.exp(-t / m.learning_time))
    return np.full(n, m.level_min)  # lagging: the timing error comes on top of the shape


def _lagged(m: NonStationaryTrainee, rng: np.random.Generator, X: np.ndarray) -> np.ndarray:
    """X_E(t − τ(t)) − X_E(t) with τ slowly varying in ``lag_range`` (linear interpolation of the expert)."""
    n, dt = X.shape[0], m.dt
    lo, hi = m.lag_range
    z = band_limited_noise(rng, n, 1, 0.05, dt)[:, 0]
    tau = lo + (hi - lo) * (0.5 + 0.5 * np.tanh(z))
    s = np.clip(np.arange(n) - tau / dt, 0.0, n - 1.0)
    i = np.floor(s).astype(int)
    f = (s - i)[:, None]
    j = np.minimum(i + 1, n - 1)
    return (1.0 - f) * X[i] + f * X[j] - X


@lru_cache(maxsize=16)
def _generate(m: NonStationaryTrainee, subseed: int) -> NonStationaryDraw:
    n, M = int(round(m.duration / m.dt)), m.window_samples
    seed = m.seed * 101 + subseed
    rng = np.random.default_rng(seed + 7)
    if m.pooled:
        X, D_s, D_r = _task_material(m.task, m.duration, m.dt, seed % TraineePopulation.material_seeds)
    else:
        X = expert_trajectory(m.task, m.duration, m.dt, seed=seed)
        D_s, D_r = trainee_deviations(X, m.dt, seed=seed)
    shape = math.cos(m.roughness) * D_s + math.sin(m.roughness) * D_r
    desired = None
    clean_expert = X
    if m.reference == "desired":
        desired = X
        clean_expert = X + m.expert_fraction * m.rmse_limit * expert_drift(rng, n, M, m.dt)
        shape = shape @ PLANE
    if m.equalize:
        shape = equalize_rms(shape, M)
    shape = shape / math.sqrt(float(np.einsum("ij,ij->", shape, shape)) / shape.shape[0])  # not BLAS: see _unit_rms
    top = level_cap(m, shape)
    level = np.minimum(_level_profile(m, rng, X, top), top)
    dev = m.rmse_limit * level[:, None] * shape
    if m.kind == "lagging":
        lag = _lagged(m, rng, X)
        dev = dev + (lag @ PLANE if desired is not None else lag)
    noise = sensor_noise(rng, n, m.sensor_noise) if m.pooled else white_noise(rng, m.sensor_noise, (2, n, 3))
    expert = clean_expert + noise[0]
    trainee = clean_expert + dev + noise[1]
    out = NonStationaryDraw(m, expert, trainee, desired, level, subseed)
    for a in (expert, trainee, level) + (() if desired is None else (desired,)):
        a.flags.writeable = False
    return out


def heldout_trainees(count: int = 7, seed: int = 0, *, thresholds=(0.0015, 0.002),
                     kinds=NONSTATIONARY_KINDS, tasks=ALL_TASKS, duration: float = 200.0,
                     desired_every: int = 4) -> list[NonStationaryTrainee]:
    """``count`` non-stationary trainee models for evaluation, drawn from ``seed`` (kinds in turn).

    Their seeds start at 30 000 + 1 000·seed, apart from every training draw; every ``desired_every``-th
    is against a desired trajectory.
    """
    rng = np.random.default_rng(30_000 + 1000 * int(seed))
    out = []
    for i in range(int(count)):
        kind = kinds[i % len(kinds)]
        task = tasks[int(rng.integers(len(tasks)))]
        eps = float(thresholds[int(rng.integers(len(thresholds)))])
        ref = "desired" if desired_every and i % desired_every == desired_every - 1 else "expert"
        out.append(NonStationaryTrainee(kind=kind, task=task, rmse_limit=eps, reference=ref, duration=duration,
                                        seed=30_000 + 1000 * int(seed) + i))
    return out


def with_seed(model: NonStationaryTrainee, seed: int) -> NonStationaryTrainee:
    """The same model with another seed."""
    return replace(model, seed=int(seed))
