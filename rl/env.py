"""The engagement-regulation MDP (§4.1) as a Gymnasium environment: a thin adapter over the session loop.

One ``step`` is one decision window of the one session core
(:class:`shared_control.TrainingSession`): the action ω̂ ∈ [0, 1] becomes
ω = ζ·ω̂ (Eq. 6), rate-limited, bounded by the safety filter and guard (on by
default), the window's samples are fused and driven through the slave, and the
observation is (Φ_Δ, ω, Δ/ε).  The reward is Eq. (8), r = ω − Δ (Δ in cm as in
the paper), less a penalty on the excess of Δ over ε and a penalty on how much
the safety filter had to change the proposal.  ``info["cost"]`` is the excess
Δ − ε (m) when positive, as safe-RL libraries expect.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safety import default_layers
from shared_control import (
    ArrayDevice,
    SessionConfig,
    TrainingSession,
    build_session,
    get_scenario,
    load_session,
)
from shared_control.continuity import screen_clean
from shared_control.contracts import FEEDBACK_MODES, OBSERVATION_HIGH
from shared_control.nonstationary import NONSTATIONARY_KINDS, NonStationaryTrainee
from shared_control.operators import TASKS, LearningModel
from shared_control.scenarios import TraineePopulation, draw_from_population
from shared_control.session import END_OF_DATA
from shared_control.settings import Settings, embeds_settings

__all__ = ["EnvConfig", "EngagementEnv", "OBS_HIGH", "THRESHOLDS", "TRAINEE_KINDS"]

TRAINEE_KINDS = ("stationary", "learning", "distribution", "nonstationary")

"""The built-in trainees of :class:`EnvConfig` (else ``trainee`` names a recorded session file)."""

OBS_HIGH = OBSERVATION_HIGH[2]
"""Upper bound of the Δ/ε observation (larger deviations are clipped)."""
THRESHOLDS = (0.002, 0.0015, 0.005, 0.0033)
"""The paper's RMSE limits ε (m): 0.2, 0.15, 0.5 and 0.33 cm."""


