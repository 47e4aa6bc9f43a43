"""The paper's training recipe for ``dualtrain reproduce``: DDPG's settings, the generalist's environment and
validation trainees, training it, and scoring one case.

A *generalist* agent is trained over a distribution of trainees
(optimal authority 0.3–1.0, skills across the range, the paper's thresholds)
and deployed on all seven cases without retraining, as the paper loads its
trained model into scenarios II and III.  Each generalist keeps the
training snapshot that did best on 14 validation trainees drawn from the
same distribution with seeds of their own (:func:`validation_envs`, scored by
a trimmed mean of their errors,
:class:`rl.selection.PolicySelector`): DDPG's last snapshot is good or bad by
luck of the seed.  :class:`GeneralistRecipe` trains one; the main job trains
:data:`MAIN_JOB_MEMBERS` of them together and deploys the median of their
proposals, which removes most of one seed's own error (:mod:`rl.ensemble`).

Agents are trained on the MDP without the safety layers (the violation
penalty of the reward teaches the limit) and deployed behind the predictive
filter and the budget guard, which then guarantee the limit whatever the agent
proposes.  The main job itself (the tables and figures) is the application's:
:func:`dualtrain.reproduce.reproduce`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import partial

import numpy as np

from shared_control import get_scenario
from shared_control.rig import RigProfile

from .background_selection import BackgroundSelector
from .baselines import compare, trace_metrics
from .ddpg import DDPGConfig
from .env import EngagementEnv
from .optimum import optimal_engagement, reward_optimal_engagement
from .reward import RewardConfig
from .selection import PolicySelector, SelectionConfig
from .training import regulate, train

__all__ = ["TRAINING_CONFIG", "GeneralistRecipe", "BUILT_IN_RIG", "GENERALIST_VIOLATION_PENALTY",
           "GENERALIST_VIOLATION_EXCESS",
           "GENERALIST_LENGTH_UNIT", "GENERALIST_ROUGHNESS_POWER", "generalist_env", "generalist_reward",
           "episodes_for", "validation_envs", "VALIDATION_SEED", "VALIDATION_OMEGAS", "score_case", "train_generalist",
           "member_seeds", "members_metadata", "MAX_TOGETHER", "MAIN_JOB_MEMBERS", "MAIN_JOB_SWING_COST",
           "main_job_recipe"]

TRAINING_CONFIG = DDPGConfig(ou_sigma=0.1, noise_decay=0.97, noise_min=0.02, reward_scale=0.1)
"""Table I's DDPG, with OU exploration σ = 0.1 decaying 3 % per episode (the paper does not give σ) and
rewards scaled by 0.1 for learning (why: docs/equations.md, the choices the paper leaves open)."""


GENERALIST_VIOLATION_PENALTY = 4.0
"""The generalist's training penalty per unit of excess (the authority above the session's ω*,
:data:`GENERALIST_VIOLATION_EXCESS`; the per-case default is 20 per unit of relative excess): a stiffer one keeps
one agent far below ω* across a distribution of trainees, a softer one (2) spreads the agents above and below
it (the measurements: docs/results.md)."""

GENERALIST_VIOLATION_EXCESS = "session"
"""How the generalist's penalty measures a window's excess (``RewardConfig.violation_excess``): the authority above
the session's ω*, so that the reward's optimum is ω* itself on every trainee (its trainees are simulated, their ω*
known). Priced per window in authority (the default until 2026-12-24) the optimum sat 1–4 % of ω* above it and
the agents followed it; relative to ε (2 per unit, the default before) they also kept a margin below ω* on the
weaker trainees (docs/results.md)."""

GENERALIST_LENGTH_UNIT = 0.1
"""Length unit of Δ in the generalist's training reward (m): dm instead of the paper's cm, which flattens the
reward's slope near ω* at the larger thresholds; the optimum is the same ω* (docs/equations.md)."""


