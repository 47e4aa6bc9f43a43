"""Training (Algorithm 1) and regulation (Algorithm 2)."""

from __future__ import annotations

import csv
import math
import numbers
import os
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shared_control.observation import observation_of

from .ddpg import DDPG, DDPGConfig

__all__ = ["EpisodeLog", "LOG_COLUMNS", "TrainResult", "train", "algorithm1", "EpisodeRun", "Clock", "RegulationTrace",
           "regulate", "load_policy"]


@dataclass(frozen=True)
class EpisodeLog:
    """One training episode, as written to the CSV log."""

    episode: int
    steps: int
    episode_return: float
    mean_decision: float
    final_decision: float
    violations: int
    interventions: int
    omega_star: float
    seconds: float

    @classmethod
    def of(cls, episode: int, run: EpisodeRun) -> EpisodeLog:
        """The log of episode ``episode`` (1-based) from what its environment did."""
        return cls(episode=episode, steps=run.steps, episode_return=run.total,
                   mean_decision=float(np.mean(run.decisions)) if run.decisions else math.nan,
                   final_decision=run.decisions[-1] if run.decisions else math.nan, violations=run.violations,
                   interventions=run.interventions, omega_star=float(run.info.get("omega_star", math.nan)),
                   seconds=run.seconds)

    def csv_row(self) -> list:
        """The row of the CSV log (:data:`LOG_COLUMNS`)."""
        return [self.episode, self.steps, f"{self.episode_return:.6f}", f"{self.mean_decision:.6f}",
                f"{self.final_decision:.6f}", self.violations, self.interventions, f"{self.omega_star:.6f}",
                f"{self.seconds:.3f}"]


LOG_COLUMNS = ("episode", "steps", "return", "mean_decision", "final_decision", "violations", "interventions",
               "omega_star", "seconds")
"""The columns of a training's CSV log, one row per episode."""


@dataclass
class TrainResult:
    """The trained agent and its per-episode log."""

    agent: DDPG
    episodes: list[EpisodeLog] = field(default_factory=list)
    env_seconds: float = 0.0
    """Time spent in the environment's ``reset`` and ``step`` (s)."""
    reset_seconds: float = 0.0
    """The part of ``env_seconds`` spent in ``reset`` (drawing and preparing each episode's trainee) (s)."""
    learn_seconds: float = 0.0
    """Time spent in the agent's learning steps (s)."""
    members: list[TrainResult] = field(default_factory=list)
    """Where ``agent`` is an ensemble (:class:`rl.ensemble.MedianEnsemble`): each member's own result (its agent
    and its log; the times are the ensemble's, its members trained in one loop); ``episodes`` is then the first
    member's."""


