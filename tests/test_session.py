import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared_control import load_session
from shared_control.continuity import command_steps
from shared_control.contracts import OBSERVATION_HIGH, clip_observation
from shared_control.robot import LinearSlaveModel, SlaveRobot
from shared_control.scenarios import get_scenario
from shared_control.session import ArrayDevice, ConstantPolicy, SessionConfig, TrainingSession


def _session(name="I-1", slave=None, action=0.8, n=None, **kw):
    sc = get_scenario(name)
    tr = sc.generate()
    n = n or tr.t.size
    cfg = SessionConfig(rmse_limit=sc.rmse_limit, reference="desired" if sc.reference == "desired" else "expert", **kw)
    desired = ArrayDevice(tr.desired[:n]) if tr.desired is not None else None
    return TrainingSession(cfg, ArrayDevice(tr.expert[:n]), ArrayDevice(tr.trainee[:n]), desired=desired,
                           policy=ConstantPolicy(action), slave=slave), sc, tr


@pytest.mark.parametrize("name", ["I-1", "III-2"])
def test_block_and_per_sample_processing_agree(name):
    a, _, _ = _session(name, slave=LinearSlaveModel(0.2), n=5000)
    b, _, _ = _session(name, slave=LinearSlaveModel(0.2), n=5000)
    ra = a.run(windows=5)
    rb = b.run(windows=5, block=1)
    la, lb = a.log(), b.log()
    for key in ("fused", "output", "omega", "phi", "error"):
        assert np.allclose(la[key], lb[key], rtol=0, atol=1e-9), key
    assert all(abs(x.delta - y.delta) < 1e-9 and abs(x.skill - y.skill) < 1e-9 for x, y in zip(ra, rb))


def test_fused_command_and_deviation_follow_eq1_and_eq9():
    s, sc, tr = _session(n=3000, action=0.5, rate_limit=1e3)
    res = s.run(windows=3)
    L = s.log()
    w = L["omega"][:, None]
    assert np.allclose(L["fused"], (1 - w) * tr.expert[:3000] + w * tr.trainee[:3000], atol=1e-15)
    d = np.sqrt(np.mean(np.sum((L["fused"][1000:2000] - tr.expert[1000:2000]) ** 2, axis=1)))
    assert res[1].delta == pytest.approx(d, rel=1e-12)
    assert res[1].observation[1] == pytest.approx(0.5)
    assert res[1].observation[2] == pytest.approx(res[0].delta / sc.rmse_limit)


def test_rate_limit_shapes_the_authority_ramp():
    s, _, _ = _session(n=3000, action=1.0, rate_limit=0.5)
    s.run(windows=2)
    w = s.log()["omega"]
    assert w[999] == pytest.approx(0.5) and w[1999] == pytest.approx(1.0)
    assert np.all(np.diff(w) <= 0.5e-3 + 1e-15)


def test_a_nan_trainee_burst_is_bridged_then_decays_within_the_contract_and_never_reaches_the_slave():
    sc = get_scenario("I-1")
    tr = sc.generate()
    XT = np.array(tr.trainee[:2000])
    XT[500:510] = np.nan
    cfg = SessionConfig(rmse_limit=sc.rmse_limit, initial_omega=0.6)
    s = TrainingSession(cfg, ArrayDevice(tr.expert[:2000]), ArrayDevice(XT), policy=ConstantPolicy(0.6))
    res = s.run()
    L = s.log()
    assert np.isfinite(L["fused"]).all() and np.isfinite(L["output"]).all()
    nb = cfg.continuity.bridge_samples
    held = tr.trainee[499] - tr.expert[499]
    # bridged: the command keeps its offset from the expert, ω unchanged
    np.testing.assert_allclose(L["fused"][500 : 500 + nb] - tr.expert[500 : 500 + nb], np.tile(0.6 * held, (nb, 1)),
                               atol=1e-15)
    assert np.all(L["omega"][500 : 500 + nb] == 0.6)
    # then a decay, never a jump: ω falls, and no step of the command breaks the contract
    w = L["omega"][500 + nb : 510]
    assert np.all(np.diff(w) < 0) and w[-1] < 0.6
    steps = command_steps(L["fused"], L["reference"], cfg.dt, cfg.continuity)
    assert steps["breaches"] == 0 and steps["max_ratio"] <= 1.0
    assert res[0].trainee_faults == 10
    assert any("bridged" in e for _, e in s.events) and any("fault cleared" in e for _, e in s.events)
    assert L["omega"][1999] == pytest.approx(0.6)  # back to the decision once the trainee returns