GENERALIST_ROUGHNESS_POWER = 2.0
"""The generalist's draw of the trainees' roughness, θ = 0.12·u² (u uniform): a uniform θ left skilled trainees
(Φ_Δ > 0.85, as case I-1's 0.92) to one draw in twelve, and the agent overshot ω* on them (docs/results.md)."""


MAX_TOGETHER = 16
"""The most generalists :class:`GeneralistRecipe` trains together (``members``)."""

MAIN_JOB_MEMBERS = 5
"""Generalists the main job trains together and deploys as the median of their proposals (``reproduce --members``'
default; :class:`GeneralistRecipe` alone trains one): one seed's agent was within 0.02 of ω* on every case for 7 of
10 seeds, the median of five disjoint seeds' for 10 of 10 (docs/results.md)."""

MAIN_JOB_SWING_COST = 0.5
"""The main job's reward cost per unit of the proposal's change from the last window (``reproduce --swing-cost``'
default; :class:`GeneralistRecipe` alone: 0, the paper's Eq. (8)). Behind the median of five, over ten disjoint
runs: every run within 0.02 of ω* on every case (mean worst 0.010 against 0.012 without it), held-out decision
variability 0.243 against 0.279 and η 0.818 against 0.814 (docs/results.md). On one agent alone it cost the cases
their accuracy."""


def members_metadata(selection: dict) -> list[dict[str, str]]:
    """What each member's checkpoint records of its own (its seed, its kept episode), from the selection record of
    :func:`train_generalist` with ``members`` > 1 (``MedianEnsemble.save``'s ``member_metadata``)."""
    return [{"seed": str(r["seed"]), "selected_episode": str(r["episode"])} for r in selection["members"]]


def member_seeds(seed: int, members: int) -> list[int]:
    """The training seeds of run ``seed``'s ``members`` generalists: ``seed·members … seed·members + members − 1``
    (one member: ``seed`` itself; the runs of different seeds share none)."""
    return [seed * members + j for j in range(members)]


#: What the main job's checkpoints record as their rig: the built-in settings they were trained at.
BUILT_IN_RIG = json.dumps(RigProfile().as_dict())


@dataclass(frozen=True)
class GeneralistRecipe:
    """How the generalist is trained and its snapshot chosen; the defaults are the paper's way (Algorithm 1 on
    the MDP without the layers, the paper's observation and reward, the snapshot nearest ω*)."""

    observation: str = "paper"
    """The agent's observation: "paper" (Φ_Δ, ω, Δ/ε), "forecast", "worst" or "worst-age"
    (``shared_control.observation``)."""
    behind_layers: bool = False
    """Train behind the default safety layers it is deployed with (the decision's feedback)."""
    nonstationary_fraction: float = 0.0
    """The share of training trainees drawn non-stationary (the training kinds and seeds only)."""
    cut_cost: float = 0.0
    """The reward's cost per unit of the share of a window the layers cut (``RewardConfig.cut_cost``)."""
    swing_cost: float = 0.0
    """The reward's cost per unit of the proposal's change (``RewardConfig.swing_cost``)."""
    selection: str = "omega"
    """How the snapshot is chosen (``SelectionConfig.criterion``): "omega" or "engagement"."""
    violation_excess: str | None = None
    """How the reward's violation penalty measures a window's excess (``RewardConfig.violation_excess``):
    "relative" to ε (the paper's), in "authority" or against the "session"'s ω* (None:
    ``GENERALIST_VIOLATION_EXCESS``, session)."""
    violation_penalty: float | None = None
    """The reward's violation penalty (None: ``GENERALIST_VIOLATION_PENALTY``)."""
    members: int = 1
    """Generalists trained together (:class:`rl.batched.BatchedDDPG`, seeds :func:`member_seeds`), each keeping its
    own validated snapshot, and deployed as the median of their proposals (:class:`rl.ensemble.MedianEnsemble`)."""

    def __post_init__(self) -> None:  # each setting checked by the part it sets, now rather than when training
        from shared_control.observation import observation_dim

        from .reward import RewardConfig
        from .trainees import TraineeConfig

        observation_dim(self.observation)
        RewardConfig(cut_cost=self.cut_cost, swing_cost=self.swing_cost,
                     violation_excess=self.violation_excess or GENERALIST_VIOLATION_EXCESS,
                     violation_penalty=GENERALIST_VIOLATION_PENALTY if self.violation_penalty is None
                     else self.violation_penalty)
        TraineeConfig(nonstationary_fraction=self.nonstationary_fraction)
        SelectionConfig(criterion=self.selection)
        if not (isinstance(self.members, int) and 1 <= self.members <= MAX_TOGETHER):
            raise ValueError(f"GeneralistRecipe.members must be an integer in [1, {MAX_TOGETHER}], got "
                             f"{self.members!r}")

    def env_kwargs(self) -> dict:
        """The training environment's settings this recipe sets (over :func:`generalist_env`'s)."""
        kw = {"observation": self.observation, "safety": self.behind_layers,
              "nonstationary_fraction": self.nonstationary_fraction, "cut_cost": self.cut_cost,
              "swing_cost": self.swing_cost}
        if self.violation_excess is not None:
            kw["violation_excess"] = self.violation_excess
        if self.violation_penalty is not None:
            kw["violation_penalty"] = self.violation_penalty
        return kw


