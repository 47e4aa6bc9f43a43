import numpy as np
import pytest

from shared_control import assess_skill
from shared_control.scenarios import SCENARIOS, _omega_check, get_scenario, window_rmse


def test_the_seven_cases_as_in_the_paper():
    assert list(SCENARIOS) == ["I-1", "I-2", "II-1", "II-2", "II-3", "III-1", "III-2"]
    table = {k: (s.reference, s.rmse_limit, s.target_skill, s.paper_omega) for k, s in SCENARIOS.items()}
    assert table["I-1"] == ("expert", 0.002, 0.92, 0.81)
    assert table["II-2"] == ("recorded", 0.0015, 0.40, 0.55)
    assert table["III-2"] == ("desired", 0.0033, 0.55, 0.55)
    sc = get_scenario("ii-2")
    assert sc.duration == 200.0 and sc.dt == 1e-3 and sc.units == "m"
    assert sc.target_deviation == pytest.approx(0.0015 / 0.55)
    with pytest.raises(ValueError, match="unknown scenario"):
        get_scenario("IV-1")


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_each_trainee_measures_its_target_and_implies_the_paper_omega(name):
    sc = get_scenario(name)
    tr = sc.generate()
    assert tr.t.shape == (200_000,) and tr.expert.shape == tr.trainee.shape == (200_000, 3)
    assert (tr.desired is not None) == (sc.reference == "desired")
    phi = assess_skill(tr.expert, tr.trainee, sc.dt).phi  # through the estimation pipeline
    assert abs(phi - sc.target_skill) <= 0.01
    assert _omega_check(sc, tr) == pytest.approx(sc.paper_omega, abs=0.005)
    if sc.reference == "desired":  # the expert alone stays within ε in every window
        assert window_rmse(tr.expert - tr.desired, sc.window_samples).max() <= sc.rmse_limit


def test_generation_is_deterministic_and_read_only():
    sc = get_scenario("I-2")
    a, b = sc.generate(), sc.generate()
    assert a is b  # cached
    with pytest.raises(ValueError):
        a.trainee[0, 0] = 1.0
    c = sc.generate(seed=99)
    assert not np.array_equal(a.trainee, c.trainee)


def test_every_sample_of_the_seven_trainees_passes_the_default_continuity_screen():
    # a screened sample is bridged and, after a few, decays the authority: the paper's own trainees must
    # never be mistaken for a fault (III-1's deviation grows at up to 8.8 cm/s over 10 ms)
    from reference_core import screen_clean as reference_screen_clean

    from shared_control.continuity import ContinuityConfig, screen_clean

    cfg = ContinuityConfig()
    for sc in SCENARIOS.values():
        tr = sc.generate()
        D = np.asarray(tr.trainee) - np.asarray(tr.expert)
        assert D.shape == (200_000, 3)
        assert screen_clean(D, sc.dt, cfg), sc.name  # the core's screen (C)
        assert reference_screen_clean(D, sc.dt, cfg), sc.name  # and its numpy reference
        # the same trainee with one glitch planted (a step of 1.5 step_max·dt at a tenth of the session): both
        # screens catch it, so a pass above says the trainee is clean, not that the screen sees nothing
        glitch = D.copy()
        glitch[20_000:] += np.array([1.5 * cfg.step_max * sc.dt, 0.0, 0.0])
        assert not screen_clean(glitch, sc.dt, cfg) and not reference_screen_clean(glitch, sc.dt, cfg), sc.name


def test_a_population_draw_is_seeded_and_sized_so_its_omega_target_is_the_optimum():
    from shared_control.scenarios import TraineePopulation, draw_from_population

    pop = TraineePopulation(desired_fraction=0.0)
    draws = [draw_from_population(pop, np.random.default_rng(s), 20.0, 1e-3, 1.0) for s in (3, 3, 4)]
    assert np.array_equal(draws[0].trainee, draws[1].trainee) and not np.array_equal(draws[0].trainee,
                                                                                    draws[2].trainee)
    targets = []
    for s in range(6):
        d = draw_from_population(pop, np.random.default_rng(s), 20.0, 1e-3, 1.0)
        assert d.rmse_limit in pop.thresholds and pop.omega_range[0] <= d.omega_target <= pop.omega_range[1]
        worst = window_rmse(d.trainee - d.expert, 1000).max()  # ω* = ε / worst window (expert reference)
        assert d.rmse_limit / worst == pytest.approx(d.omega_target, rel=0.02)
        targets.append(d.omega_target)
    assert np.ptp(targets) > 0.1  # six different trainees, each sized to its own target
    seen = []
    draw_from_population(pop, np.random.default_rng(0), 20.0, 1e-3, 1.0,
                         accept=lambda e, t: seen.append(1) or len(seen) == 3)
    assert len(seen) == 3  # drawn again until accepted
