"""The engagement-regulation MDP (§4.1) as a Gymnasium environment: a thin adapter over the session loop.

One ``step`` is one decision window of the one session core
(:class:`shared_control.TrainingSession`): the action ω̂ ∈ [0, 1] becomes
ω = ζ·ω̂ (Eq. 6), rate-limited, bounded by the safety filter and guard (on by
default), the window's samples are fused and driven through the slave, and the
observation is (Φ_Δ, ω, Δ/ε).  The reward is Eq. (8), r = ω − Δ (Δ in cm as in
the paper), less a penalty on the excess of Δ over ε and a penalty on how much
the safety filter had to change the proposal (:class:`~rl.reward.RewardConfig`).
``info["cost"]`` is the excess Δ − ε (m) when positive, as safe-RL libraries expect.

The environment is three parts and a loop: the settings block the sessions run at
(:class:`~shared_control.settings.Settings`), where each episode's trainee comes from
(:class:`~rl.trainees.TraineeConfig`, drawn by a :mod:`rl.trainees` source) and the reward's settings.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safety import default_layers
from shared_control import ArrayDevice, SessionConfig, TrainingSession, get_scenario
from shared_control.contracts import FEEDBACK_MODES, OBSERVATION_HIGH, OBSERVATIONS
from shared_control.observation import observation_high
from shared_control.session import END_OF_DATA
from shared_control.settings import Settings, embeds_part, embeds_settings

from .reward import RewardConfig
from .trainees import TRAINEE_KINDS, TraineeConfig, TraineeDraw, trainee_source

__all__ = ["EnvConfig", "EngagementEnv", "OBS_HIGH", "THRESHOLDS", "TRAINEE_KINDS", "TraineeConfig", "RewardConfig"]

OBS_HIGH = OBSERVATION_HIGH[2]
"""Upper bound of the Δ/ε observation (larger deviations are clipped)."""
THRESHOLDS = (0.002, 0.0015, 0.005, 0.0033)
"""The paper's RMSE limits ε (m): 0.2, 0.15, 0.5 and 0.33 cm."""

_TRAINEE_NAMES = {"trainee": "kind", "units": "units", "columns": "columns", "holdout": "holdout", "split": "split",
                  "learning_rate": "learning_rate", "initial_skill": "initial_skill",
                  "omega_range": "population.omega_range", "roughness_range": "population.roughness_range",
                  "thresholds": "population.thresholds", "roughness_power": "population.roughness_power",
                  "desired_fraction": "population.desired_fraction",
                  "nonstationary_fraction": "nonstationary_fraction", "nonstationary_kinds": "nonstationary_kinds",
                  "nonstationary_thresholds": "nonstationary_thresholds", "model": "model"}
_REWARD_NAMES = {"violation_penalty": "violation_penalty", "intervention_penalty": "intervention_penalty",
                 "reward_length_unit": "length_unit", "cut_cost": "cut_cost", "swing_cost": "swing_cost",
                 "violation_excess": "violation_excess"}


