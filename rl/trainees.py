"""Where the environment's trainees come from: one source per kind, each drawing an episode's consoles.

Every source has ``draw(rng) -> TraineeDraw``: the consoles of one episode (the expert's samples, the
trainee's, the desired trajectory's where there is one), the ε they are held to and the reference.  The
generator is the episode's (the environment seeds it), so the same seed draws the same trainee.

* :class:`ScenarioTrainee`: a built-in case's calibrated trainee, the same every episode ("stationary"), or one
  who learns with practice ("learning": a device whose samples depend on the authority given);
* :class:`RecordedTrainees`: a user's recording, or one of a folder of them per episode (some held out);
* :class:`PopulationTrainees`: a new trainee per episode from the paper's population ("distribution"), a share
  of them (or all: "nonstationary") from the non-stationary models.

:class:`TraineeConfig` holds what they are built from; :func:`trainee_source` builds the one it names.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from shared_control import get_scenario, load_session
from shared_control.continuity import screen_clean
from shared_control.nonstationary import NONSTATIONARY_KINDS, NonStationaryTrainee
from shared_control.operators import TASKS, LearningModel
from shared_control.scenarios import Scenario, TraineePopulation, draw_from_population, learning_trainee
from shared_control.settings import Settings

__all__ = ["TRAINEE_KINDS", "TraineeConfig", "TraineeDraw", "TraineeSource", "ScenarioTrainee", "RecordedTrainees",
           "PopulationTrainees", "trainee_source"]

TRAINEE_KINDS = ("stationary", "learning", "distribution", "nonstationary")
"""The built-in trainees (else the trainee names a recorded session file or a folder of them)."""


@dataclass(frozen=True)
class TraineeConfig:
    """What the environment's trainees are drawn from."""

    kind: str = "stationary"
    """"stationary", "learning", "distribution", "nonstationary" (or "nonstationary:KIND", one kind), a recorded
    session (CSV/NPZ), or a folder of them (one dataset)."""
    units: str | None = None
    """Units of a recorded trainee file that declares none ("m", "cm" or "mm")."""
    columns: str | None = None
    """A recorded trainee file's column map, e.g. ``"t=time,expert_x=ex"`` (CSV only)."""
    holdout: float = 0.0
    """A folder of recordings: the share held out of training (the last ones by file name)."""
    split: str = "train"
    """A folder of recordings: "train" draws each episode's recording from those not held out, "holdout" from
    the held-out ones (to regulate or validate on recordings the agent never saw)."""
    learning_rate: float = 0.01
    """Learning trainee: η, relative skill gain per second at full authority (1/s)."""
    initial_skill: float = 0.5
    """Learning trainee: latent skill σ_0 at the start of an episode."""
    population: TraineePopulation = field(default_factory=TraineePopulation)
    """Distribution trainee: the population drawn from (ω*, roughness and ε ranges, desired share)."""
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
    """A given non-stationary trainee model (``kind="nonstationary"``): every episode replays it."""

    def __post_init__(self) -> None:
        if self.kind.startswith("nonstationary:"):  # one kind of non-stationary trainee: "nonstationary:jumps"
            one = self.kind.split(":", 1)[1]
            if one not in NONSTATIONARY_KINDS:
                raise ValueError(f"unknown non-stationary trainee {one!r}: choose one of "
                                 f"{', '.join(NONSTATIONARY_KINDS)}")
            object.__setattr__(self, "kind", "nonstationary")
            object.__setattr__(self, "nonstationary_kinds", (one,))
        if self.kind == "nonstationary" and not (self.nonstationary_kinds and set(self.nonstationary_kinds)
                                                 <= set(NONSTATIONARY_KINDS)):
            raise ValueError(f"nonstationary_kinds must name some of {', '.join(NONSTATIONARY_KINDS)}, got "
                             f"{self.nonstationary_kinds!r}")
        if not (0.0 <= self.nonstationary_fraction <= 1.0):
            raise ValueError(f"nonstationary_fraction must lie in [0, 1], got {self.nonstationary_fraction!r}")
        if not (0.0 <= self.holdout < 1.0) or self.split not in ("train", "holdout"):
            raise ValueError(f"holdout must lie in [0, 1) and split be 'train' or 'holdout', got {self.holdout!r}, "
                             f"{self.split!r}")

    @property
    def recorded(self) -> bool:
        """Whether the trainee is a recording (a file or a folder), not a built-in kind."""
        return self.kind not in TRAINEE_KINDS