def main_job_recipe(per_case: bool = False) -> GeneralistRecipe:
    """The recipe ``dualtrain reproduce`` trains by default: :data:`MAIN_JOB_MEMBERS` generalists with the swing cost
    :data:`MAIN_JOB_SWING_COST`, the rest the paper's way; per case, the paper's way (one agent each)."""
    if per_case:
        return GeneralistRecipe()
    return GeneralistRecipe(members=MAIN_JOB_MEMBERS, swing_cost=MAIN_JOB_SWING_COST)


def generalist_env(**kwargs) -> EngagementEnv:
    """The environment the generalist trains on: a distribution of trainees, its reward settings, no safety layers."""
    opts = {"trainee": "distribution", "safety": False, "violation_penalty": GENERALIST_VIOLATION_PENALTY,
            "violation_excess": GENERALIST_VIOLATION_EXCESS,
            "reward_length_unit": GENERALIST_LENGTH_UNIT, "roughness_power": GENERALIST_ROUGHNESS_POWER, **kwargs}
    return EngagementEnv(**opts)


VALIDATION_SEED = 10_000
"""Seeds of the generalist's validation trainees start here (training episodes use seeds 0, 1, …)."""

VALIDATION_OMEGAS = (0.35, 0.45, 0.55, 0.65, 0.75, 0.85, 0.95)
"""ω* of the generalist's validation trainees, each against the expert and against a desired trajectory."""


def validation_envs(seed: int = 0, observation: str = "paper", safety: bool = False) -> list[EngagementEnv]:
    """Held-out trainees from the generalist's own distribution (never the seven cases it is reported on).

    One trainee per ω* in ``VALIDATION_OMEGAS`` for each reference kind; the
    task, threshold, roughness and noise are drawn from their own seeds; the agent observes them as it
    trains (``observation``), behind the default layers with ``safety``.
    """
    envs = []
    for j, fraction in enumerate((0.0, 1.0)):
        for i, w in enumerate(VALIDATION_OMEGAS):
            envs.append(generalist_env(omega_range=(w, w), desired_fraction=fraction, observation=observation,
                                       safety=safety, seed=VALIDATION_SEED + 1000 * seed + 10 * j + i))
    return envs


def episodes_for(per_case: bool, quick: bool) -> int:
    """Training episodes: the paper's 200 per case; the generalist gets more (it must learn every case)."""
    if per_case:
        return 60 if quick else 200
    return 80 if quick else 300


