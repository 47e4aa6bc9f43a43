"""rl.ceiling: the clairvoyant proposals, the hindsight schedule and the frontier rows, each against a hand
calculation or another run of the same loop."""

import math

import numpy as np
import pytest

from rl.baselines import trace_metrics
from rl.ceiling import Clairvoyant, frontier, frontier_table, hindsight_schedule
from rl.env import EngagementEnv
from rl.training import regulate
from shared_control.nonstationary import heldout_trainees


@pytest.fixture(scope="module")
def env():
    return EngagementEnv(trainee="nonstationary", model=heldout_trainees(7, 0)[0], episode_windows=12)


def test_a_schedule_of_one_scale_is_that_scale_and_infinity_is_the_maximum(env):
    one = regulate(Clairvoyant(env, 1.25), env, 12, initial_omega=0.0, seed=0)
    sched = regulate(Clairvoyant(env, [1.25] * 12), env, 12, initial_omega=0.0, seed=0)
    assert np.array_equal(one.proposed, sched.proposed) and np.array_equal(one.omega, sched.omega)
    b, zeta = env.window_bounds, env.session.config.max_authority
    assert np.allclose(one.proposed, np.minimum(1.25 * b[:12] / zeta, 1.0) * zeta, rtol=0, atol=1e-7)  # float32 action
    top = regulate(Clairvoyant(env, math.inf), env, 12, initial_omega=0.0, seed=0)
    maximum = regulate(lambda obs: 1.0, env, 12, initial_omega=0.0, seed=0)
    assert np.array_equal(top.omega, maximum.omega) and np.all(top.proposed == zeta)


def test_the_hindsight_schedule_takes_each_windows_best_by_hand():
    omega = np.array([[0.5, 0.6, 0.7], [0.6, 0.6, 0.9], [0.7, 0.8, 0.9]])  # three scales × three windows
    cuts = np.array([[0, 0, 0], [100, 0, 10], [900, 50, 900]], float)
    scales = (1.0, 1.5, math.inf)
    assert hindsight_schedule(omega, cuts, 1.0, 0.0, scales).tolist() == [math.inf, math.inf, 1.5]  # ties: first
    # a cut priced 1e-3 per sample: window 0 0.5 | 0.5 | -0.2, window 1 0.6 | 0.6 | 0.75, window 2 0.7 | 0.89 | 0.0
    assert hindsight_schedule(omega, cuts, 1.0, 1e-3, scales).tolist() == [1.0, math.inf, 1.5]
    assert hindsight_schedule(omega, cuts, 1.0, 1.0, scales).tolist() == [1.0, 1.0, 1.0]


def test_frontier_rows_are_the_runs_metrics_and_the_table_their_shares(env):
    model = env.config.model
    rows = frontier([model], steps=12, scales=(1.0,))
    assert [r["proposal"] for r in rows] == ["constant ζ", "1 b_k"]
    m = trace_metrics(regulate(lambda obs: 1.0, env, 12, initial_omega=0.0, seed=0), env.window_bounds)
    assert rows[0]["efficiency"] == m.efficiency and rows[0]["cuts"] == m.guard_samples + m.filter_samples
    lines = frontier_table(rows)
    share = rows[1]["cuts"] / rows[0]["cuts"]
    assert lines[2].startswith("| constant ζ |") and f"| {share:.0%} |" in lines[3] and len(lines) == 4
