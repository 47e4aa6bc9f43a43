"""``dualtrain reproduce``: the paper's seven cases — train, regulate from 10 random starts, tabulate, plot.

By default one *generalist* agent is trained over a distribution of trainees
(optimal authority 0.3–1.0, skills across the range, the paper's thresholds)
and deployed on all seven cases without retraining, as the paper loads its
trained model into scenarios II and III.  The generalist deployed is the
training snapshot that did best on 14 validation trainees drawn from the
same distribution with seeds of their own (:func:`validation_envs`, scored by
a trimmed mean of their errors,
:class:`rl.selection.PolicySelector`): DDPG's last snapshot is good or bad by
luck of the seed.  ``per_case`` trains one agent per case for the paper's
200 episodes × 200 steps.

Agents are trained on the MDP without the safety layers (the violation
penalty of the reward teaches the limit) and deployed behind the predictive
filter and the budget guard, which then guarantee the limit whatever the agent
proposes.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict
from functools import partial
from pathlib import Path

import numpy as np

from shared_control import SCENARIOS, get_scenario
from shared_control.argtypes import summary_json
from shared_control.executor import EngineConfig, run_cells
from shared_control.nonstationary import heldout_trainees
from shared_control.rig import RigProfile

from .baselines import compare, trace_metrics
from .ceiling import STACKS, layers_table, score_trainee, summarize_layers
from .ddpg import DDPGConfig
from .env import EngagementEnv
from .figures import plot_against_bound, plot_deviation, plot_regulation, plot_training
from .heldout import HELDOUT_COUNT, markdown_table, score_nonstationary, summarize
from .optimum import optimal_engagement
from .selection import PolicySelector, SelectionConfig
from .training import regulate, train

__all__ = ["reproduce", "TRAINING_CONFIG", "GENERALIST_VIOLATION_PENALTY", "GENERALIST_LENGTH_UNIT",
           "GENERALIST_ROUGHNESS_POWER", "generalist_env",
           "episodes_for", "validation_envs", "VALIDATION_SEED", "VALIDATION_OMEGAS", "score_case", "train_generalist"]

TRAINING_CONFIG = DDPGConfig(ou_sigma=0.1, noise_decay=0.97, noise_min=0.02, reward_scale=0.1)
"""Table I's DDPG, with OU exploration σ = 0.1 decaying 3 % per episode (the paper does not give σ) and
rewards scaled by 0.1 for learning (why: docs/equations.md, the choices the paper leaves open)."""


GENERALIST_VIOLATION_PENALTY = 2.0
"""The generalist's training penalty per unit of excess over ε (the per-case default is 20): a stiff one
keeps one agent far below ω* across a distribution of trainees (the measurements: docs/equations.md)."""

GENERALIST_LENGTH_UNIT = 0.1
"""Length unit of Δ in the generalist's training reward (m): dm instead of the paper's cm, which flattens the
reward's slope near ω* at the larger thresholds; the optimum is the same ω* (docs/equations.md)."""


GENERALIST_ROUGHNESS_POWER = 2.0
"""The generalist's draw of the trainees' roughness, θ = 0.12·u² (u uniform): a uniform θ left skilled trainees
(Φ_Δ > 0.85, as case I-1's 0.92) to one draw in twelve, and the agent overshot ω* on them (docs/results.md)."""


#: What the main job's checkpoints record as their rig: the built-in settings they were trained at.
_BUILT_IN_RIG = json.dumps(RigProfile().as_dict())


def generalist_env(**kwargs) -> EngagementEnv:
    """The environment the generalist trains on: a distribution of trainees, its reward settings, no safety layers."""
    opts = {"trainee": "distribution", "safety": False, "violation_penalty": GENERALIST_VIOLATION_PENALTY,
            "reward_length_unit": GENERALIST_LENGTH_UNIT, "roughness_power": GENERALIST_ROUGHNESS_POWER, **kwargs}
    return EngagementEnv(**opts)


VALIDATION_SEED = 10_000
"""Seeds of the generalist's validation trainees start here (training episodes use seeds 0, 1, …)."""

VALIDATION_OMEGAS = (0.35, 0.45, 0.55, 0.65, 0.75, 0.85, 0.95)
"""ω* of the generalist's validation trainees, each against the expert and against a desired trajectory."""


