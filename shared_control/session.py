"""The one session loop: read both consoles → estimate → assess skill → decide → bound → fuse → slave → measure.

Training, validation and live use all run :class:`TrainingSession`.  It works
on blocks of samples: a whole decision window at once in simulation, one
sample at a time live; both are the same code, and a window processed as one
block equals the same window fed sample by sample (tested to 1e-9).

The loop depends only on the small protocols defined here, so ``safety`` and
``rl`` plug into it without this package importing them:

* :class:`OperatorDevice` yields console samples (a NaN row is a missing sample);
* :class:`AuthorityPolicy` maps the observation (Φ_Δ, ω, Δ/ε) to an action ω̂ ∈ [0, 1];
* :class:`SafetyLayer` screens samples, bounds ω at each decision and guards it per sample;
* :class:`Slave` turns the fused command into the robot's actual output.

Built in, whatever layers are plugged: a non-finite trainee sample gets ω = 0
(and the ramp restarts from 0); a non-finite expert sample holds the last
command and stops the session with a reason.  A NaN never reaches the slave.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from estimation import KinematicsConfig, KinematicState

from .fusion import Authority, AuthorityConfig
from .skill import OnlineSkillAssessor

__all__ = [
    "OperatorDevice",
    "AuthorityPolicy",
    "SafetyLayer",
    "Slave",
    "SessionConfig",
    "DecisionContext",
    "BlockContext",
    "WindowResult",
    "TrainingSession",
    "ArrayDevice",
    "LearningTraineeDevice",
    "ConstantPolicy",
]


@runtime_checkable
class OperatorDevice(Protocol):
    """A console, real or synthetic: :meth:`read` returns the next ``n`` samples."""

    def read(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(t, x)``: time stamps (n,) in seconds and positions (n, 3) in metres; NaN rows are missing."""

    def reset(self) -> None:
        """Rewind to the start."""


class AuthorityPolicy(Protocol):
    """Maps the observation ``[Φ_Δ, ω, Δ/ε]`` to the action ω̂ ∈ [0, 1]."""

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