def test_without_layers_a_window_with_bridged_samples_reports_the_decisions_feedback_from_its_own_samples():
    """A bare session skips the look-back of a whole window that nothing reads; one with a bridged trainee sample is
    read (its decision's feedback, ``layers_cut``): whole windows give what blocks of 250 samples give, which
    always write it, and the feedback is the decision's, not the applied one."""
    sc = get_scenario("I-1")
    tr = sc.generate()
    XT = np.array(tr.trainee[:4000])
    XT[1500:1510] = np.nan  # window 1 bridges 10 samples

    def run(block, feedback="decision"):
        cfg = SessionConfig(rmse_limit=sc.rmse_limit, initial_omega=0.6, feedback=feedback)
        s = TrainingSession(cfg, ArrayDevice(tr.expert[:4000]), ArrayDevice(XT), policy=ConstantPolicy(0.6))
        return s.run(block=block)

    whole, blocks, applied = run(None), run(250), run(None, "applied")
    assert [w.trainee_faults for w in whole] == [0, 10, 0, 0]
    # (1e-9: the skill's Kalman filter over a block and over its parts differ by rounding)
    np.testing.assert_allclose([w.observation for w in whole], [w.observation for w in blocks], rtol=0, atol=1e-9)
    assert whole[2].observation[2] != applied[2].observation[2]  # the decision's Δ, from the window's own samples
    assert whole[3].observation.tolist() == applied[3].observation.tolist()  # no cut in window 2: the same


def test_behind_the_guard_alone_whole_windows_report_the_decisions_feedback_as_blocks_of_250_do():
    """The guard is a rule of the core, not a decision bound: a guard-only session's cut windows read their
    look-back (the decision's feedback), so it is written for whole windows too."""
    from safety import default_layers

    sc = get_scenario("I-1")
    tr = sc.generate()
    XE = np.array(tr.expert[:4000])
    XT = XE + np.array([1.2 * sc.rmse_limit, 0.0, 0.0])  # every window over ε at ω = 1: the guard cuts each

    def run(block):
        cfg = SessionConfig(rmse_limit=sc.rmse_limit, initial_omega=1.0)
        s = TrainingSession(cfg, ArrayDevice(XE), ArrayDevice(XT), policy=ConstantPolicy(1.0),
                            safety=default_layers(watchdog=False, filter=False))
        return s.run(block=block)

    whole, blocks = run(None), run(250)
    assert all(w.guard_samples > 0 for w in whole)
    np.testing.assert_allclose([w.observation for w in whole], [w.observation for w in blocks], rtol=0, atol=1e-9)
    assert whole[2].observation[2] == pytest.approx(1.2)  # the decision's Δ/ε: the offset at ω = 1, uncut


def test_a_bad_expert_sample_holds_and_stops_cleanly():
    sc = get_scenario("I-1")
    tr = sc.generate()
    XE = np.array(tr.expert[:3000])
    XE[1500] = np.inf
    s = TrainingSession(SessionConfig(rmse_limit=sc.rmse_limit), ArrayDevice(XE), ArrayDevice(tr.trainee[:3000]),
                        policy=ConstantPolicy(0.5))
    res = s.run()
    assert s.stopped and "expert console sample 1500" in s.stop_reason
    assert len(s.log()["t"]) == 1500 and np.isfinite(s.log()["fused"]).all()
    assert res[-1].stopped and res[-1].samples == 500


def test_pinocchio_slave_in_the_loop_and_linear_model_within_10_percent():
    a, sc, _ = _session(slave=SlaveRobot(), n=4000, action=0.8)
    b, _, _ = _session(slave=LinearSlaveModel(0.0), n=4000, action=0.8)
    ra, rb = a.run(), b.run()
    da = np.array([r.delta for r in ra[1:]])
    db = np.array([r.delta for r in rb[1:]])
    assert np.all(np.abs(da - db) <= 0.1 * da)


