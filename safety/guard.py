r"""The per-sample RMSE budget guard, which plans its ramp-down.

In a decision window of M samples the deviation satisfies Δ ≤ ε exactly when
the squared deviations sum to at most the budget :math:`B = M\varepsilon^2`.
ω may not drop in one sample (that would make the command jump), so at every
sample the guard keeps in reserve what a worst-case ramp-down, started right
after it, would still spend, and starts that ramp-down when the rest of the
budget reaches the reserve:

.. math:: S_k + \lVert E_k + \omega_k D_k \rVert^2 + R(\omega_k, \Delta\omega_k, \lVert D_k \rVert) \le B,
    \qquad E = X_E - X_{ref},\; D = X_T - X_E.

R comes from the continuity contract and the screened bounds on how fast the
deviation can grow (:func:`shared_control.continuity.rampdown_spend`).  With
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

from shared_control.continuity import ContinuityConfig, rampdown_spend, step_authority
from shared_control.contracts import BlockContext

__all__ = ["RmseBudgetGuard"]


class RmseBudgetGuard:
    """Per-sample RMSE budget guard, a session :class:`~shared_control.SafetyLayer`.

    Parameters
    ----------
    rmse_limit : float, optional
        ε (m); by default the session's.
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
        self.rmse_limit = rmse_limit
        self.reserve = reserve
        self.reserve_margin = float(reserve_margin)
        self.memory = int(memory)
        self.reset()

    def reset(self) -> None:
        self.spent = 0.0
        self.peak = 0.0
        self.peaks: list[float] = []
        self.exhausted = False
        self.cuts = 0
        self.infeasible_samples = 0
        self._ramp: tuple[float, float] | None = None
        self._ctx_cfg, self._ctx_dt = ContinuityConfig(), 1e-3

    def screen(self, t_expert, x_expert, t_trainee, x_trainee):
        n = len(t_expert)
        return np.ones(n, bool), np.ones(n, bool), []

    def decide(self, proposed: float, previous: float, ctx) -> tuple[float, dict]:
        return proposed, {}

    @property
    def overrides(self) -> bool:
        """True while the guard's own ramp-down is in progress (the loop then runs sample by sample)."""
        return self._ramp is not None

    def guard(self, omega: np.ndarray, ctx) -> np.ndarray:
        """The authority the window's budget allows, per sample: ω itself, or a planned ramp-down to 0.

        At each sample the guard keeps the proposed ω only if the budget spent so far, this
        sample's spend and the worst-case spend of a ramp-down started right after it still fit
        (the reserve :func:`~shared_control.continuity.rampdown_spend`), and that whole ramp-down
        would fit in a fresh window.  Otherwise the ramp-down starts at this sample from the
        previous sample's ω and speed, within the continuity contract, and ω stays 0 until the
        window ends.

        *The window bound, expert reference* (E = 0, spend ‖ω D‖²): let sample i be the first
        whose proposal fails.  Sample i − 1 passed, so
        ``S_{i−1} + R(ω_{i−1}) ≤ B`` where R bounds Σ_j ‖ω_j D_j‖² over the ramp-down started at i
        for every trainee path within the screened bounds (``‖D_{i−1+j}‖ ≤ ‖D_{i−1}‖ + b + g j dt``,
        ω_j ≤ ω̄).  The ramp then spends at most R, and the rest of the window with ω = 0 spends 0:
        ``Σ_window ≤ S_{i−1} + R ≤ B = M ε²``, i.e. Δ ≤ ε.  A ramp-down that outlasts the window was
        also checked to cost ≤ B, which the next window's budget covers.  If no sample fails, every
        sample passed its own check, so ``S_M ≤ B``.  □
        """
        eps = ctx.rmse_limit if self.rmse_limit is None else self.rmse_limit
        M = ctx.window_samples
        k0 = ctx.sample_in_window
        if k0 == 0:
            self._new_window()
        budget = self._budget(M, eps)
        cfg, dt = ctx.continuity, ctx.dt
        w = np.asarray(omega, dtype=float)
        n = w.shape[0]
        D = ctx.trainee - ctx.expert
        E = ctx.expert - ctx.reference
        dd = np.einsum("ij,ij->i", D, D)
        ed = np.einsum("ij,ij->i", E, D)
        ee = np.einsum("ij,ij->i", E, E)
        d = np.sqrt(dd)
        self.peak = max(self.peak, float(ee.max()) if n else 0.0)
        out = w.copy()
        self._ctx_cfg, self._ctx_dt = cfg, dt
        i = 0
        if self._ramp is not None or self.exhausted:  # the guard has the authority until its ramp ends
            i = self._continue(out, d, 0)
            self.spent += float(np.sum(ee[:i] + 2.0 * out[:i] * ed[:i] + out[:i] ** 2 * dd[:i]))
            if i == n:
                return out
        rest = M - (k0 + np.arange(i + 1, n + 1))  # samples left in the window after each one
        wi = w[i:]
        speed = np.diff(np.concatenate([[ctx.omega_prev if i == 0 else out[i - 1]], wi]))
        spend = ee[i:] + 2.0 * wi * ed[i:] + wi * wi * dd[i:]  # ‖E + ωD‖² per sample
        reserve, full = self._reserve(wi, speed, d[i:], rest, dt, cfg)
        total = self.spent + np.cumsum(spend)
        over = np.flatnonzero((total + reserve > budget) | (full > budget))
        if over.size == 0:
            self.spent = float(total[-1])
            return out
        j = i + int(over[0])
        if j > i:
            self.spent = float(total[j - i - 1])
        w_prev = ctx.omega_prev if j == 0 else float(out[j - 1])
        if j == 0:
            s_prev = ctx.speed_prev
        else:
            s_prev = float(out[j - 1]) - (ctx.omega_prev if j == 1 else float(out[j - 2]))
        if budget - self.spent < ee[j] * (1 + rest[j - i]):  # the expert alone, at this level, would overspend
            self.infeasible_samples += 1
        self._ramp = (w_prev, s_prev)
        self.exhausted = True
        self._continue(out, d, j)
        self.cuts += int(np.count_nonzero(out[j:] < w[j:]))
        self.spent += float(np.sum(ee[j:] + 2.0 * out[j:] * ed[j:] + out[j:] ** 2 * dd[j:]))
        return out

    def _reserve(self, w, speed, d, rest, dt, cfg):
        """Worst-case spend of a ramp-down started after each sample: in this window, and in all."""
        ramp, _ = rampdown_spend(w, speed, d, rest, dt, cfg)
        ramp_all, T = rampdown_spend(w, speed, d, np.full(w.shape, np.inf), dt, cfg)
        e2 = 0.0
        if self.reserve == "peak":
            e2 = max([self.peak] + self.peaks) * (1.0 + self.reserve_margin)
        if e2 > 0.0:  # Σ(e + c_j)² ≤ k e² + 2 e √(k Σc²) + Σc² (Cauchy–Schwarz), then e² per sample after it
            e = math.sqrt(e2)
            k = np.minimum(rest, T)
            with np.errstate(invalid="ignore"):
                reserve = rest * e2 + 2.0 * e * np.sqrt(k * ramp) + ramp
                full = T * e2 + 2.0 * e * np.sqrt(T * ramp_all) + ramp_all
            return reserve, np.where(np.isfinite(full), full, np.where(w > 0, np.inf, 0.0))
        return ramp, ramp_all

    def _continue(self, out: np.ndarray, d: np.ndarray, j: int) -> int:
        """Run the guard's ramp-down (then ω = 0 until the window ends) from sample j; returns where it let go."""
        n = out.shape[0]
        ctx_cfg, dt = self._ctx_cfg, self._ctx_dt
        dl = d.tolist()
        while j < n:
            if self._ramp is not None:
                w, s = step_authority(self._ramp[0], self._ramp[1], 0.0, dl[j], dt, ctx_cfg, 1.0)
                out[j] = w
                self._ramp = None if (w == 0.0 and s == 0.0) else (w, s)
                if self._ramp is None:
                    out[j] = 0.0
            elif self.exhausted:
                out[j] = 0.0
            else:
                return j
            j += 1
        return j

    def screen_one(self, t_expert, x_expert, t_trainee, x_trainee):
        return True, True, []

    def guard_one(self, omega: float, expert: np.ndarray, trainee: np.ndarray, reference: np.ndarray,
                  sample_in_window: int, window_samples: int, rmse_limit: float, *, dt: float = 1e-3,
                  continuity: ContinuityConfig | None = None, omega_prev: float = 0.0,
                  speed_prev: float = 0.0) -> float:
        """:meth:`guard` for one sample (positions (3,)): the same rule on a one-row block."""
        ctx = BlockContext(t=np.zeros(1), expert=expert[None], trainee=trainee[None], reference=reference[None],
                           sample_in_window=sample_in_window, window_samples=window_samples, rmse_limit=rmse_limit,
                           dt=dt, continuity=continuity or ContinuityConfig(), omega_prev=omega_prev,
                           speed_prev=speed_prev)
        return float(self.guard(np.array([float(omega)]), ctx)[0])

    def _new_window(self) -> None:
        self.spent = 0.0
        self.exhausted = False
        self.peaks = (self.peaks + [self.peak])[-self.memory :] if self.memory else []
        self.peak = 0.0

    def _budget(self, M: int, eps: float) -> float:
        # Σ‖e‖² ≤ M ε²  ⇔  window RMSE ≤ ε; a rounding margin, and the optional relative margin
        return M * eps * eps * (1.0 - self.budget_margin) * (1 - 1e-12)
