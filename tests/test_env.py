import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rl import EngagementEnv
from rl.env import EnvConfig


def test_passes_gymnasium_env_checker():
    check_env(EngagementEnv(scenario="I-1", seed=0), skip_render_check=True)
    check_env(EngagementEnv(trainee="distribution", seed=1, episode_windows=20), skip_render_check=True)


def test_registered_and_makeable():
    import gymnasium as gym

    env = gym.make("dualtrain/Engagement-v0", scenario="II-1", episode_windows=5)
    obs, info = env.reset(seed=0)
    assert obs.shape == (3,) and "omega_star" in info
    env.close()


def test_step_reward_info_and_eq6():
    env = EngagementEnv(scenario="I-1", safety=False, rate_limit=100.0)
    obs, info = env.reset(seed=0, options={"initial_omega": 0.5})
    assert obs[1] == pytest.approx(0.5)
    obs, r, term, trunc, info = env.step(np.array([0.6], np.float32))
    assert info["proposed"] == pytest.approx(0.6)  # ζ = 1: ω = ζ ω̂ (Eq. 6)
    for key in ("cost", "deviation", "proposed", "applied", "skill", "intervened", "fallback"):
        assert key in info
    assert obs[2] == pytest.approx(info["deviation_over_limit"], rel=1e-5)


def test_the_reward_is_eq8_by_hand_on_the_cases_own_consoles():
    """ω held from the start (no ramp), no layers, no slave: the window's RMSE is that of ω (X_T − X_E)
    over the case's first 1 000 generated samples, and r = ω − Δ/1 cm − 20 min(max(0, Δ/ε − 1), 1), computed
    here from the scenario's trajectories, not read from the env."""
    from shared_control import get_scenario

    sc = get_scenario("I-1")
    tr = sc.generate()
    M = int(round(sc.window / sc.dt))
    D = np.asarray(tr.trainee[:M]) - np.asarray(tr.expert[:M])
    for w, penalty in ((0.625, 20.0), (1.0, 20.0), (1.0, 3.0)):  # ω exact in float32, the action's type
        env = EngagementEnv(scenario="I-1", safety=False, violation_penalty=penalty)
        env.reset(seed=0, options={"initial_omega": w})
        _, r, *_, info = env.step(np.array([w], np.float32))
        delta = float(np.sqrt(np.mean(np.sum((w * D) ** 2, axis=1))))  # Δ = RMSE(X_R − X_E), X_R − X_E = ω D
        excess = min(max(0.0, delta / sc.rmse_limit - 1.0), 1.0)
        assert info["deviation"] == pytest.approx(delta, rel=1e-9)
        assert r == pytest.approx(w - delta / 0.01 - penalty * excess, rel=1e-9, abs=1e-12)  # Eq. (8) + penalty
        assert info["cost"] == pytest.approx(max(0.0, delta - sc.rmse_limit), abs=1e-15)


def test_episode_length_and_truncation():
    env = EngagementEnv(scenario="I-2", episode_windows=7)
    env.reset(seed=0)
    for _ in range(7):
        _, _, term, trunc, _ = env.step(np.array([0.5], np.float32))
    assert trunc and not term


def test_safety_on_by_default_keeps_the_limit():
    env = EngagementEnv(scenario="II-2", episode_windows=60)
    env.reset(seed=0)
    infos = [env.step(np.array([1.0], np.float32))[4] for _ in range(60)]
    assert not any(i["violation"] for i in infos) and any(i["intervened"] for i in infos)
    assert all(i["cost"] == 0.0 for i in infos)


def test_trainee_options_and_slaves(tmp_path):
    from shared_control import build_session, get_scenario

    dev = {}
    for kw in ({}, {"trainee": "learning"}, {"slave": "linear"}, {"slave": "pinocchio", "episode_windows": 2}):
        env = EngagementEnv(scenario="I-1", safety=False, **kw)
        env.reset(seed=0, options={"initial_omega": 0.5})
        devs = []
        for _ in range(2):
            obs, r, *_, info = env.step(np.array([0.5], np.float32))
            assert env.observation_space.contains(obs) and np.isfinite(r)
            devs.append(info["deviation"])
        dev[tuple(kw.items())] = devs
    plain = dev[()]
    assert dev[(("slave", "linear"),)][0] != plain[0]
    assert dev[(("slave", "pinocchio"), ("episode_windows", 2))][0] != plain[0]
    # a learning trainee starts as the calibrated stationary one (σ = σ_0) and improves with practice: the same
    # first window, a different second one
    learning = dev[(("trainee", "learning"),)]
    assert learning[0] == pytest.approx(plain[0], rel=1e-12) and abs(learning[1] - plain[1]) > 1e-3 * plain[1]
    s = build_session(get_scenario("I-1"), policy=lambda o: 0.5)
    s.run(windows=5)
    rec = s.save(tmp_path / "rec.npz")
    env = EngagementEnv(trainee=str(rec), rmse_limit=0.002, episode_windows=5)
    env.reset(seed=0)
    obs, *_ = env.step(np.array([0.5], np.float32))
    assert env.observation_space.contains(obs) and 0.0 <= env.omega_star <= 1.0
    with pytest.raises(ValueError, match="rmse_limit"):
        EngagementEnv(trainee=str(rec))
    with pytest.raises(ValueError, match="slave"):
        EngagementEnv(slave="magic")

