"""rl.trainees: each source draws what its kind says, the same seed draws the same trainee, and the env's flat
names reach the parts they now live in."""

from dataclasses import replace

import numpy as np
import pytest

from rl.env import EngagementEnv, EnvConfig
from rl.trainees import (
    PopulationTrainees,
    RecordedTrainees,
    ScenarioTrainee,
    TraineeConfig,
    trainee_source,
)
from shared_control import get_scenario
from shared_control.operators import LearningModel


def test_the_scenario_trainee_is_the_cases_own_consoles_every_episode_and_the_learner_a_fresh_device():
    sc = get_scenario("III-1")
    src = ScenarioTrainee(sc, sc.settings)
    a, b = src.draw(np.random.default_rng(0)), src.draw(np.random.default_rng(1))
    tr = sc.generate()
    assert a.trainee is tr.trainee and b.trainee is tr.trainee and a.expert is tr.expert  # the same arrays
    assert a.reference == "desired" and a.rmse_limit == sc.rmse_limit and a.device is None
    learner = ScenarioTrainee(sc, sc.settings, LearningModel(0.01, 0.5))
    one, two = learner.draw(np.random.default_rng(0)), learner.draw(np.random.default_rng(0))
    assert one.trainee is None and one.device is not None and one.device is not two.device
    t, x = one.device.read(1000)  # at σ = σ_0 the learner is the calibrated trainee, sample for sample
    assert np.allclose(x, tr.trainee[:1000], rtol=0, atol=1e-12)


def test_a_population_draw_is_its_seeds_and_its_epsilon_one_of_the_kinds_thresholds():
    s = get_scenario("I-1").settings
    cfg = TraineeConfig(kind="distribution")
    src = PopulationTrainees(cfg, s, episode_windows=10)
    a, b, c = (src.draw(np.random.default_rng(k)) for k in (3, 3, 4))
    assert np.array_equal(a.trainee, b.trainee) and a.rmse_limit == b.rmse_limit  # the same seed, the same trainee
    assert not np.array_equal(a.trainee, c.trainee)
    eps = {src.draw(np.random.default_rng(k)).rmse_limit for k in range(12)}
    assert eps <= set(cfg.population.thresholds) and len(eps) > 1
    ns = PopulationTrainees(replace(cfg, kind="nonstationary"), s, 10, only_nonstationary=True)
    eps_ns = {ns.draw(np.random.default_rng(k)).rmse_limit for k in range(6)}
    assert eps_ns <= set(cfg.nonstationary_thresholds)
    assert all(src.draw(np.random.default_rng(k)).expert.shape == (10_000, 3) for k in range(2))  # 10 windows of 1 s


def test_recorded_trainees_draw_from_the_split_and_name_a_missing_file(tmp_path):
    from shared_control import build_session

    for k in range(4):
        s = build_session(get_scenario("I-1"), policy=lambda o: 0.5)
        s.run(windows=2 + k)
        s.save(tmp_path / f"rec{k}.npz")
    settings = replace(get_scenario("I-1").settings, rmse_limit=0.002)
    train = RecordedTrainees(TraineeConfig(kind=str(tmp_path), holdout=0.25), settings)
    held = RecordedTrainees(TraineeConfig(kind=str(tmp_path), holdout=0.25, split="holdout"), settings)
    assert [p.rsplit("/", 1)[-1] for p in train.files] == ["rec0.npz", "rec1.npz", "rec2.npz"]
    assert [p.rsplit("/", 1)[-1] for p in held.files] == ["rec3.npz"]
    lengths = {train.draw(np.random.default_rng(k)).expert.shape[0] for k in range(20)}
    assert lengths == {2000, 3000, 4000} and held.draw(np.random.default_rng(0)).expert.shape[0] == 5000
    assert train.rates_hz == [pytest.approx(1000.0)] * 3
    with pytest.raises(ValueError, match="no recorded session file"):
        RecordedTrainees(TraineeConfig(kind=str(tmp_path / "nothere.csv")), settings)
    with pytest.raises(ValueError, match="did you mean 'stationary'"):
        trainee_source(TraineeConfig(kind="stationery"), "I-1", settings, 10)


def test_one_kind_of_nonstationary_trainee_is_named_in_the_kind_and_refused_when_unknown():
    cfg = TraineeConfig(kind="nonstationary:fatigue")
    assert (cfg.kind, cfg.nonstationary_kinds) == ("nonstationary", ("fatigue",))
    with pytest.raises(ValueError, match="unknown non-stationary trainee 'sleepy'"):
        TraineeConfig(kind="nonstationary:sleepy")
    with pytest.raises(ValueError, match="nonstationary_fraction"):
        TraineeConfig(nonstationary_fraction=1.5)


def test_the_envs_flat_names_set_and_read_their_parts():
    cfg = EnvConfig(trainee="distribution", omega_range=(0.4, 0.9), violation_penalty=2.0, reward_length_unit=0.1,
                    dt=2e-3)
    assert cfg.source.kind == "distribution" and cfg.source.population.omega_range == (0.4, 0.9)
    assert (cfg.reward.violation_penalty, cfg.reward.length_unit) == (2.0, 0.1) and cfg.settings.dt == 2e-3
    assert (cfg.trainee, cfg.omega_range, cfg.violation_penalty, cfg.reward_length_unit, cfg.dt) == (
        "distribution", (0.4, 0.9), 2.0, 0.1, 2e-3)
    again = replace(cfg, roughness_power=2.0, intervention_penalty=0.5)  # replace keeps what it does not name
    assert again.source.population.omega_range == (0.4, 0.9) and again.source.population.roughness_power == 2.0
    assert (again.reward.violation_penalty, again.reward.intervention_penalty) == (2.0, 0.5)
    assert again.source.population.thresholds == cfg.source.population.thresholds
    env = EngagementEnv(cfg, episode_windows=3)
    assert env.population is env.config.source.population and env.config.episode_windows == 3
    with pytest.raises(ValueError, match="violation_penalty"):
        EnvConfig(violation_penalty=-1.0)
    with pytest.raises(ValueError, match="reward_length_unit"):
        EnvConfig(reward_length_unit=0.0)
    for part in (EnvConfig().source, EnvConfig().reward, EnvConfig()):  # the parts stay small (the env's 13th:
        assert len(part.__dataclass_fields__) <= 13                      # the observation, a session setting)