def train(env, config: DDPGConfig | None = None, *, episodes: int = 200, steps: int | None = None,
          seed: int = 0, log_csv: str | os.PathLike | None = None, tensorboard: str | None = None,
          progress: bool = True, agent: DDPG | None = None, desc: str = "training",
          callback=None) -> TrainResult:
    """Algorithm 1: train a DDPG agent on ``env`` for ``episodes`` episodes of ``steps`` decisions.

    Each episode starts from a random authority (the environment's default),
    with the OU noise reset; every step stores the transition and takes one
    learning step (after the warm-up in ``config.learning_starts``).

    Parameters
    ----------
    env : EngagementEnv (or any Gymnasium env with a Box(0, 1) action)
    config : DDPGConfig, optional
    episodes : int
        The paper trains 200 episodes × 200 steps (40 000 steps).
    steps : int, optional
        Decisions per episode; the environment's own episode length by default.
    seed : int
        Seeds the environment's episodes (``seed + episode``); the agent's seed is ``config.seed``.
    log_csv : path, optional
        Per-episode CSV: return, mean decision, violations, interventions.
    tensorboard : path, optional
        A TensorBoard log directory (needs the ``tensorboard`` package).
    progress : bool
        Show a progress bar.
    agent : DDPG, optional
        Continue training an existing agent.
    callback : callable, optional
        Called after every episode as ``callback(episode_log, agent)`` (e.g. a
        :class:`rl.selection.PolicySelector`); its time is not counted as
        environment or learning time.

    Returns
    -------
    TrainResult
    """
    from tqdm.auto import tqdm

    cfg = config or DDPGConfig()
    obs_dim = int(np.prod(env.observation_space.shape))
    act_dim = int(np.prod(env.action_space.shape))
    agent = agent or DDPG(obs_dim, act_dim, cfg)
    writer = None
    if tensorboard:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:  # pragma: no cover
            raise ValueError("tensorboard logging needs the 'tensorboard' package: pip install "
                             "'dualtrain[tensorboard]' (or pip install tensorboard); nothing was trained") from exc
        writer = SummaryWriter(tensorboard)
    fh = None
    if log_csv is not None:
        log_path = Path(log_csv)
        log_path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(log_path, "w", newline="")
        out = csv.writer(fh)
        out.writerow(LOG_COLUMNS)
    result = TrainResult(agent=agent)
    bar = tqdm(range(episodes), desc=desc, disable=not progress, unit="ep")

    def logged(ep: int, runs: list[EpisodeRun]) -> None:
        run = runs[0]
        rec = EpisodeLog.of(ep + 1, run)
        result.episodes.append(rec)
        if fh is not None:
            out.writerow(rec.csv_row())
            fh.flush()
        if writer is not None:
            writer.add_scalar("episode/return", rec.episode_return, rec.episode)
            writer.add_scalar("episode/mean_decision", rec.mean_decision, rec.episode)
            writer.add_scalar("episode/violations", rec.violations, rec.episode)
        bar.set_postfix(ret=f"{run.total:.1f}", omega=f"{rec.mean_decision:.3f}")
        if callback is not None:
            callback(rec, agent)

    try:
        clock = algorithm1([env], [agent], agent.update, episodes=bar, steps=steps, seeds=[seed],
                           on_episode=logged)
    finally:
        if fh is not None:
            fh.close()
        if writer is not None:
            writer.close()
    result.env_seconds, result.reset_seconds, result.learn_seconds = clock.env, clock.reset, clock.learn
    return result


@dataclass
class EpisodeRun:
    """What one environment did in one episode of :func:`algorithm1`."""

    steps: int = 0
    total: float = 0.0
    decisions: list[float] = field(default_factory=list)
    violations: int = 0
    interventions: int = 0
    info: dict = field(default_factory=dict)
    """The last step's ``info`` (the reset's when no step ran)."""
    seconds: float = 0.0


@dataclass
class Clock:
    """Where :func:`algorithm1`'s time went (s)."""

    env: float = 0.0
    """In the environments' ``reset`` and ``step``."""
    reset: float = 0.0
    """The part of ``env`` spent in ``reset``."""
    learn: float = 0.0
    """In the learning steps."""


def _record(run: EpisodeRun, r: float, a, info: dict) -> None:
    """What one step adds to its episode's record."""
    run.steps += 1
    run.total += r
    run.decisions.append(float(info.get("proposed", a[0])))
    run.violations += int(info.get("violation", False))
    run.interventions += int(info.get("intervened", False))
    run.info = info


def algorithm1(envs, agents, learn, *, episodes, steps: int | None, seeds, on_episode=None, overlap=None,
               reset_threads: int | None = None) -> Clock:
    """Algorithm 1's loop, for one seed or many: agent i explores on ``envs[i]``, its episodes seeded
    ``seeds[i] + episode``, and after every step ``learn()`` runs ``updates_per_step`` times (one agent's
    :meth:`~rl.DDPG.update`, or every seed's at once: :meth:`rl.batched.BatchedDDPG.update`).

    The environments step in lockstep: an episode lasts until each has run ``steps`` decisions (its own
    ``episode_windows`` by default) or ended, and an ended one waits.  A step in which no window ran (a
    recording that ran out) stores no transition and ends that environment's episode.  ``on_episode(ep,
    runs)`` is called after every episode with each environment's :class:`EpisodeRun`; ``episodes`` is a
    count or an iterable of episode indices (a progress bar).

    ``overlap`` (a :class:`rl.batched.BatchedDDPG`, with one update per step) starts each seed's update as soon
    as its environment has stepped, on the learning step's own thread, while the next seed's environment steps
    (``begin_step``, ``learn_seed``, ``end_step``); where a step's learning is not certain beforehand (the
    buffers still filling) that step calls ``learn()`` as usual. Either way each seed's weights are the same.
    Several environments are reset at an episode's start on ``reset_threads`` threads (None:
    :data:`RESET_THREADS`), at most the cores the process may use (the same draws on any number).
    """
    with _reset_threads(len(envs), reset_threads) as pool:
        return _episodes(envs, agents, learn, episodes, steps, seeds, on_episode, overlap, pool)


