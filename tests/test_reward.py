"""rl.reward: Eq. (8) and its penalties, by hand."""

import numpy as np
import pytest

from rl.reward import RewardConfig


def test_the_reward_by_hand_below_at_and_beyond_the_limit():
    r = RewardConfig()  # the paper's cm, 20 per unit of relative excess (capped at one ε), 1 per unit of cut
    eps = 0.002
    assert r.reward(0.8, 0.001, eps, 0.8, 0.8) == pytest.approx(0.8 - 0.1)  # Δ = 0.1 cm, within ε: no penalty
    assert r.reward(0.8, 0.003, eps, 0.9, 0.8) == pytest.approx(0.8 - 0.3 - 20 * 0.5 - 0.1)  # Δ = 1.5 ε, cut 0.1
    assert r.reward(0.8, 0.010, eps, 0.8, 0.8) == pytest.approx(0.8 - 1.0 - 20 * 1.0)  # the excess capped at one ε
    dm = RewardConfig(violation_penalty=2.0, intervention_penalty=0.0, length_unit=0.1)
    assert dm.reward(0.5, 0.003, eps, 1.0, 0.5) == pytest.approx(0.5 - 0.03 - 2 * 0.5)


@pytest.mark.parametrize("field, value", [("violation_penalty", -1.0), ("intervention_penalty", float("nan")),
                                          ("cut_cost", -0.1), ("swing_cost", float("inf")),
                                          ("length_unit", 0.0), ("length_unit", True)])
def test_a_bad_setting_is_refused_naming_it(field, value):
    with pytest.raises(ValueError, match=field.replace("length_unit", "reward_length_unit")):
        RewardConfig(**{field: value})


def test_the_cut_and_swing_costs_by_hand_and_off_by_default():
    eps = 0.002
    paper = RewardConfig()
    assert paper.reward(0.8, 0.001, eps, 0.9, 0.8, cut_share=0.5, swing=-0.3) == paper.reward(0.8, 0.001, eps, 0.9,
                                                                                                0.8)
    even = RewardConfig(cut_cost=0.4, swing_cost=2.0)
    want = 0.8 - 0.1 - 0.1 - 0.4 * 0.25 - 2.0 * 0.3  # Eq. (8), the filter's cut, a quarter cut, a swing of 0.3 down
    assert even.reward(0.8, 0.001, eps, 0.9, 0.8, cut_share=0.25, swing=-0.3) == pytest.approx(want)


def test_the_env_charges_the_layers_cuts_and_the_proposals_swings():
    """Behind the default layers on case I-1 with both costs: each window's reward is Eq. (8)'s (the same run
    without the costs) less the costs of the cut share and the proposal's change, worked from the step's info."""
    import numpy as np

    from rl.env import EngagementEnv

    costs = EngagementEnv(scenario="I-1", cut_cost=0.5, swing_cost=0.7)
    plain = EngagementEnv(scenario="I-1")
    costs.reset(seed=1, options={"initial_omega": 0.2})
    plain.reset(seed=1, options={"initial_omega": 0.2})
    last, cut_windows = 0.2, 0
    for a in (1.0, 1.0, 0.3, 0.9, 1.0, 0.1):
        _, r, _, _, info = costs.step(np.array([a], np.float32))
        _, r0, _, _, info0 = plain.step(np.array([a], np.float32))
        assert info0["proposed"] == info["proposed"]
        share = info["cut_share"]  # each cut sample once: guard and filter may both mark one
        assert 0.0 <= share <= 1.0 and share * info["samples"] <= info["guard_samples"] + info["filter_samples"]
        assert share * info["samples"] >= max(info["guard_samples"], info["filter_samples"])
        assert r == pytest.approx(r0 - 0.5 * share - 0.7 * abs(info["proposed"] - last), abs=1e-12)
        last = info["proposed"]
        cut_windows += share > 0
    assert cut_windows >= 2  # the cut cost was charged


