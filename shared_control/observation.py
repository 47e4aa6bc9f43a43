r"""The policy's observation: the paper's three numbers, or those and what a forecaster of the next bound needs.

Two kinds (``SessionConfig.observation``):

* ``"paper"``, the paper's §4.1 state, :math:`s_k = (\Phi_\Delta, \omega, \Delta/\varepsilon)` (3 numbers);
* ``"forecast"``, the paper's three and five more, each measured on windows that have closed (causal):

  - the bounds :math:`\hat b_{k-1}, \hat b_{k-2}, \hat b_{k-3}` of the last three windows: the largest constant
    ω that would have kept each of them within ε, from its own samples,

    .. math:: \hat b = \max\{\omega \in [0, 1] : \overline{\lVert E + \omega D \rVert^2} \le \varepsilon^2\}
              = \frac{-\overline{E\cdot D} + \sqrt{\overline{E\cdot D}^2
                - \overline{\lVert D\rVert^2}\,(\overline{\lVert E\rVert^2} - \varepsilon^2)}}
                {\overline{\lVert D\rVert^2}}

    with :math:`D = X_T - X_E` (the deviation as fused) and :math:`E = X_E - X_{ref}` (the expert's own error,
    0 against the expert reference, where :math:`\hat b = \varepsilon / \mathrm{rms}(D)`); it does not depend on
    the ω the window ran at, so it reads the trainee, not the decision;
  - the same bound over the last quarter of the last window: the trend inside it;
  - the share of the last window's samples the layers cut (guard-cut plus filter-held samples): how hard the
    proposal leaned on them.

* ``"worst"``, the forecast's eight and one more: the worst (smallest) bound :math:`\hat b` of the session's
  windows so far (its last :data:`WORST_WINDOWS`). For a stationary trainee it tends to ω* (the bound of the worst
  window), which the reward's own optimum does not: the reward prices each window's excess, so it pays most for
  a constant near the trainee's median window bound (``rl.optimum.reward_optimum``). An agent that observes the
  worst bound can hold ω* without a margin for the worst window it has not yet seen. It is a stationary
  trainee's observation: a trainee whose level rises stays held to its worst early window.
* ``"worst-age"``, the worst's nine and two more, so that an agent can tell a stale worst bound from a current
  one: the worst bound's age (the windows closed since it was seen, :math:`a`, as :math:`a / (a + 30)`) and the
  worst bound of the last :data:`RECENT_WINDOWS` windows. For a stationary trainee the recent worst sits a
  little above the session's and the age grows; for one whose level has risen the recent worst is far above
  the session's.

Before a window has closed a bound reads 1 and the cut share 0, as the paper's Δ/ε reads 0: nothing seen yet.
The bounds use the ε the observation is made with (an instructor's tighter one in a live session).
"""

from __future__ import annotations

from collections import deque
from itertools import islice

import numpy as np

from .contracts import OBSERVATION_HIGH, OBSERVATIONS, clip_observation
from .window import quadratic_interval

__all__ = ["OBSERVATIONS", "WORST_WINDOWS", "RECENT_WINDOWS", "observation_dim", "observation_for_dim",
           "observation_of", "observation_high", "window_bound", "ForecastHistory", "make_observation"]

_DIMS = {"paper": 3, "forecast": 8, "worst": 9, "worst-age": 11}
_BOUNDS_KEPT = 3  # the last three windows' bounds
WORST_WINDOWS = 3600
"""Windows the "worst" observation's worst bound is taken over: the session's, up to its last hour at 1 s windows
(the memory it keeps). Over the last 60 windows only, the agents' cases came out worse (docs/results.md)."""
RECENT_WINDOWS = 10
"""Windows the "worst-age" observation's recent worst bound is taken over."""
_AGE_SCALE = 30.0  # windows: an age a reads a / (a + 30), 0.5 at half a minute of 1 s windows


def observation_dim(kind: str) -> int:
    """The number of entries in an observation of ``kind``."""
    if kind not in _DIMS:
        raise ValueError(f"observation must be one of {', '.join(OBSERVATIONS)}, got {kind!r}")
    return _DIMS[kind]


def observation_for_dim(dim: int) -> str:
    """The observation kind an agent with ``dim`` inputs was trained on (a checkpoint records ``obs_dim``)."""
    for kind, n in _DIMS.items():
        if n == dim:
            return kind
    raise ValueError(f"no observation has {dim} entries ({', '.join(f'{k}: {n}' for k, n in _DIMS.items())})")


def observation_of(policy, default: str = "paper") -> str:
    """The observation kind ``policy`` takes: its ``obs_dim`` says which (an agent's, a checkpoint's), else
    ``default`` (a policy that does not say, such as a constant)."""
    dim = getattr(policy, "obs_dim", None)
    return default if dim is None else observation_for_dim(int(dim))


def observation_high(kind: str) -> np.ndarray:
    """The upper bounds of an observation of ``kind`` (the lower ones are 0)."""
    return np.array(OBSERVATION_HIGH + (1.0,) * (observation_dim(kind) - 3), np.float32)


