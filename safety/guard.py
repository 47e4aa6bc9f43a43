r"""The per-sample RMSE budget guard, which plans its ramp-down.

In a decision window of M samples the deviation satisfies Δ ≤ ε exactly when
the squared deviations sum to at most the budget :math:`B = M\varepsilon^2`.
ω may not drop in one sample (that would make the command jump), so at every
sample the guard keeps in reserve what a worst-case ramp-down, started right
after it, would still spend, and starts that ramp-down when the rest of the
budget reaches the reserve:

.. math:: S_k + \lVert E_k + \omega_k D_k \rVert^2 + R(\omega_k, \Delta\omega_k, \lVert D_k \rVert) \le B,
    \qquad E = X_E - X_{ref},\; D = X_T - X_E.

R is the spend of the *planned* ramp-down (:func:`shared_control.continuity.rampdown_plan`):
ω stepped to 0 within the continuity contract at the worst deviation the trainee can reach
meanwhile under the screened bounds, d̂ = ‖D‖ + b + g T, so its values ω_j are known in
advance and R = Σ ω_j² (‖D‖ + b + g j dt)² bounds what it can spend.  With
the expert as the reference (scenarios I and II) E = 0, ω = 0 spends nothing,
and the window RMSE of the command X_R is ≤ ε **by construction** (the proof is
in :meth:`RmseBudgetGuard.guard`).  With a desired trajectory (scenario III)
the expert alone may already exceed ε; the reserve then adds the largest
expert-alone deviation seen recently (a bound in practice, not by proof), and
a window the expert alone breaks is reported as *infeasible for any ω*.

The guarantee is on the fused command X_R; with a slave model in the loop its
own tracking error (≤ 0.5 mm for the iiwa at the scenarios' speeds) adds to Δ.
"""

from __future__ import annotations

import math

import numpy as np

from rtcore import as_doubles, ffi, lib
from shared_control.continuity import ContinuityConfig, c_contract
from shared_control.settings import DEFAULT_SETTINGS, tighter_rmse_limit

__all__ = ["RmseBudgetGuard"]


def _row(x) -> np.ndarray:
    """A C-contiguous float64 (3,) array (no copy when it already is one)."""
    if isinstance(x, np.ndarray) and x.dtype == np.float64 and x.flags.c_contiguous:
        return x
    return np.ascontiguousarray(x, dtype=np.float64)