def test_log_saves_as_a_recorded_session(tmp_path):
    s, _, tr = _session(n=2000)
    s.run()
    p = s.save(tmp_path / "run.npz")
    back = load_session(p)
    assert np.allclose(back.expert, tr.expert[:2000]) and np.allclose(back.trainee, tr.trainee[:2000])
    with pytest.raises(FileExistsError):
        s.save(p)


def test_config_validation():
    with pytest.raises(ValueError, match="rmse_limit"):
        SessionConfig(rmse_limit=0.0)
    with pytest.raises(ValueError, match="reference"):
        SessionConfig(rmse_limit=0.1, reference="moon")
    with pytest.raises(ValueError, match="desired-trajectory device"):
        TrainingSession(SessionConfig(rmse_limit=0.1, reference="desired"), ArrayDevice(np.zeros((5, 3))),
                        ArrayDevice(np.zeros((5, 3))))


def test_learning_trainee_improves_only_under_authority():
    from shared_control.operators import LearningModel
    from shared_control.scenarios import build_session

    sc = get_scenario("I-2")
    still = build_session(sc, policy=ConstantPolicy(0.0), learning=LearningModel(0.02, 0.5))
    plain = build_session(sc, policy=ConstantPolicy(0.0))
    still.run(windows=3)
    plain.run(windows=3)
    # σ stays at σ0 without authority: the learning trainee equals the calibrated stationary one
    assert np.allclose(still.log()["trainee"], plain.log()["trainee"], atol=1e-12)
    practised = build_session(sc, policy=ConstantPolicy(1.0), learning=LearningModel(0.02, 0.5), rate_limit=10.0)
    res = practised.run(windows=60)
    assert practised.trainee.sigma > 0.8
    assert res[-1].delta < 0.5 * res[1].delta and res[-1].skill > res[1].skill


def test_replaying_a_recorded_session_with_its_time_stamps(tmp_path):
    s, _, _ = _session(n=2000)
    s.run()
    rec = load_session(s.save(tmp_path / "rec.csv"))
    cfg = SessionConfig(rmse_limit=0.002)
    replay = TrainingSession(cfg, ArrayDevice(rec.expert, t=rec.t), ArrayDevice(rec.trainee, t=rec.t),
                             policy=ConstantPolicy(0.8))
    replay.run()
    assert np.allclose(replay.log()["t"], rec.t)
    assert np.allclose(replay.log()["fused"], s.log()["fused"], atol=1e-9)


@pytest.mark.parametrize("rate_limit", [1.0, 0.3, 50.0])
def test_a_window_replayed_from_the_skill_trace_equals_the_filtered_one(rate_limit):
    # jumps up (a ramp through the window, or longer than it), holds, drops, tiny steps
    actions = [1.0, 0.0, 1.0, 0.5, 0.52, 0.52, 0.1, 0.9, 0.9, 0.0005]
    results = []
    for traced in (True, False):
        s, sc, tr = _session("II-2", n=12_000, rate_limit=rate_limit, initial_omega=0.2)
        s.record = False
        if traced:
            s.use_skill_trace(s.skill.trace(s.expert.x, s.trainee.x, s.config.window_samples))
        out = [s.run_window(action=a) for a in actions]
        assert (s._trace is not None) == traced
        results.append((out, s.authority.omega, s.phi, s.sample, s.expert.i))
    (fa, wa, pa, na, ia), (fb, wb, pb, nb, ib) = results
    assert (na, ia) == (nb, ib) == (10_000, 10_000)
    assert wa == pytest.approx(wb, abs=1e-15) and pa == pytest.approx(pb, rel=1e-9)
    assert len(fa) == len(fb) == len(actions)
    for x, y in zip(fa, fb):
        assert x.delta == pytest.approx(y.delta, rel=1e-12, abs=1e-18)
        assert x.omega_mean == pytest.approx(y.omega_mean, rel=1e-12, abs=1e-15)
        assert x.omega_last == pytest.approx(y.omega_last, abs=1e-15)
        assert (x.samples, x.violation) == (y.samples, y.violation) and x.skill == pytest.approx(y.skill, rel=1e-9)