def test_the_excess_in_authority_is_the_authority_above_the_windows_bound():
    """Against the expert Δ = ω̄ d, so the bound is b = ε/d and ω̄(1 − ε/Δ) = ω̄ − b; capped at Δ = 2ε (ω̄/2),
    0 within ε; the relative excess of the same window is (ω̄ − b)/b."""
    eps, d = 0.002, 0.004  # b = 0.5
    auth = RewardConfig(violation_penalty=4.0, intervention_penalty=0.0, length_unit=0.1, violation_excess="authority")
    rel = RewardConfig(violation_penalty=4.0, intervention_penalty=0.0, length_unit=0.1)
    compared = 0
    for w in (0.3, 0.5, 0.6, 0.8, 0.95, 1.0):
        delta = w * d
        want = 0.0 if w <= 0.5 else min(w - 0.5, w / 2)  # the excess reaches 2ε at ω = 1
        assert auth.excess(w, delta, eps) == pytest.approx(want, abs=1e-15)
        assert rel.excess(w, delta, eps) == pytest.approx(min(max(w / 0.5 - 1, 0), 1), abs=1e-15)
        assert auth.reward(w, delta, eps, w, w) == pytest.approx(w - delta / 0.1 - 4.0 * want, abs=1e-15)
        compared += 1
    assert compared == 6
    assert auth.excess(0.8, 0.010, eps) == pytest.approx(0.4)  # past 2ε: ω̄/2
    assert auth.excess(0.0, 0.0, eps) == 0.0
    with pytest.raises(ValueError, match="violation_excess must be one of relative, authority, session"):
        RewardConfig(violation_excess="absolute")


def test_the_excess_against_the_session_is_the_authority_above_omega_star_whatever_the_window():
    """ω̄ − ω* for every window above ω* (capped at ω̄/2, past 2ω*), 0 at or below it, whatever the window's
    own Δ; without a known ω* (NaN) the window's own authority excess stands in."""
    eps, star = 0.002, 0.6
    ses = RewardConfig(violation_penalty=4.0, intervention_penalty=0.0, length_unit=0.1, violation_excess="session")
    auth = RewardConfig(violation_penalty=4.0, intervention_penalty=0.0, length_unit=0.1, violation_excess="authority")
    compared = 0
    for w in (0.3, 0.6, 0.65, 0.9, 1.0, 1.3):
        for delta in (0.0005, 0.002, 0.003, 0.006):  # within ε, at it, over it, past 2ε
            want = 0.0 if w <= star else min(w - star, w / 2)
            assert ses.excess(w, delta, eps, star) == pytest.approx(want, abs=1e-15)
            assert ses.reward(w, delta, eps, w, w, optimum=star) == pytest.approx(w - delta / 0.1 - 4.0 * want,
                                                                                 abs=1e-15)
            assert ses.excess(w, delta, eps) == auth.excess(w, delta, eps)  # no ω*: the window's own bound
            compared += 1
    assert compared == 24


def test_the_environment_prices_the_session_excess_against_its_trainees_omega_star():
    from rl import EngagementEnv

    env = EngagementEnv(scenario="II-2", safety=False, violation_excess="session", violation_penalty=4.0,
                        reward_length_unit=0.1)
    env.reset(seed=0, options={"initial_omega": 0.9})
    star = env.omega_star
    assert star == pytest.approx(0.55, abs=1e-3)  # the case's trainee is calibrated to ω* = 0.55 (the paper's)
    cfg, compared = env.config.reward, 0
    for a in (0.9, 0.9, 0.56, 0.3):
        _, r, _, _, info = env.step(np.array([a], np.float32))
        eps = env.session.config.rmse_limit
        want = info["applied"] - info["deviation"] / 0.1 - 4.0 * min(max(0.0, info["applied"] - star),
                                                                    info["applied"] / 2)
        want -= cfg.intervention_penalty * abs(info["proposed"] - info["omega_target"])
        assert r == pytest.approx(want, abs=1e-12)
        assert cfg.excess(info["applied"], info["deviation"], eps, star) > 0 or info["applied"] <= star
        compared += 1
    assert compared == 4