RESET_THREADS = 2
"""Threads that reset many seeds' environments at an episode's start (each draws its own trainee from its own
seed, so the draws are the same on any thread; the draws' numpy fills and C passes run without the GIL)."""


def _reset_threads(n: int, threads: int | None = None):
    """A pool of up to ``threads`` (None: :data:`RESET_THREADS`) for :func:`_reset_all` where there are several
    environments and cores to share (else none)."""
    k = min(n, RESET_THREADS if threads is None else threads, usable_cores())
    return ThreadPoolExecutor(k, thread_name_prefix="reset") if k > 1 else nullcontext()


def usable_cores() -> int:
    """The cores this process may run on (its affinity where the OS says; else the machine's count)."""
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity is not None else os.cpu_count() or 1


def _reset_all(envs, seeds, ep: int, pool) -> list:
    """Each environment reset with its episode's seed, in order, on ``pool``'s threads where there is one."""
    if pool is None:
        return [env.reset(seed=s + ep) for env, s in zip(envs, seeds)]
    return list(pool.map(lambda pair: pair[0].reset(seed=pair[1] + ep), zip(envs, seeds)))


def _episodes(envs, agents, learn, episodes, steps, seeds, on_episode, overlap, pool) -> Clock:
    clock = Clock()
    repeat = agents[0].config.updates_per_step
    for ep in (range(int(episodes)) if isinstance(episodes, numbers.Integral) else episodes):
        t_ep = time.perf_counter()
        pairs = _reset_all(envs, seeds, ep, pool)
        clock.reset += time.perf_counter() - t_ep
        clock.env += time.perf_counter() - t_ep
        obs = [o for o, _ in pairs]
        runs = [EpisodeRun(info=info) for _, info in pairs]
        for agent in agents:
            agent.reset_noise()
        live = [True] * len(envs)
        limit = steps or getattr(getattr(envs[0], "config", None), "episode_windows", None) or 10**9
        for _ in range(limit):
            stepped = False
            overlapped = overlap is not None and repeat == 1 and overlap.begin_step()
            try:
                for i, (env, agent, run) in enumerate(zip(envs, agents, runs)):
                    if not live[i]:
                        continue
                    a = agent.act(obs[i], explore=True)  # line 6: μ(s) + OU noise
                    t0 = time.perf_counter()
                    obs2, r, terminated, truncated, info = env.step(a)  # line 7
                    clock.env += time.perf_counter() - t0
                    if "applied" not in info:  # no window ran (the recording ended): no transition
                        live[i] = False
                        continue
                    agent.remember(obs[i], a, r, obs2, terminated)  # line 8
                    stepped = True
                    if overlapped:
                        overlap.learn_seed(i)  # lines 9–13 for seed i, beside the next seeds' steps
                    _record(run, r, a, info)
                    obs[i] = obs2
                    live[i] = not (terminated or truncated)
            except BaseException:
                if overlapped:
                    overlap.abort_step()  # no update still writing weights after an error
                raise
            if overlapped:
                t0 = time.perf_counter()
                overlap.end_step(stepped)
                clock.learn += time.perf_counter() - t0
            elif stepped:
                t0 = time.perf_counter()
                for _ in range(repeat):
                    learn()  # lines 9–13
                clock.learn += time.perf_counter() - t0
            if not any(live):
                break
        for run in runs:
            run.seconds = time.perf_counter() - t_ep
        if on_episode is not None:
            on_episode(ep, runs)
    return clock