class SafetyLayer(Protocol):
    """A safety hook. All three methods are called by the loop; return inputs unchanged to abstain."""

    def reset(self) -> None: ...

    def screen(self, t_expert: np.ndarray, x_expert: np.ndarray, t_trainee: np.ndarray, x_trainee: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Masks of usable expert and trainee samples (n,) and event strings."""

    def decide(self, proposed: float, previous: float, ctx: DecisionContext) -> tuple[float, dict]:
        """The bounded authority for the next window and a record of what was done."""

    def guard(self, omega: np.ndarray, ctx: BlockContext) -> np.ndarray:
        """Per-sample authority (n,), never above ``omega``."""


class Slave(Protocol):
    """The slave robot (or a model of it): fused command block (n, 3) → actual output (n, 3)."""

    def reset(self) -> None: ...

    def track_block(self, X: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class SessionConfig:
    """The session loop's settings."""

    rmse_limit: float
    """ε, the expert's RMSE threshold on Δ (m)."""
    dt: float = 1e-3
    """Sample interval (s)."""
    window: float = 1.0
    """Decision window (s); one agent decision per window."""
    max_authority: float = 1.0
    """ζ, the instructor's cap (Eq. 6)."""
    rate_limit: float = 1.0
    """Largest increase of ω per second (1/s)."""
    reference: str = "expert"
    """"expert" (X_E is the reference) or "desired" (a desired-trajectory device is)."""
    initial_omega: float = 0.0
    """Authority at the start (clipped to [0, ζ])."""
    kinematics: KinematicsConfig = field(default_factory=KinematicsConfig)
    """Tuning of the online Kalman filters."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rmse_limit) and self.rmse_limit > 0):
            raise ValueError(f"SessionConfig.rmse_limit must be a finite number > 0 (m), got {self.rmse_limit!r}")
        if not (self.dt > 0 and self.window >= self.dt):
            raise ValueError("SessionConfig needs dt > 0 and window >= dt (s)")
        if self.reference not in ("expert", "desired"):
            raise ValueError(f"SessionConfig.reference must be 'expert' or 'desired', got {self.reference!r}")
        AuthorityConfig(self.max_authority, self.rate_limit)  # validates both

    @property
    def window_samples(self) -> int:
        """Samples per decision window."""
        return int(round(self.window / self.dt))


@dataclass(frozen=True)
class WindowResult:
    """One decision window: what was decided and what happened."""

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


class ConstantPolicy:
    """A policy that always answers the same action ω̂."""

    def __init__(self, action: float) -> None:
        if not (0.0 <= action <= 1.0):
            raise ValueError(f"ConstantPolicy action must lie in [0, 1], got {action!r}")
        self.action = float(action)

    def __call__(self, observation: np.ndarray) -> float:
        return self.action


class ArrayDevice:
    """Replays pre-computed samples (a synthetic operator or a recorded session) as a console."""

    def __init__(self, x: np.ndarray, dt: float = 1e-3, t: np.ndarray | None = None) -> None:
        self.x = np.asarray(x, dtype=float)
        if self.x.ndim != 2 or self.x.shape[1] != 3:
            raise ValueError(f"ArrayDevice needs positions of shape (N, 3), got {self.x.shape}")
        self.t = np.arange(self.x.shape[0]) * dt if t is None else np.asarray(t, dtype=float)
        self.reset()

    def __len__(self) -> int:
        return self.x.shape[0]

    def reset(self) -> None:
        self.i = 0

    @property
    def remaining(self) -> int:
        return self.x.shape[0] - self.i

    def read(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        j = min(self.i + n, self.x.shape[0])
        t, x = self.t[self.i : j], self.x[self.i : j]
        self.i = j
        return t, x


class LearningTraineeDevice:
    """A trainee console whose latent skill grows with the authority they are given.

    Driven by :class:`shared_control.operators.LearningModel` (a model, stated
    as such there): the session reports each block's applied ω through
    :meth:`observe`, and the next samples are generated with the updated skill,

    ``X_T = X_E + d_0 g · unit(cos(θ_0 g) D_s + sin(θ_0 g) D_r)``, ``g = (1 − σ)/(1 − σ_0)``.

    Parameters
    ----------
    expert : ndarray (N, 3)
        The expert's noise-free positions.
    D_s, D_r : ndarray (N, 3)
        Unit-RMS smooth and rough deviation shapes (:func:`~shared_control.operators.trainee_deviations`).
    scale, theta : float
        The calibrated stationary trainee's deviation scale d_0 and mix angle θ_0.
    model : LearningModel
    noise : ndarray (N, 3), optional
        Sensor noise added to the output.
    dt : float
    """

    def __init__(self, expert, D_s, D_r, scale: float, theta: float, model, noise=None, dt: float = 1e-3) -> None:
        self.expert = np.asarray(expert, dtype=float)
        self.D_s = np.asarray(D_s, dtype=float)
        self.D_r = np.asarray(D_r, dtype=float)
        # mean squares and cross term of the shapes: the RMS of any mix without touching the samples
        self._ss = float(np.mean(np.sum(self.D_s * self.D_s, axis=1)))
        self._rr = float(np.mean(np.sum(self.D_r * self.D_r, axis=1)))
        self._cross = float(np.mean(np.sum(self.D_s * self.D_r, axis=1)))
        self.scale, self.theta, self.model, self.dt = float(scale), float(theta), model, float(dt)
        self.noise = np.zeros_like(self.expert) if noise is None else np.asarray(noise, dtype=float)
        self.reset()

    def reset(self) -> None:
        self.i = 0
        self.sigma = float(self.model.initial_skill)

    def read(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        j = min(self.i + n, self.expert.shape[0])
        g = float(self.model.gap(self.sigma))
        th = self.theta * g
        c, s = math.cos(th), math.sin(th)
        rms = math.sqrt(max(c * c * self._ss + s * s * self._rr + 2 * c * s * self._cross, 1e-300))
        sl = slice(self.i, j)
        x = self.expert[sl] + (self.scale * g / rms) * (c * self.D_s[sl] + s * self.D_r[sl]) + self.noise[sl]
        t = np.arange(self.i, j) * self.dt
        self.i = j
        return t, x

    def observe(self, omega: np.ndarray) -> None:
        """The authority applied to the last samples: practice under authority raises the skill."""
        if len(omega):
            self.sigma = float(self.model.advance(self.sigma, np.asarray(omega), self.dt)[-1])


class _Identity:
    def reset(self) -> None:
        pass

    def track_block(self, X: np.ndarray) -> np.ndarray:
        return X


class TrainingSession:
    """The one session core.

    Parameters
    ----------
    config : SessionConfig
    expert, trainee : OperatorDevice
        The two consoles.
    desired : OperatorDevice, optional
        The desired trajectory X_D (``config.reference == "desired"``).
    policy : AuthorityPolicy, optional
        Asked at every decision unless :meth:`run_window` is given an action.
    safety : sequence of SafetyLayer
        Applied in order.
    slave : Slave, optional
        The robot (or its model); without one X_out = X_R.
    record : bool
        Keep per-sample logs (see :meth:`log`).
    """

    def __init__(self, config: SessionConfig, expert: OperatorDevice, trainee: OperatorDevice,
                 desired: OperatorDevice | None = None, policy: AuthorityPolicy | None = None,
                 safety: tuple | list = (), slave: Slave | None = None, record: bool = True) -> None:
        if config.reference == "desired" and desired is None:
            raise ValueError("reference 'desired' needs a desired-trajectory device")
        self.config = config
        self.expert, self.trainee, self.desired = expert, trainee, desired
        self.policy = policy
        self.safety = list(safety)
        self.slave = slave or _Identity()
        self.record = record
        self.authority = Authority(AuthorityConfig(config.max_authority, config.rate_limit))
        self.skill = OnlineSkillAssessor(config.dt, 3, config.kinematics)
        self.reset()

    # -- state ----------------------------------------------------------------------
    def reset(self, initial_omega: float | None = None) -> None:
        """Rewind devices, filters, budgets and logs; start from ``initial_omega``."""
        for dev in (self.expert, self.trainee, self.desired):
            if dev is not None:
                dev.reset()
        for layer in self.safety:
            layer.reset()
        self.slave.reset()
        self.skill.reset()
        w0 = self.config.initial_omega if initial_omega is None else initial_omega
        self.authority.reset(w0)
        if self.desired is not None and self.config.reference == "desired":
            from estimation import KinematicKF

            self._kf_ref = KinematicKF(self.config.dt, 3, self.config.kinematics, steady=True)
        else:
            self._kf_ref = None
        self.sample = 0
        self.stopped = False
        self.stop_reason = ""
        self.events: list[tuple[int, str]] = []
        self.windows: list[WindowResult] = []
        self._phi = 1.0
        self._last_delta = 0.0
        self._sumsq = 0.0
        self._in_window = 0
        self._win = None
        self._last_cmd = None
        M = self.config.window_samples
        self._last = {k: np.zeros((M, 3)) for k in ("expert", "trainee", "reference")}
        self._logs: dict[str, list[np.ndarray]] = {k: [] for k in
                                                   ("t", "expert", "trainee", "reference", "fused", "output",
                                                    "omega", "phi", "error")}

    def observation(self) -> np.ndarray:
        """``[Φ_Δ, ω, Δ/ε]``: the skill so far, the current authority and the last window's deviation."""
        return np.array([self._phi, self.authority.omega, self._last_delta / self.config.rmse_limit])

    # -- the loop -------------------------------------------------------------------
    def _decide(self, action: float | None) -> None:
        cfg = self.config
        obs = self.observation()
        if action is None:
            if self.policy is None:
                raise ValueError("no action given and the session has no policy")
            action = float(self.policy(obs))
        proposed = self.authority.set_action(action)
        omega, info = proposed, {"intervened": False, "fallback": False}
        ctx = DecisionContext(
            dt=cfg.dt, window_samples=cfg.window_samples, rmse_limit=cfg.rmse_limit,
            max_authority=cfg.max_authority, rate_limit=cfg.rate_limit,
            expert_state=self.skill.expert_state(), trainee_state=self.skill.trainee_state(),
            reference_state=None if self._kf_ref is None else self._kf_ref.state(),
            last_expert=self._last["expert"], last_trainee=self._last["trainee"],
            last_reference=self._last["reference"], reference=cfg.reference,
        )
        for layer in self.safety:
            omega, rec = layer.decide(omega, self.authority.omega, ctx)
            info["intervened"] |= bool(rec.get("intervened", False))
            info["fallback"] |= bool(rec.get("fallback", False))
            info.update({k: v for k, v in rec.items() if k not in ("intervened", "fallback")})
        self.authority.set_target(omega)
        self._win = {"index": len(self.windows), "obs": obs, "action": float(action), "proposed": proposed,
                     "target": float(omega), "info": info, "omega_sum": 0.0, "guard": 0, "faults": 0}
        self._sumsq = 0.0
        self._in_window = 0

    def _close_window(self) -> WindowResult:
        cfg = self.config
        w = self._win
        n = max(self._in_window, 1)
        delta = math.sqrt(self._sumsq / n)  # Eq. (9), RMSE over the window
        self._last_delta = delta
        res = WindowResult(
            index=w["index"], observation=w["obs"], action=w["action"], proposed=w["proposed"],
            omega_target=w["target"], omega_mean=w["omega_sum"] / n, omega_last=self.authority.omega,
            delta=delta, cost=max(0.0, delta - cfg.rmse_limit), violation=delta > cfg.rmse_limit * (1 + 1e-9),
            skill=self._phi, intervened=w["info"]["intervened"], fallback=w["info"]["fallback"],
            guard_samples=w["guard"], trainee_faults=w["faults"], samples=self._in_window,
            stopped=self.stopped, filter_info=w["info"],
        )
        self.windows.append(res)
        self._win = None
        self._in_window = 0
        self._sumsq = 0.0
        return res

    def process(self, n: int, action: float | None = None) -> int:
        """Process up to ``n`` samples, never crossing a window boundary; returns samples processed.

        A decision is taken first when the block starts a window (with ``action``
        or, if None, the policy).
        """
        cfg = self.config
        M = cfg.window_samples
        if self.stopped:
            return 0
        n = min(n, M - self._in_window)
        t_e, XE = self.expert.read(n)
        t_t, XT = self.trainee.read(n)
        m = min(XE.shape[0], XT.shape[0])
        if self.desired is not None:
            _, XD = self.desired.read(n)
            m = min(m, XD.shape[0])
        if m == 0:
            self._stop("a console has no more samples")
            if self._win is not None and self._in_window:
                self._close_window()
            return 0
        if self._win is None:
            self._decide(action)
        t_e, XE, t_t, XT = t_e[:m], XE[:m], t_t[:m], XT[:m]
        ok_e = np.isfinite(XE).all(axis=1)
        ok_t = np.isfinite(XT).all(axis=1)
        for layer in self.safety:
            se, st, events = layer.screen(t_e, XE, t_t, XT)
            ok_e &= se
            ok_t &= st
            self.events.extend((self.sample, e) for e in events)
        if not ok_e.all():  # hold the last safe command and stop cleanly at the first bad expert sample
            k = int(np.argmin(ok_e))
            self._stop(f"expert console sample {self.sample + k} is unusable; holding the last command")
            if k == 0:
                if self._in_window:
                    self._close_window()
                return 0
            m = k
            t_e, XE, t_t, XT, ok_t = t_e[:m], XE[:m], t_t[:m], XT[:m], ok_t[:m]
        XD = XD[:m] if self.desired is not None else None
        XT_use = np.where(ok_t[:, None], XT, XE)
        phi = self.skill.update_block(XE, np.where(ok_t[:, None], XT, np.nan))
        if self._kf_ref is not None:
            self._kf_ref.filter_block(XD)
        X_ref = XE if cfg.reference == "expert" else XD
        omega = self.authority.ramp(m, cfg.dt)
        if not ok_t.all():
            omega = np.where(ok_t, omega, 0.0)
            last_bad = int(np.flatnonzero(~ok_t)[-1])
            # after a bad trainee sample the ramp restarts from 0 at the rate limit
            tail = np.arange(1, m - last_bad) * cfg.rate_limit * cfg.dt
            omega[last_bad + 1 :] = np.minimum(omega[last_bad + 1 :], tail)
            self._win["faults"] += int((~ok_t).sum())
            self.events.extend((self.sample + int(i), "trainee sample unusable: omega = 0")
                               for i in np.flatnonzero(~ok_t))
        guarded = omega
        if self.safety:
            ctx = BlockContext(t=t_e, expert=XE, trainee=XT_use, reference=X_ref,
                               sample_in_window=self._in_window, window_samples=M, rmse_limit=cfg.rmse_limit)
            for layer in self.safety:
                guarded = layer.guard(guarded, ctx)
            self._win["guard"] += int(np.count_nonzero(guarded < omega - 1e-15))
        self.authority.omega = float(guarded[-1])
        XR = XE + guarded[:, None] * (XT_use - XE)  # Eq. (1): (1 − ω) X_E + ω X_T
        Xout = self.slave.track_block(XR)
        for dev in (self.expert, self.trainee):
            observe = getattr(dev, "observe", None)
            if observe is not None:
                observe(guarded)
        err = Xout - X_ref
        sq = np.einsum("ij,ij->i", err, err)
        self._sumsq += float(sq.sum())
        self._win["omega_sum"] += float(guarded.sum())
        self._phi = float(phi[-1])
        self._last_cmd = XR[-1]
        i0 = self._in_window
        self._last["expert"][i0 : i0 + m] = XE
        self._last["trainee"][i0 : i0 + m] = XT_use
        self._last["reference"][i0 : i0 + m] = X_ref
        if self.record:
            L = self._logs
            for key, val in (("t", t_e), ("expert", XE), ("trainee", XT), ("reference", X_ref), ("fused", XR),
                             ("output", Xout), ("omega", guarded), ("phi", phi), ("error", np.sqrt(sq))):
                L[key].append(np.array(val, copy=True))
        self.sample += m
        self._in_window += m
        if self._in_window >= M or self.stopped:
            self._close_window()
        return m

    def _stop(self, reason: str) -> None:
        if not self.stopped:
            self.stopped = True
            self.stop_reason = reason
            self.events.append((self.sample, f"stop: {reason}"))

    def run_window(self, action: float | None = None, block: int | None = None) -> WindowResult | None:
        """Run one decision window, as one block (default) or in blocks of ``block`` samples.

        Returns the window's result, or None when the session had already stopped.
        """
        M = self.config.window_samples
        step = M if block is None else int(block)
        start = len(self.windows)
        first = True
        while len(self.windows) == start:
            done = self.process(step, action if first else None)
            first = False
            if done == 0 and len(self.windows) == start:
                return None
        return self.windows[-1]

    def run(self, windows: int | None = None, block: int | None = None) -> list[WindowResult]:
        """Run until the consoles end, the session stops, or ``windows`` windows are done."""
        out = []
        while not self.stopped and (windows is None or len(out) < windows):
            r = self.run_window(block=block)
            if r is None:
                break
            out.append(r)
        return out

    # -- logs -----------------------------------------------------------------------
    def log(self) -> dict[str, np.ndarray]:
        """Per-sample logs: t, expert, trainee, reference, fused (X_R), output (X_out), omega, phi, error.

        ``error`` is ‖X_out − X_ref‖ per sample.
        """
        return {k: (np.concatenate(v) if v else np.empty((0,) if k in ("t", "omega", "phi", "error") else (0, 3)))
                for k, v in self._logs.items()}

    def save(self, path, units: str = "m", overwrite: bool = False):
        """Save the per-sample log as a recorded session (time, expert, trainee, and desired if any)."""
        from .recording import Session, save_session

        L = self.log()
        desired = L["reference"] if self.config.reference == "desired" else None
        sess = Session(t=L["t"], expert=L["expert"], trainee=np.where(np.isfinite(L["trainee"]), L["trainee"],
                                                                       L["expert"]), desired=desired)
        return save_session(sess, path, units=units, overwrite=overwrite)