@dataclass(frozen=True)
class TraineeDraw:
    """One episode's consoles: positions (N, 3) in metres at the run's sample period."""

    expert: np.ndarray
    trainee: np.ndarray | None
    """The trainee's samples; None when they depend on the authority (``device``)."""
    desired: np.ndarray | None
    """The desired trajectory, the reference where there is one."""
    rmse_limit: float
    """ε the episode is held to (m)."""
    device: object | None = None
    """A trainee console whose samples depend on the authority given (the learning trainee)."""

    @property
    def reference(self) -> str:
        """"desired" against a desired trajectory, else "expert"."""
        return "desired" if self.desired is not None else "expert"

    def same_consoles(self, other: TraineeDraw | None) -> bool:
        """Whether ``other`` is this draw's very consoles and ε (a replayed trainee, drawn again)."""
        return other is not None and other.rmse_limit == self.rmse_limit and all(
            getattr(other, k) is getattr(self, k) for k in ("expert", "trainee", "desired"))


class TraineeSource(Protocol):
    """Draws an episode's trainee from the episode's generator."""

    def draw(self, rng: np.random.Generator) -> TraineeDraw:
        """The episode's consoles, drawn with the episode's generator (the same seed draws the same trainee)."""


class ScenarioTrainee:
    """A built-in case's trainee: the calibrated stationary one (the same consoles every episode), or, with a
    learning model, one whose deviation shrinks with the authority given (starting as that trainee)."""

    def __init__(self, scenario: Scenario, settings: Settings, learning: LearningModel | None = None) -> None:
        if (scenario.dt, scenario.window) != (settings.dt, settings.window):  # generated at the run's period
            scenario = replace(scenario, dt=settings.dt, window=settings.window)
        self.scenario, self.rmse_limit, self.learning = scenario, settings.rmse_limit, learning

    def draw(self, rng: np.random.Generator) -> TraineeDraw:
        """The case's consoles (``rng`` unused: the trainee is the case's own), a fresh learning device."""
        tr = self.scenario.generate()  # cached: the same arrays every episode
        if self.learning is None:
            return TraineeDraw(tr.expert, tr.trainee, tr.desired, self.rmse_limit)
        return TraineeDraw(tr.expert, None, tr.desired, self.rmse_limit, learning_trainee(self.scenario, self.learning))


class RecordedTrainees:
    """A recorded session, or a folder of them (one dataset, a share held out): one recording per episode, at the
    run's rate (resampled when made at another; ``rates_hz`` keeps each one's own)."""

    def __init__(self, config: TraineeConfig, settings: Settings) -> None:
        from shared_control.recording import parse_column_map, recording_files, resample

        where = Path(config.kind)
        if where.is_dir():
            chosen = recording_files(where, config.holdout, config.split)
        elif where.is_file():
            chosen = [where]
        else:
            if where.suffix.lower() in (".csv", ".npz") or len(where.parts) > 1:  # meant as a file
                raise ValueError(f"no recorded session file at {where} (the trainee: {', '.join(TRAINEE_KINDS)}, "
                                 "a recorded session file or a folder of them)")
            near = difflib.get_close_matches(config.kind, TRAINEE_KINDS, n=1)
            hint = f"did you mean {near[0]!r}? " if near else ""
            raise ValueError(f"unknown trainee {config.kind!r}: {hint}choose {', '.join(TRAINEE_KINDS)}, a "
                             "recorded session file (.csv or .npz) or a folder of them")
        columns = parse_column_map(config.columns)
        self.files = [str(p) for p in chosen] if where.is_dir() else [config.kind]
        self.rates_hz: list[float] = []
        self.recordings = []
        for path in chosen:
            session = load_session(path, default_units=config.units, columns=columns)
            self.rates_hz.append(1.0 / session.dt)
            self.recordings.append(resample(session, 1.0 / settings.dt))
        self.rmse_limit = settings.rmse_limit

    def draw(self, rng: np.random.Generator) -> TraineeDraw:
        """One recording: drawn uniformly from the folder's (one integer from ``rng``), or the one file."""
        recs = self.recordings
        rec = recs[int(rng.integers(len(recs)))] if len(recs) > 1 else recs[0]
        return TraineeDraw(rec.expert, rec.trainee, rec.desired, self.rmse_limit)