def _regulate_case(agent, case: str, runs: int, steps: int, seed: int, baselines: bool = True
                   ) -> tuple[list, list, dict]:
    env = EngagementEnv(scenario=case, safety=True)
    traces = [regulate(agent, env, steps, seed=seed + 1000 * r) for r in range(runs)]
    bounds = env.window_bounds
    agent_metrics = [trace_metrics(t, bounds) for t in traces]
    measured = {name: met.as_dict() for name, (_, met) in
                compare(None, env, steps, seed, traces[0].initial_omega).items()} if baselines else {}
    base = EngagementEnv(scenario=case, safety=False)
    base.reset(seed=seed, options={"initial_omega": base.scenario.max_authority})
    without = []
    for _ in range(steps):
        _, _, term, trunc, info = base.step(np.array([1.0], np.float32))
        without.append(info["deviation"])
        if term or trunc:
            break
    engagement = {
        "efficiency": float(np.mean([m.efficiency for m in agent_metrics])),
        "bound_mean": float(np.mean([m.bound_mean for m in agent_metrics])),
        "mean_authority": float(np.mean([m.mean_authority for m in agent_metrics])),
        "guard_samples": int(sum(m.guard_samples for m in agent_metrics)),
        "interventions": int(sum(m.interventions for m in agent_metrics)),
        "decision_variability": float(np.mean([m.decision_variability for m in agent_metrics])),
        "baselines": measured,
    }
    return traces, without, engagement