def window_bound(dd: float, ed: float, ee: float, rmse_limit: float) -> float:
    r"""The largest ω in [0, 1] with :math:`\overline{\lVert D\rVert^2}\omega^2 + 2\overline{E\cdot D}\omega +
    \overline{\lVert E\rVert^2} \le \varepsilon^2`, from the window's means; 0 when no ω in [0, 1] is.

    .. math:: \hat b = \big(-\overline{E\cdot D} + \sqrt{\overline{E\cdot D}^2 - \overline{\lVert D\rVert^2}
              (\overline{\lVert E\rVert^2} - \varepsilon^2)}\big) / \overline{\lVert D\rVert^2}

    The quadratic is convex, so the ω that keep the window within ε are the interval between its roots: the
    bound is the upper root, clipped to 1, where that interval reaches into [0, 1]. Where the expert alone
    exceeds ε (a desired reference) the interval may still lie above 0, when the trainee errs against the
    expert's error (E·D < 0).
    """
    lo, hi = quadratic_interval(ee, ed, dd, rmse_limit * rmse_limit)  # the ω with the window within ε
    if lo > hi or hi < 0.0 or lo > 1.0:
        return 0.0  # none in [0, 1]
    return min(hi, 1.0)


def _means(expert: np.ndarray, trainee: np.ndarray, reference: np.ndarray) -> tuple[float, float, float]:
    D = trainee - expert
    E = expert - reference
    n = max(D.shape[0], 1)
    return (float(np.einsum("ij,ij->", D, D)) / n, float(np.einsum("ij,ij->", E, D)) / n,
            float(np.einsum("ij,ij->", E, E)) / n)


class ForecastHistory:
    """What the forecast observation keeps of the windows that closed: each one's means (‖D‖², E·D, ‖E‖²) over
    the window and over its last quarter, and its cut share; :meth:`features` makes the five entries, and
    :meth:`worst_features` the "worst" observations' (its memory bounded: the last :data:`WORST_WINDOWS`)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget every window (a new session)."""
        self._windows: deque = deque(maxlen=WORST_WINDOWS)  # [means, its bound at _bounds_eps or None], oldest first
        self._bounds_eps: float | None = None
        self._quarter: tuple[float, float, float] | None = None
        self._cut_share = 0.0

    def close(self, expert: np.ndarray, trainee: np.ndarray, reference: np.ndarray, cut_samples: int) -> None:
        """A window closed with these samples (n, 3) each, ``cut_samples`` of them cut by the layers."""
        n = expert.shape[0]
        if n == 0:
            return
        self._windows.append([_means(expert, trainee, reference), None])
        q = slice(n - max(n // 4, 1), n)
        self._quarter = _means(expert[q], trainee[q], reference[q])
        self._cut_share = min(max(cut_samples / n, 0.0), 1.0)

    def _bound(self, entry: list, rmse_limit: float) -> float:
        """A window's b̂ at ε = ``rmse_limit``, computed once for an ε (all again when the ε changes)."""
        if self._bounds_eps != rmse_limit:
            self._bounds_eps = rmse_limit
            for e in self._windows:
                e[1] = None
        if entry[1] is None:
            entry[1] = window_bound(*entry[0], rmse_limit)
        return entry[1]

    def features(self, rmse_limit: float) -> list[float]:
        """``[b̂_{k−1}, b̂_{k−2}, b̂_{k−3}, b̂ of the last quarter, cut share]`` at ε = ``rmse_limit``."""
        bounds = [self._bound(e, rmse_limit) for e in islice(reversed(self._windows), _BOUNDS_KEPT)]  # newest first
        bounds += [1.0] * (_BOUNDS_KEPT - len(bounds))
        quarter = 1.0 if self._quarter is None else window_bound(*self._quarter, rmse_limit)
        return bounds + [quarter, self._cut_share]

    def worst_features(self, rmse_limit: float) -> list[float]:
        """``[worst b̂, its age a / (a + 30), worst b̂ of the last RECENT_WINDOWS]`` at ε = ``rmse_limit``: the
        smallest bound of the windows closed (the last :data:`WORST_WINDOWS`), the windows closed since the newest
        window with that bound, and the smallest of the last :data:`RECENT_WINDOWS` (1, 0 and 1 before any
        closed)."""
        worst, age, recent = 1.0, 0, 1.0
        n = len(self._windows)
        for i, e in enumerate(self._windows):
            b = self._bound(e, rmse_limit)
            if b <= worst:  # the newest of equal bounds sets the age
                worst, age = b, n - 1 - i
            if i >= n - RECENT_WINDOWS:
                recent = min(recent, b)
        return [worst, age / (age + _AGE_SCALE), recent]


def make_observation(kind: str, phi: float, omega: float, relative_deviation: float,
                     history: ForecastHistory | None, rmse_limit: float) -> np.ndarray:
    """The observation of ``kind``: :func:`~shared_control.contracts.clip_observation`'s three, then (forecast)
    the history's five, then (worst) its worst bound, then (worst-age) that bound's age and the recent windows'
    worst bound, each in [0, 1]."""
    paper = clip_observation(phi, omega, relative_deviation)
    if kind == "paper":
        return paper
    extra = history.features(rmse_limit) if history is not None else [1.0, 1.0, 1.0, 1.0, 0.0]
    if kind in ("worst", "worst-age"):
        worst = history.worst_features(rmse_limit) if history is not None else [1.0, 0.0, 1.0]
        extra = extra + (worst[:1] if kind == "worst" else worst)
    return np.concatenate([paper, np.clip(np.nan_to_num(np.asarray(extra, float), nan=0.0), 0.0, 1.0)])