@embeds_settings("dt", "window", "rate_limit", "continuity", "workspace", "rmse_limit")
@dataclass(frozen=True)
class EnvConfig:
    """Options of :class:`EngagementEnv`.

    The rig's settings are one :class:`~shared_control.settings.Settings` (``settings``); the names the
    environment took before (``dt``, ``window``, ``rate_limit``, ``continuity``, ``workspace``, ``rmse_limit``)
    are keywords applied over it and read back from it.
    """

    scenario: str = "I-1"
    """Built-in case providing the task, ε, ζ and the stationary trainee."""
    settings: Settings | None = None
    """The settings the sessions run at (sample period, window, ε, ζ, rate limit, contract, workspace); None: the
    scenario's own (``resolved_settings``).  A drawn trainee (distribution, non-stationary) replaces ε by its own
    draw; a recorded trainee needs its ε given (``rmse_limit``)."""
    trainee: str = "stationary"
    """"stationary", "learning", "distribution", "nonstationary" (or "nonstationary:KIND", one kind), a recorded
    session (CSV/NPZ), or a folder of them (one dataset)."""
    units: str | None = None
    """Units of a recorded trainee file that declares none ("m", "cm" or "mm")."""
    columns: str | None = None
    """A recorded trainee file's column map, e.g. ``"t=time,expert_x=ex"`` (CSV only)."""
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
    "decision" (its own consequences) or "applied" (the previous version's observation)."""
    episode_windows: int = 200
    """Decisions per episode (200 s at the default 1 s window)."""
    violation_penalty: float = 20.0
    """Reward penalty per unit of relative excess max(0, Δ/ε − 1), the excess capped at 1 (one ε)."""
    intervention_penalty: float = 1.0
    """Reward penalty per unit of |proposal − filtered ω|."""
    reward_length_unit: float = 0.01
    """Length unit of Δ in the reward, Eq. (8) (m); the paper's cm."""
    random_initial_omega: bool = True
    """Start each episode from a random ω in [0, ζ] (the paper's protocol)."""
    learning_rate: float = 0.01
    """Learning trainee: η, relative skill gain per second at full authority (1/s)."""
    initial_skill: float = 0.5
    """Learning trainee: latent skill σ_0 at the start of an episode."""
    omega_range: tuple[float, float] = (0.3, 1.0)
    """Distribution trainee: range of the optimal authority ω* drawn per episode."""
    roughness_range: tuple[float, float] = (0.0, 0.12)
    """Distribution trainee: range of the mix angle θ (rad) between smooth and rough deviation; sets the skill."""
    thresholds: tuple[float, ...] = THRESHOLDS
    """Distribution trainee: the ε drawn per episode (m)."""
    roughness_power: float = 1.0
    """Distribution trainee: θ = lo + (hi − lo)·u^p (u uniform); p > 1 draws skilled trainees more often."""
    desired_fraction: float = 0.25
    """Distribution trainee: share of episodes against a desired trajectory (scenario III)."""
    seed: int | None = None
    """Default seed of the environment's random draws."""
    skill_replay: bool = True
    """Compute a replayed trainee's online skill once per recording instead of in every step (same values)."""
    holdout: float = 0.0
    """A folder of recordings as the trainee: the share held out of training (the last ones by file name)."""
    split: str = "train"
    """A folder of recordings: "train" draws each episode's recording from those not held out, "holdout" from
    the held-out ones (to regulate or validate on recordings the agent never saw)."""
    nonstationary_fraction: float = 0.0
    """Distribution trainee: share of episodes drawn from the non-stationary models instead (0: the paper's
    stationary population alone)."""
    nonstationary_kinds: tuple[str, ...] = ("jumps", "segments", "bursts", "drift", "fatigue")
    """Non-stationary trainees drawn for training (``shared_control.nonstationary``); learning and lagging
    trainees are left for evaluation."""
    nonstationary_thresholds: tuple[float, ...] = (0.0015, 0.002)
    """Non-stationary trainees: the ε drawn (m); larger ones leave most windows' bound at ζ, because the models'
    deviation is capped where the rig's continuity screen would start bridging it."""
    model: NonStationaryTrainee | None = None
    """A given non-stationary trainee model (``trainee="nonstationary"``): every episode replays it."""

    @staticmethod
    def settings_base(arguments: dict) -> Settings:
        """The settings that keywords such as ``dt=`` apply over when none are given: the scenario's."""
        return get_scenario(arguments.get("scenario", "I-1")).settings

    def __post_init__(self) -> None:
        if self.settings is None and self.trainee not in TRAINEE_KINDS and not self.trainee.startswith(
                "nonstationary:") and Path(self.trainee).exists():
            raise ValueError("a recorded-session trainee needs rmse_limit (ε in m; --rmse-limit in cm on the "
                             "command line)")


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
        Fields of :class:`EnvConfig` (``EngagementEnv(scenario="II-2", safety=False)``).
    """

    metadata = {"render_modes": []}

    def __init__(self, config: EnvConfig | None = None, **kwargs) -> None:
        super().__init__()
        cfg = replace(config or EnvConfig(), **kwargs)
        if cfg.trainee.startswith("nonstationary:"):  # one kind of non-stationary trainee: "nonstationary:jumps"
            kind = cfg.trainee.split(":", 1)[1]
            if kind not in NONSTATIONARY_KINDS:
                raise ValueError(f"unknown non-stationary trainee {kind!r}: choose one of "
                                 f"{', '.join(NONSTATIONARY_KINDS)}")
            cfg = replace(cfg, trainee="nonstationary", nonstationary_kinds=(kind,))
        if cfg.trainee == "nonstationary" and not (cfg.nonstationary_kinds and set(cfg.nonstationary_kinds)
                                                    <= set(NONSTATIONARY_KINDS)):
            raise ValueError(f"nonstationary_kinds must name some of {', '.join(NONSTATIONARY_KINDS)}, got "
                             f"{cfg.nonstationary_kinds!r}")
        self.config = cfg
        self.scenario = get_scenario(cfg.scenario)
        if cfg.slave not in ("none", "linear", "pinocchio"):
            raise ValueError(f"slave must be 'none', 'linear' or 'pinocchio', got {cfg.slave!r}")
        if cfg.episode_windows < 1:
            raise ValueError("episode_windows must be >= 1")
        if not set(cfg.layers) <= {"watchdog", "filter", "guard"}:
            raise ValueError(f"layers must name some of 'watchdog', 'filter', 'guard', got {cfg.layers!r}")
        if cfg.feedback not in FEEDBACK_MODES:
            raise ValueError(f"feedback must be one of {', '.join(FEEDBACK_MODES)}, got {cfg.feedback!r}")
        if not (0.0 <= cfg.nonstationary_fraction <= 1.0):
            raise ValueError(f"nonstationary_fraction must lie in [0, 1], got {cfg.nonstationary_fraction!r}")
        if not (0.0 <= cfg.holdout < 1.0) or cfg.split not in ("train", "holdout"):
            raise ValueError(f"holdout must lie in [0, 1) and split be 'train' or 'holdout', got {cfg.holdout!r}, "
                             f"{cfg.split!r}")
        self.observation_space = spaces.Box(np.zeros(3, np.float32), np.array([1.0, 1.0, OBS_HIGH], np.float32),
                                            dtype=np.float32)
        self.action_space = spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
        self.population = TraineePopulation(cfg.omega_range, cfg.roughness_range, cfg.thresholds, cfg.desired_fraction,
                                            roughness_power=cfg.roughness_power)
        self.session: TrainingSession | None = None
        self.omega_star = math.nan
        self._episode = 0
        self._recorded = None
        self._trace_key = None
        self._optimum = None
        self._recordings: list = []
        self.recording_rates_hz: list[float] = []
        """The rate each recording was made at (it runs resampled to the settings' rate, 1/dt)."""
        self._consoles = None
        self._bounds = None
        self._t = 0
        if cfg.trainee not in TRAINEE_KINDS:
            from shared_control.recording import parse_column_map, recording_files

            where = Path(cfg.trainee)
            if where.is_dir():  # a folder of recordings: one dataset, some held out
                chosen = recording_files(where, cfg.holdout, cfg.split)
                self._recordings = [self._load(p, parse_column_map(cfg.columns)) for p in chosen]
                self.recording_files = [str(p) for p in chosen]
            elif not where.is_file():
                import difflib

                if where.suffix.lower() in (".csv", ".npz") or len(where.parts) > 1:  # meant as a file
                    raise ValueError(f"no recorded session file at {where} (the trainee: {', '.join(TRAINEE_KINDS)}, "
                                     "a recorded session file or a folder of them)")
                near = difflib.get_close_matches(cfg.trainee, TRAINEE_KINDS, n=1)
                hint = f"did you mean {near[0]!r}? " if near else ""
                raise ValueError(f"unknown trainee {cfg.trainee!r}: {hint}choose {', '.join(TRAINEE_KINDS)}, a "
                                 "recorded session file (.csv or .npz) or a folder of them")
            else:
                self._recordings = [self._load(cfg.trainee, parse_column_map(cfg.columns))]
                self.recording_files = [cfg.trainee]
            self._recorded = self._recordings[0]

    def _load(self, path, columns):
        """A recording at the run's rate (resampled when made at another), its own rate noted."""
        from shared_control.recording import resample

        session = load_session(path, default_units=self.config.units, columns=columns)
        self.recording_rates_hz.append(1.0 / session.dt)
        return resample(session, 1.0 / self.config.dt)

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

    def _session(self, eps: float, reference: str, w0: float, expert, trainee, desired) -> TrainingSession:
        """A session on replayed consoles at the environment's settings with the trainee's ε."""
        cfg = self.config
        conf = SessionConfig(settings=replace(cfg.resolved_settings, rmse_limit=eps), reference=reference,
                             initial_omega=w0, feedback=cfg.feedback)
        dt = conf.dt
        self.omega_star = _optimum_from_logs(expert, trainee, desired, eps, conf.max_authority, conf.window_samples,
                                             cfg.reward_length_unit)
        self._set_consoles(expert, trainee, desired, eps, conf.max_authority)
        return TrainingSession(conf, ArrayDevice(expert, dt), ArrayDevice(trainee, dt),
                               desired=None if desired is None else ArrayDevice(desired, dt), safety=self._layers(),
                               slave=self._slave(), record=False)

    def _build(self, rng: np.random.Generator) -> TrainingSession:
        cfg = self.config
        settings = cfg.resolved_settings
        zeta = settings.max_authority
        w0 = float(rng.uniform(0.0, zeta)) if cfg.random_initial_omega else 0.0
        if cfg.trainee in ("stationary", "learning"):
            sc = self.scenario
            eps = settings.rmse_limit
            learning = LearningModel(cfg.learning_rate, cfg.initial_skill) if cfg.trainee == "learning" else None
            if (sc.dt, sc.window) != (settings.dt, settings.window):  # the env's sample period and window
                sc = replace(sc, dt=settings.dt, window=settings.window)
            s = build_session(sc, learning=learning, safety=self._layers(), slave=self._slave(), initial_omega=w0,
                              record=False, settings=settings, feedback=cfg.feedback)
            if cfg.trainee == "stationary":  # the same recordings every episode: computed once
                arrays = (s.expert.x, s.trainee.x, None if s.desired is None else s.desired.x)
                key = tuple(id(a) for a in arrays) + (eps, zeta)
                if self._optimum is None or self._optimum[0] != key:
                    w = _optimum_from_logs(*(None if a is None else np.asarray(a) for a in arrays), eps, zeta,
                                           settings.window_samples, cfg.reward_length_unit)
                    self._optimum = (key, arrays, w)  # the arrays are held, so their ids stay theirs
                self.omega_star = self._optimum[2]
            else:
                self.omega_star = math.nan
            if learning is None:
                self._set_consoles(s.expert.x, s.trainee.x, None if s.desired is None else s.desired.x, eps, zeta)
            else:
                self._consoles = self._bounds = None
            return s
        if self._recordings:  # one recording, or one drawn from the folder's
            rec = self._recordings[int(rng.integers(len(self._recordings)))] if len(self._recordings) > 1 \
                else self._recorded
            ref = "desired" if rec.desired is not None else "expert"
            return self._session(settings.rmse_limit, ref, w0, rec.expert, rec.trainee, rec.desired)
        # a distribution over trainees and thresholds, drawn per episode (shared_control.scenarios)
        screen = settings.continuity  # the session's contract

        def accept(expert, trainee) -> bool:
            # a deviation that steps faster than the rig's step_max or grows faster than d_rate_max would be
            # bridged sample after sample and its authority decayed: the agent would learn from windows its
            # action did not shape, so such a trainee is drawn again
            return screen_clean(trainee - expert, settings.dt, screen)

        if cfg.trainee == "nonstationary" or (cfg.nonstationary_fraction > 0
                                              and rng.random() < cfg.nonstationary_fraction):
            d = self._nonstationary(rng).generate(accept)
        else:
            d = draw_from_population(self.population, rng, cfg.episode_windows * settings.window, settings.dt,
                                     settings.window, accept)
        ref = "desired" if d.desired is not None else "expert"
        return self._session(d.rmse_limit, ref, w0, d.expert, d.trainee, d.desired)

    def _nonstationary(self, rng: np.random.Generator) -> NonStationaryTrainee:
        """The given model, or one drawn for training: kind, task (the paper's five), ε, reference and seed."""
        cfg = self.config
        if cfg.model is not None:
            return replace(cfg.model, dt=cfg.dt, window=cfg.window, duration=cfg.episode_windows * cfg.window)
        kind = cfg.nonstationary_kinds[int(rng.integers(len(cfg.nonstationary_kinds)))]
        task = TASKS[int(rng.integers(len(TASKS)))]
        eps = float(cfg.nonstationary_thresholds[int(rng.integers(len(cfg.nonstationary_thresholds)))])
        ref = "desired" if rng.random() < cfg.desired_fraction else "expert"
        return NonStationaryTrainee(kind=kind, task=task, rmse_limit=eps, reference=ref, dt=cfg.dt, window=cfg.window,
                                    duration=cfg.episode_windows * cfg.window, seed=int(rng.integers(20_000)),
                                    pooled=True)  # a training draw: the pooled material

    def _set_consoles(self, expert, trainee, desired, eps: float, zeta: float) -> None:
        if self._consoles is None or self._consoles[1] is not trainee:
            self._consoles = (expert, trainee, desired, eps, zeta)
            self._bounds = None

    @property
    def window_bounds(self) -> np.ndarray | None:
        """The clairvoyant bound b_k of each window of the current trainee (``safety.engagement``), or None
        for a trainee whose samples depend on the authority (the learning trainee)."""
        if self._consoles is None:
            return None
        if self._bounds is None:
            from safety.engagement import window_bounds

            XE, XT, XD, eps, zeta = self._consoles
            self._bounds = window_bounds(XE, XT, XD, eps, zeta, self.config.resolved_settings.window_samples)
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
        obs = self._obs()
        return obs, {"omega_star": self.omega_star, "rmse_limit": self.session.config.rmse_limit}

    def _replay_skill(self, s: TrainingSession) -> None:
        """Give the session the skill trace of its replayed consoles (computed once per recording).

        The online skill depends on the consoles alone, not on ω, so for
        replayed (non-learning) trainees it is computed once and the session
        skips the two filter passes per window (``TrainingSession.use_skill_trace``).
        """
        XE, XT = getattr(s.expert, "x", None), getattr(s.trainee, "x", None)
        if XE is None or XT is None or hasattr(s.trainee, "observe") or not self.config.skill_replay:
            return
        key = (id(XE), id(XT))
        if self._trace_key is None or self._trace_key[0] != key:
            if not (np.isfinite(XE).all() and np.isfinite(XT).all()):
                return
            trace = s.skill.trace(XE, XT, s.config.window_samples)
            self._trace_key = (key, XE, XT, trace)  # the arrays are held, so their ids stay theirs
        s.use_skill_trace(self._trace_key[3])

    def _obs(self) -> np.ndarray:
        return self.session.observation().astype(np.float32)  # clipped to the observation space

    def step(self, action):
        if self.session is None:
            raise RuntimeError("call reset() before step()")
        cfg = self.config
        a = float(np.asarray(action, dtype=float).reshape(-1)[0])
        a = min(max(a, 0.0), 1.0) if math.isfinite(a) else 0.0
        res = self.session.run_window(action=a)
        self._t += 1
        ended = self.session.stop_reason == END_OF_DATA  # the recording ran out: a time limit, not a terminal state
        if res is None:
            return self._obs(), 0.0, not ended, ended, {"cost": 0.0, "stopped": True,
                                                        "stop_reason": self.session.stop_reason}
        eps = self.session.config.rmse_limit
        reward = res.omega_mean - res.delta / cfg.reward_length_unit  # Eq. (8): r = ω − Δ
        reward -= cfg.violation_penalty * min(max(0.0, res.delta / eps - 1.0), 1.0)
        reward -= cfg.intervention_penalty * abs(res.proposed - res.omega_target)
        info = {
            "cost": res.cost, "deviation": res.delta, "deviation_over_limit": res.delta / eps,
            "proposed": res.proposed, "applied": res.omega_mean, "omega_target": res.omega_target,
            "skill": res.skill, "intervened": res.intervened, "fallback": res.fallback,
            "violation": res.violation, "guard_samples": res.guard_samples, "omega_star": self.omega_star,
            "filter_samples": res.filter_samples, "omega_variation": res.omega_variation,
            "partial": res.partial, "stop_reason": self.session.stop_reason,
        }
        terminated = bool(res.stopped) and not ended  # a safety stop (an unusable expert sample) ends the MDP
        truncated = (self._t >= cfg.episode_windows or ended) and not terminated
        return self._obs(), float(reward), terminated, truncated, info


def _optimum_from_logs(expert, trainee, desired, eps, zeta, M, unit) -> float:
    from .optimum import optimal_constant_authority

    return optimal_constant_authority(np.asarray(expert), np.asarray(trainee),
                                      None if desired is None else np.asarray(desired), eps, zeta, M, unit).omega