@embeds_part("reward", _REWARD_NAMES)
@embeds_part("source", _TRAINEE_NAMES)
@embeds_settings("dt", "window", "rate_limit", "continuity", "workspace", "rmse_limit")
@dataclass(frozen=True)
class EnvConfig:
    """Options of :class:`EngagementEnv`: the settings block, the trainee source, the reward, and the episode.

    The names the environment took before it was split into parts stay keywords, applied over their part and
    read back from it: the settings' (``dt``, ``window``, ``rate_limit``, ``continuity``, ``workspace``,
    ``rmse_limit``), the trainee's (``trainee`` for ``source.kind``, ``units``, ``omega_range``, …) and the
    reward's (``violation_penalty``, ``intervention_penalty``, ``reward_length_unit``).
    """

    scenario: str = "I-1"
    """Built-in case providing the task, ε, ζ and the stationary trainee."""
    settings: Settings | None = None
    """The settings the sessions run at (sample period, window, ε, ζ, rate limit, contract, workspace); None: the
    scenario's own (``resolved_settings``).  A drawn trainee (distribution, non-stationary) replaces ε by its own
    draw; a recorded trainee needs its ε given (``rmse_limit``)."""
    source: TraineeConfig = field(default_factory=TraineeConfig)
    """Where each episode's trainee comes from (:mod:`rl.trainees`)."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """The reward's settings, Eq. (8) and its penalties."""
    slave: str = "none"
    """"none" (X_out = X_R), "linear" (the fitted linear slave model) or "pinocchio" (the iiwa)."""
    safety: bool = True
    """Pass ω through the input watchdog, the predictive filter and the budget guard (on, as a session runs;
    ``dualtrain train`` and ``reproduce`` turn it off to train as the paper's Algorithm 1 does)."""
    layers: tuple[str, ...] = ("watchdog", "filter", "guard")
    """With ``safety``: which of the default stack's layers run (the input watchdog, the predictive filter,
    the budget guard); fewer only to measure what each costs or adds."""
    feedback: str = "decision"
    """What the observation's ω and Δ report after a layer cut a decision (``SessionConfig.feedback``):
    "decision" (the decision's own consequences) or "applied" (what the layers applied)."""
    observation: str = "paper"
    """The agent's observation (``SessionConfig.observation``): "paper", the paper's (Φ_Δ, ω, Δ/ε);
    "forecast", those and the last three windows' bounds, the last window's trend and its cut share; "worst",
    those and the session's worst window bound so far; or "worst-age", those and that bound's age and the recent
    windows' worst bound."""
    episode_windows: int = 200
    """Decisions per episode (200 s at the default 1 s window)."""
    random_initial_omega: bool = True
    """Start each episode from a random ω in [0, ζ] (the paper's protocol)."""
    seed: int | None = None
    """Default seed of the environment's random draws."""
    skill_replay: bool = True
    """Compute a replayed trainee's online skill once per recording instead of in every step (same values)."""

    @staticmethod
    def settings_base(arguments: dict) -> Settings:
        """The settings that keywords such as ``dt=`` apply over when none are given: the scenario's."""
        return get_scenario(arguments.get("scenario", "I-1")).settings

    def __post_init__(self) -> None:
        if not isinstance(self.source, TraineeConfig) or not isinstance(self.reward, RewardConfig):
            raise ValueError("EnvConfig.source must be a TraineeConfig and EnvConfig.reward a RewardConfig")
        if self.slave not in ("none", "linear", "pinocchio"):
            raise ValueError(f"slave must be 'none', 'linear' or 'pinocchio', got {self.slave!r}")
        if not (isinstance(self.episode_windows, numbers.Integral) and self.episode_windows >= 1):
            raise ValueError(f"episode_windows must be an integer >= 1, got {self.episode_windows!r}")
        if not set(self.layers) <= {"watchdog", "filter", "guard"}:
            raise ValueError(f"layers must name some of 'watchdog', 'filter', 'guard', got {self.layers!r}")
        if self.feedback not in FEEDBACK_MODES:
            raise ValueError(f"feedback must be one of {', '.join(FEEDBACK_MODES)}, got {self.feedback!r}")
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {', '.join(OBSERVATIONS)}, got {self.observation!r}")
        if self.settings is None and self.source.recorded and Path(self.source.kind).exists():
            raise ValueError("a recorded-session trainee needs rmse_limit (ε in m; --rmse-limit in cm on the "
                             "command line)")


def _observation_space(kind: str) -> spaces.Box:
    """The Box of an observation of ``kind``: each entry in [0, its upper bound]."""
    high = observation_high(kind)
    return spaces.Box(np.zeros_like(high), high, dtype=np.float32)


@lru_cache(maxsize=2)
def _fitted_linear_pole(scenario: str) -> float:
    from shared_control.robot import LinearSlaveModel, SlaveRobot

    tr = get_scenario(scenario).generate()
    X = np.asarray(tr.expert[:3000])
    return LinearSlaveModel.fit(X, SlaveRobot().track_block(X)).pole