def test_the_constant_time_window_is_left_to_the_general_path_near_the_recording_end():
    s, _, _ = _session("II-2", n=2500)
    s.record = False
    s.use_skill_trace(s.skill.trace(s.expert.x, s.trainee.x, s.config.window_samples))
    res = s.run()
    assert [r.samples for r in res] == [1000, 1000, 500]
    assert s.stopped


@settings(max_examples=200, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True),
       st.floats(allow_nan=True, allow_infinity=True))
def test_the_observation_is_always_inside_the_policys_domain(phi, omega, rel):
    obs = clip_observation(phi, omega, rel)
    assert obs.shape == (3,) and np.all(np.isfinite(obs))
    assert np.all(obs >= 0) and np.all(obs <= np.array(OBSERVATION_HIGH))
    for v, o, worst, hi in zip((phi, omega, rel), obs, (0.0, 0.0, 10.0), OBSERVATION_HIGH):
        assert o == (min(max(v, 0.0), hi) if np.isfinite(v) else worst)


def test_the_sessions_observation_clips_a_huge_deviation_to_ten_limits():
    sc = get_scenario("I-1")
    xe = np.zeros((3000, 3))
    xt = xe + [0.05, 0.0, 0.0]  # 5 cm = 25 ε
    s = TrainingSession(SessionConfig(rmse_limit=sc.rmse_limit, initial_omega=1.0), ArrayDevice(xe, sc.dt),
                        ArrayDevice(xt, sc.dt), policy=ConstantPolicy(1.0))
    s.run(2)
    raw = s.windows[-1].delta / sc.rmse_limit
    assert raw > 10 and s.observation()[2] == 10.0


def test_a_window_cut_short_is_partial_and_judged_by_the_whole_windows_budget_not_as_a_violation():
    from safety import RmseBudgetGuard

    eps = 0.002
    n = 300  # the recording ends 300 samples into the first window
    xe = np.zeros((n, 3))
    xt = xe + [1.2 * eps, 0.0, 0.0]  # ω = 1 spends 1.44 ε² a sample: 432 ε² of the window's 1000 ε² by the end
    s = TrainingSession(SessionConfig(rmse_limit=eps, initial_omega=1.0), ArrayDevice(xe), ArrayDevice(xt),
                        policy=ConstantPolicy(1.0), safety=(RmseBudgetGuard(eps),))
    s.run(1)
    (cut,) = s.windows
    assert cut.partial and cut.samples == n and cut.stopped
    assert cut.delta > eps  # the RMSE over the samples it had exceeds ε ...
    assert not cut.violation  # ... within the window's budget M ε²: no violation
    full = TrainingSession(SessionConfig(rmse_limit=eps, initial_omega=1.0), ArrayDevice(np.zeros((1000, 3))),
                           ArrayDevice(np.zeros((1000, 3)) + [1.2 * eps, 0, 0]), policy=ConstantPolicy(1.0))
    full.run(1)
    assert not full.windows[0].partial and full.windows[0].violation  # unguarded, the whole window overspends


def test_a_stop_on_robot_base_coordinates_names_the_workspace_box():
    from safety import default_layers

    xe = np.zeros((500, 3)) + [0.45, 0.0, 0.3]  # robot-base coordinates, not the console's
    s = TrainingSession(SessionConfig(rmse_limit=0.002), ArrayDevice(xe), ArrayDevice(xe + 0.001),
                        policy=ConstantPolicy(0.5), safety=default_layers(0.002))
    for block in (None, 1):
        s.reset()
        s.run(1, block=block)
        assert s.stopped and "expert console sample 0 is unusable" in s.stop_reason
        reason = s.stop_reason
        assert "outside the workspace" in reason and "0.12" in reason and "WatchdogConfig" in reason


