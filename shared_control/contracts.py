"""The session loop's contracts: the protocols it plugs into, its settings and what it reports.

:class:`~shared_control.session.TrainingSession` depends only on these, so
``safety`` and ``rl`` plug into it without this package importing them:

* :class:`OperatorDevice` yields console samples (a NaN row is a missing sample);
* :class:`AuthorityPolicy` maps the observation (Φ_Δ, ω, Δ/ε) to an action ω̂ ∈ [0, 1];
* :class:`SafetyLayer` screens samples, bounds ω at each decision and guards it per sample;
* :class:`Slave` turns the fused command into the robot's actual output.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from estimation import KinematicsConfig, KinematicState

from .continuity import ContinuityConfig
from .settings import DEFAULT_SETTINGS, Settings, embeds_settings

__all__ = ["VIOLATION_EXCESS", "OBSERVATION_HIGH", "clip_observation", "OperatorDevice", "AuthorityPolicy",
           "SafetyLayer", "CoreRule", "InputScreen", "DecisionBound", "Resets", "Prepares", "PythonSampleGuard",
           "Slave",
           "SessionConfig", "REFERENCES", "FEEDBACK_MODES", "OBSERVATIONS", "DecisionContext",
           "BlockContext", "WindowResult"]


@runtime_checkable
class OperatorDevice(Protocol):
    """A console, real or synthetic: :meth:`read` returns the next ``n`` samples."""

    def read(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(t, x)``: time stamps (n,) in seconds and positions (n, 3) in metres; NaN rows are missing."""

    def reset(self) -> None:
        """Rewind to the start."""


OBSERVATION_HIGH = (1.0, 1.0, 10.0)
"""Upper bounds of the observation ``[Φ_Δ, ω, Δ/ε]``, the policy's input domain (the lower bounds are 0)."""


def clip_observation(phi: float, omega: float, relative_deviation: float) -> np.ndarray:
    """The policy's observation ``[Φ_Δ, ω, Δ/ε]``, each clipped to ``[0, OBSERVATION_HIGH]``.

    One form for training (the environment), the session loop and the server's decider, so that a
    policy never sees an input outside the domain it was trained on.  A non-finite entry is read as its
    worst case: Φ_Δ and ω as 0, Δ/ε as its upper bound.
    """
    worst = (0.0, 0.0, OBSERVATION_HIGH[2])
    out = np.empty(3)
    for i, v in enumerate((phi, omega, relative_deviation)):
        v = float(v)
        out[i] = min(max(v, 0.0), OBSERVATION_HIGH[i]) if math.isfinite(v) else worst[i]
    return out


class AuthorityPolicy(Protocol):
    """Maps the observation to the action ω̂ ∈ [0, 1]: the paper's ``[Φ_Δ, ω, Δ/ε]``, or the forecast observation
    (:mod:`shared_control.observation`) for a policy whose ``obs_dim`` is 8."""

    def __call__(self, observation: np.ndarray) -> float: ...


@dataclass(frozen=True)
class DecisionContext:
    """What a safety layer may use to bound ω at a decision (the start of a window)."""

    dt: float
    window_samples: int
    rmse_limit: float
    max_authority: float
    rate_limit: float
    expert_state: KinematicState
    trainee_state: KinematicState
    reference_state: KinematicState | None
    last_expert: np.ndarray
    last_trainee: np.ndarray
    last_reference: np.ndarray
    reference: str
    last_deviation_sq: np.ndarray | None = None
    """‖X_T − X_E‖² per sample of the last window (M,), kept by the loop as it runs (saves a pass at decisions)."""
    continuity: ContinuityConfig = field(default_factory=ContinuityConfig)
    """The session's command-continuity contract (how fast ω can move to a new value)."""


@dataclass(frozen=True)
class BlockContext:
    """What a safety layer sees of a block of samples before they are fused."""

    t: np.ndarray
    expert: np.ndarray
    trainee: np.ndarray
    reference: np.ndarray
    sample_in_window: int
    window_samples: int
    rmse_limit: float
    dt: float = DEFAULT_SETTINGS.dt
    """Sample interval (s), the session's."""
    continuity: ContinuityConfig = field(default_factory=ContinuityConfig)
    """The session's command-continuity contract (a layer that changes ω keeps it)."""
    omega_prev: float = 0.0
    """The authority applied at the sample before the block."""
    speed_prev: float = 0.0
    """Its change at that sample, Δω."""