class EngagementEnv(gym.Env):
    """Gymnasium environment ``dualtrain/Engagement-v0``.

    Parameters
    ----------
    config : EnvConfig, optional
    **kwargs
        Fields of :class:`EnvConfig`, or the names its parts embed (``EngagementEnv(scenario="II-2",
        safety=False)``, ``EngagementEnv(trainee="distribution", violation_penalty=2.0)``).
    """

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None, **kwargs) -> None:
        super().__init__()
        self.config = cfg = replace(config or EnvConfig(), **kwargs)
        self.scenario = get_scenario(cfg.scenario)
        self.source = trainee_source(cfg.source, cfg.scenario, cfg.resolved_settings, cfg.episode_windows)
        self.observation_space = _observation_space(cfg.observation)
        self.action_space = spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
        self.session: TrainingSession | None = None
        self.omega_star = math.nan
        self._episode, self._t = 0, 0
        self._draw: TraineeDraw | None = None
        self._last_proposed = 0.0
        self._optimum = self._bounds = self._trace = None

    def observe_as(self, observation: str) -> None:
        """Give the policy the observation ``observation`` (one of ``OBSERVATIONS``) from the next
        reset on: what regulating with an agent trained on another one needs (the dynamics do not depend on it).

        The environment keeps it (``regulate`` calls this for its agent, so the baselines run after it see it
        too). The next reset builds the session anew, so a ``same_trainee`` reset draws from its seed again.
        """
        if observation == self.config.observation:
            return
        self.config = replace(self.config, observation=observation)
        self.observation_space = _observation_space(observation)
        self.session = None  # the next reset builds the session with it

    @property
    def recording_files(self) -> list[str]:
        """The recorded trainee's files (a folder's: those of the split drawn from); empty for a built-in one."""
        return list(getattr(self.source, "files", []))

    @property
    def recording_rates_hz(self) -> list[float]:
        """The rate each recording was made at (it runs resampled to the settings' rate, 1/dt)."""
        return list(getattr(self.source, "rates_hz", []))

    @property
    def population(self):
        """The population a distribution trainee is drawn from (a
        :class:`~shared_control.scenarios.TraineePopulation`)."""
        return self.config.source.population

    # -- episode construction ---------------------------------------------------------
    def _slave(self):
        cfg = self.config
        if cfg.slave == "none":
            return None
        from shared_control.robot import LinearSlaveModel, SlaveRobot

        if cfg.slave == "linear":
            return LinearSlaveModel(_fitted_linear_pole(self.scenario.name), cfg.dt)
        return SlaveRobot()

    def _layers(self):
        """The safety stack the environment runs (each layer reads ε, ζ, dt and the window from the session)."""
        cfg = self.config
        if not cfg.safety:
            return []
        on = set(cfg.layers)
        return default_layers(watchdog="watchdog" in on, filter="filter" in on, guard="guard" in on)

    def _build(self, rng: np.random.Generator) -> TrainingSession:
        """An episode's session: its starting ω (random in [0, ζ] by default), then its trainee, drawn."""
        cfg = self.config
        settings = cfg.resolved_settings
        w0 = float(rng.uniform(0.0, settings.max_authority)) if cfg.random_initial_omega else 0.0
        d = self.source.draw(rng)
        conf = SessionConfig(settings=replace(settings, rmse_limit=d.rmse_limit), reference=d.reference,
                             initial_omega=w0, feedback=cfg.feedback, observation=cfg.observation)
        if d.trainee is None:  # its samples depend on the authority: no clairvoyant bound, no ω*
            self._draw = self._bounds = None
            self._optimum = math.nan
        elif not d.same_consoles(self._draw):  # a new trainee (the stationary one: computed once)
            self._draw, self._bounds = d, None
            self._optimum = _optimum_from_logs(d.expert, d.trainee, d.desired, d.rmse_limit, conf.max_authority,
                                               conf.window_samples, cfg.reward.length_unit)
        self.omega_star = self._optimum
        dt = conf.dt
        trainee = d.device if d.trainee is None else ArrayDevice(d.trainee, dt)
        return TrainingSession(conf, ArrayDevice(d.expert, dt), trainee,
                               desired=None if d.desired is None else ArrayDevice(d.desired, dt),
                               safety=self._layers(), slave=self._slave(), record=False)

    @property
    def trainee_draw(self) -> TraineeDraw | None:
        """The current trainee's consoles and ε (:class:`~rl.trainees.TraineeDraw`), or None before the first
        reset and for a trainee whose samples depend on the authority (the learning trainee)."""
        return self._draw

    @property
    def window_bounds(self) -> np.ndarray | None:
        """The clairvoyant bound b_k of each window of the current trainee (``safety.engagement``), or None
        for a trainee whose samples depend on the authority (the learning trainee)."""
        if self._draw is None:
            return None
        if self._bounds is None:
            from safety.engagement import window_bounds

            d = self._draw
            zeta = self.config.resolved_settings.max_authority
            self._bounds = window_bounds(d.expert, d.trainee, d.desired, d.rmse_limit, zeta,
                                         self.config.resolved_settings.window_samples)
        return self._bounds

    @property
    def windows_done(self) -> int:
        """Decisions taken since the episode's reset."""
        return self._t

    # -- gymnasium API ------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode.

        Options: ``initial_omega`` (the starting authority; random in [0, ζ] by
        default) and ``same_trainee`` (True: replay the previous episode's
        trainee, threshold and recordings from the start instead of drawing or
        building them again; what evaluating a policy from several starts on
        one drawn trainee needs).
        """
        if seed is None and self._episode == 0 and self.config.seed is not None:
            seed = self.config.seed
        super().reset(seed=seed)
        self._episode += 1
        if not (options and options.get("same_trainee") and self.session is not None):
            self.session = self._build(self.np_random)
            self._replay_skill(self.session)
        if options and "initial_omega" in options:
            self.session.reset(initial_omega=float(options["initial_omega"]))
        else:
            self.session.reset()
        self._t = 0
        self._last_proposed = self.session.authority.omega  # the first window's swing is from the start's ω
        return self._obs(), {"omega_star": self.omega_star, "rmse_limit": self.session.config.rmse_limit}

    def _replay_skill(self, s: TrainingSession) -> None:
        """Give the session the skill trace of its replayed consoles (computed once per recording).

        The online skill depends on the consoles alone, not on ω, so for
        replayed (non-learning) trainees it is computed once and the session
        skips the two filter passes per window (``TrainingSession.use_skill_trace``).
        """
        d = self._draw
        if d is None or not self.config.skill_replay:
            return
        if self._trace is None or self._trace[0] is not d.trainee or self._trace[1] is not d.expert:
            if not (np.isfinite(d.expert).all() and np.isfinite(d.trainee).all()):
                return
            self._trace = (d.trainee, d.expert, s.skill.trace(d.expert, d.trainee, s.config.window_samples))
        s.use_skill_trace(self._trace[2])

    def _obs(self) -> np.ndarray:
        return self.session.observation().astype(np.float32)  # clipped to the observation space

    def step(self, action):
        if self.session is None:
            raise RuntimeError("call reset() before step()")
        a = float(np.asarray(action, dtype=float).reshape(-1)[0])
        a = min(max(a, 0.0), 1.0) if math.isfinite(a) else 0.0
        res = self.session.run_window(action=a)
        self._t += 1
        ended = self.session.stop_reason == END_OF_DATA  # the recording ran out: a time limit, not a terminal state
        if res is None:
            return self._obs(), 0.0, not ended, ended, {"cost": 0.0, "stopped": True,
                                                        "stop_reason": self.session.stop_reason}
        eps = self.session.config.rmse_limit
        cut_share = res.cut_samples / max(res.samples, 1)  # each cut sample once (guard and filter may overlap)
        reward = self.config.reward.reward(res.omega_mean, res.delta, eps, res.proposed, res.omega_target,
                                           cut_share, res.proposed - self._last_proposed, self.omega_star)
        self._last_proposed = res.proposed
        info = {
            "cost": res.cost, "deviation": res.delta, "deviation_over_limit": res.delta / eps,
            "proposed": res.proposed, "applied": res.omega_mean, "omega_target": res.omega_target,
            "skill": res.skill, "intervened": res.intervened, "fallback": res.fallback,
            "violation": res.violation, "guard_samples": res.guard_samples, "omega_star": self.omega_star,
            "filter_samples": res.filter_samples, "omega_variation": res.omega_variation,
            "partial": res.partial, "stop_reason": self.session.stop_reason, "cut_share": cut_share,
            "samples": res.samples,
        }
        terminated = bool(res.stopped) and not ended  # a safety stop (an unusable expert sample) ends the MDP
        truncated = (self._t >= self.config.episode_windows or ended) and not terminated
        return self._obs(), float(reward), terminated, truncated, info


def _optimum_from_logs(expert, trainee, desired, eps, zeta, M, unit) -> float:
    from .optimum import optimal_constant_authority

    return optimal_constant_authority(np.asarray(expert), np.asarray(trainee),
                                      None if desired is None else np.asarray(desired), eps, zeta, M, unit).omega

