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


def _f32_policy(obs):
    """A policy that reads its whole observation (in float32, as the server hands it over)."""
    o = np.asarray(obs, dtype=np.float32).astype(float)
    return float(min(1.0, 0.35 + 0.6 * o[1] + 0.05 * o[2] + 0.1 * o[0]))


class _ForecastPolicy:
    """A policy of the forecast observation's eight inputs (``obs_dim`` says so, as an agent's does)."""

    obs_dim = 8

    def __call__(self, obs):
        o = np.asarray(obs, dtype=np.float32).astype(float)
        assert o.shape == (8,)
        return float(min(1.0, 0.2 + 0.5 * o[3] + 0.2 * o[6] + 0.1 * o[1] - 0.1 * o[7]))


@pytest.mark.parametrize("reference, observation", [("expert", "paper"), ("desired", "paper"),
                                                    ("expert", "forecast"), ("desired", "forecast")])
def test_the_decider_decides_and_observes_as_the_session_on_the_same_telemetry(reference, observation):
    """A session run sample by sample behind the default layers (guard cuts, a NaN burst the core bridges) and a
    WindowDecider fed the telemetry its core produced: every window's observation, action, proposal and target
    the same (windows 1 on; the server decides from window 1), the forecast observation's history included."""
    from safety import default_layers
    from shared_control import ArrayDevice, SessionConfig, TrainingSession
    from shared_control.core import ACCEPTED, GUARD

    M, K, eps = 250, 8, 0.002
    n = M * K
    t = np.arange(n) * 1e-3
    XE = np.stack([0.03 * np.sin(0.7 * t), 0.02 * np.cos(0.7 * t), 0.0 * t], 1)
    # the trainee's level rises inside window 4 (within the screen's rates, so the guard has to cut) and falls
    level = 0.0015 + 0.0065 * np.clip((t - 1.05) / 0.15, 0, 1) - 0.0055 * np.clip((t - 1.55) / 0.15, 0, 1)
    XT = XE + level[:, None] * np.stack([np.sin(3.1 * t), np.cos(2.3 * t), 0.3 * np.sin(1.1 * t)], 1)
    XT[1700:1709] = np.nan  # the trainee's console drops out: bridged, then the authority decays
    XD = XE + 0.0005 * np.stack([np.sin(0.4 * t), np.cos(0.5 * t), 0 * t], 1) if reference == "desired" else None
    cfg = SessionConfig(rmse_limit=eps, window=M * 1e-3, reference=reference, max_authority=0.9,
                        observation=observation)
    policy = _f32_policy if observation == "paper" else _ForecastPolicy()
    actions = iter([0.0] + [None] * K)  # window 0 at ω = 0, as a station before the server's first decision
    s = TrainingSession(cfg, ArrayDevice(XE), ArrayDevice(XT), desired=None if XD is None else ArrayDevice(XD),
                        policy=policy, safety=default_layers())
    rows = []
    for k in range(n):
        if s.tick(t[k], XE[k], t[k], XT[k], None if XD is None else XD[k], action=next(actions) if k % M == 0 else
                  None) is None:
            break
        o = s.core.out1
        f = int(o["flags"])
        xt = XT[k] if f & ACCEPTED else XE[k] + o["deviation"]  # the station's telemetry of the trainee
        rows.append(P.Sample(float(t[k]), tuple(XE[k]), tuple(xt), tuple(XE[k] if XD is None else XD[k]),
                             float(o["omega"]), f, int(o["trainee_event"]) << 8))
    assert len(rows) == n and len(s.windows) == K
    flags = np.array([r.flags for r in rows])
    assert (flags & GUARD).sum() > 10 and ((flags & ACCEPTED) == 0).sum() >= 9  # both kinds of cut were run
    hello = P.Hello.of(cfg.settings, reference=reference)
    d = WindowDecider(hello, policy, safety_filter=default_layers(watchdog=False, guard=False)[0])
    for j in range(0, n, 10):
        d.add(P.Telemetry(first_tick=j, samples=tuple(rows[j:j + 10])))
    assert [x.window for x in d.decisions] == list(range(1, K + 1))
    compared = 0
    for w in s.windows[1:]:
        x = d.decisions[w.index - 1]
        assert x.observation == tuple(w.observation.tolist()), w.index
        assert (x.action, x.proposed, x.target) == (w.action, w.proposed, w.omega_target), w.index
        compared += 1
    assert compared == K - 1
    assert any(wi.guard_samples or wi.trainee_faults for wi in s.windows[1:])  # the feedback was exercised
    if observation == "forecast":  # the history moved: bounds below 1 and a window the layers cut
        obs = np.array([w.observation for w in s.windows[1:]])
        assert obs.shape == (K - 1, 8) and obs[1:, 3].min() < 0.9 and obs[:, 7].max() > 0.0


def test_a_window_the_station_timed_out_is_observed_as_the_decision_made_it():
    """A decision that reached the station late (DECISION_TIMEOUT: the expert alone for the rest of the window)
    is a cut like the guard's: the next observation reports what the decision would have done."""
    from rtcore import lib
    from shared_control.window import decision_feedback

    rng = np.random.default_rng(2)
    hello = P.Hello(dt=1e-3, window_samples=M, reference=0, rmse_limit=4e-3, max_authority=1.0, rate_limit=1.0,
                    batch=10)
    seen = []
    d = WindowDecider(hello, lambda obs: seen.append(obs.copy()) or 0.6)
    first = _telemetry(rng, 0, np.full(M, 0.0), lib.DT_RT_ACCEPTED)
    late = np.concatenate([np.full(100, 0.3), np.linspace(0.3, 0.0, 20), np.zeros(80)])  # timed out at 100
    second = _telemetry(rng, 1, late, lib.DT_RT_ACCEPTED)
    second = [P.Sample(x.t, x.expert, x.trainee, x.reference, x.omega,
                       x.flags | (lib.DT_RT_DECISION_TIMEOUT if i == 100 else 0), 0) for i, x in enumerate(second)]
    for w, samples in enumerate((first, second)):
        for j in range(0, M, 10):
            d.add(P.Telemetry(first_tick=w * M + j, samples=tuple(samples[j:j + 10])))
    XE, XT = (np.array([getattr(x, k) for x in second]) for k in ("expert", "trainee"))
    applied = math.sqrt(np.mean(np.sum((late[:, None] * (XT - XE)) ** 2, axis=1)))
    want = decision_feedback(applied, 0.6, 0.0, late, XT - XE)
    assert seen[1][1] == pytest.approx(want[0]) and seen[1][2] == pytest.approx(want[1] / 4e-3, rel=1e-9)
    assert want[1] > applied * 1.2  # the decision's Δ, not the timed-out window's