def score_case(agent, case: str, runs: int = 10, steps: int = 200, seed: int = 0, baselines: bool = True,
               reward: RewardConfig | None = None) -> tuple[dict, list, list]:
    """Regulate one case from ``runs`` random starts behind the layers and score it against ω*.

    Returns the case's row of ``results.json`` (ω* and the agent's decisions, their largest error and their
    mean's signed one, the constant the agent's training reward pays most for on the case's trainee
    (:func:`rl.optimum.reward_optimum`, for ``reward``, the training's; default the generalist's,
    :func:`generalist_reward`) and the decisions' largest distance from it, the final RMSE/ε, violations
    with and without the agent, its engagement efficiency and the baselines' on the same trainee,
    :mod:`rl.baselines`), the regulation traces, and the deviations of the session without the agent (ω = ζ,
    no layers).
    """
    sc = get_scenario(case)
    traces, without, engagement = _regulate_case(agent, sc.name, runs, steps, seed, baselines)
    conv = np.array([t.converged for t in traces])
    final = np.array([t.deviation[-max(1, len(t.deviation) // 4):].max() for t in traces]) / sc.rmse_limit
    w_star = optimal_engagement(sc)
    w_reward = reward_optimal_engagement(sc, reward if reward is not None else generalist_reward())
    row = {
        "case": sc.name,
        "reference": sc.reference,
        "rmse_limit": sc.rmse_limit,
        "rmse_limit_cm": sc.rmse_limit * 100,
        "target_skill": sc.target_skill,
        "measured_skill": float(sc.generate().measured_skill),
        "online_skill": float(np.mean([t.skill[-1] for t in traces])),
        "paper_omega": sc.paper_omega,
        "omega_star": w_star,
        "agent_omega_mean": float(conv.mean()),
        "agent_omega_std": float(conv.std()),
        "agent_omega_error": float(np.abs(conv - w_star).max()),
        "agent_omega_bias": float(conv.mean() - w_star),
        "reward_optimum": w_reward,
        "agent_reward_error": float(np.abs(conv - w_reward).max()),
        "final_rmse_over_limit": float(final.max()),
        "violations": int(sum(t.violations for t in traces)),
        "violations_without_agent": int(sum(d > sc.rmse_limit * (1 + 1e-9) for d in without)),
        "runs": runs,
        "steps": steps,
        "settled_runs": int(sum(t.settled() for t in traces)),
        **engagement,
    }
    return row, traces, without


def _training_env(recipe: GeneralistRecipe, env_kwargs: dict | None) -> EngagementEnv:
    return generalist_env(**{**recipe.env_kwargs(), **(env_kwargs or {})})


def generalist_reward(recipe: GeneralistRecipe | None = None, env_kwargs: dict | None = None) -> RewardConfig:
    """The reward :func:`train_generalist` trains on for this ``recipe`` and these ``env_kwargs``."""
    return _training_env(recipe or GeneralistRecipe(), env_kwargs).config.reward


def train_generalist(cfg: DDPGConfig, episodes: int, seed: int = 0, *, steps: int | None = None,
                     log_csv=None, progress: bool = True, env_kwargs: dict | None = None, select: bool = True,
                     recipe: GeneralistRecipe | None = None, reset_threads: int | None = None):
    """Train the generalist over the trainee distribution and keep its best validated snapshot.

    Returns the training result (its agent holds the chosen snapshot) and the selection's record
    (the chosen episode, its validation errors and every evaluation).  ``env_kwargs`` override the
    training environment's settings (e.g. ``violation_penalty``), over the ``recipe``'s (default: the paper's
    way, :class:`GeneralistRecipe`); the validation trainees take its observation.  ``select=False`` keeps the
    last snapshot (the record then names the last episode and no errors).  The recipe's ``selection``:
    "omega", nearest ω* without the layers (the paper's cases' measure), or "engagement", η less the layers'
    cuts behind the default layers.

    With ``recipe.members`` > 1 the generalists of :func:`member_seeds` train together (one batched learning step;
    with the compiled step, ``cfg.fused_step``, each member is to the bit the agent its seed trains alone; with
    torch's, to float rounding), each keeps its own validated snapshot, and the result's
    agent is their median (:class:`rl.ensemble.MedianEnsemble`; ``members`` holds each one's result); the record's
    ``episode`` is then the members' chosen episodes, its errors the worst and the mean over the members, and
    ``members`` each one's own record. ``reset_threads`` caps the threads that draw the members' trainees at an
    episode's start (None: :data:`rl.training.RESET_THREADS`; 1 in a process that has one core of its own).
    """
    recipe = recipe or GeneralistRecipe()
    if recipe.members > 1:
        return _train_together(cfg, episodes, seed, steps=steps, log_csv=log_csv, progress=progress,
                               env_kwargs=env_kwargs, select=select, recipe=recipe, reset_threads=reset_threads)
    env = _training_env(recipe, env_kwargs)
    if not select:
        res = train(env, cfg, episodes=episodes, steps=steps, seed=seed, log_csv=log_csv, progress=progress,
                    desc="training generalist")
        return res, _selection_record(None, [], episodes)
    selector = _selector(seed, env.config.observation, recipe.selection, episodes, cfg)
    try:
        res = train(env, cfg, episodes=episodes, steps=steps, seed=seed, log_csv=log_csv, progress=progress,
                    desc="training generalist", callback=selector)
        chosen = selector.finish(res.agent, episodes)
    finally:
        if isinstance(selector, BackgroundSelector):
            selector.close()
    return res, _selection_record(chosen, selector.history, episodes)


def _selector(seed: int, observation: str, criterion: str, episodes: int, cfg: DDPGConfig):
    """The selection of seed ``seed``'s snapshot: on the CPU its evaluations run in a second process while training
    goes on (the same evaluations, the same choice as PolicySelector's: rl.background_selection). A training too
    short to evaluate any snapshot before its last (``episodes`` ≤ the first evaluation) has nothing to overlap
    with: its one evaluation runs here, without starting an interpreter for it."""
    make = partial(validation_envs, seed, observation, safety=criterion == "engagement")
    sel_cfg = SelectionConfig(start=max(10, episodes // 3), criterion=criterion)
    on_cpu = str(cfg.device).split(":")[0] == "cpu"
    if on_cpu and episodes > sel_cfg.start:
        return BackgroundSelector(make, sel_cfg)
    return PolicySelector(make(), sel_cfg)


def _selection_record(chosen, history, episodes: int) -> dict:
    """The selection's record: the chosen snapshot's episode and validation errors, and every evaluation (without
    a selection: the last episode and no errors)."""
    if chosen is None:
        return {"episode": episodes, "validation_worst_error": None, "validation_mean_error": None,
                "validation_score": None, "validation_violations": None, "evaluations": []}
    return {"episode": chosen.episode, "validation_worst_error": chosen.worst, "validation_mean_error": chosen.mean,
            "validation_score": chosen.score, "validation_violations": chosen.violations,
            "evaluations": [{"episode": e.episode, "score": e.score, "worst_error": e.worst, "mean_error": e.mean}
                            for e in history]}


def _train_together(cfg: DDPGConfig, episodes: int, seed: int, *, steps, log_csv, progress: bool,
                    env_kwargs: dict | None, select: bool, recipe: GeneralistRecipe, reset_threads: int | None):
    """:func:`train_generalist` for ``recipe.members`` generalists at once (see there)."""
    import csv
    from pathlib import Path

    from tqdm.auto import tqdm

    from .batched import BatchedDDPG
    from .ensemble import MedianEnsemble
    from .training import LOG_COLUMNS, EpisodeLog, TrainResult, algorithm1

    seeds = member_seeds(seed, recipe.members)
    envs = [_training_env(recipe, env_kwargs) for _ in seeds]
    batched = BatchedDDPG(seeds, int(np.prod(envs[0].observation_space.shape)), 1, cfg,
                          kernel="auto" if cfg.fused_step else "torch")  # the learning step the config names
    members = [TrainResult(agent=a) for a in batched.agents]
    selectors, fh = [], None
    try:
        for s in seeds if select else ():  # each appended as it starts: an error in the next still closes it
            selectors.append(_selector(s, envs[0].config.observation, recipe.selection, episodes, cfg))
        if log_csv is not None:  # each member's episodes as they end, the member named by its seed
            Path(log_csv).parent.mkdir(parents=True, exist_ok=True)
            fh = open(log_csv, "w", newline="")
            out = csv.writer(fh)
            out.writerow(("seed", *LOG_COLUMNS))

        def on_episode(ep: int, runs) -> None:
            for j, run in enumerate(runs):
                rec = EpisodeLog.of(ep + 1, run)
                members[j].episodes.append(rec)
                if fh is not None:
                    out.writerow([seeds[j], *rec.csv_row()])
                if selectors:
                    selectors[j](rec, batched.agents[j])
            if fh is not None:
                fh.flush()

        bar = tqdm(range(episodes), desc=f"training {len(seeds)} generalists", disable=not progress, unit="ep")
        clock = algorithm1(envs, batched.agents, batched.update, episodes=bar, steps=steps, seeds=batched.seeds,
                           on_episode=on_episode, overlap=batched, reset_threads=reset_threads)
        chosen = [sel.finish(a, episodes) for sel, a in zip(selectors, batched.agents)]
    finally:
        batched.close()
        for sel in selectors:
            if isinstance(sel, BackgroundSelector):
                sel.close()
        if fh is not None:
            fh.close()
    if select:
        records = [{"seed": s, **_selection_record(c, sel.history, episodes)}
                   for s, c, sel in zip(seeds, chosen, selectors)]
    else:
        records = [{"seed": s, **_selection_record(None, [], episodes)} for s in seeds]
    res = TrainResult(agent=MedianEnsemble([m.agent for m in members]), episodes=members[0].episodes,
                      env_seconds=clock.env, reset_seconds=clock.reset, learn_seconds=clock.learn, members=members)
    over = {}  # the members' validation errors: the worst, the means, all windows over ε
    if select:
        over = {"validation_worst_error": max(r["validation_worst_error"] for r in records),
                "validation_mean_error": float(np.mean([r["validation_mean_error"] for r in records])),
                "validation_score": float(np.mean([r["validation_score"] for r in records])),
                "validation_violations": sum(r["validation_violations"] for r in records)}
    selection = {**_selection_record(None, [], episodes), **over, "episode": [r["episode"] for r in records],
                 "members": records}
    return res, selection