def _guarded(feedback, name="II-1", action=1.0, n=6000):
    from safety import default_layers

    sc = get_scenario(name)
    tr = sc.generate()
    ref = "desired" if sc.reference == "desired" else "expert"
    cfg = SessionConfig(rmse_limit=sc.rmse_limit, reference=ref, feedback=feedback)
    desired = ArrayDevice(tr.desired[:n]) if tr.desired is not None else None
    s = TrainingSession(cfg, ArrayDevice(tr.expert[:n]), ArrayDevice(tr.trainee[:n]), desired=desired,
                        policy=ConstantPolicy(action), safety=default_layers(sc.rmse_limit))
    return s, sc, tr


@pytest.mark.parametrize("name", ["II-1", "III-2"])
def test_behind_the_layers_the_observation_reports_what_the_decision_did(name):
    s, sc, tr = _guarded("decision", name)
    res = s.run(windows=5)
    L = s.log()
    ref = L["reference"]
    M = s.config.window_samples
    checked = 0
    for k in range(4):
        r = res[k]
        cut = r.guard_samples or r.trainee_faults or r.filter_samples or r.omega_target < r.proposed
        rows = slice(k * M, (k + 1) * M)
        XE, XT = tr.expert[rows], tr.trainee[rows]
        u = np.maximum(L["omega"][rows], r.proposed) if cut else L["omega"][rows]
        oracle = np.sqrt(np.mean(np.sum((XE + u[:, None] * (XT - XE) - ref[rows]) ** 2, axis=1)))
        assert res[k + 1].observation[2] == pytest.approx(oracle / sc.rmse_limit, rel=1e-9)
        assert res[k + 1].observation[1] == pytest.approx(max(L["omega"][rows][-1], r.proposed) if cut
                                                          else L["omega"][rows][-1])
        checked += bool(cut)
    assert checked >= 3  # the layers cut ζ·1 in these windows: the feedback was exercised
    a, _, _ = _guarded("applied", name)
    ra = a.run(windows=5)
    assert [x.delta for x in ra] == [x.delta for x in res]  # only the observation differs, not what ran
    assert ra[2].observation[2] == pytest.approx(res[1].delta / sc.rmse_limit)


def test_without_layers_both_feedbacks_observe_the_same():
    a, _, _ = _session(n=4000, action=0.9, feedback="decision")
    b, _, _ = _session(n=4000, action=0.9, feedback="applied")
    assert [r.observation.tolist() for r in a.run()] == [r.observation.tolist() for r in b.run()]


def test_an_unknown_feedback_is_refused():
    with pytest.raises(ValueError, match="feedback"):
        SessionConfig(rmse_limit=0.002, feedback="filtered")


class _Regulator:
    """Half its last ω, half the ω that one window says gives Δ = 0.97 ε (Δ ∝ ω against the expert): a closed
    loop that, like the agent's, keeps part of its last ω as memory."""

    def __call__(self, obs):
        estimate = 0.97 * obs[1] / obs[2] if obs[2] > 0 else 1.0
        return float(np.clip(0.5 * obs[1] + 0.5 * estimate, 0.0, 1.0))


def _settled(feedback, layers, n=40000):
    from safety import default_layers

    sc = get_scenario("II-1")
    tr = sc.generate()
    cfg = SessionConfig(rmse_limit=sc.rmse_limit, initial_omega=0.3, feedback=feedback)
    s = TrainingSession(cfg, ArrayDevice(tr.expert[:n]), ArrayDevice(tr.trainee[:n]), policy=_Regulator(),
                        safety=default_layers(sc.rmse_limit) if layers else (), record=False)
    res = s.run()
    return float(np.mean([r.proposed for r in res[-15:]])), res


def test_with_the_decisions_feedback_a_regulator_settles_behind_the_layers_where_it_settles_without_them():
    free, _ = _settled("decision", layers=False)
    behind, res = _settled("decision", layers=True)
    applied, _ = _settled("applied", layers=True)
    assert sum(r.omega_target < r.proposed or r.guard_samples > 0 or r.filter_samples > 0 for r in res[-15:]) >= 5
    assert abs(behind - free) < 0.01 < abs(applied - free)


