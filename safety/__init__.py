"""Safety (layer 3 of dualtrain): the predictive QP filter, the RMSE budget guard, the input
watchdog and scripted validation.

Each is a session :class:`~shared_control.SafetyLayer`; plug them into
:class:`~shared_control.TrainingSession` (or use :func:`default_layers`).
"""

from .filter import (
    FilterConfig,
    FilterResult,
    SafetyFilter,
    deviation_coefficients,
    feasible_interval,
    forecast,
    forecast_coefficients,
)
from .guard import RmseBudgetGuard
from .watchdog import InputWatchdog, WatchdogConfig


def default_layers(rmse_limit: float | None = None, max_authority: float | None = None,
                   rate_limit: float | None = None, *, filter: bool = True, guard: bool = True, watchdog: bool = True,
                   workspace: tuple[float, float, float] | None = None, **filter_kwargs) -> list:
    """The standard stack, in order: watchdog, predictive filter, budget guard.

    Each layer reads ε, ζ, the rate limit, the window, the sample period and the workspace box from the
    session it joins (its settings).  ``rmse_limit`` (m) gives the filter and the guard an ε of their own,
    which may only be tighter than the session's; ``max_authority`` and ``rate_limit`` are the filter's for
    use on its own; ``workspace`` gives the watchdog a box of its own (half-widths, m).
    """
    layers: list = []
    if watchdog:
        layers.append(InputWatchdog() if workspace is None else
                      InputWatchdog(WatchdogConfig(workspace=tuple(float(w) for w in workspace))))
    if filter:
        kw = {k: v for k, v in (("max_authority", max_authority), ("rate_limit", rate_limit)) if v is not None}
        filter_kwargs.pop("window", None)  # the session's, read at each decision
        layers.append(SafetyFilter(rmse_limit, **kw, **filter_kwargs))
    if guard:
        layers.append(RmseBudgetGuard(rmse_limit))
    return layers


__all__ = [
    "SafetyFilter", "FilterConfig", "FilterResult", "deviation_coefficients", "feasible_interval", "forecast",
    "forecast_coefficients",
    "RmseBudgetGuard", "InputWatchdog", "WatchdogConfig", "default_layers",
]
