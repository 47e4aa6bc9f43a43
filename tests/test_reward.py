"""rl.reward: Eq. (8) and its penalties, by hand."""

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
                                          ("length_unit", 0.0), ("length_unit", True)])
def test_a_bad_setting_is_refused_naming_it(field, value):
    with pytest.raises(ValueError, match=field.replace("length_unit", "reward_length_unit")):
        RewardConfig(**{field: value})