@runtime_checkable
class CoreRule(Protocol):
    """A safety layer that is one of the real-time core's own per-sample rules (the input watchdog, the budget
    guard): the session hands it its core when it is built, and the rule switches itself on there, writes its
    settings and keeps its state in the core (``core``: a :class:`~shared_control.core.SessionCore`)."""

    def attach(self, core) -> None:
        """Take part in ``core``'s ticks from now on (settings checked against the session's, e.g. ε only tighter)."""


@runtime_checkable
class InputScreen(Protocol):
    """A layer that screens console samples in Python before the core sees them (a custom check)."""

    def screen(self, t_expert: np.ndarray, x_expert: np.ndarray, t_trainee: np.ndarray, x_trainee: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Masks of usable expert and trainee samples (n,) and event strings; an unusable one is bridged (the
        trainee's) or stops the session (the expert's), as an unusable sample of the core's own watchdog."""


@runtime_checkable
class DecisionBound(Protocol):
    """A layer that bounds the authority at each decision (the predictive filter)."""

    def decide(self, proposed: float, previous: float, ctx: DecisionContext) -> tuple[float, dict]:
        """The bounded authority for the next window (≤ ``proposed``) and a record of what was done."""


@runtime_checkable
class Resets(Protocol):
    """A layer with state of its own that a new episode forgets (the session calls :meth:`reset` at each start)."""

    def reset(self) -> None:
        """Forget the last episode."""


@runtime_checkable
class Prepares(Protocol):
    """A layer that builds something lazily (a solver's workspace) and can build it before a live run starts."""

    def prepare(self) -> None:
        """Build it now (:meth:`~shared_control.session.TrainingSession.prepare`)."""


@runtime_checkable
class PythonSampleGuard(Protocol):
    """A per-sample guard written in Python (``guard(omega, ctx)``): what a session refuses, since the per-sample
    safety arithmetic is the real-time core's alone (a guard takes part as a :class:`CoreRule`)."""

    def guard(self, omega: np.ndarray, ctx: BlockContext) -> np.ndarray:
        """The authority the window's budget allows, per sample."""


SafetyLayer = CoreRule | InputScreen | DecisionBound
"""A session's safety layer: a rule of the core, an input screen, or a decision bound (or several of them).

The per-sample safety is the core's alone (C, :mod:`shared_control.core`); a layer adds per-sample
arithmetic only by being one of its rules.  A layer may also be :class:`Resets` (called at each episode's
start) and :class:`Prepares` (builds its solver workspace before a live run)."""


class Slave(Protocol):
    """The slave robot (or a model of it): fused command block (n, 3) → actual output (n, 3)."""

    def reset(self) -> None:
        """Return the robot (model) to its start state."""

    def track_block(self, X: np.ndarray) -> np.ndarray:
        """The robot's actual positions X_out (n, 3) for the commanded X_R (n, 3)."""

    # optional: track_one(x: (3,)) -> (3,), the same for one sample (the live path)


REFERENCES = ("expert", "desired")
"""What a window's deviation is measured against: the expert's command, or a desired-trajectory device.  Its
index is the reference's code on the wire (``live.protocol.Hello.reference``) and in the core."""

OBSERVATIONS = ("paper", "forecast", "worst", "worst-age")
"""The policy's observation kinds (:mod:`shared_control.observation`): the paper's (Φ_Δ, ω, Δ/ε); those
three with the last windows' bounds, the last window's trend and its cut share (a forecaster's inputs); those
eight with the worst window bound of the session so far (the bound ω* is, for a stationary trainee); and those
nine with that bound's age and the recent windows' worst bound."""

VIOLATION_EXCESS = ("relative", "authority", "session")
"""How a reward's violation penalty measures a window's excess over ε (``rl.reward.RewardConfig.violation_excess``,
a rig profile's ``[reward] violation_excess``): relative to ε (the paper's), in authority (the authority above
the window's bound), or against the session's ω* (the authority above the largest constant whose every window
stays within ε; a simulated trainee's, known where it is drawn)."""

FEEDBACK_MODES = ("decision", "applied")
"""What the next observation's ω and Δ report where the safety layers lowered a window's authority below its
decision: the decision's own consequences (:func:`shared_control.window.decision_feedback`), or the applied."""


@embeds_settings("rmse_limit", "dt", "window", "max_authority", "rate_limit", "continuity", "workspace")
@dataclass(frozen=True)
class SessionConfig:
    """The session loop's settings: the rig's block, and what is the session's own.

    ``SessionConfig(rmse_limit=0.002, dt=2e-3)`` still works: each setting's name is a keyword applied over
    ``settings`` (:func:`~shared_control.settings.embeds_settings`), and reads back as ``cfg.rmse_limit``.
    """

    settings: Settings = field(default_factory=Settings)
    """The rig's settings: dt, the window, ε, ζ, the rate limit, the continuity contract, the workspace box."""
    reference: str = "expert"
    """"expert" (X_E is the reference) or "desired" (a desired-trajectory device is)."""
    initial_omega: float = 0.0
    """Authority at the start (clipped to [0, ζ])."""
    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    """Tuning of the online Kalman filters."""
    feedback: str = "decision"
    """What the observation's ω and Δ report after a layer cut the decision: "decision" or "applied"."""
    observation: str = "paper"
    """The policy's observation: "paper" (Φ_Δ, ω, Δ/ε), "forecast" (those and five more), "worst" (the
    forecast's and the session's worst window bound so far) or "worst-age" (those, that bound's age and the recent
    windows' worst), :mod:`shared_control.observation`."""

    def __post_init__(self) -> None:
        if not isinstance(self.settings, Settings):
            raise ValueError(f"SessionConfig.settings must be a Settings, got {type(self.settings).__name__}")
        if self.feedback not in FEEDBACK_MODES:
            raise ValueError(f"SessionConfig.feedback must be one of {FEEDBACK_MODES}, got {self.feedback!r}")
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"SessionConfig.observation must be one of {OBSERVATIONS}, got {self.observation!r}")
        if self.reference not in REFERENCES:
            raise ValueError(f"SessionConfig.reference must be 'expert' or 'desired', got {self.reference!r}")
        if not (isinstance(self.initial_omega, (int, float)) and math.isfinite(self.initial_omega)):
            raise ValueError(f"SessionConfig.initial_omega must be a finite number in [0, 1], "
                             f"got {self.initial_omega!r}")

    @property
    def window_samples(self) -> int:
        """Samples per decision window."""
        return self.settings.window_samples