class RmseBudgetGuard:
    """Per-sample RMSE budget guard: a rule of the real-time core (:class:`~shared_control.contracts.CoreRule`).

    In a session the guard is the core's own rule (``dt_rt_guard_one``, C): :meth:`attach` switches it on in
    the session's core with these settings, and its state (:attr:`spent`, :attr:`cuts`, …) is the core's
    from then on.  On its own, :meth:`guard` and :meth:`guard_one` run the same C rule on its own state.

    Parameters
    ----------
    rmse_limit : float, optional
        ε (m); by default the session's.  A layer may only tighten the session's ε: a larger one is refused
        when the session is built.
    reserve : str
        "peak": reserve, for each remaining sample of the window, the largest
        squared expert-alone deviation seen in this window or the previous
        ``memory`` windows, times ``1 + reserve_margin`` (desired reference only;
        the expert's own error drifts slowly, so its recent peak bounds the rest
        of the window in practice, not by proof); "none": no reserve.
    reserve_margin : float
        Relative margin on the reserve.
    memory : int
        Windows of expert-alone peaks remembered.
    budget_margin : float
        Fraction of the budget M ε² held back, in [0, 1): the guard keeps the window's RMSE at or below
        ε·sqrt(1 − budget_margin).  0 offline; a live server keeps a little for samples it has to bridge
        (a lost packet) whose true error it cannot know.
    """

    def __init__(self, rmse_limit: float | None = None, reserve: str = "peak", reserve_margin: float = 0.5,
                 memory: int = 5, budget_margin: float = 0.0) -> None:
        if not (0.0 <= budget_margin < 1.0):
            raise ValueError(f"budget_margin must lie in [0, 1), got {budget_margin!r}")
        self.budget_margin = float(budget_margin)
        if reserve not in ("peak", "none"):
            raise ValueError(f"reserve must be 'peak' or 'none', got {reserve!r}")
        if not reserve_margin >= 0:
            raise ValueError(f"reserve_margin must be >= 0, got {reserve_margin!r}")
        if rmse_limit is not None and not (math.isfinite(rmse_limit) and rmse_limit > 0):
            raise ValueError(f"RmseBudgetGuard.rmse_limit must be None (the session's ε) or a finite number > 0 (m), "
                             f"got {rmse_limit!r}")
        if int(memory) != memory or not (0 <= memory <= lib.DT_RT_MEMORY_MAX):
            raise ValueError(f"memory must be an integer in [0, {lib.DT_RT_MEMORY_MAX}] windows, got {memory!r}")
        self.rmse_limit = rmse_limit
        self.reserve = reserve
        self.reserve_margin = float(reserve_margin)
        self.memory = int(memory)
        self._core = None
        self.rt_guard = ffi.new("dt_rt_guard *")  # its own state, until a session's core holds it
        self._configure(self.rt_guard, 0.0 if rmse_limit is None else float(rmse_limit))
        self.reset()

    def _configure(self, state, eps: float) -> None:
        state.rmse_limit = eps
        state.reserve_peak = int(self.reserve == "peak")
        state.reserve_margin, state.memory, state.budget_margin = self.reserve_margin, self.memory, self.budget_margin

    def attach(self, core) -> None:
        """Run as the rule of a session's core (:class:`~shared_control.core.SessionCore`): ε is the session's, or
        this guard's own when tighter (a looser one is refused); the state is the core's from now on."""
        eps = tighter_rmse_limit(self.rmse_limit, core.config.rmse_limit, "RmseBudgetGuard")
        self.rt_guard = core.attach_guard(eps, self.reserve == "peak", self.reserve_margin, self.memory,
                                          self.budget_margin)
        self._core = core  # (keeps the core's memory alive while its guard is read through this layer)
        self.reset()

    def reset(self) -> None:
        """Forget the budget, the peaks and any ramp-down (the core's guard state is reset)."""
        lib.dt_rt_guard_reset(self.rt_guard)

    spent = property(lambda self: self.rt_guard.spent, lambda self, v: setattr(self.rt_guard, "spent", v),
                     doc="Σ‖X_R − X_ref‖² spent in the current window (m²).")
    peak = property(lambda self: self.rt_guard.peak, lambda self, v: setattr(self.rt_guard, "peak", v),
                    doc="The largest squared expert-alone deviation of the current window (m²).")
    exhausted = property(lambda self: bool(self.rt_guard.exhausted),
                         lambda self, v: setattr(self.rt_guard, "exhausted", int(v)),
                         doc="The guard took the authority for the rest of the window.")
    cuts = property(lambda self: self.rt_guard.cuts, lambda self, v: setattr(self.rt_guard, "cuts", int(v)),
                    doc="Samples at which the guard lowered ω.")
    infeasible_samples = property(lambda self: self.rt_guard.infeasible_samples,
                                  lambda self, v: setattr(self.rt_guard, "infeasible_samples", int(v)),
                                  doc="Samples at which the expert alone would have overspent the budget.")

    @property
    def peaks(self) -> list[float]:
        """The expert-alone peaks of the last ``memory`` windows, oldest first (m²)."""
        return [self.rt_guard.peaks[k] for k in range(self.rt_guard.n_peaks)]

    @property
    def ramping(self) -> bool:
        """True while the guard's own ramp-down is in progress."""
        return bool(self.rt_guard.ramp_active)

    def guard(self, omega: np.ndarray, ctx) -> np.ndarray:
        """The authority the window's budget allows, per sample: ω itself, or a planned ramp-down to 0.

        The core's rule (``dt_rt_guard_rows``, C) over a block of fixed proposals ``omega`` (n,) on the
        guard's own state; ``ctx`` is a :class:`~shared_control.contracts.BlockContext` (positions, the
        sample in the window, the contract).

        At each sample the guard keeps the proposed ω only if the budget spent so far, this
        sample's spend and the worst-case spend of a ramp-down started right after it still fit
        (the reserve :func:`~shared_control.continuity.rampdown_plan`), and that whole ramp-down
        would fit in a fresh window.  Otherwise the ramp-down starts at this sample from the
        previous sample's ω and speed, within the continuity contract.  During the ramp-down each
        proposal that is a contract step from the ramp's last state is checked too, and the first that
        passes ends it (so a small overspend costs a dip in ω, not a fall to 0 and a climb back at the
        rate limit); otherwise the ramp-down ends at ω = 0, and the proposals are checked again.

        *The window bound, expert reference* (E = 0, spend ‖ω D‖²): let sample i be the first
        whose proposal fails.  Sample i − 1 passed, so
        ``S_{i−1} + R(ω_{i−1}) ≤ B`` where R = Σ_j ω_j² (‖D_{i−1}‖ + b + g j dt)² is the spend bound of
        the ramp-down planned from sample i − 1's state at d̂ = ‖D_{i−1}‖ + b + g T; the guard then runs
        exactly that plan.  For every trainee path within the screened bounds ``‖D_{i−1+j}‖ ≤
        ‖D_{i−1}‖ + b + g j dt ≤ d̂`` (j ≤ T), so the caps at d̂ are the tightest and the plan keeps the
        contract, and ``‖ω_j D_{i−1+j}‖² ≤ ω_j² (‖D_{i−1}‖ + b + g j dt)²``.  The ramp, ending at sample
        m with ω = 0, therefore spends at most R:
        ``S_m ≤ S_{i−1} + R ≤ B``, which is the invariant ``S + R(ω) ≤ B`` again, since R(0) = 0.
        A ramp-down ended earlier, at sample m by a passing proposal, ends with the invariant too: it
        is that check, ``S_m + R(ω_m) ≤ B``.
        From m on every sample either passes its own check (the invariant holds after it) or starts
        the next ramp-down, from the state of the last sample that passed, covered in the same way.
        At the window's end therefore ``Σ_window = S_M ≤ B = M ε²``, i.e. Δ ≤ ε.  A ramp-down that
        outlasts the window was also checked to cost ≤ B, which the next window's budget covers.  □
        """
        eps = ctx.rmse_limit if self.rmse_limit is None else min(self.rmse_limit, ctx.rmse_limit)
        w = np.ascontiguousarray(omega, dtype=np.float64).copy()
        n = w.shape[0]
        out = np.empty(n)
        if n == 0:
            return out
        f64 = np.float64
        XE, XT, XR = (np.ascontiguousarray(a, dtype=f64) for a in (ctx.expert, ctx.trainee, ctx.reference))
        lib.dt_rt_guard_rows(self.rt_guard, n, as_doubles(w), as_doubles(XE), as_doubles(XT), as_doubles(XR),
                             ctx.sample_in_window, ctx.window_samples, eps, ctx.dt, c_contract(ctx.continuity),
                             ctx.omega_prev, ctx.speed_prev, 0, as_doubles(out))
        return out

    def guard_one(self, omega: float, expert: np.ndarray, trainee: np.ndarray, reference: np.ndarray,
                  sample_in_window: int, window_samples: int, rmse_limit: float, *, dt: float = DEFAULT_SETTINGS.dt,
                  continuity: ContinuityConfig | None = None, omega_prev: float = 0.0,
                  speed_prev: float = 0.0) -> float:
        """:meth:`guard` for one sample (positions (3,)): the core's rule (``dt_rt_guard_one``, C)."""
        cfg = continuity or ContinuityConfig()
        return lib.dt_rt_guard_one(self.rt_guard, float(omega), as_doubles(_row(expert)), as_doubles(_row(trainee)),
                                   as_doubles(_row(reference)), sample_in_window, window_samples, rmse_limit, dt,
                                   c_contract(cfg), omega_prev, speed_prev)
