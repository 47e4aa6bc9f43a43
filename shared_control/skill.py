"""Skill assessment, Eqs. (2)–(5): path length, cumulative jerk and their similarity.

The trainee is scored relative to the expert working beside them.  Both
features are integrals of derivatives, which come from :mod:`estimation`
(never from raw finite differences: at 1 kHz a triple difference multiplies
the console noise by about 4.5·10⁹ s⁻³).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from estimation import KinematicKF, Kinematics, KinematicsConfig, estimate_kinematics, filter_blocks

__all__ = [
    "SkillAssessment",
    "similarity",
    "path_length",
    "cumulative_jerk",
    "assess_skill",
    "OnlineSkillAssessor",
    "SkillTrace",
]


@dataclass(frozen=True)
class SkillAssessment:
    """The trainee's skill relative to the expert.

    Attributes
    ----------
    phi_path : float
        Φ_ϱ, similarity of path lengths (Eq. 3b).
    phi_jerk : float
        Φ_ν, similarity of cumulative jerks (Eq. 4b).
    phi : float
        Φ_Δ = Φ_ϱ · Φ_ν (Eq. 5).
    path_expert, path_trainee : float
        ϱ_E, ϱ_T (m).
    jerk_expert, jerk_trainee : float
        ν_E, ν_T (m/s²: the time integral of ‖jerk‖).
    """

    phi_path: float
    phi_jerk: float
    phi: float
    path_expert: float = math.nan
    path_trainee: float = math.nan
    jerk_expert: float = math.nan
    jerk_trainee: float = math.nan


def similarity(a: float, b: float) -> float:
    """Normalized similarity of two non-negative features, Eq. (2).

    .. math:: S(a, b) = 1 - \\frac{|a - b|}{a + b}, \\qquad S(0, 0) = 1

    Parameters
    ----------
    a, b : float
        Non-negative, finite.

    Returns
    -------
    float in [0, 1]; 1 when ``a == b``, symmetric, invariant to a common scale.
    """
    a = float(a)
    b = float(b)
    for name, v in (("a", a), ("b", b)):
        if not math.isfinite(v) or v < 0:
            raise ValueError(f"similarity: {name} must be finite and >= 0, got {v!r}")
    return _sim(a, b)


def _kinematics(x: np.ndarray | Kinematics, dt: float | None, config: KinematicsConfig | None) -> Kinematics:
    if isinstance(x, Kinematics):
        return x
    if dt is None:
        raise ValueError("dt is required when positions (not Kinematics) are given")
    return estimate_kinematics(x, dt, config=config)


def path_length(
    x: np.ndarray | Kinematics, dt: float | None = None, config: KinematicsConfig | None = None
) -> float:
    """Path length, Eq. (3a).

    .. math:: \\varrho = \\int_0^t \\lVert \\dot x(\\tau) \\rVert \\, d\\tau

    Parameters
    ----------
    x : ndarray (N, D) of positions (m), or a :class:`estimation.Kinematics`
    dt : float
        Sample interval (s); needed for positions.
    config : KinematicsConfig, optional
        Estimator tuning.

    Returns
    -------
    float (m)
    """
    kin = _kinematics(x, dt, config)
    return float(np.linalg.norm(kin.vel, axis=1).sum() * kin.dt)  # Eq. (3a)


def cumulative_jerk(
    x: np.ndarray | Kinematics, dt: float | None = None, config: KinematicsConfig | None = None
) -> float:
    """Cumulative jerk, Eq. (4a).

    .. math:: \\nu = \\int_0^t \\lVert \\dddot x(\\tau) \\rVert \\, d\\tau

    Parameters and return as :func:`path_length` (result in m/s²).
    """
    kin = _kinematics(x, dt, config)
    return float(np.linalg.norm(kin.jerk, axis=1).sum() * kin.dt)  # Eq. (4a)


def _assessment(rho_e: float, rho_t: float, nu_e: float, nu_t: float) -> SkillAssessment:
    phi_path = similarity(rho_e, rho_t)  # Eq. (3b)
    phi_jerk = similarity(nu_e, nu_t)  # Eq. (4b)
    return SkillAssessment(
        phi_path=phi_path,
        phi_jerk=phi_jerk,
        phi=phi_path * phi_jerk,  # Eq. (5)
        path_expert=rho_e,
        path_trainee=rho_t,
        jerk_expert=nu_e,
        jerk_trainee=nu_t,
    )


def assess_skill(
    expert: np.ndarray | Kinematics,
    trainee: np.ndarray | Kinematics,
    dt: float | None = None,
    config: KinematicsConfig | None = None,
) -> SkillAssessment:
    """Assess a whole recording offline (smoothed derivatives), Eqs. (3b), (4b), (5).

    .. math:: \\Phi_\\Delta = \\Phi_\\varrho \\cdot \\Phi_\\nu

    Parameters
    ----------
    expert, trainee : ndarray (N, D) positions (m) or :class:`estimation.Kinematics`
    dt : float
        Sample interval (s).
    config : KinematicsConfig, optional

    Returns
    -------
    SkillAssessment
    """
    ke = _kinematics(expert, dt, config)
    kt = _kinematics(trainee, dt, config)
    return _assessment(path_length(ke), path_length(kt), cumulative_jerk(ke), cumulative_jerk(kt))


@dataclass(frozen=True)
class SkillTrace:
    """The online skill of a whole replayed recording, computed once (:meth:`OnlineSkillAssessor.trace`).

    What a session needs to skip the skill filters on a window it replays: Φ_Δ
    after every sample, and the assessor's state at every window's end.
    """

    phi: np.ndarray
    """Φ_Δ after each sample, (N,)."""
    every: int
    """Samples per window."""
    x_expert: np.ndarray
    """The expert filter's scaled state after each window, (K, 4, D)."""
    x_trainee: np.ndarray
    """The trainee filter's scaled state after each window, (K, 4, D)."""
    sums: np.ndarray
    """ϱ_E, ϱ_T, ν_E, ν_T after each window, (K, 4)."""
    deviation_sq: np.ndarray
    """‖X_T − X_E‖² per sample, (N,): a replaying session's window deviation without the positions."""

    @cached_property
    def window_moments(self) -> np.ndarray:
        """``Σ_{j<J} u_j^p ‖D_j‖²`` within each window, ``u_j = j + 1``, p = 0, 1, 2: shape (3, K, M + 1).

        With these a window whose authority ramps linearly and then holds
        (``ω_j = ω_0 + s u_j`` for ``j < J``, then ω_1) has its sum of squares
        ``Σ ω_j² ‖D_j‖²`` in constant time (all terms are non-negative: no
        cancellation).
        """
        M = self.every
        K = self.deviation_sq.shape[0] // M
        d = self.deviation_sq[: K * M].reshape(K, M)
        u = np.arange(1, M + 1, dtype=float)
        out = np.zeros((3, K, M + 1))
        for p in range(3):
            np.cumsum(d * u**p, axis=1, out=out[p, :, 1:])
        out.flags.writeable = False
        return out


