"""Choosing the deployed snapshot on validation trainees (rl.selection) and the env's same-trainee replay."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from rl import EngagementEnv
from rl.ddpg import DDPG, DDPGConfig
from rl.selection import Evaluation, PolicySelector, SelectionConfig

SMALL = DDPGConfig(hidden=(8,), seed=0)


def _constant_agent(omega_hat: float) -> DDPG:
    """An agent whose actor answers ω̂ whatever it observes."""
    agent = DDPG(3, 1, SMALL)
    with torch.no_grad():
        last = agent.actor.net[-1]
        last.weight.zero_()
        last.bias.fill_(math.log(omega_hat / (1.0 - omega_hat)))  # sigmoid⁻¹
    return agent


def _envs():
    return [EngagementEnv(scenario="II-2", safety=False, episode_windows=30, seed=1)]


def test_same_trainee_replays_the_episode_from_the_start():
    env = EngagementEnv(trainee="distribution", safety=False, episode_windows=8, seed=4)
    env.reset()
    star, x = env.omega_star, env.session.expert.x
    runs = []
    for _ in range(2):
        obs, info = env.reset(options={"same_trainee": True, "initial_omega": 0.3})
        assert info["omega_star"] == star and env.session.expert.x is x
        out = [obs]
        for k in range(8):
            obs, r, *_ = env.step(np.array([0.2 + 0.1 * k], np.float32))
            out.append(np.r_[obs, r])
        runs.append(np.concatenate(out))
    assert np.array_equal(runs[0], runs[1])
    env.reset()  # without the option a new trainee is drawn
    assert env.session.expert.x is not x


def test_the_optimal_constant_policy_scores_zero_and_is_kept():
    envs = _envs()
    envs[0].reset()
    star = envs[0].omega_star  # ζ = 1 in scenario II
    good, bad = _constant_agent(star), _constant_agent(0.15)
    sel = PolicySelector(envs, SelectionConfig(steps=12, tail=4))
    e1 = sel.consider(bad, 10)
    e2 = sel.consider(good, 20)
    sel.consider(bad, 30)
    assert e2.worst < 1e-6 and e1.worst == pytest.approx(star - 0.15, abs=1e-6)
    assert len(e2.errors) == 1  # one trainee, the worse of its two starts
    assert sel.best.episode == 20 and [e.episode for e in sel.history] == [10, 20, 30]
    chosen = sel.finish(bad, 30)  # the last policy was evaluated already: no second evaluation
    assert chosen.episode == 20 and len(sel.history) == 3
    obs = np.array([0.5, 0.3, 0.8])
    assert bad(obs) == pytest.approx(good(obs), abs=1e-7)  # the kept snapshot was loaded


def test_the_callback_evaluates_on_its_schedule_and_finish_adds_the_last_policy():
    sel = PolicySelector(_envs(), SelectionConfig(start=3, every=2, steps=5, tail=2))
    agent = _constant_agent(0.5)
    for ep in range(1, 9):
        sel(SimpleNamespace(episode=ep), agent)
    assert [e.episode for e in sel.history] == [3, 5, 7]
    sel.finish(agent, 8)
    assert [e.episode for e in sel.history] == [3, 5, 7, 8]


def test_evaluations_order_by_their_trimmed_mean_then_the_worst_error():
    a = Evaluation(1, (0.01, 0.03, 0.5), 0, trim=1)  # the outlier is trimmed: score 0.02
    b = Evaluation(2, (0.02, 0.02, 0.02), 0, trim=1)  # score 0.02, smaller worst error
    c = Evaluation(3, (0.0, 0.02, 0.9), 0, trim=1)  # score 0.01
    assert a.score == pytest.approx(0.02) and c.score == pytest.approx(0.01)
    assert b.better_than(a) and c.better_than(b) and not a.better_than(c) and a.better_than(None)
    assert Evaluation(4, (0.1,), 0, trim=2).score == pytest.approx(0.1)  # too few to trim


def test_bad_selection_settings_are_refused():
    with pytest.raises(ValueError, match="every"):
        SelectionConfig(every=0)
    with pytest.raises(ValueError, match="tail"):
        SelectionConfig(steps=5, tail=6)
    with pytest.raises(ValueError, match="trim"):
        SelectionConfig(trim=-1)
    with pytest.raises(ValueError, match="initial_omegas"):
        SelectionConfig(initial_omegas=(1.5,))
    with pytest.raises(ValueError, match="at least one"):
        PolicySelector([])
    with pytest.raises(ValueError, match="optimum"):
        PolicySelector([EngagementEnv(scenario="I-1", trainee="learning", safety=False, episode_windows=3)])


def test_the_engagement_criterion_is_eta_less_the_priced_cuts_behind_the_layers():
    """Behind the default layers on case II-2: each start's loss is (1 − η) + p_c · cut share, worked from the
    same rollouts through regulate and the engagement metrics; the worse start is the trainee's error, and a
    proposal the layers must cut back (ω̂ = 1) loses to one near the bound."""
    from rl.baselines import trace_metrics
    from rl.training import regulate

    env = EngagementEnv(scenario="II-2", episode_windows=12, seed=1)
    cfg = SelectionConfig(steps=12, tail=4, criterion="engagement", cut_price=0.5)
    sel = PolicySelector([env], cfg)
    M = env.config.resolved_settings.window_samples
    evals = {}
    for a in (0.999, 0.55):
        got = sel.consider(_constant_agent(a), int(a * 100))
        assert got.strict and len(got.errors) == 1
        losses = []
        for w0 in cfg.initial_omegas:
            oracle = EngagementEnv(scenario="II-2", episode_windows=12, seed=1)
            tr = regulate(_constant_agent(a), oracle, steps=12, initial_omega=w0, seed=1)
            m = trace_metrics(tr, oracle.window_bounds)
            ws = oracle.session.windows  # its cut samples, each once (held to the log's flags in test_session)
            assert sum(w.samples for w in ws) == 12 * M
            losses.append((1 - m.efficiency) + 0.5 * sum(w.cut_samples for w in ws) / (12 * M))
        assert got.errors[0] == pytest.approx(max(losses), rel=1e-9)
        evals[a] = got
    assert evals[0.999].errors[0] > evals[0.55].errors[0] and sel.best.episode == 55


def test_a_snapshot_over_eps_loses_to_any_within_under_the_engagement_criterion():
    over = Evaluation(episode=1, errors=(0.01,), violations=1, strict=True)
    within = Evaluation(episode=2, errors=(0.30,), violations=0, strict=True)
    assert within.better_than(over) and not over.better_than(within)
    with pytest.raises(ValueError, match="criterion"):
        SelectionConfig(criterion="eta")
