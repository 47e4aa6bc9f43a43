"""Baselines measured beside every agent, on the same trainee in the same run, and the engagement figures.

An agent earns its place only against what a user would get without it, behind the same safety layers:

* ``constant ζ``: always propose the maximum and let the predictive filter and the guard cut it (the
  filter's own safe maximum, window by window, and the guard's ramp-downs within the window);
* ``constant ω*``: the best constant authority of the whole session, known only in hindsight
  (:func:`rl.optimum.optimal_constant_authority`), the paper's yardstick;
* ``previous window``: a causal rule by hand, the clairvoyant bound of the window *just finished*,
  :math:`\\hat\\omega_k = b_{k-1} / \\zeta` (window k−1's consoles are known when window k is decided);
  it tracks a trainee whose level changes slowly and lags one window behind one that jumps;
* the *clairvoyant bound* :math:`b_k` itself (:mod:`safety.engagement`) is the denominator of the
  efficiency, not a policy.

:func:`compare` regulates one environment's trainee with the agent and each baseline from the same start
and returns their :class:`~safety.engagement.EngagementMetrics`.
"""

from __future__ import annotations

import math
from functools import partial

import numpy as np

from safety.engagement import EngagementMetrics, engagement_metrics

from .training import RegulationTrace, regulate

__all__ = ["PreviousWindowRule", "BASELINES", "baseline_policy", "trace_metrics", "compare"]

BASELINES = ("constant ζ", "constant ω*", "previous window")
"""The baselines of :func:`compare`, in the order the tables print them."""


class PreviousWindowRule:
    """The causal rule ω̂_k = b_{k−1}/ζ on an :class:`~rl.env.EngagementEnv`: the last window's clairvoyant bound.

    The first window keeps the session's initial authority.  Needs a trainee whose bounds are known from
    its consoles (``env.window_bounds``); for the learning trainee it proposes 0.
    """

    def __init__(self, env) -> None:
        self.env = env

    def __call__(self, observation: np.ndarray) -> float:
        env, k = self.env, self.env.windows_done
        zeta = env.session.config.max_authority
        bounds = env.window_bounds
        if bounds is None or zeta <= 0:
            return 0.0
        if k == 0:
            return min(env.session.authority.omega / zeta, 1.0)
        return float(min(bounds[min(k - 1, bounds.size - 1)] / zeta, 1.0))


def _constant_optimum(env, obs) -> float:
    """ω̂ = ω*/ζ of the trainee the environment is running (0 where ω* is undefined)."""
    w, zeta = env.omega_star, env.session.config.max_authority
    return 0.0 if not math.isfinite(w) or zeta <= 0 else min(w / zeta, 1.0)


def baseline_policy(name: str, env):
    """The baseline ``name`` (one of :data:`BASELINES`) as a policy (observation → ω̂) on ``env``.

    The policies read the trainee the environment runs when they are called, so one built before a
    reset serves the episode that reset starts.
    """
    if name == "constant ζ":
        return lambda obs: 1.0
    if name == "constant ω*":
        return partial(_constant_optimum, env)
    if name == "previous window":
        return PreviousWindowRule(env)
    raise ValueError(f"unknown baseline {name!r}; choose one of {', '.join(BASELINES)}")


def trace_metrics(trace: RegulationTrace, bounds) -> EngagementMetrics:
    """The engagement figures of one regulation run, against the trainee's window bounds (None: unknown)."""
    return engagement_metrics(trace.omega, bounds, trace.proposed, violations=trace.violations,
                              guard_samples=int(np.sum(trace.guard_samples)),
                              interventions=int(np.sum(trace.intervened)),
                              filter_samples=int(np.sum(trace.filter_samples)),
                              omega_variation=float(np.mean(trace.omega_variation)) if trace.omega_variation.size
                              else 0.0)


def compare(agent, env, steps: int = 200, seed: int = 0, initial_omega: float | None = None,
            baselines=BASELINES) -> dict[str, tuple[RegulationTrace, EngagementMetrics]]:
    """Regulate ``env``'s trainee with ``agent`` (skipped when None) and each baseline, from the same start.

    Every run resets the environment with the same seed, so a drawn trainee is drawn the same for each.
    Returns ``{"agent": (trace, metrics), "constant ζ": …, …}``.
    """
    out = {}
    if agent is not None:
        tr = regulate(agent, env, steps, initial_omega=initial_omega, seed=seed)
        out["agent"] = (tr, trace_metrics(tr, env.window_bounds))
    w0 = out["agent"][0].initial_omega if out else initial_omega
    for name in baselines:
        tr = regulate(baseline_policy(name, env), env, steps, initial_omega=w0, seed=seed)
        out[name] = (tr, trace_metrics(tr, env.window_bounds))
    return out