@dataclass(slots=True)
class WindowResult:
    """One decision window: what was decided and what happened.

    A plain (slotted) record, not a frozen one: one is built per decision on
    the training hot path, and a frozen dataclass costs five times as much to
    build.  Treat it as read-only.
    """

    index: int
    observation: np.ndarray
    action: float
    proposed: float
    omega_target: float
    omega_mean: float
    omega_last: float
    delta: float
    cost: float
    violation: bool
    skill: float
    intervened: bool
    fallback: bool
    guard_samples: int
    trainee_faults: int
    samples: int
    stopped: bool
    filter_info: dict
    partial: bool = False
    """The session stopped before the window's end: ``delta`` is the RMSE over the samples it had, and
    ``violation`` says whether they overspent the whole window's budget M ε² (the guarantee's terms)."""
    timed_out: bool = False
    """No decision reached the station in time: the expert alone from the time-out on (live sessions only)."""
    filter_samples: int = 0
    """Samples at which the predictive filter held the target below the proposal (at the window's start or in
    its re-projections inside the window) while ω was below the proposal."""
    omega_variation: float = 0.0
    """Σ|Δω| over the window's samples: how much the applied authority moved inside it (swings, chattering)."""
    cut_samples: int = 0
    """Samples the layers cut, each once: the guard lowered ω there, or the filter held it below the proposal (a
    sample can be both, so this is at most ``guard_samples + filter_samples`` and at most ``samples``)."""