def validation_envs(seed: int = 0) -> list[EngagementEnv]:
    """Held-out trainees from the generalist's own distribution (never the seven cases it is reported on).

    One trainee per ω* in ``VALIDATION_OMEGAS`` for each reference kind; the
    task, threshold, roughness and noise are drawn from their own seeds.
    """
    envs = []
    for j, fraction in enumerate((0.0, 1.0)):
        for i, w in enumerate(VALIDATION_OMEGAS):
            envs.append(generalist_env(omega_range=(w, w), desired_fraction=fraction,
                                       seed=VALIDATION_SEED + 1000 * seed + 10 * j + i))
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


def score_case(agent, case: str, runs: int = 10, steps: int = 200, seed: int = 0, baselines: bool = True
               ) -> tuple[dict, list, list]:
    """Regulate one case from ``runs`` random starts behind the layers and score it against ω*.

    Returns the case's row of ``results.json`` (ω* and the agent's decisions, their largest error, the
    final RMSE/ε, violations with and without the agent, its engagement efficiency and the baselines'
    on the same trainee, :mod:`rl.baselines`), the regulation traces, and the deviations of the session
    without the agent (ω = ζ, no layers).
    """
    sc = get_scenario(case)
    traces, without, engagement = _regulate_case(agent, sc.name, runs, steps, seed, baselines)
    conv = np.array([t.converged for t in traces])
    final = np.array([t.deviation[-max(1, len(t.deviation) // 4):].max() for t in traces]) / sc.rmse_limit
    w_star = optimal_engagement(sc)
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
        "final_rmse_over_limit": float(final.max()),
        "violations": int(sum(t.violations for t in traces)),
        "violations_without_agent": int(sum(d > sc.rmse_limit * (1 + 1e-9) for d in without)),
        "runs": runs,
        "steps": steps,
        "settled_runs": int(sum(t.settled() for t in traces)),
        **engagement,
    }
    return row, traces, without


def train_generalist(cfg: DDPGConfig, episodes: int, seed: int = 0, *, steps: int | None = None,
                     log_csv=None, progress: bool = True, env_kwargs: dict | None = None, select: bool = True):
    """Train the generalist over the trainee distribution and keep its best validated snapshot.

    Returns the training result (its agent holds the chosen snapshot) and the selection's record
    (the chosen episode, its validation errors and every evaluation).  ``env_kwargs`` override the
    training environment's settings (e.g. ``violation_penalty``), not the validation trainees'.
    ``select=False`` keeps the last snapshot (the record then names the last episode and no errors).
    """
    env = generalist_env(**(env_kwargs or {}))
    if not select:
        res = train(env, cfg, episodes=episodes, steps=steps, seed=seed, log_csv=log_csv, progress=progress,
                    desc="training generalist")
        return res, {"episode": episodes, "validation_worst_error": None, "validation_mean_error": None,
                     "validation_score": None, "validation_violations": None, "evaluations": []}
    selector = PolicySelector(validation_envs(seed), SelectionConfig(start=max(10, episodes // 3)))
    res = train(env, cfg, episodes=episodes, steps=steps, seed=seed, log_csv=log_csv, progress=progress,
                desc="training generalist", callback=selector)
    chosen = selector.finish(res.agent, episodes)
    selection = {"episode": chosen.episode, "validation_worst_error": chosen.worst,
                 "validation_mean_error": chosen.mean, "validation_score": chosen.score,
                 "validation_violations": chosen.violations,
                 "evaluations": [{"episode": e.episode, "score": e.score, "worst_error": e.worst,
                                  "mean_error": e.mean} for e in selector.history]}
    return res, selection


def _score_cell(cell, runs: int, steps: int, seed: int):
    """One case (its row, traces and deviations without the agent), one held-out trainee (its row, first), or
    the layers' table of one held-out trainee (every stack × proposal: :mod:`rl.ceiling`)."""
    kind, what, policy = cell
    if kind == "case":
        return score_case(policy, what, runs, steps, seed)
    if kind == "layers":
        return score_trainee(what, steps, seed)
    return score_nonstationary(policy, [what], steps=steps, seed=seed)


def reproduce(out: str | os.PathLike = "results", *, quick: bool = False, per_case: bool = False,
              cases: list[str] | None = None, seed: int = 0, runs: int = 10, steps: int = 200,
              progress: bool = True, force: bool = False, episodes: int | None = None,
              workers: int | None = None) -> dict:
    """Run the main job and write ``results.json``, ``results.md``, the checkpoints and the figures into ``out``.

    ``episodes`` overrides the training length of :func:`episodes_for`; ``runs``
    and ``steps`` set the regulation (Algorithm 2) per case; ``workers`` the processes that score
    the cases and the held-out trainees (default: the cores; the results do not depend on it).
    """
    t_start = time.perf_counter()
    out = Path(out)
    names = [get_scenario(c).name for c in (cases or list(SCENARIOS))]
    if (out / "results.json").exists() and not force:
        raise FileExistsError(f"{out / 'results.json'} exists; use --force to replace the results")
    out.mkdir(parents=True, exist_ok=True)
    (out / "figures").mkdir(exist_ok=True)
    cfg = DDPGConfig(**{**asdict(TRAINING_CONFIG), "seed": seed})
    if episodes is not None and (int(episodes) != episodes or episodes < 1):
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    episodes = int(episodes) if episodes is not None else episodes_for(per_case, quick)
    agents, logs = {}, {}
    selection = None
    if per_case:
        for case in names:
            env = EngagementEnv(scenario=case, safety=False)
            res = train(env, cfg, episodes=episodes, seed=seed, log_csv=out / f"training_{case}.csv",
                        progress=progress, desc=f"training {case}")
            agents[case] = res.agent
            logs[case] = res
            res.agent.save(out / f"agent_{case}.safetensors", {"case": case, "trainee": f"case {case}",
                                                                 "episodes": str(episodes), "seed": str(seed),
                                                                 "rig": _BUILT_IN_RIG}, overwrite=True)
            plot_training(out / "figures" / f"training_{case}.png", res.episodes,
                          f"Case {case}: training (Algorithm 1)", optimal_engagement(case))
    else:
        res, selection = train_generalist(cfg, episodes, seed, log_csv=out / "training_generalist.csv",
                                          progress=progress)
        res.agent.save(out / "agent_generalist.safetensors", {"trainee": "distribution", "episodes": str(episodes),
                                                              "selected_episode": str(selection["episode"]),
                                                              "seed": str(seed), "rig": _BUILT_IN_RIG},
                       overwrite=True)
        plot_training(out / "figures" / "training_generalist.png", res.episodes,
                      "Generalist: training over a distribution of trainees (Algorithm 1)",
                      selected=selection["episode"])
        for case in names:
            agents[case] = res.agent
            logs[case] = res
    rows, traces_by_case, with_agent, without_agent = [], {}, {}, {}
    # every case, and the held-out trainees (the generalist), scored in parallel by frozen numpy copies of the
    # actors (the arithmetic the agent acts with on the CPU, so the same decisions)
    models = [] if per_case else heldout_trainees(HELDOUT_COUNT, seed)
    cells = [("case", case, agents[case].numpy_policy()) for case in names]
    cells += [("heldout", m, next(iter(agents.values())).numpy_policy()) for m in models]
    cells += [("layers", m, None) for m in models]  # what each stack leaves, whatever is proposed
    scored = run_cells(partial(_score_cell, runs=runs, steps=steps, seed=seed), cells, EngineConfig(workers=workers),
                       progress=progress, desc="regulating")
    for case, (row, traces, without) in zip(names, scored[: len(names)]):
        traces_by_case[case] = traces
        with_agent[case] = traces[0].deviation
        without_agent[case] = without
        rows.append(row)
    stars = {r["case"]: r["omega_star"] for r in rows}
    groups = {"I": [c for c in names if c.startswith("I-")], "II": [c for c in names if c.startswith("II-")],
              "III": [c for c in names if c.startswith("III-")]}
    figs = {}
    for label, fig_no in (("I", 15), ("II", 16), ("III", 17)):
        if groups[label]:
            figs[f"fig{fig_no}"] = str(plot_regulation(out / "figures" / f"fig{fig_no}_decisions_scenario_{label}.png",
                                                       {c: traces_by_case[c] for c in groups[label]}, stars,
                                                       f"Scenario {label}: decisions from 10 random starts"))
    figs["fig18"] = str(plot_deviation(out / "figures" / "fig18_deviation.png", with_agent, without_agent,
                                       {c: get_scenario(c).rmse_limit for c in names}))
    held_rows, held_summary, layer_rows = [], {}, []
    if models:  # the generalist on held-out non-stationary trainees, beside the baselines
        held = scored[len(names): len(names) + len(models)]
        layer_rows = [r for rows_ in scored[len(names) + len(models):] for r in rows_]
        held_rows = [rows_[0] for rows_, _ in held]
        held_summary = summarize(held_rows)
        figs["heldout"] = str(plot_against_bound(out / "figures" / "heldout_against_bound.png", held[0][1]))
    from shared_control.plotting import plot_scenario

    for case in names:
        plot_scenario(out / "figures" / f"trajectories_{case}.png", get_scenario(case),
                      omega=stars[case], overwrite=True, omega_name="the optimal constant ω*")
    runs = list({id(r): r for r in logs.values()}.values())  # the generalist's one run stands for every case
    meta = {
        "mode": "per-case" if per_case else "generalist",
        "quick": quick,
        "episodes": episodes,
        "steps_per_episode": 200,
        "seed": seed,
        "ddpg": asdict(cfg),
        "seconds": time.perf_counter() - t_start,
        "env_seconds": float(sum(r.env_seconds for r in runs)),
        "learn_seconds": float(sum(r.learn_seconds for r in runs)),
        "figures": figs,
        "selection": selection,
    }
    layers = {"stacks": {k: list(v) if v else [] for k, v in STACKS.items()}, "rows": layer_rows,
              "summary": summarize_layers(layer_rows) if layer_rows else []}
    doc = {"cases": rows, "nonstationary": {"trainees": held_rows, "summary": held_summary}, "layers": layers,
           "meta": meta}
    (out / "results.json").write_text(summary_json(doc, indent=2))
    (out / "results.md").write_text(_markdown(rows, meta, held_rows, held_summary, layers["summary"]))
    return doc


def _markdown(rows: list[dict], meta: dict, held_rows: list[dict] = (), held_summary: dict | None = None,
              layers: list[dict] = ()) -> str:
    """``results.md``: the cases' table, their engagement beside the baselines, and the held-out trainees."""
    lines = [
        "# Reproduction of the paper's seven cases",
        "",
        f"Mode: **{meta['mode']}**{' (quick)' if meta['quick'] else ''}, {meta['episodes']} training episodes × "
        f"{meta['steps_per_episode']} steps, seed {meta['seed']}; {meta['seconds']:.0f} s in all. Regulation "
        f"(Algorithm 2) from {rows[0]['runs'] if rows else 10} random initial ω, {rows[0]['steps'] if rows else 200} "
        "decisions each, behind the safety filter and guard.",
        "",
        "| case | ε (cm) | target Φ_Δ | measured Φ_Δ | paper ω | ω* | agent ω (mean ± sd) | max abs(ω − ω*) | "
        "final RMSE/ε | violations | violations without agent |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['rmse_limit_cm']:.2f} | {r['target_skill']:.2f} | {r['measured_skill']:.3f} | "
            f"{r['paper_omega']:.2f} | {r['omega_star']:.3f} | "
            f"{r['agent_omega_mean']:.3f} ± {r['agent_omega_std']:.3f} | "
            f"{r['agent_omega_error']:.3f} | {r['final_rmse_over_limit']:.3f} | {r['violations']} | "
            f"{r['violations_without_agent']} |"
        )
    lines += ["", "ω* is the analytic optimum (see the docs) for the case's stationary trainee; measured Φ_Δ is the "
              "offline assessment (Kalman filter + RTS smoother) of the synthetic trainee. Figures: `figures/`.", ""]
    if any(math.isnan(r["omega_star"]) for r in rows):
        lines.append("ω* is undefined where no constant ω keeps every window within ε.")
    lines += ["## Engagement against the clairvoyant bound", "",
              "η = Σ ω / Σ min(ζ, ε/d_k) per window, the agent (mean over its runs) and the baselines from the "
              "first run's start, every one behind the same layers.", "",
              "| case | mean bound | agent η | constant ζ η | constant ω* η | previous window η | agent decision "
              "variability | settled runs |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        b = r["baselines"]
        lines.append(f"| {r['case']} | {r['bound_mean']:.3f} | {r['efficiency']:.3f} | "
                     f"{b['constant ζ']['efficiency']:.3f} | {b['constant ω*']['efficiency']:.3f} | "
                     f"{b['previous window']['efficiency']:.3f} | {r['decision_variability']:.3f} | "
                     f"{r['settled_runs']}/{r['runs']} |")
    if held_rows:
        lines += ["", "## Held-out non-stationary trainees", "",
                  "Trainees whose error level changes while the session runs (the non-stationary models of the docs), "
                  "from seeds no training or selection draw uses; every policy behind the same layers, from ω = 0.",
                  ""] + markdown_table(held_rows, held_summary)
    if layers:
        lines += ["", "## What the safety layers leave", "",
                  "The same held-out trainees behind each stack with three proposals: always the maximum, the "
                  "clairvoyant bound b_k of each window (known only in hindsight) and the previous window's bound; "
                  "from ω = 0. Guard-cut samples: where the budget guard lowered ω; filter-held samples: where the "
                  "predictive filter held ω below the proposal (at a window's start or in a re-projection inside "
                  "it); interventions: windows whose proposal the filter changed at their start; Σ|Δω|: how much ω "
                  "moved inside a window, the mean over windows.", ""] + layers_table(layers)
    return "\n".join(lines) + "\n"