class PopulationTrainees:
    """A new trainee every episode: from the paper's population, or (a share ``nonstationary_fraction``, or every
    one with ``only_nonstationary``) from the non-stationary models; each draw's ε is its own."""

    def __init__(self, config: TraineeConfig, settings: Settings, episode_windows: int,
                 only_nonstationary: bool = False) -> None:
        self.config, self.settings, self.episode_windows = config, settings, episode_windows
        self.only_nonstationary = only_nonstationary

    def _accept(self, expert: np.ndarray, trainee: np.ndarray) -> bool:
        # a deviation that steps faster than the rig's step_max or grows faster than d_rate_max would be
        # bridged sample after sample and its authority decayed: the agent would learn from windows its
        # action did not shape, so such a trainee is drawn again
        return screen_clean(trainee - expert, self.settings.dt, self.settings.continuity)

    def draw(self, rng: np.random.Generator) -> TraineeDraw:
        """A new trainee and its ε: from the population or a non-stationary model, drawn again while the rig's
        deviation screen would bridge it (:func:`~shared_control.continuity.screen_clean`)."""
        cfg, s = self.config, self.settings
        if self.only_nonstationary or (cfg.nonstationary_fraction > 0 and rng.random() < cfg.nonstationary_fraction):
            d = self.nonstationary(rng).generate(self._accept)
        else:
            d = draw_from_population(cfg.population, rng, self.episode_windows * s.window, s.dt, s.window,
                                     self._accept)
        return TraineeDraw(d.expert, d.trainee, d.desired, d.rmse_limit)

    def nonstationary(self, rng: np.random.Generator) -> NonStationaryTrainee:
        """The given model, or one drawn for training: kind, task (the paper's five), ε, reference and seed."""
        cfg, s = self.config, self.settings
        duration = self.episode_windows * s.window
        if cfg.model is not None:
            return replace(cfg.model, dt=s.dt, window=s.window, duration=duration)
        kind = cfg.nonstationary_kinds[int(rng.integers(len(cfg.nonstationary_kinds)))]
        task = TASKS[int(rng.integers(len(TASKS)))]
        eps = float(cfg.nonstationary_thresholds[int(rng.integers(len(cfg.nonstationary_thresholds)))])
        ref = "desired" if rng.random() < cfg.population.desired_fraction else "expert"
        return NonStationaryTrainee(kind=kind, task=task, rmse_limit=eps, reference=ref, dt=s.dt, window=s.window,
                                    duration=duration, seed=int(rng.integers(20_000)),
                                    pooled=True)  # a training draw: the pooled material


def trainee_source(config: TraineeConfig, scenario: str, settings: Settings, episode_windows: int) -> TraineeSource:
    """The source ``config.kind`` names, at the run's ``settings`` (episodes of ``episode_windows`` windows)."""
    if config.kind in ("stationary", "learning"):
        learning = LearningModel(config.learning_rate, config.initial_skill) if config.kind == "learning" else None
        return ScenarioTrainee(get_scenario(scenario), settings, learning)
    if config.kind in ("distribution", "nonstationary"):
        return PopulationTrainees(config, settings, episode_windows, only_nonstationary=config.kind == "nonstationary")
    return RecordedTrainees(config, settings)
