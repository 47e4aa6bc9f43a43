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


def default_layers(rmse_limit: float, max_authority: float = 1.0, rate_limit: float = 1.0, *,
                   filter: bool = True, guard: bool = True, watchdog: bool = True,
                   workspace: tuple[float, float, float] | None = None, **filter_kwargs) -> list:
    """The standard stack, in order: watchdog, predictive filter, budget guard.

    ``workspace`` gives the watchdog the rig's console box (half-widths, m); the watchdog takes its sample
    period from the session it joins.
    """
    layers: list = []
    if watchdog:
        layers.append(InputWatchdog() if workspace is None else
                      InputWatchdog(WatchdogConfig(workspace=tuple(float(w) for w in workspace))))
    if filter:
        layers.append(SafetyFilter(rmse_limit, max_authority, rate_limit, **filter_kwargs))
    if guard:
        layers.append(RmseBudgetGuard(rmse_limit))
    return layers


__all__ = [
    "SafetyFilter", "FilterConfig", "FilterResult", "deviation_coefficients", "feasible_interval", "forecast",
    "forecast_coefficients",
    "RmseBudgetGuard", "InputWatchdog", "WatchdogConfig", "default_layers",
]