@dataclass(frozen=True)
class RegulationTrace:
    """Algorithm 2's output: the decisions over time and what they did."""

    omega: np.ndarray
    """Applied authority (window mean) per decision."""
    proposed: np.ndarray
    """The agent's decision ζ·ω̂ per step."""
    deviation: np.ndarray
    """Δ per window (m)."""
    skill: np.ndarray
    """Φ_Δ observed per step."""
    reward: np.ndarray
    violations: int
    initial_omega: float
    guard_samples: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    """Samples the budget guard cut, per window."""
    intervened: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    """Whether the predictive filter changed the proposal, per window."""
    filter_samples: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    """Samples the predictive filter held ω below the proposal, per window."""
    omega_variation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Σ|Δω| inside each window."""

    @property
    def converged(self) -> float:
        """The mean proposal over the last quarter of the run (a converged decision only if :meth:`settled`)."""
        k = max(1, len(self.proposed) // 4)
        return float(np.mean(self.proposed[-k:]))

    def settled(self, tol: float = 0.01) -> bool:
        """Whether the decisions have converged: over the last quarter of the run their sd is at most ``tol``
        and the means of its two halves differ by at most ``tol`` (no trend)."""
        k = max(2, len(self.proposed) // 4)
        tail = np.asarray(self.proposed[-k:], dtype=float)
        if tail.size < 2:
            return False
        h = tail.size // 2
        return bool(np.std(tail) <= tol and abs(tail[:h].mean() - tail[h:].mean()) <= tol)


def match_observation(policy, env) -> None:
    """Give ``env`` the observation ``policy`` was trained on (an agent's ``obs_dim`` says which: 3 the paper's,
    8 the forecast one), for good (:meth:`rl.env.EngagementEnv.observe_as`); a policy without ``obs_dim`` (a
    baseline) takes the env's as it is."""
    dim = getattr(policy, "obs_dim", None)
    if dim is None or dim == int(np.prod(env.observation_space.shape)):
        return
    if not hasattr(env, "observe_as"):
        raise ValueError(f"the policy takes {dim} observation entries, the environment gives "
                         f"{int(np.prod(env.observation_space.shape))}")
    env.observe_as(observation_of(policy))


def regulate(policy, env, steps: int = 200, initial_omega: float | None = None, seed: int = 0) -> RegulationTrace:
    """Algorithm 2: regulate the trainee's engagement with a trained actor for ``steps`` decisions.

    Parameters
    ----------
    policy : DDPG, callable (observation → ω̂) or path of a checkpoint
    env : EngagementEnv
    steps : int
    initial_omega : float, optional
        Starting authority; random in [0, ζ] (seeded) when None.
    seed : int
    """
    if isinstance(policy, (str, os.PathLike)):
        policy = load_policy(policy)
    match_observation(policy, env)
    rng = np.random.default_rng(seed)
    zeta = env.scenario.max_authority if hasattr(env, "scenario") else 1.0
    w0 = float(rng.uniform(0.0, zeta)) if initial_omega is None else float(initial_omega)
    obs, info = env.reset(seed=seed, options={"initial_omega": w0})
    cols: dict[str, list[float]] = {k: [] for k in ("omega", "proposed", "deviation", "skill", "reward",
                                                      "guard_samples", "intervened", "filter_samples",
                                                      "omega_variation")}
    viol = 0
    for _ in range(steps):
        a = policy(obs)
        obs, r, terminated, truncated, info = env.step(np.array([a], np.float32))
        if "applied" not in info:  # no window ran (the recording ended, or the session had stopped)
            break
        cols["omega"].append(info["applied"])
        cols["proposed"].append(info["proposed"])
        cols["deviation"].append(info["deviation"])
        cols["skill"].append(info["skill"])
        cols["reward"].append(r)
        cols["guard_samples"].append(int(info["guard_samples"]))
        cols["intervened"].append(bool(info["intervened"]))
        cols["filter_samples"].append(int(info["filter_samples"]))
        cols["omega_variation"].append(float(info["omega_variation"]))
        viol += int(info["violation"])
        if terminated or truncated:
            break
    return RegulationTrace(**{k: np.array(v) for k, v in cols.items()}, violations=viol, initial_omega=w0)


def load_policy(path: str | os.PathLike, allow_unverified: bool = False):
    """A trained actor from a checkpoint, or the median of several from an ensemble's folder
    (:class:`rl.ensemble.MedianEnsemble`), as a policy (observation → ω̂); a format-1 file only with
    ``allow_unverified`` (it carries no SHA-256)."""
    if Path(path).is_dir():
        from .ensemble import MedianEnsemble

        return MedianEnsemble.load(path, allow_unverified=allow_unverified)
    return DDPG.load(path, allow_unverified=allow_unverified)
