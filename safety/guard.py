"""The per-sample RMSE budget guard.

In a decision window of M samples the deviation satisfies Δ ≤ ε exactly when
the squared deviations sum to at most the budget :math:`B = M\\varepsilon^2`.
At every sample the guard knows the budget already spent, S_k, and lowers ω
at once to the largest value (never above what it was given) for which

.. math:: S_k + \\lVert E_k + \\omega D_k \\rVert^2 + R_k \\le B,
    \\qquad E = X_E - X_{ref},\\; D = X_T - X_E,

where R_k reserves the budget that the expert alone will still need in the
rest of the window.  With the expert as the reference (scenarios I and II),
E = 0 and R = 0: ω = 0 spends nothing, so the rule can always be met and the
window RMSE of the command X_R is ≤ ε **by construction**.  With a desired
trajectory (scenario III) the expert alone may already exceed ε; such a
window is reported as *infeasible for any ω*, separately from violations, and
the guard then keeps ω at the value that minimises the deviation.

The guarantee is on the fused command X_R; with a slave model in the loop its
own tracking error (≤ 0.5 mm for the iiwa at the scenarios' speeds) adds to Δ.
"""

from __future__ import annotations

import math

import numpy as np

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

    def screen(self, t_expert, x_expert, t_trainee, x_trainee):
        n = len(t_expert)
        return np.ones(n, bool), np.ones(n, bool), []

    def decide(self, proposed: float, previous: float, ctx) -> tuple[float, dict]:
        return proposed, {}

    def guard(self, omega: np.ndarray, ctx) -> np.ndarray:
        """Lower ω where continuing would overspend the window's budget; returns ω' ≤ ω."""
        eps = ctx.rmse_limit if self.rmse_limit is None else self.rmse_limit
        M = ctx.window_samples
        k0 = ctx.sample_in_window
        if k0 == 0:
            self._new_window()
        budget = self._budget(M, eps)
        w = np.asarray(omega, dtype=float)
        n = w.shape[0]
        D = ctx.trainee - ctx.expert
        E = ctx.expert - ctx.reference
        if n == 1:
            return np.array([self._one(float(w[0]), D[0].tolist(), E[0].tolist(), budget, M - k0 - 1)])
        dd = np.einsum("ij,ij->i", D, D)
        ed = np.einsum("ij,ij->i", E, D)
        ee = np.einsum("ij,ij->i", E, E)
        if self.exhausted:
            self.spent += float(ee.sum())
            self.peak = max(self.peak, float(ee.max()))
            return np.zeros(n)
        spend = ee + 2.0 * w * ed + w * w * dd  # ‖E + ωD‖² per sample
        rest = M - (k0 + np.arange(1, n + 1))  # samples left in the window after each one
        if self.reserve == "peak" and np.any(ee > 0):
            peak = np.maximum(np.maximum.accumulate(ee), max([self.peak] + self.peaks))
            reserve = rest * peak * (1.0 + self.reserve_margin)
        else:
            reserve = np.zeros(n)
        total = self.spent + np.cumsum(spend)
        over = np.flatnonzero(total + reserve > budget)
        out = w.copy()
        if over.size:
            # the first sample that would overspend gets the largest safe ω; once the budget is
            # spent, the expert has the robot alone until the window ends (ω = 0)
            i = int(over[0])
            spent = self.spent + (float(np.sum(spend[:i])) if i else 0.0)
            avail = budget - spent - float(reserve[i])
            wi = _largest_safe(float(ee[i]), float(ed[i]), float(dd[i]), avail, float(w[i]))
            if ee[i] > avail:
                self.infeasible_samples += 1
            out[i] = wi
            out[i + 1 :] = 0.0
            self.cuts += int(np.count_nonzero(out < w))
            self.spent = spent + ee[i] + 2 * wi * ed[i] + wi * wi * dd[i] + float(ee[i + 1 :].sum())
            self.exhausted = True
        else:
            self.spent = float(total[-1])
        self.peak = max(self.peak, float(ee.max()))
        return out

    def screen_one(self, t_expert, x_expert, t_trainee, x_trainee):
        return True, True, []

    def guard_one(self, omega: float, expert: np.ndarray, trainee: np.ndarray, reference: np.ndarray,
                  sample_in_window: int, window_samples: int, rmse_limit: float) -> float:
        """:meth:`guard` for one sample (positions (3,)), in scalar arithmetic: the 1 kHz live path."""
        eps = rmse_limit if self.rmse_limit is None else self.rmse_limit
        if sample_in_window == 0:
            self._new_window()
        xe0, xe1, xe2 = expert.tolist()
        xt0, xt1, xt2 = trainee.tolist()
        xr0, xr1, xr2 = reference.tolist()
        D = (xt0 - xe0, xt1 - xe1, xt2 - xe2)
        E = (xe0 - xr0, xe1 - xr1, xe2 - xr2)
        return self._one(float(omega), D, E, self._budget(window_samples, eps), window_samples - sample_in_window - 1)

    def _new_window(self) -> None:
        self.spent = 0.0
        self.exhausted = False
        self.peaks = (self.peaks + [self.peak])[-self.memory :] if self.memory else []
        self.peak = 0.0

    def _budget(self, M: int, eps: float) -> float:
        # Σ‖e‖² ≤ M ε²  ⇔  window RMSE ≤ ε; a rounding margin, and the optional relative margin
        return M * eps * eps * (1.0 - self.budget_margin) * (1 - 1e-12)

    def _one(self, w: float, D, E, budget: float, rest: int) -> float:
        """The same rule for a single sample, in scalar arithmetic (the 1 kHz live path)."""
        dd = D[0] * D[0] + D[1] * D[1] + D[2] * D[2]
        ed = E[0] * D[0] + E[1] * D[1] + E[2] * D[2]
        ee = E[0] * E[0] + E[1] * E[1] + E[2] * E[2]
        self.peak = max(self.peak, ee)
        if self.exhausted:
            self.spent += ee
            return 0.0
        reserve = 0.0
        if self.reserve == "peak" and (ee > 0 or self.peak > 0):
            reserve = rest * max([self.peak] + self.peaks) * (1.0 + self.reserve_margin)
        spend = ee + 2.0 * w * ed + w * w * dd
        if self.spent + spend + reserve <= budget:
            self.spent += spend
            return w
        avail = budget - self.spent - reserve
        wi = _largest_safe(ee, ed, dd, avail, w)
        if ee > avail:
            self.infeasible_samples += 1
        if wi < w:
            self.cuts += 1
        self.spent += ee + 2 * wi * ed + wi * wi * dd
        self.exhausted = True
        return wi


def _largest_safe(ee: float, ed: float, dd: float, avail: float, w: float) -> float:
    """Largest ω ≤ w with ee + 2ω·ed + ω²·dd ≤ avail; if none ≥ 0, the ω in [0, w] of least deviation."""
    if dd <= 1e-300:
        return w if ee + 2 * w * ed <= avail else 0.0
    disc = ed * ed - dd * (ee - avail)
    if disc >= 0:
        s = math.sqrt(disc)
        lo, hi = (-ed - s) / dd, (-ed + s) / dd
        top = min(w, hi)
        if top >= max(lo, 0.0):
            return max(top, 0.0)
    return min(max(-ed / dd, 0.0), w)  # nothing fits: least deviation
