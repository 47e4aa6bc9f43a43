"""live.decider: the server's observation after the station's layers cut a decision, against an oracle."""

import math

import numpy as np
import pytest

from live import protocol as P
from live.decider import WindowDecider

M = 200


def _telemetry(rng, window, omega, flags, desired=False):
    samples = []
    for i in range(M):
        xe = rng.normal(0, 1e-2, 3)
        xt = xe + rng.normal(0, 3e-3, 3)
        xr = xe + (rng.normal(0, 1e-3, 3) if desired else 0.0)
        samples.append(P.Sample(t=(window * M + i) * 1e-3, expert=tuple(xe), trainee=tuple(xt), reference=tuple(xr),
                                omega=float(omega[i]), flags=flags, events=0))
    return samples


@pytest.mark.parametrize("desired", [False, True])
@pytest.mark.parametrize("feedback", ["decision", "applied"])
def test_a_guard_cut_window_is_observed_as_the_decision_made_it(desired, feedback):
    rng = np.random.default_rng(7)
    hello = P.Hello(dt=1e-3, window_samples=M, reference=int(desired), rmse_limit=4e-3, max_authority=0.9,
                    rate_limit=1.0, batch=10)
    seen = []
    d = WindowDecider(hello, lambda obs: seen.append(obs.copy()) or 0.8, feedback=feedback)
    first = _telemetry(rng, 0, np.full(M, 0.3), 1, desired)
    cut = np.concatenate([np.full(120, 0.72), np.linspace(0.72, 0.2, 80)])  # the guard's ramp-down
    second = _telemetry(rng, 1, cut, 1 | 8, desired)  # ACCEPTED | GUARD
    out = []
    for w, samples in enumerate((first, second)):
        for j in range(0, M, 10):
            out += d.add(P.Telemetry(first_tick=w * M + j, samples=tuple(samples[j:j + 10])))
    assert [x.window for x in out] == [1, 2]
    p = 0.9 * 0.8  # ζ·ω̂ of window 1's decision
    XE, XT, XR = (np.array([getattr(s, k) for s in second]) for k in ("expert", "trainee", "reference"))
    applied = math.sqrt(np.mean(np.sum((XE + cut[:, None] * (XT - XE) - XR) ** 2, axis=1)))
    u = np.maximum(cut, p)
    decided = math.sqrt(np.mean(np.sum((XE + u[:, None] * (XT - XE) - XR) ** 2, axis=1)))
    assert out[1].last_delta == pytest.approx(applied, rel=1e-12)  # what is logged is what ran
    if feedback == "decision":
        assert seen[1][1] == pytest.approx(p) and seen[1][2] == pytest.approx(decided / 4e-3, rel=1e-6)
    else:
        assert seen[1][1] == pytest.approx(0.2) and seen[1][2] == pytest.approx(applied / 4e-3, rel=1e-6)


def test_an_unknown_feedback_is_refused():
    hello = P.Hello(dt=1e-3, window_samples=M, reference=0, rmse_limit=4e-3, max_authority=1.0, rate_limit=1.0,
                    batch=10)
    with pytest.raises(ValueError, match="feedback"):
        WindowDecider(hello, lambda obs: 0.5, feedback="filtered")
