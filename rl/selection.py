r"""Choosing the policy to deploy: the training snapshot that does best on held-out validation trainees.

DDPG's policy keeps moving while it trains (the critic chases a changing
target, the exploration noise keeps feeding it new transitions), so the last
episode's actor is one sample of a wandering process, good or bad by luck of
the seed.  :class:`PolicySelector` evaluates the deterministic policy every few
episodes on a fixed set of validation trainees, drawn from the training
distribution with seeds of their own (never the cases it is reported on), and
keeps the snapshot whose converged decisions lie nearest the trainees'
analytic optima ω* — early stopping on a validation set, as supervised
learning does it.

The score is a trimmed mean: each trainee's error (the worse of its starts),
the ``trim`` largest dropped, the rest averaged.  One network does not fit
every corner of a wide distribution equally well (against a desired
trajectory, a trainee with ω* ≈ 0.35 is the hardest), and a plain worst case
or mean lets that one corner decide which snapshot is kept while the policy
improves everywhere else.  Measured on two seeds' snapshots (every 10
episodes from 60 to 300, errors on the seven cases of the paper): the worst
and the mean picked snapshots 0.031–0.057 from ω* on the cases, the trimmed
mean 0.019 and 0.008.

That criterion (``criterion="omega"``, the default) suits an agent trained as the paper's Algorithm 1 is,
on the MDP without layers, whose converged proposal should be ω*.  An agent trained behind the layers is
better judged behind them (``criterion="engagement"``): each rollout's loss is what it left of the
trainee's engagement and how much of it the layers had to cut,

.. math:: \ell = (1 - \eta) + p_c\,\frac{\text{cut samples}}{\text{samples}},
          \qquad \eta = \frac{\sum_k \bar\omega_k}{\sum_k b_k}

(η against the clairvoyant bounds b_k, the cut samples those the guard cut or the filter held below the
proposal, p_c = ``cut_price``), trimmed and averaged the same way; a snapshot with a window over ε is
worse than any without.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from safety.engagement import engagement_metrics

__all__ = ["SelectionConfig", "Evaluation", "PolicySelector"]


@dataclass(frozen=True)
class SelectionConfig:
    """When and how the policy is evaluated during training."""

    every: int = 10
    """Evaluate the current policy every this many episodes."""
    start: int = 100
    """First episode after which the policy is evaluated (earlier snapshots are still learning)."""
    steps: int = 60
    """Decisions per validation rollout."""
    tail: int = 20
    """A rollout's converged decision: the mean of its last this many proposals."""
    initial_omegas: tuple[float, ...] = (0.1, 0.9)
    """Starting authorities of the rollouts on every validation trainee (fractions of ζ)."""
    trim: int = 2
    """Trainees whose errors are dropped (the largest) before the errors are averaged into the score."""
    criterion: str = "omega"
    """"omega": a trainee's error is |converged proposal − ω*|; "engagement": (1 − η) plus ``cut_price`` times
    the share of samples the layers cut (validation environments behind the layers)."""
    cut_price: float = 0.5
    """With ``criterion="engagement"``: the loss of a rollout whose every sample the layers cut."""

    def __post_init__(self) -> None:
        if self.criterion not in ("omega", "engagement"):
            raise ValueError(f"SelectionConfig.criterion must be 'omega' or 'engagement', got {self.criterion!r}")
        if not (isinstance(self.cut_price, (int, float)) and math.isfinite(self.cut_price) and self.cut_price >= 0):
            raise ValueError(f"SelectionConfig.cut_price must be a finite number >= 0, got {self.cut_price!r}")
        if int(self.trim) != self.trim or self.trim < 0:
            raise ValueError(f"SelectionConfig.trim must be a non-negative integer, got {self.trim!r}")
        for name in ("every", "start", "steps", "tail"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"SelectionConfig.{name} must be a positive integer, got {v!r}")
        if self.tail > self.steps:
            raise ValueError(f"SelectionConfig.tail ({self.tail}) must not exceed steps ({self.steps})")
        if not self.initial_omegas or not all(0.0 <= w <= 1.0 for w in self.initial_omegas):
            raise ValueError(f"SelectionConfig.initial_omegas must lie in [0, 1], got {self.initial_omegas!r}")

    def due(self, episode: int) -> bool:
        """Whether the policy is evaluated after ``episode``: at ``start``, ``start + every``, …"""
        return episode >= self.start and (episode - self.start) % self.every == 0


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of a policy on the validation trainees."""

    episode: int
    """Training episodes completed when the policy was evaluated."""
    errors: tuple[float, ...]
    """Per validation trainee, the worse of its starts: |converged decision − ω*|, or the engagement loss (the
    selection record's ``validation_worst_error`` and ``validation_mean_error`` hold these, whichever they are)."""
    violations: int
    """Windows over ε in all rollouts."""
    trim: int = 0
    """The largest errors left out of :attr:`score`."""
    strict: bool = False
    """A window over ε makes this evaluation worse than any without (the engagement criterion)."""

    @property
    def worst(self) -> float:
        """The largest error over the validation trainees."""
        return max(self.errors)

    @property
    def mean(self) -> float:
        """The mean error over the validation trainees."""
        return float(np.mean(self.errors))

    @property
    def score(self) -> float:
        """The trimmed mean: the errors without the ``trim`` largest, averaged (all of them if too few)."""
        e = np.sort(np.asarray(self.errors))
        keep = e[: len(e) - self.trim] if len(e) > self.trim else e
        return float(keep.mean())

    def better_than(self, other: Evaluation | None) -> bool:
        """Smaller score, then smaller worst error (with ``strict``: none over ε first)."""
        if other is None:
            return True
        if self.strict and (self.violations > 0) != (other.violations > 0):
            return self.violations == 0
        return (self.score, self.worst) < (other.score, other.worst)


class PolicySelector:
    """Keep the training snapshot whose policy is nearest ω* on validation trainees; a ``train`` callback.

    Parameters
    ----------
    envs : sequence of EngagementEnv
        The validation trainees, stationary (a defined ω*). Each is reset once
        here (its ``seed`` draws its trainee) and replayed from the start for
        every rollout (``options={"same_trainee": True}``).
    config : SelectionConfig, optional

    Examples
    --------
    >>> selector = PolicySelector(validation_envs)                     # doctest: +SKIP
    >>> result = train(env, cfg, episodes=300, callback=selector)      # doctest: +SKIP
    >>> selector.finish(result.agent, 300)                             # doctest: +SKIP
    """

    def __init__(self, envs, config: SelectionConfig | None = None) -> None:
        self.envs = list(envs)
        if not self.envs:
            raise ValueError("PolicySelector needs at least one validation environment")
        self.config = config or SelectionConfig()
        for env in self.envs:
            env.reset()
            if not math.isfinite(env.omega_star):
                raise ValueError("a validation trainee needs a defined optimum ω* (a stationary trainee)")
        self.history: list[Evaluation] = []
        self.best: Evaluation | None = None
        self._snapshot = None

    def evaluate(self, policy, episode: int) -> Evaluation:
        """Run the deterministic ``policy`` on every validation trainee from every start."""
        cfg = self.config
        errors, violations = [], 0
        for env in self.envs:
            dim = getattr(policy, "obs_dim", None)
            if dim is not None and dim != env.observation_space.shape[0]:
                raise ValueError(f"the policy takes {dim} observation entries, the validation environment gives "
                                 f"{env.observation_space.shape[0]} (build it with the training's observation)")
            zeta = env.scenario.max_authority
            worst = 0.0
            for w0 in cfg.initial_omegas:
                obs, _ = env.reset(options={"same_trainee": True, "initial_omega": w0 * zeta})
                proposed, applied, cut, samples = [], [], 0, 0
                for _ in range(cfg.steps):
                    obs, _, terminated, truncated, info = env.step(np.array([policy(obs)], np.float32))
                    proposed.append(info["proposed"])
                    applied.append(info["applied"])
                    cut += round(info["cut_share"] * info["samples"])  # each cut sample once
                    samples += int(info["samples"])
                    violations += int(info["violation"])
                    if terminated or truncated:
                        break
                if cfg.criterion == "omega":
                    loss = abs(float(np.mean(proposed[-cfg.tail :])) - env.omega_star)
                else:  # what it left of the engagement, and what the layers had to cut
                    eta = engagement_metrics(applied, env.window_bounds).efficiency
                    loss = (1.0 - eta) + cfg.cut_price * cut / max(samples, 1)
                worst = max(worst, loss)
            errors.append(worst)
        ev = Evaluation(episode=int(episode), errors=tuple(errors), violations=violations, trim=cfg.trim,
                        strict=cfg.criterion == "engagement")
        self.history.append(ev)
        return ev

    def consider(self, agent, episode: int) -> Evaluation:
        """Evaluate ``agent`` now and keep a copy of its networks if it is the best so far."""
        ev = self.evaluate(agent, episode)
        if ev.better_than(self.best):
            self.best = ev
            self._snapshot = {k: v.clone() for k, v in agent.state_tensors().items()}
        return ev

    def __call__(self, episode_log, agent) -> None:
        """The ``train`` callback: evaluate at episodes start, start + every, …"""
        if self.config.due(episode_log.episode):
            self.consider(agent, episode_log.episode)

    def finish(self, agent, episode: int) -> Evaluation:
        """Evaluate the final policy too (if not just done), then load the best snapshot into ``agent``.

        Returns the chosen snapshot's evaluation.  The optimiser's state is not
        part of a snapshot: the agent is for deployment, not for more training.
        """
        if not self.history or self.history[-1].episode != episode:
            self.consider(agent, episode)
        agent.load_state_tensors(self._snapshot)
        return self.best
