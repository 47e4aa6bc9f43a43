"""The paper's seven cases (§5.2–5.4) as built-in, seeded scenarios.

Each scenario names its reference (the live expert, an expert recorded once,
or a desired trajectory), the expert's RMSE limit ε, the instructor's cap ζ,
the trainee's target skill Φ_Δ and the paper's converged authority.  The
paper's trajectories are not published, so :meth:`Scenario.generate` builds
synthetic consoles: a minimum-jerk expert on the scenario's task and a
trainee calibrated (through the estimation pipeline) to the target skill and
to the deviation the paper's converged ω implies, sized by the worst decision
window so that the analytic optimum ω* (docs/equations.md) equals the paper's ω:

* expert reference: ``max_k RMSE_k(X_T − X_E) = ε / ω_paper``;
* desired reference: ``max_k RMSE_k(X_R(ω_paper) − X_D) = ε``, the expert
  alone staying within ``expert_fraction·ε`` of X_D in every window (a slow
  drift normal to the task plane), the trainee's errors in the plane.

Lengths are metres in code (ε = 0.2 cm is ``rmse_limit = 0.002``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np

from .operators import (
    TASKS,
    TraineeFactors,
    band_limited_noise,
    calibrate_trainee,
    equalize_rms,
    expert_trajectory,
    mix_deviations,
    trainee_deviations,
    white_noise,
)
from .settings import Settings, embeds_settings, samples_per_window

__all__ = ["Scenario", "Trajectories", "SCENARIOS", "get_scenario", "window_rmse", "build_session", "expert_drift",
           "scale_for_desired", "PLANE", "TraineePopulation", "PopulationDraw", "draw_from_population", "sensor_noise",
           "learning_trainee"]

SCENARIO_REFERENCES = ("expert", "recorded", "desired")
"""A scenario's expert and reference: a live expert, an expert recorded once (both the reference), or a desired
trajectory (:attr:`Scenario.session_reference` maps them onto the session's two)."""
PLANE = np.diag([1.0, 1.0, 0.0])
"""Projection onto the task plane (x, y): the trainee's errors against a desired trajectory lie in it."""


def window_rmse(d: np.ndarray, window: int) -> np.ndarray:
    """RMSE of each complete window of ``window`` samples of the deviation rows ``d`` (N, 3)."""
    k = d.shape[0] // window
    head = d[: k * window]
    sq = np.einsum("ij,ij->i", head, head).reshape(k, window)
    return np.sqrt(sq.mean(axis=1))


@dataclass(frozen=True)
class Trajectories:
    """A scenario's console signals as the consoles measure them (with sensor noise), metres."""

    t: np.ndarray
    expert: np.ndarray
    trainee: np.ndarray
    desired: np.ndarray | None
    measured_skill: float
    theta: float
    scale: float
    clean_expert: np.ndarray


@embeds_settings("rmse_limit", "max_authority", "dt", "window")
@dataclass(frozen=True)
class Scenario:
    """One of the paper's cases: its task and trainee, and the settings it runs at (``settings``: its ε and ζ,
    the paper's rig otherwise; ``sc.rmse_limit`` reads ``sc.settings.rmse_limit``)."""

    name: str
    """Case label, e.g. "II-2"."""
    reference: str
    """"expert" (live), "recorded" (expert recorded once) or "desired" (a desired trajectory X_D)."""
    target_skill: float
    """The trainee's skill Φ_Δ the paper reports (III-1 gives none; ours is stated in ``notes``)."""
    paper_omega: float
    """The paper's converged authority."""
    task: str
    """Task from the operators' library."""
    settings: Settings = field(default_factory=Settings)
    """The case's settings: ε (the expert's RMSE threshold, m; the paper's 0.2 cm is 0.002), ζ, dt, the window."""
    duration: float = 200.0
    """Episode length (s)."""
    seed: int = 0
    """Seed of the synthetic operators."""
    expert_fraction: float = 0.5
    """Desired reference only: the expert's own worst-window RMSE from X_D, as a fraction of ε."""
    notes: str = ""
    """What the paper says of the case and what we chose where it is silent."""
    units: str = "m"
    """Unit of every length in this object and in :meth:`generate`'s output."""

    def __post_init__(self) -> None:
        if self.reference not in SCENARIO_REFERENCES:
            raise ValueError(f"Scenario.reference must be one of {SCENARIO_REFERENCES}, got {self.reference!r}")
        if not (0 < self.paper_omega <= self.max_authority <= 1):
            raise ValueError("Scenario needs 0 < paper_omega <= max_authority <= 1")

    @property
    def target_deviation(self) -> float:
        """Worst-window RMSE(X_T − X_E) implied by the paper's ω for an expert reference, ε/ω (m)."""
        return self.rmse_limit / self.paper_omega

    @property
    def window_samples(self) -> int:
        """Samples per decision window."""
        return self.settings.window_samples

    @property
    def session_reference(self) -> str:
        """What the session measures the deviation against (:data:`~shared_control.contracts.REFERENCES`): a
        desired trajectory in scenario III, else the expert (live or recorded once, as scenario II's)."""
        return "desired" if self.reference == "desired" else "expert"

    def generate(self, seed: int | None = None) -> Trajectories:
        """Build the consoles' signals deterministically from the seed (the scenario's own by default)."""
        return _generate(self, self.seed if seed is None else int(seed))


def expert_drift(rng: np.random.Generator, n: int, window: int, dt: float) -> np.ndarray:
    """The expert's own offset from a desired trajectory: a slow (0.3 Hz) drift along z, normal to the task
    plane, its level stationary, scaled so that its worst window RMS is 1. Shape (n, 3)."""
    z = equalize_rms(band_limited_noise(rng, n, 1, 0.3, dt), window)[:, 0]  # along z alone: x, y are 0
    worst = window_rmse(z[:, None], window).max()  # the same bits as the padded rows': 0² + z² + 0² is z²
    return np.pad((z / worst)[:, None], ((0, 0), (2, 0)))


def scale_for_desired(E: np.ndarray, shape: np.ndarray, rmse_limit: float, omega: float, window: int) -> float:
    """The deviation scale s with ``max_k RMSE_k(E + ω s · shape) = ε``: the trainee for which ω is optimal
    against a desired trajectory (E = X_E − X_D)."""
    from scipy.optimize import brentq

    k = E.shape[0] // window  # complete windows, as window_rmse
    e, x = E[: k * window].reshape(k, -1), shape[: k * window].reshape(k, -1)
    ee, ex, xx = np.einsum("ki,ki->k", e, e), np.einsum("ki,ki->k", e, x), np.einsum("ki,ki->k", x, x)

    def worst(s: float) -> float:  # max_k RMSE_k(E + g·shape) − ε, g = ω s: Σ‖E + g x‖² = Σ‖E‖² + 2g ΣE·x + g² Σ‖x‖²
        g = omega * s
        return math.sqrt(max(float(np.max(ee + g * (2.0 * ex + g * xx))), 0.0) / window) - rmse_limit

    hi = 4.0 * rmse_limit / omega
    while worst(hi) < 0:
        hi *= 2.0
    return brentq(worst, 0.0, hi, xtol=1e-10)


@lru_cache(maxsize=32)
def _generate(sc: Scenario, seed: int) -> Trajectories:
    n = int(round(sc.duration / sc.dt))
    t = np.arange(n) * sc.dt
    M = sc.window_samples
    rng = np.random.default_rng(seed)
    factors = TraineeFactors()
    path = expert_trajectory(sc.task, sc.duration, sc.dt, seed=seed)
    desired = None
    project = None
    if sc.reference == "desired":
        # the expert's own offset from X_D: a slow drift normal to the task plane, its level stationary;
        # the trainee's errors lie in the plane, so the two are uncorrelated window by window
        desired = path
        clean_expert = desired + sc.expert_fraction * sc.rmse_limit * expert_drift(rng, n, M, sc.dt)
        project = PLANE
    else:
        clean_expert = path
    noisy_expert = clean_expert + white_noise(rng, factors.sensor_noise, clean_expert.shape)

    if sc.reference == "desired":
        E = clean_expert - desired

        def scale_rule(shape: np.ndarray) -> float:
            return scale_for_desired(E, shape, sc.rmse_limit, sc.paper_omega, M)
    else:

        def scale_rule(shape: np.ndarray) -> float:
            return sc.target_deviation / float(window_rmse(shape, M).max())

    cal = calibrate_trainee(clean_expert, sc.target_skill, sc.target_deviation, sc.dt, factors,
                            seed=seed, noisy_expert=noisy_expert, scale_rule=scale_rule, equalize=M,
                            project=project)
    out = Trajectories(t=t, expert=noisy_expert, trainee=cal.trainee, desired=desired,
                       measured_skill=cal.skill, theta=cal.theta, scale=cal.scale, clean_expert=clean_expert)
    for arr in (out.t, out.expert, out.trainee, out.clean_expert) + (() if desired is None else (desired,)):
        arr.flags.writeable = False
    return out


_CASES = (
    Scenario("I-1", "expert", 0.92, 0.81, "figure_eight", Settings(rmse_limit=0.002), seed=11,
             notes="Scenario I: both operate at once, no fixed way to do the task; the live expert is the reference."),
    Scenario("I-2", "expert", 0.74, 0.57, "reach_and_place", Settings(rmse_limit=0.002), seed=12,
             notes="Scenario I with a weaker trainee (longer, jerkier path)."),
    Scenario("II-1", "recorded", 0.90, 0.90, "corridor", Settings(rmse_limit=0.0015), seed=21,
             notes="Scenario II: restricted range; the expert's single recording is replayed and is the reference."),
    Scenario("II-2", "recorded", 0.40, 0.55, "corridor", Settings(rmse_limit=0.0015), seed=22,
             notes="Scenario II, skill 0.4; the paper's ω = 0.55 exceeds its skill, the deviation is what bounds it."),
    Scenario("II-3", "recorded", 0.80, 0.86, "corridor", Settings(rmse_limit=0.0015), seed=23,
             notes="Scenario II, skill 0.8."),
    Scenario("III-1", "desired", 0.70, 0.60, "corridor", Settings(rmse_limit=0.005), seed=31,
             notes="Scenario III: a desired trajectory within the designated range; the paper gives no skill, "
                   "0.70 is our choice."),
    Scenario("III-2", "desired", 0.55, 0.55, "circle", Settings(rmse_limit=0.0033), seed=32,
             notes="Scenario III without constraints; the expert is closer to X_D than the trainee."),
)

SCENARIOS: dict[str, Scenario] = {sc.name: sc for sc in _CASES}
"""The paper's seven cases by name."""


def get_scenario(name: str) -> Scenario:
    """A built-in scenario by name ("I-1", "I-2", "II-1", "II-2", "II-3", "III-1", "III-2")."""
    key = name.strip().upper()
    if key not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    return SCENARIOS[key]


def build_session(scenario: Scenario, *, seed: int | None = None, policy=None, safety=(), slave=None,
                  learning=None, initial_omega: float = 0.0, rate_limit: float | None = None, record: bool = True,
                  max_authority: float | None = None, rmse_limit: float | None = None, continuity=None,
                  feedback: str = "decision", settings: Settings | None = None):
    """A :class:`~shared_control.session.TrainingSession` on a scenario's consoles.

    Parameters
    ----------
    scenario : Scenario
    seed : int, optional
        Operators' seed (the scenario's own by default).
    policy, safety, slave, record
        As for :class:`~shared_control.session.TrainingSession`.
    learning : LearningModel, optional
        Replace the stationary trainee by a learning one starting from the calibrated trainee.
    initial_omega : float
        The session's starting authority.
    settings : Settings, optional
        The settings the session runs at (a rig's); the scenario's own by default.  Its sample period and
        window must be the scenario's (the consoles are generated at them).
    rate_limit, max_authority, rmse_limit, continuity : optional
        Settings applied over ``settings`` (None: keep its value).
    feedback : str
        ``SessionConfig.feedback``: what the observation reports after a layer cut a decision.
    """
    from .session import ArrayDevice, SessionConfig, TrainingSession

    base = scenario.settings if settings is None else settings
    if (base.dt, base.window) != (scenario.dt, scenario.window):
        raise ValueError(f"build_session: the settings' dt and window ({base.dt:g} s, {base.window:g} s) must be the "
                         f"scenario's ({scenario.dt:g} s, {scenario.window:g} s)")
    over = {k: v for k, v in (("rmse_limit", rmse_limit), ("max_authority", max_authority),
                              ("rate_limit", rate_limit), ("continuity", continuity)) if v is not None}
    tr = scenario.generate(seed)
    s = scenario.seed if seed is None else int(seed)
    cfg = SessionConfig(settings=replace(base, **over) if over else base,
                        reference=scenario.session_reference,
                        initial_omega=initial_omega, feedback=feedback)
    expert = ArrayDevice(tr.expert, scenario.dt)
    trainee = ArrayDevice(tr.trainee, scenario.dt) if learning is None else learning_trainee(scenario, learning, s)
    desired = ArrayDevice(tr.desired, scenario.dt) if tr.desired is not None else None
    return TrainingSession(cfg, expert, trainee, desired=desired, policy=policy, safety=safety, slave=slave,
                           record=record)


def learning_trainee(scenario: Scenario, learning, seed: int | None = None):
    """The scenario's trainee as one who learns (a :class:`~shared_control.devices.LearningTraineeDevice`): at
    its starting skill σ_0 it is the calibrated stationary trainee of ``scenario.generate(seed)``, sample for
    sample; its deviation shrinks with practice at the authority it is given (``learning``: a
    :class:`~shared_control.operators.LearningModel`)."""
    from .devices import LearningTraineeDevice
    from .operators import equalizing_gain

    s = scenario.seed if seed is None else int(seed)
    tr = scenario.generate(s)
    D_s, D_r = trainee_deviations(tr.clean_expert, scenario.dt, TraineeFactors(), seed=s)
    if scenario.reference == "desired":
        D_s, D_r = D_s @ PLANE, D_r @ PLANE
    noise = np.asarray(tr.trainee) - tr.clean_expert  # reuse the stationary trainee's sensor noise floor
    noise = noise - tr.scale * mix_deviations(D_s, D_r, tr.theta, scenario.window_samples)
    # the stationary trainee's equalizing gain, applied to both shapes: at σ = σ0 the device is that trainee
    gain = equalizing_gain(math.cos(tr.theta) * D_s + math.sin(tr.theta) * D_r, scenario.window_samples)
    D_s, D_r = D_s * gain[:, None], D_r * gain[:, None]
    return LearningTraineeDevice(tr.clean_expert, D_s, D_r, tr.scale, tr.theta, learning, noise, scenario.dt)


def _omega_check(sc: Scenario, tr: Trajectories) -> float:  # used by tests and docs
    from scipy.optimize import brentq

    M = sc.window_samples
    if sc.reference == "desired":
        E = tr.expert - tr.desired
        D = tr.trainee - tr.expert
        f = lambda w: float(window_rmse(E + w * D, M).max()) - sc.rmse_limit  # noqa: E731
        return brentq(f, 0.0, 1.0) if f(1.0) > 0 else 1.0
    return min(sc.max_authority, sc.rmse_limit / float(window_rmse(tr.trainee - tr.expert, M).max()))


if __name__ == "__main__":  # pragma: no cover
    for sc in _CASES:
        tr = sc.generate()
        print(sc.name, round(tr.measured_skill, 4), round(_omega_check(sc, tr), 4), sc.paper_omega,
              math.sqrt(np.mean(np.sum((tr.trainee - tr.expert) ** 2, 1))))


# -- a population of trainees: the generalist's training and validation draws --------------------------


@dataclass(frozen=True)
class TraineePopulation:
    """A distribution over trainees, tasks and thresholds, drawn per episode (the generalist's curriculum).

    Each draw picks a task, one of ``material_seeds`` expert trajectories on it, a threshold ε, whether the
    reference is a desired trajectory (the expert then drifting off it by up to ``expert_fraction``·ε, as
    in scenarios III), and a trainee: an optimal authority ω* in ``omega_range`` and a roughness θ in
    ``roughness_range`` mix the smooth and rough deviation shapes, scaled so that ω* is the analytic optimum.
    """

    omega_range: tuple[float, float] = (0.3, 1.0)
    """Range of the optimal authority ω* drawn."""
    roughness_range: tuple[float, float] = (0.0, 0.12)
    """Range of the mix angle θ (rad) between smooth and rough deviation; sets the skill."""
    thresholds: tuple[float, ...] = (0.002, 0.0015, 0.005, 0.0033)
    """The ε drawn (m): the paper's 0.2, 0.15, 0.5 and 0.33 cm."""
    desired_fraction: float = 0.25
    """Share of draws against a desired trajectory."""
    expert_fraction: float = Scenario.expert_fraction
    """Against a desired trajectory: the expert's drift from it, as a fraction of ε (as the scenarios')."""
    sensor_noise: float = TraineeFactors.sensor_noise
    """Console sensor noise (m), on both consoles."""
    material_seeds: int = 4
    """Expert trajectories (and deviation shapes) per task."""
    draws: int = 20
    """Trainees drawn at most per episode for one whose deviation the continuity screen accepts."""
    roughness_power: float = 1.0
    """θ = lo + (hi − lo)·u^p, u uniform: p = 1 draws θ uniformly; p > 1 draws smooth (skilled) trainees more
    often (the skill Φ_Δ falls steeply with θ: 0.9 at θ = 0.005, 0.4 at 0.05)."""


@lru_cache(maxsize=4)
def _noise_pool(n: int) -> np.ndarray:
    """Unit normal noise (2, 2n, 3), drawn once per process from a fixed seed (read-only)."""
    pool = np.random.default_rng(0x5E550).standard_normal((2, 2 * n, 3))
    pool.flags.writeable = False
    return pool


def sensor_noise(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    """Both consoles' sensor noise (2, n, 3) of standard deviation ``sigma``: a stretch of the process's noise
    pool at an offset drawn from ``rng`` (the same ``rng`` state gives the same noise).

    Drawing 1.2 million normals for every 200 s episode was two thirds of a trainee's draw; within an episode
    the samples are independent normals as before, and two episodes' stretches are offsets of one sequence
    (at σ = 10 µm, far below anything the skill or the deviation resolves).  The non-stationary training
    draws use it (``NonStationaryTrainee.pooled``); the population's draws keep their own noise, because
    the generalist's training is chaotic in its trainees: with pooled noise the same seed trained an agent
    0.065 from ω* on III-2 (0.015 at worst with its own): a change of luck, not of method (how much an
    agent depends on its seed is what ``reproduce --seeds`` measures).
    """
    pool = _noise_pool(int(n))
    offset = int(rng.integers(int(n) + 1))
    return sigma * pool[:, offset : offset + int(n)]


@lru_cache(maxsize=len(TASKS) * 4)  # every (task, seed) pair: ~14 MB each at 200 s
def _task_material(task: str, duration: float, dt: float, seed: int):
    X = expert_trajectory(task, duration, dt, seed=seed)
    D_s, D_r = trainee_deviations(X, dt, seed=seed)
    for a in (X, D_s, D_r):
        a.flags.writeable = False
    return X, D_s, D_r


@dataclass(frozen=True)
class PopulationDraw:
    """One trainee of a :class:`TraineePopulation`: consoles (N, 3), threshold and what was drawn."""

    task: str
    """The task's name (one of ``TASKS``)."""
    rmse_limit: float
    """ε drawn (m)."""
    expert: np.ndarray
    """X_E (N, 3), with sensor noise (and drift off X_D against a desired trajectory)."""
    trainee: np.ndarray
    """X_T (N, 3)."""
    desired: np.ndarray | None
    """X_D (N, 3), or None for the expert reference."""
    omega_target: float
    """The optimal authority ω* the trainee was sized for."""
    roughness: float
    """The mix angle θ (rad) of its deviation."""


def draw_from_population(population: TraineePopulation, rng: np.random.Generator, duration: float, dt: float,
                         window: float, accept=None) -> PopulationDraw:
    """Draw one trainee (seeded by ``rng``) for a session of ``duration`` s at ``dt``, windows of ``window`` s.

    ``accept(expert, trainee)``, optional: a drawn trainee is kept only if it returns True (the session's
    deviation screen), else drawn again, up to ``population.draws`` times (the last draw is kept).
    """
    p = population
    task = TASKS[int(rng.integers(len(TASKS)))]
    X, D_s, D_r = _task_material(task, duration, dt, int(rng.integers(p.material_seeds)))
    eps = float(rng.choice(p.thresholds))
    M = samples_per_window(window, dt)
    noise = white_noise(rng, p.sensor_noise, (2,) + X.shape)  # its own noise: see sensor_noise
    desired = None
    expert = X + noise[0]
    if rng.random() < p.desired_fraction:  # as the scenarios: expert drift normal to the plane
        desired = X
        expert = X + p.expert_fraction * eps * expert_drift(rng, X.shape[0], M, dt) + noise[0]
        D_s, D_r = D_s @ PLANE, D_r @ PLANE
    for _ in range(p.draws):
        target = float(rng.uniform(*p.omega_range))
        lo, hi = p.roughness_range
        theta = float(lo + (hi - lo) * rng.uniform() ** p.roughness_power)
        shape = mix_deviations(D_s, D_r, theta, M)
        if desired is not None:
            scale = scale_for_desired(expert - desired, shape, eps, target, M)
        else:
            scale = eps / (target * float(window_rmse(shape, M).max()))
        trainee = np.multiply(shape, scale, out=shape)  # expert + scale·shape + noise, in the shape's buffer
        trainee += expert
        trainee += noise[1]
        if accept is None or accept(expert, trainee):
            break
    return PopulationDraw(task, eps, expert, trainee, desired, target, theta)