class OnlineSkillAssessor:
    """Φ(t) sample by sample, as the paper's real-time assessment needs.

    Each console has a causal constant-jerk filter (steady-state gain, no
    smoother); ϱ and ν accumulate ``‖v‖·dt`` and ``‖j‖·dt``.  The value
    differs from :func:`assess_skill` on the same recording because a causal
    filter cannot look ahead: its jerk estimate carries more noise (the RTS
    smoother roughly halves the noise bandwidth) and lags by a few samples.
    Noise adds to ν of both operators, which pulls Φ_ν towards 1 for very
    smooth pairs; path length is hardly affected (online and offline ϱ agree
    to about 1 %).  Use the offline value for reports, this one for control.

    Parameters
    ----------
    dt : float
        Sample interval (s).
    dims : int
        Position axes.
    config : KinematicsConfig, optional
    """

    def __init__(self, dt: float, dims: int = 3, config: KinematicsConfig | None = None) -> None:
        self.dt = float(dt)
        self._kf_e = KinematicKF(dt, dims, config, steady=True)
        self._kf_t = KinematicKF(dt, dims, config, steady=True)
        inv = self._kf_e.inv_scale[:, 0]
        self._vel_scale = float(inv[1]) * self.dt  # scaled state → ‖v‖·dt
        self._jerk_scale = float(inv[3]) * self.dt
        self.reset()

    def reset(self) -> None:
        """Restart the integrals and the filters."""
        self._kf_e.reset()
        self._kf_t.reset()
        self.rho_e = self.rho_t = self.nu_e = self.nu_t = 0.0

    def update(self, x_expert: np.ndarray | None, x_trainee: np.ndarray | None) -> SkillAssessment:
        """Add one sample of each console (a missing one is predicted) and return Φ(t)."""
        se = self._kf_e.update(x_expert)
        st = self._kf_t.update(x_trainee)
        dt = self.dt
        self.rho_e += math.sqrt(float(se.vel @ se.vel)) * dt  # Eq. (3a)
        self.rho_t += math.sqrt(float(st.vel @ st.vel)) * dt
        self.nu_e += math.sqrt(float(se.jerk @ se.jerk)) * dt  # Eq. (4a)
        self.nu_t += math.sqrt(float(st.jerk @ st.jerk)) * dt
        return self.current()

    def update_one(self, x_expert: np.ndarray, x_trainee: np.ndarray | None) -> float:
        """One sample of each console (``x_trainee`` None or non-finite: predicted); returns Φ_Δ.

        The live path of :meth:`update`: in-place filter updates and scalar
        arithmetic, no :class:`SkillAssessment` built.
        """
        kf_e, kf_t = self._kf_e, self._kf_t
        kf_e.update_inplace(x_expert)
        if x_trainee is None:
            kf_t.update(None)
        else:
            kf_t.update_inplace(x_trainee)
        sv, sj = self._vel_scale, self._jerk_scale
        _, ve, _, je = kf_e.scaled_x.tolist()
        _, vt, _, jt = kf_t.scaled_x.tolist()
        self.rho_e += math.sqrt(sum(v * v for v in ve)) * sv  # Eq. (3a)
        self.rho_t += math.sqrt(sum(v * v for v in vt)) * sv
        self.nu_e += math.sqrt(sum(j * j for j in je)) * sj  # Eq. (4a)
        self.nu_t += math.sqrt(sum(j * j for j in jt)) * sj
        return _sim(self.rho_e, self.rho_t) * _sim(self.nu_e, self.nu_t)  # Eq. (5)

    def update_block(self, X_expert: np.ndarray, X_trainee: np.ndarray) -> np.ndarray:
        """Add a block of samples; return Φ_Δ after each sample, shape (N,).

        Equal to calling :meth:`update` on every row (to rounding).
        """
        se, st = filter_blocks([self._kf_e, self._kf_t], [X_expert, X_trainee])
        dt = self.dt
        re = self.rho_e + np.cumsum(_norms(se.vel)) * dt  # Eq. (3a), running
        rt = self.rho_t + np.cumsum(_norms(st.vel)) * dt
        ne = self.nu_e + np.cumsum(_norms(se.jerk)) * dt  # Eq. (4a), running
        nt = self.nu_t + np.cumsum(_norms(st.jerk)) * dt
        self.rho_e, self.rho_t, self.nu_e, self.nu_t = float(re[-1]), float(rt[-1]), float(ne[-1]), float(nt[-1])
        return _similarity_array(re, rt) * _similarity_array(ne, nt)

    def trace(self, X_expert: np.ndarray, X_trainee: np.ndarray, every: int) -> SkillTrace:
        """Φ_Δ over a whole recording from a fresh start, with the state after every ``every`` samples.

        Equal to :meth:`update_block` on the recording, in blocks of any size
        (to rounding); this assessor's own state is left untouched.  The
        recordings must be finite (a session only uses a trace on windows
        whose samples are all usable).
        """
        XE, XT = np.asarray(X_expert, float), np.asarray(X_trainee, float)
        if XE.shape != XT.shape or XE.ndim != 2:
            raise ValueError(f"expert and trainee must share one shape (N, D), got {XE.shape} and {XT.shape}")
        if not (np.isfinite(XE).all() and np.isfinite(XT).all()):
            raise ValueError("a skill trace needs finite recordings")
        kf = self._kf_e
        if kf.steady and XE.shape[0] >= 1 and 1 <= XE.shape[1] <= 8:  # the C pass (dualtrain_skill.h)
            return self._trace_c(XE, XT, int(every))
        return self.trace_reference(XE, XT, every)

    def _trace_c(self, XE: np.ndarray, XT: np.ndarray, every: int, avx: int = -1) -> SkillTrace:
        """The C pass; ``avx``: -1 the widest the CPU runs, 0 the build's own target, 1 AVX (the tests compare
        them: every choice gives the same bits)."""
        from rtcore import as_doubles, ffi, lib

        n, dims = XE.shape
        K = n // every
        kf = self._kf_e
        XE, XT = np.ascontiguousarray(XE), np.ascontiguousarray(XT)
        A, Kg = np.ascontiguousarray(kf.model.A, dtype=float), np.ascontiguousarray(kf.model.K, dtype=float).reshape(-1)
        phi, dev = np.empty(n), np.empty(n)
        sums, xe, xt = np.empty((K, 4)), np.empty((K, 4, dims)), np.empty((K, 4, dims))
        inv = kf.inv_scale.reshape(-1)
        rc = lib.dt_skill_trace_at(avx, as_doubles(XE), as_doubles(XT), n, dims, every, as_doubles(A),
                                   as_doubles(Kg), float(inv[1]), float(inv[3]), self.dt,
                                   ffi.from_buffer("double[]", phi), ffi.from_buffer("double[]", dev),
                                   ffi.from_buffer("double[]", sums), ffi.from_buffer("double[]", xe),
                                   ffi.from_buffer("double[]", xt))
        if rc == -2:
            raise RuntimeError("this CPU has no AVX")
        if rc != 0:
            raise ValueError(f"a skill trace needs 1 to 8 coordinates and every >= 1, got {dims} and {every}")
        return SkillTrace(phi=phi, every=every, x_expert=xe, x_trainee=xt, sums=sums, deviation_sq=dev)

    def trace_reference(self, X_expert: np.ndarray, X_trainee: np.ndarray, every: int) -> SkillTrace:
        """:meth:`trace` in numpy (the filters' block recursion): the test reference of the C pass, and the
        trace of a filter that is not in steady mode."""
        XE, XT = np.asarray(X_expert, float), np.asarray(X_trainee, float)
        fresh = OnlineSkillAssessor(self.dt, XE.shape[1], self._kf_e.config)
        se, st = filter_blocks([fresh._kf_e, fresh._kf_t], [XE, XT])
        dt = self.dt
        sums = np.stack([np.cumsum(_norms(se.vel)), np.cumsum(_norms(st.vel)),  # Eq. (3a), running
                         np.cumsum(_norms(se.jerk)), np.cumsum(_norms(st.jerk))], axis=1) * dt  # Eq. (4a)
        phi = _similarity_array(sums[:, 0], sums[:, 1]) * _similarity_array(sums[:, 2], sums[:, 3])
        ends = np.arange(every - 1, XE.shape[0], every)
        scale = self._kf_e.model.scale[None, :, None]
        xe = np.stack([se.pos[ends], se.vel[ends], se.acc[ends], se.jerk[ends]], axis=1) * scale
        xt = np.stack([st.pos[ends], st.vel[ends], st.acc[ends], st.jerk[ends]], axis=1) * scale
        D = XT - XE
        return SkillTrace(phi=phi, every=int(every), x_expert=xe, x_trainee=xt, sums=sums[ends],
                          deviation_sq=np.einsum("ij,ij->i", D, D))

    def restore(self, trace: SkillTrace, k: int) -> None:
        """Take the state a trace recorded after its window ``k`` (0-based)."""
        for kf, x in ((self._kf_e, trace.x_expert[k]), (self._kf_t, trace.x_trainee[k])):
            kf.set_state(x)
        self.rho_e, self.rho_t, self.nu_e, self.nu_t = trace.sums[k].tolist()

    def expert_state(self):
        """The expert console's current causal estimate (pos, vel, acc, jerk)."""
        return self._kf_e.state()

    def trainee_state(self):
        """The trainee console's current causal estimate (pos, vel, acc, jerk)."""
        return self._kf_t.state()

    def current(self) -> SkillAssessment:
        """Φ from the samples seen so far."""
        return _assessment(self.rho_e, self.rho_t, self.nu_e, self.nu_t)


def _sim(a: float, b: float) -> float:
    """Eq. (2) for non-negative features, without the argument checks (the one scalar form)."""
    total = a + b
    return 1.0 - abs(a - b) / total if total > 0.0 else 1.0  # Eq. (2)


def _norms(v: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def _similarity_array(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Eq. (2) element-wise (the block form of :func:`_sim`)."""
    total = a + b
    with np.errstate(invalid="ignore", divide="ignore"):
        s = 1.0 - np.abs(a - b) / total  # Eq. (2), element-wise
    return np.where(total > 0, s, 1.0)