def test_a_windows_cut_samples_are_the_logged_samples_the_guard_or_the_filter_marked():
    """cut_samples counts a sample the guard cut and the filter held once (the flags overlap), against the log's
    own flags, window by window, behind the default layers proposing the maximum."""
    from safety import default_layers
    from shared_control import get_scenario
    from shared_control.core import FILTER, GUARD
    from shared_control.scenarios import build_session

    sc = get_scenario("I-1")
    s = build_session(sc, policy=lambda obs: 1.0, safety=default_layers(), record=True)
    s.reset()
    windows = s.run(windows=6)
    flags = s.log()["flags"].astype(int)
    M = s.config.window_samples
    both = 0
    for w in windows:
        f = flags[w.index * M:(w.index + 1) * M]
        assert w.cut_samples == int(np.count_nonzero(f & (GUARD | FILTER)))
        both += int(np.count_nonzero(((f & GUARD) != 0) & ((f & FILTER) != 0)))
        assert w.cut_samples <= w.samples
    assert sum(w.guard_samples + w.filter_samples for w in windows) == sum(w.cut_samples for w in windows) + both
    assert both > 0  # the overlap this count exists for was run


class _SeesReference:
    """A decision bound that changes nothing and keeps the reference's Kalman state each decision saw."""

    def __init__(self) -> None:
        self.seen = []

    def decide(self, proposed, previous, ctx):
        self.seen.append(ctx.reference_state)
        return proposed, {}


@pytest.mark.parametrize("block", [None, 1])
def test_the_reference_filter_runs_for_decision_bounds_and_only_for_them(block):
    """Against a desired trajectory the reference's Kalman state reaches the decision bounds (block and
    one-sample paths), tracking X_D; a session without a decision bound runs no reference filter and
    fuses the same (nothing it computes depends on that state)."""
    sc = get_scenario("III-2")
    tr = sc.generate()
    n, M = 4000, sc.window_samples
    cfg = SessionConfig(rmse_limit=sc.rmse_limit, reference="desired")
    bound = _SeesReference()

    def session(safety):
        return TrainingSession(cfg, ArrayDevice(tr.expert[:n]), ArrayDevice(tr.trainee[:n]),
                               desired=ArrayDevice(tr.desired[:n]), policy=ConstantPolicy(0.7), safety=safety)

    bounded, bare = session([bound]), session([])
    a, b = bounded.run(windows=4, block=block), bare.run(windows=4, block=block)
    assert bare._kf_ref is None and bounded._kf_ref is not None
    assert len(bound.seen) == 4 and bound.seen[0] is not None
    for k, state in enumerate(bound.seen[1:], start=1):  # the filtered position at window k's start
        assert np.linalg.norm(state.pos - tr.desired[k * M - 1]) < 1e-3
    assert [w.delta for w in a] == [w.delta for w in b] and len(a) == 4
    np.testing.assert_array_equal(bounded.log()["fused"], bare.log()["fused"])


@pytest.mark.parametrize("name,slave", [("I-1", None), ("III-2", None), ("I-1", "linear")])
def test_the_windows_sums_are_the_numpy_forms_of_the_logged_samples_to_the_bit(name, slave):
    """The window's RMSE, mean ω and variation from the core's rows (dt_rt_fill_in, dt_rt_rows_errors) without a
    slave model, from numpy with one: both equal numpy's sums over the logged output, reference and ω, exactly."""
    s, _, _ = _session(name, slave=LinearSlaveModel(0.2) if slave else None, n=4000, action=0.7, rate_limit=0.5)
    res = s.run(windows=4)
    L = s.log()
    before, compared = 0.0, 0  # the session starts from ω = 0
    for k, r in enumerate(res):
        i = slice(1000 * k, 1000 * (k + 1))
        err = L["output"][i] - L["reference"][i]
        sq = np.einsum("ij,ij->i", err, err)
        w = np.ascontiguousarray(L["omega"][i])
        assert r.delta == float(np.sqrt(float(sq.sum()) / 1000))
        assert r.omega_mean == float(w.sum()) / 1000
        assert r.omega_variation == float(np.abs(np.diff(w)).sum()) + abs(float(w[0]) - before)
        before, compared = float(w[-1]), compared + 1
    assert compared == 4 and res[-1].omega_variation >= 0.0
