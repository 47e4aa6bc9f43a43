"""The slave robot: a KUKA LBR iiwa 14 in Pinocchio, closed-loop IK at 1 kHz, and a linear model of it.

``IiwaModel`` wraps the Pinocchio model (built once from
``robots/iiwa_urdf/iiwa14.urdf``).  ``SlaveRobot`` maps the fused console
command into the robot's workspace and tracks it with damped-least-squares
closed-loop inverse kinematics that respects the joint position and velocity
limits.  ``LinearSlaveModel`` is a first-order model of
that tracking (python-control), fitted to the Pinocchio slave, which the
training loop uses for speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .settings import DEFAULT_SETTINGS

__all__ = ["URDF_PATH", "IiwaModel", "SlaveConfig", "SlaveRobot", "LinearSlaveModel", "HOME_Q"]

URDF_PATH = Path(__file__).resolve().parent.parent / "robots" / "iiwa_urdf" / "iiwa14.urdf"
HOME_Q = (0.0, 0.7, 0.0, -1.4, 0.0, 1.0, 0.0)
"""Home posture (rad): elbow up, flange about 0.6 m in front of the base, pointing down-forward."""


class IiwaModel:
    """Kinematic model of the LBR iiwa 14 R820 (Pinocchio), built once.

    Parameters
    ----------
    urdf : path-like, optional
        URDF file; the packaged ``iiwa14.urdf`` by default.
    ee_frame : str
        End-effector frame (the media flange).

    Attributes
    ----------
    nq : int
        Number of joints (7).
    q_min, q_max : ndarray (7,)
        Joint position limits (rad).
    v_max : ndarray (7,)
        Joint velocity limits (rad/s).
    tau_max : ndarray (7,)
        Joint torque limits (N m).
    """

    def __init__(self, urdf: str | Path | None = None, ee_frame: str = "iiwa_link_ee") -> None:
        import pinocchio as pin

        self._pin = pin
        path = Path(urdf) if urdf is not None else URDF_PATH
        if not path.exists():
            raise FileNotFoundError(f"URDF not found: {path}")
        self.model = pin.buildModelFromUrdf(str(path))
        self.data = self.model.createData()
        if not self.model.existFrame(ee_frame):
            raise ValueError(f"frame {ee_frame!r} is not in {path.name}")
        self.ee_id = self.model.getFrameId(ee_frame)
        self.nq = int(self.model.nq)
        self.q_min = np.array(self.model.lowerPositionLimit, dtype=float)
        self.q_max = np.array(self.model.upperPositionLimit, dtype=float)
        self.v_max = np.array(self.model.velocityLimit, dtype=float)
        self.tau_max = np.array(self.model.effortLimit, dtype=float)

    def _check(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (self.nq,):
            raise ValueError(f"q must have shape ({self.nq},), got {q.shape}")
        return q

    def ee_pose(self, q: np.ndarray):
        """End-effector placement (``pin.SE3``) at ``q``."""
        q = self._check(q)
        self._pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.ee_id]

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """End-effector position (3,) in the base frame (m)."""
        return np.array(self.ee_pose(q).translation)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Frame Jacobian (6, nq) of the end effector, in the world-aligned frame at the flange.

        Rows 0–2 map joint velocities to the flange's linear velocity, rows 3–5 to its angular velocity.
        """
        q = self._check(q)
        self._pin.computeJointJacobians(self.model, self.data, q)
        self._pin.updateFramePlacements(self.model, self.data)
        return np.array(
            self._pin.getFrameJacobian(self.model, self.data, self.ee_id, self._pin.LOCAL_WORLD_ALIGNED)
        )

    def manipulability(self, q: np.ndarray) -> float:
        """Yoshikawa's translational manipulability √det(J_v J_vᵀ)."""
        Jv = self.jacobian(q)[:3]
        return float(math.sqrt(max(np.linalg.det(Jv @ Jv.T), 0.0)))

    def integrate(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Step on the configuration manifold: ``pin.integrate(model, q, dq)``."""
        return np.array(self._pin.integrate(self.model, self._check(q), np.asarray(dq, dtype=float)))

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether ``q`` respects the joint position limits."""
        q = self._check(q)
        return bool(np.all(q >= self.q_min - tol) and np.all(q <= self.q_max + tol))


@dataclass(frozen=True)
class SlaveConfig:
    """The slave's workspace mapping and its closed-loop IK."""

    home_q: tuple[float, ...] = HOME_Q
    """Home posture (rad); the console origin maps to the flange position here."""
    scale: float = 1.0
    """Console-to-robot motion scale; 1:1 as in the paper."""
    rotation: tuple[tuple[float, ...], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    """Rotation from the console frame to the robot base frame."""
    dt: float = DEFAULT_SETTINGS.dt
    """Control period (s): the loop's sample period."""
    gain: float = 300.0
    """Feedback gain of the closed-loop IK (1/s)."""
    damping: float = 1e-3
    """Damping λ of the least-squares inverse (m)."""
    posture_gain: float = 2.0
    """Null-space pull towards the home posture (1/s)."""
    limit_margin: float = 0.02
    """Joints stop this far inside their position limits (rad)."""
    unreachable_tolerance: float = 2e-3
    """A tracking error above this (m) flags the command as unreachable."""
    settle_first: bool = True
    """Bring the arm to the first command after a reset before tracking (as a rig is homed before a session)."""

    def __post_init__(self) -> None:
        for name in ("scale", "dt", "gain", "damping"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"SlaveConfig.{name} must be a finite number > 0, got {v!r}")
        if self.gain * self.dt >= 1.0:
            raise ValueError(f"SlaveConfig.gain·dt must be < 1 for a stable loop, got {self.gain * self.dt:.3g}")
        R = np.asarray(self.rotation, dtype=float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
            raise ValueError("SlaveConfig.rotation must be a proper 3x3 rotation matrix")


class SlaveRobot:
    """The iiwa tracking the fused console command at 1 kHz.

    Each :meth:`step` maps the command into the workspace,
    ``x_des = p_home + s·R·x_console``, and takes one damped-least-squares IK
    step with velocity feed-forward,

    .. math::

        \\dot q = J^T (J J^T + \\lambda^2 I)^{-1} (\\dot x_{des} + K e)
                 + (I - J^+ J)\\, k_p (q_{home} - q), \\qquad e = x_{des,k-1} - p(q),

    scaled down uniformly so that no joint exceeds its velocity limit, clipped
    so that no joint crosses its position limit (less a margin), and applied
    with ``pin.integrate``.

    Parameters
    ----------
    config : SlaveConfig, optional
    model : IiwaModel, optional
        Shared model (built once).
    """

    def __init__(self, config: SlaveConfig | None = None, model: IiwaModel | None = None) -> None:
        self.config = config or SlaveConfig()
        self.model = model or IiwaModel()
        self._R = np.asarray(self.config.rotation, dtype=float)
        self._plain = self.config.scale == 1.0 and np.array_equal(self._R, np.eye(3))  # 1:1, no rotation
        self.home_q = np.asarray(self.config.home_q, dtype=float)
        if not self.model.within_limits(self.home_q):
            raise ValueError("SlaveConfig.home_q is outside the joint limits")
        self.home_position = self.model.ee_position(self.home_q)
        self._lo = self.model.q_min + self.config.limit_margin
        self._hi = self.model.q_max - self.config.limit_margin
        self._inv_vmax = 1.0 / self.model.v_max
        self._inv_dt = 1.0 / self.config.dt
        self._lambda2 = self.config.damping**2
        self.reset()

    def reset(self, q: np.ndarray | None = None) -> None:
        """Return to the home posture (or ``q``)."""
        self.q = self.home_q.copy() if q is None else np.asarray(q, dtype=float).copy()
        self._prev_des: np.ndarray | None = None
        self._kinematics()
        self.unreachable = 0

    def _kinematics(self) -> None:
        """One kinematics pass at ``q``: the flange position and the Jacobian for the next step."""
        m = self.model
        pin = m._pin
        pin.computeJointJacobians(m.model, m.data, self.q)
        pin.updateFramePlacements(m.model, m.data)
        self.position = m.data.oMf[m.ee_id].translation.copy()
        self._J = pin.getFrameJacobian(m.model, m.data, m.ee_id, pin.LOCAL_WORLD_ALIGNED)[:3]

    def to_workspace(self, x_console: np.ndarray) -> np.ndarray:
        """Map console positions (..., 3) into the robot base frame."""
        if self._plain:
            return self.home_position + x_console
        return self.home_position + self.config.scale * (np.asarray(x_console, dtype=float) @ self._R.T)

    def to_console(self, x_robot: np.ndarray) -> np.ndarray:
        """Map base-frame positions (..., 3) back into the console frame."""
        if self._plain:
            return x_robot - self.home_position
        return ((np.asarray(x_robot, dtype=float) - self.home_position) @ self._R) / self.config.scale

    def step(self, x_console: np.ndarray) -> tuple[np.ndarray, bool]:
        """Track one command sample.

        Parameters
        ----------
        x_console : ndarray (3,)
            The fused command in the console frame (m).

        Returns
        -------
        (position, reachable): the flange position after the step, in the
        console frame, and whether the tracking error is within tolerance.
        """
        cfg = self.config
        m = self.model
        x_des = self.to_workspace(x_console)
        if self._prev_des is None and cfg.settle_first:
            self._settle(x_des)
        prev = x_des if self._prev_des is None else self._prev_des
        self._prev_des = x_des
        pin = m._pin
        J = self._J
        post = self.home_q - self.q
        kp, gain, inv_dt = cfg.posture_gain, cfg.gain, self._inv_dt
        xd, pv, ps = x_des.tolist(), prev.tolist(), self.position.tolist()
        jp = (J @ post).tolist()
        # v = (x_des − prev)/dt (feed-forward), e = prev − p(q) (feedback at the current instant); then
        # J⁺(v + K e) + k_p (I − J⁺J) post = k_p post + Jᵀ (J Jᵀ + λ²I)⁻¹ (v + K e − k_p J post): one 3×3 solve
        r = [(xd[i] - pv[i]) * inv_dt + gain * (pv[i] - ps[i]) - kp * jp[i] for i in range(3)]
        dq = np.dot(_solve3(J @ J.T, self._lambda2, r), J)
        dq += kp * post
        ratio = (np.abs(dq) * self._inv_vmax).max()
        if ratio > 1.0:
            dq /= ratio  # keep the direction, respect every velocity limit
        dq = np.minimum(np.maximum(dq, (self._lo - self.q) * inv_dt), (self._hi - self.q) * inv_dt)
        self.q = pin.integrate(m.model, self.q, dq * cfg.dt)
        self._kinematics()
        d0, d1, d2 = (a - b for a, b in zip(xd, self.position.tolist()))
        reachable = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) <= cfg.unreachable_tolerance
        if not reachable:
            self.unreachable += 1
        return self.to_console(self.position), reachable

    def _settle(self, x_des: np.ndarray, iterations: int = 3000) -> None:
        """Move (limits respected, time not counted) until the flange sits on ``x_des``."""
        self._prev_des = x_des
        for _ in range(iterations):
            self._prev_des = x_des
            self.step(self.to_console(x_des))
            if np.linalg.norm(self.position - x_des) < 1e-7:
                break
        self.unreachable = 0

    def track_one(self, x_console: np.ndarray) -> np.ndarray:
        """Track one command (3,); returns the output (3,), console frame (the live path of :meth:`track_block`)."""
        out, ok = self.step(x_console)
        self.reachable = ok
        return out

    def track_block(self, X_console: np.ndarray) -> np.ndarray:
        """Track a block of commands sample by sample; returns the outputs (N, 3), console frame.

        The reachability of each sample is left in :attr:`reachable` (N,).
        """
        X = np.asarray(X_console, dtype=float)
        out = np.empty_like(X)
        ok = np.empty(X.shape[0], dtype=bool)
        for i in range(X.shape[0]):
            out[i], ok[i] = self.step(X[i])
        self.reachable = ok
        return out


def _solve3(A: np.ndarray, damp: float, r: list) -> list:
    """``(A + damp·I)⁻¹ r`` for a symmetric positive semi-definite 3×3 ``A`` by cofactors, in scalar arithmetic."""
    (a, b, c), (_, e, f), (_, _, i) = A.tolist()
    a, e, i = a + damp, e + damp, i + damp
    r0, r1, r2 = r
    c00, c01, c02 = e * i - f * f, c * f - b * i, b * f - c * e
    c11, c12, c22 = a * i - c * c, c * b - a * f, a * e - b * b
    det = a * c00 + b * c01 + c * c02
    return [(c00 * r0 + c01 * r1 + c02 * r2) / det, (c01 * r0 + c11 * r1 + c12 * r2) / det,
            (c02 * r0 + c12 * r1 + c22 * r2) / det]


@dataclass
class LinearSlaveModel:
    """Linear model of the slave's tracking, per axis:

    .. math:: X_{out}(z) = \\frac{1 - a}{1 - a z^{-1}} X_R(z)

    a first-order lag with unity DC gain (the closed-loop IK with velocity
    feed-forward reaches each command within the same sample, less a small lag),
    held as a python-control transfer function and run block-wise with
    ``scipy.signal.lfilter`` (its state carried between blocks, so blocks of
    any size give the same output).  Fit ``a`` to the Pinocchio slave with
    :meth:`fit`.

    Attributes
    ----------
    pole : float
        ``a`` in [0, 1).
    dt : float
        Sample interval (s).
    """

    pole: float = 0.0
    dt: float = DEFAULT_SETTINGS.dt
    _zi: np.ndarray | None = field(default=None, repr=False)
    _x0: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not (0.0 <= self.pole < 1.0):
            raise ValueError(f"LinearSlaveModel.pole must lie in [0, 1), got {self.pole!r}")

    @property
    def transfer_function(self):
        """The model as a discrete ``control.TransferFunction``."""
        import control

        return control.tf([1.0 - self.pole, 0.0], [1.0, -self.pole], self.dt)

    def reset(self) -> None:
        """Forget the state; the next block starts at rest on its first sample."""
        self._zi = None
        self._x0 = None

    def track_block(self, X: np.ndarray) -> np.ndarray:
        """Slave output (N, 3) for a block of commands (N, 3)."""
        from scipy.signal import lfilter

        X = np.asarray(X, dtype=float)
        if self._x0 is None:
            self._x0 = X[0].copy()
            self._zi = np.zeros((1, X.shape[1]))
        b = [1.0 - self.pole]
        a = [1.0, -self.pole]
        y, self._zi = lfilter(b, a, X - self._x0, axis=0, zi=self._zi)
        return y + self._x0

    def track_one(self, x: np.ndarray) -> np.ndarray:
        """Slave output (3,) for one command (3,): ``y_k = (1 − a) x_k + a y_{k−1}``, the block's recursion."""
        x = np.asarray(x, dtype=float)
        if self._x0 is None:
            self._x0 = x.copy()
            self._zi = np.zeros((1, x.shape[0]))
        a = self.pole
        y = (1.0 - a) * (x - self._x0) + self._zi[0]  # lfilter's direct form II transposed, one step
        self._zi[0] = a * y
        return y + self._x0

    @classmethod
    def fit(cls, commands: np.ndarray, outputs: np.ndarray, dt: float = DEFAULT_SETTINGS.dt) -> LinearSlaveModel:
        """Least-squares fit of the pole to recorded commands and slave outputs (N, 3)."""
        from scipy.optimize import minimize_scalar

        def cost(p: float) -> float:
            m = cls(pole=p, dt=dt)
            return float(np.mean((m.track_block(commands) - outputs) ** 2))

        res = minimize_scalar(cost, bounds=(0.0, 0.999), method="bounded", options={"xatol": 1e-6})
        return cls(pole=float(res.x), dt=dt)