def test_seeded_resets_repeat():
    a = EngagementEnv(trainee="distribution")
    b = EngagementEnv(trainee="distribution")
    oa, ia = a.reset(seed=5)
    ob, ib = b.reset(seed=5)
    assert np.array_equal(oa, ob) and ia == ib


def test_stable_baselines3_ddpg_trains_on_it_unchanged():
    """SB3's DDPG learns on the env as it is, and what it stored is what the env gives: its replay buffer's first
    episode, replayed action by action in a fresh env from the same seed, yields the same rewards and
    observations (another library's loop against ours)."""
    from stable_baselines3 import DDPG as SB3DDPG

    env = EngagementEnv(scenario="I-1", episode_windows=20, safety=False)
    model = SB3DDPG("MlpPolicy", env, learning_starts=20, batch_size=32, seed=0, verbose=0,
                    policy_kwargs={"net_arch": [32]})
    model.learn(total_timesteps=60)
    buf = model.replay_buffer
    assert buf.size() == 60
    obs0, acts = buf.observations[:20, 0], buf.actions[:20, 0]
    replay = EngagementEnv(scenario="I-1", episode_windows=20, safety=False)
    obs, _ = replay.reset(seed=0)
    assert np.allclose(obs, obs0[0], atol=1e-6)
    rewards = []
    for k in range(20):
        assert np.allclose(obs, obs0[k], atol=1e-6)
        obs, r, *_ = replay.step(0.5 * (acts[k] + 1.0))  # SB3 stores actions scaled to [-1, 1]
        rewards.append(r)
    assert np.allclose(rewards, buf.rewards[:20, 0], rtol=1e-5, atol=1e-6)
    a, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(a)



@pytest.mark.parametrize("trainee,scenario,safety", [("stationary", "II-2", False), ("stationary", "III-2", True),
                                                     ("distribution", "I-1", False)])
def test_replaying_the_skill_trace_changes_nothing(trainee, scenario, safety):
    runs = []
    for replay in (True, False):
        env = EngagementEnv(scenario=scenario, trainee=trainee, safety=safety, skill_replay=replay,
                            episode_windows=12, seed=3)
        out = []
        for _ep in range(2):
            obs, _ = env.reset()
            for k in range(12):
                obs, r, term, trunc, info = env.step(np.array([0.3 + 0.05 * k], np.float32))
                out.append(np.r_[obs, r, info["deviation"], info["skill"]])
        runs.append(np.array(out))
        if replay and trainee == "stationary":
            assert env.session._trace is not None  # the replay stayed on the whole episode
    assert np.allclose(runs[0], runs[1], rtol=1e-9, atol=1e-12)


def test_the_envs_window_and_sample_period_reach_the_session_the_filter_and_the_watchdog():
    from safety import InputWatchdog, SafetyFilter

    env = EngagementEnv(EnvConfig(scenario="I-1", window=0.5, dt=2e-3, episode_windows=3))
    env.reset(seed=0)
    s = env.session
    assert s.config.window == 0.5 and s.config.dt == 2e-3 and s.config.window_samples == 250
    filt = next(layer for layer in s.safety if isinstance(layer, SafetyFilter))
    dog = next(layer for layer in s.safety if isinstance(layer, InputWatchdog))
    assert dog.config.dt == 2e-3
    env.step(np.array([0.5], np.float32))
    assert s.windows[-1].samples == 250  # one step is one window of the env's length
    assert filt.config_for(s.decisions.last_context).window == 0.5  # the filter decided at the session's window


def test_a_recording_shorter_than_the_run_ends_it_truncated_and_regulate_reports_the_windows_it_had(tmp_path):
    from rl.training import regulate
    from shared_control import build_session, get_scenario

    s = build_session(get_scenario("I-1"), policy=lambda o: 0.5)
    s.run(windows=3)
    rec = s.save(tmp_path / "short.npz")  # 3 windows of data
    env = EngagementEnv(trainee=str(rec), rmse_limit=0.002, episode_windows=10)
    env.reset(seed=0, options={"initial_omega": 0.3})
    flags = []
    for _ in range(5):
        _, _, terminated, truncated, info = env.step(np.array([0.5], np.float32))
        flags.append((terminated, truncated))
        if terminated or truncated:
            break
    assert flags[-1] == (False, True) and info["stop_reason"] == "a console has no more samples"
    trace = regulate(lambda obs: 0.5, env, steps=10, initial_omega=0.3)  # once a KeyError: 'applied'
    assert 3 <= len(trace.omega) <= 4 and np.isfinite(trace.omega).all() and trace.violations == 0


def test_the_env_passes_its_feedback_to_every_kind_of_session_and_refuses_an_unknown_one():
    for feedback, kwargs in (("applied", {"scenario": "II-1", "skill_replay": False}),
                             ("decision", {"trainee": "distribution", "seed": 3}),
                             ("applied", {"trainee": "distribution", "seed": 3})):
        env = EngagementEnv(feedback=feedback, episode_windows=2, **kwargs)
        env.reset(seed=0)
        assert env.session.config.feedback == feedback
    with pytest.raises(ValueError, match="feedback"):
        EngagementEnv(feedback="filtered")
