"""The baselines beside every agent, the held-out scoring, and the environment's non-stationary trainees."""

import copy
import json

import numpy as np
import pytest

from dualtrain.heldout import POLICY_ORDER, score_nonstationary, summarize
from rl.baselines import BASELINES, PreviousWindowRule, baseline_policy, compare
from rl.ddpg import DDPG
from rl.env import EngagementEnv
from rl.training import RegulationTrace, regulate
from shared_control.nonstationary import NonStationaryTrainee


def test_the_previous_window_rule_proposes_the_last_windows_bound():
    env = EngagementEnv(scenario="I-2", safety=False, episode_windows=6)
    tr = regulate(PreviousWindowRule(env), env, 6, initial_omega=0.3)
    b = env.window_bounds
    zeta = env.scenario.max_authority
    assert tr.proposed[0] == pytest.approx(0.3) and tr.proposed[1:] == pytest.approx(zeta * np.minimum(b[:5] / zeta,
                                                                                                        1.0))
    assert len(tr.proposed) == 6


def test_compare_runs_the_agent_and_each_baseline_on_the_same_trainee():
    m = NonStationaryTrainee(kind="jumps", duration=12.0, seed=5)
    env = EngagementEnv(trainee="nonstationary", model=m, safety=True, episode_windows=12)
    agent = lambda obs: 0.7  # noqa: E731  (a constant "agent": the same as proposing ζ·0.7)
    res = compare(agent, env, 12, seed=1, initial_omega=0.0)
    assert list(res) == ["agent", *BASELINES]
    bounds = {round(met.bound_mean, 12) for _, met in res.values()}
    assert len(bounds) == 1  # one trainee for all
    star = res["constant ω*"][0]
    assert star.proposed == pytest.approx(np.full(12, env.omega_star))
    assert all(met.violations == 0 and met.windows == 12 for _, met in res.values())
    assert res["constant ζ"][1].efficiency >= res["constant ω*"][1].efficiency  # ω* is the worst window's


def test_an_unknown_baseline_is_refused_by_name():
    with pytest.raises(ValueError, match="choose one of constant ζ"):
        baseline_policy("oracle", EngagementEnv(scenario="I-1"))


def test_held_out_scoring_gives_every_policy_on_every_trainee_and_a_summary():
    models = [NonStationaryTrainee(kind=k, duration=8.0, seed=30_000 + i) for i, k in enumerate(("bursts", "drift"))]
    rows, first = score_nonstationary(lambda obs: 1.0, models, steps=8)
    s = summarize(rows)
    assert [r["kind"] for r in rows] == ["bursts", "drift"] and list(s) == list(POLICY_ORDER)
    # the agent here *is* "propose the maximum": the same runs, the same figures
    assert [r["policies"]["agent"] for r in rows] == [r["policies"]["constant ζ"] for r in rows]
    assert s["agent"]["trainees"] == 2 and first["bounds"].size == 8 and set(first["traces"]) == set(POLICY_ORDER)
    json.dumps(rows)  # plain numbers, for results.json


def test_settled_tells_a_converged_run_from_one_that_alternates():
    base = dict(omega=np.zeros(40), deviation=np.zeros(40), skill=np.zeros(40), reward=np.zeros(40), violations=0,
                initial_omega=0.0)
    assert RegulationTrace(proposed=np.full(40, 0.45), **base).settled()
    alternating = np.tile([0.66, 0.0], 20)
    assert not RegulationTrace(proposed=alternating, **base).settled()
    assert not RegulationTrace(proposed=np.linspace(0.0, 0.9, 40), **base).settled()  # still moving


def test_a_nonstationary_kind_is_named_in_the_trainee_and_a_bad_one_refused():
    env = EngagementEnv(trainee="nonstationary:fatigue", episode_windows=5, safety=False)
    assert env.config.nonstationary_kinds == ("fatigue",)
    env.reset(seed=3)
    assert env.window_bounds.size == 5 and np.isfinite(env.omega_star)
    with pytest.raises(ValueError, match="unknown non-stationary trainee 'sleepy'"):
        EngagementEnv(trainee="nonstationary:sleepy")
    with pytest.raises(ValueError, match="nonstationary_fraction must lie in"):
        EngagementEnv(trainee="distribution", nonstationary_fraction=2.0)


def test_a_distribution_with_a_nonstationary_share_draws_both_kinds_of_trainee():
    env = EngagementEnv(trainee="distribution", nonstationary_fraction=0.5, episode_windows=4, safety=False)
    spread = []
    for ep in range(8):
        env.reset(seed=ep)
        b = env.window_bounds
        spread.append(float(b.max() - b.min()))
    assert env.window_bounds.size == 4 and len(spread) == 8
    assert min(spread) < 0.05 < max(spread)  # stationary draws barely move their bound; non-stationary ones do


def test_a_deep_copied_agent_acts_with_its_own_weights():
    a = DDPG(3, 1)
    b = copy.deepcopy(a)
    b.load_state_tensors({k: v * 0 for k, v in a.state_tensors().items()})
    obs = np.array([0.5, 0.5, 0.5], np.float32)
    assert b(obs) == pytest.approx(0.5) and a(obs) != pytest.approx(0.5)  # sigmoid(0), and the original untouched


def test_the_env_runs_the_chosen_layers_only_and_refuses_an_unknown_one():
    from safety import RmseBudgetGuard, SafetyFilter

    env = EngagementEnv(scenario="I-1", layers=("watchdog", "guard"), episode_windows=2)
    env.reset(seed=0)
    kinds = [type(layer) for layer in env.session.safety]
    assert RmseBudgetGuard in kinds and SafetyFilter not in kinds and len(kinds) == 2
    with pytest.raises(ValueError, match="layers must name some of 'watchdog', 'filter', 'guard'"):
        EngagementEnv(layers=("moat",))
