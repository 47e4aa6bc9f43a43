"""``dualtrain reproduce``: the paper's seven cases — train, regulate from 10 random starts, tabulate, plot.

The training recipe (DDPG's settings, the generalist, its validation trainees, scoring one case) is the
agent's, :mod:`rl.reproduce`; this module runs the main job on it: it trains the generalist (or one agent per
case, ``per_case``: the paper's 200 episodes × 200 steps), scores the seven cases, the held-out
non-stationary trainees and the layers' table in parallel cells, and writes ``results.json``, ``results.md``,
the checkpoints and the figures.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict
from functools import partial
from pathlib import Path

from rl.ceiling import STACKS, layers_table, score_trainee, summarize_layers
from rl.ddpg import DDPGConfig
from rl.ensemble import ENSEMBLE_MANIFEST
from rl.env import EngagementEnv
from rl.optimum import optimal_engagement
from rl.reproduce import (
    BUILT_IN_RIG,
    GENERALIST_VIOLATION_EXCESS,
    GENERALIST_VIOLATION_PENALTY,
    TRAINING_CONFIG,
    GeneralistRecipe,
    episodes_for,
    generalist_reward,
    main_job_recipe,
    members_metadata,
    score_case,
    train_generalist,
)
from rl.training import train
from shared_control import SCENARIOS, get_scenario
from shared_control.argtypes import summary_json
from shared_control.nonstationary import heldout_trainees

from .executor import EngineConfig, run_cells
from .figures import plot_against_bound, plot_deviation, plot_regulation, plot_training
from .heldout import HELDOUT_COUNT, markdown_table, score_nonstationary, summarize

__all__ = ["reproduce", "recipe_text"]


def _score_cell(cell, runs: int, steps: int, seed: int):
    """One case (its row, traces and deviations without the agent, and its trajectory figure's series from the
    scenario the worker generated to score it), one held-out trainee (its row, first), or the layers' table of
    one held-out trainee (every stack × proposal: :mod:`rl.ceiling`)."""
    kind, what, policy, *reward = cell
    if kind == "case":
        from dualtrain.plotting import scenario_series

        row, traces, without = score_case(policy, what, runs, steps, seed, reward=reward[0] if reward else None)
        return row, traces, without, scenario_series(get_scenario(what), omega=row["omega_star"],
                                                     omega_name="the optimal constant ω*")
    if kind == "layers":
        return score_trainee(what, steps, seed)
    return score_nonstationary(policy, [what], steps=steps, seed=seed)


def reproduce(out: str | os.PathLike = "results", *, quick: bool = False, per_case: bool = False,
              cases: list[str] | None = None, seed: int = 0, runs: int = 10, steps: int = 200,
              progress: bool = True, force: bool = False, episodes: int | None = None,
              workers: int | None = None, recipe: GeneralistRecipe | None = None,
              learning_step: str = "compiled") -> dict:
    """Run the main job and write ``results.json``, ``results.md``, the checkpoints and the figures into ``out``.

    ``episodes`` overrides the training length of :func:`episodes_for`; ``runs``
    and ``steps`` set the regulation (Algorithm 2) per case; ``workers`` the processes that score
    the cases and the held-out trainees (default: the cores; the results do not depend on it).
    ``recipe`` says how the agent is trained and selected (default the paper's way,
    :func:`rl.reproduce.main_job_recipe`: five generalists trained together with a swing cost and deployed as
    their median; per case, one agent each, and the recipe's observation, layers and costs).
    ``learning_step``: ``compiled`` (:mod:`rl.fused`, the default) or ``torch`` (``DDPGConfig.fused_step``;
    results.json's ``ddpg`` records it).
    """
    recipe = recipe or main_job_recipe(per_case)
    if learning_step not in ("compiled", "torch"):
        raise ValueError(f"learning_step must be 'compiled' or 'torch', got {learning_step!r}")
    if per_case and (recipe.nonstationary_fraction > 0 or recipe.selection != "omega" or recipe.members > 1):
        raise ValueError("--per-case trains each case on its own stationary trainee and keeps its last snapshot: "
                         "--nonstationary-fraction, --selection and --members apply to the generalist only")
    t_start = time.perf_counter()
    out = Path(out)
    names = [get_scenario(c).name for c in (cases or list(SCENARIOS))]
    if (out / "results.json").exists() and not force:
        raise FileExistsError(f"{out / 'results.json'} exists; use --force to replace the results")
    out.mkdir(parents=True, exist_ok=True)
    (out / "figures").mkdir(exist_ok=True)
    cfg = DDPGConfig(**{**asdict(TRAINING_CONFIG), "seed": seed, "fused_step": learning_step == "compiled"})
    if episodes is not None and (int(episodes) != episodes or episodes < 1):
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    episodes = int(episodes) if episodes is not None else episodes_for(per_case, quick)
    agents, logs, rewards = {}, {}, {}  # each case's agent, its training, and the reward it trained on
    selection = None
    if per_case:
        _remove_other_layout(out, ensemble=False, per_case=True)
        for case in names:
            own = {k: v for k, v in recipe.env_kwargs().items() if k != "nonstationary_fraction"}
            env = EngagementEnv(scenario=case, **own)
            rewards[case] = env.config.reward
            res = train(env, cfg, episodes=episodes, seed=seed, log_csv=out / f"training_{case}.csv",
                        progress=progress, desc=f"training {case}")
            agents[case] = res.agent
            logs[case] = res
            res.agent.save(out / f"agent_{case}.safetensors", {"case": case, "trainee": f"case {case}",
                                                                 "episodes": str(episodes), "seed": str(seed),
                                                                 "rig": BUILT_IN_RIG,
                                                                 "reward": json.dumps(asdict(rewards[case]))},
                           overwrite=True)
            plot_training(out / "figures" / f"training_{case}.png", res.episodes,
                          f"Case {case}: training (Algorithm 1)", optimal_engagement(case))
    else:
        res, selection = train_generalist(cfg, episodes, seed, log_csv=out / "training_generalist.csv",
                                          progress=progress, recipe=recipe)
        trained_on = generalist_reward(recipe)
        about = {"trainee": "distribution", "episodes": str(episodes), "rig": BUILT_IN_RIG,
                 "recipe": json.dumps(asdict(recipe)), "reward": json.dumps(asdict(trained_on))}  # (not the rig's)
        _remove_other_layout(out, ensemble=bool(res.members))
        if res.members:  # an ensemble: a folder of the members' checkpoints and its manifest
            seeds = [r["seed"] for r in selection["members"]]
            res.agent.save(out / "agent_generalist", {**about, "seeds": ",".join(map(str, seeds)),
                                                      "selected_episodes": ",".join(map(str, selection["episode"]))},
                           overwrite=True, member_metadata=members_metadata(selection))
            for s_, m, ep in zip(seeds, res.members, selection["episode"]):
                plot_training(out / "figures" / f"training_generalist_seed{s_}.png", m.episodes,
                              f"Generalist seed {s_}, one of {len(seeds)} trained together (Algorithm 1)",
                              selected=ep)
        else:
            res.agent.save(out / "agent_generalist.safetensors",
                           {**about, "selected_episode": str(selection["episode"]), "seed": str(seed)}, overwrite=True)
            plot_training(out / "figures" / "training_generalist.png", res.episodes,
                          "Generalist: training over a distribution of trainees (Algorithm 1)",
                          selected=selection["episode"])
        for case in names:
            agents[case] = res.agent
            logs[case] = res
            rewards[case] = trained_on
    rows, traces_by_case, with_agent, without_agent = [], {}, {}, {}
    # every case, and the held-out trainees (the generalist), scored in parallel by frozen numpy copies of the
    # actors (the arithmetic the agent acts with on the CPU, so the same decisions)
    models = [] if per_case else heldout_trainees(HELDOUT_COUNT, seed)
    cells = [("case", case, agents[case].numpy_policy(), rewards[case]) for case in names]
    cells += [("heldout", m, next(iter(agents.values())).numpy_policy()) for m in models]
    cells += [("layers", m, None) for m in models]  # what each stack leaves, whatever is proposed
    scored = run_cells(partial(_score_cell, runs=runs, steps=steps, seed=seed), cells, EngineConfig(workers=workers),
                       progress=progress, desc="regulating")
    series = {}
    for case, (row, traces, without, series[case]) in zip(names, scored[: len(names)]):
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
    from dualtrain.plotting import plot_trajectories

    for case in names:  # (the series from the worker that scored the case: no scenario generated again here)
        plot_trajectories(out / "figures" / f"trajectories_{case}.png", **series[case], overwrite=True)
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
        "recipe": asdict(recipe),
    }
    layers = {"stacks": {k: list(v) if v else [] for k, v in STACKS.items()}, "rows": layer_rows,
              "summary": summarize_layers(layer_rows) if layer_rows else []}
    doc = {"cases": rows, "nonstationary": {"trainees": held_rows, "summary": held_summary}, "layers": layers,
           "meta": meta}
    (out / "results.json").write_text(summary_json(doc, indent=2))
    (out / "results.md").write_text(_markdown(rows, meta, held_rows, held_summary, layers["summary"]))
    return doc


def _remove_other_layout(out: Path, ensemble: bool, per_case: bool = False) -> None:
    """Before the agents are saved (the results they replace were allowed to go: a fresh folder or ``--force``):
    remove what an earlier run of another layout left, so that no checkpoint, log or figure in ``out`` is one that
    ``results.json`` does not describe (one generalist: ``agent_generalist.safetensors`` and its training figure;
    an ensemble: the folder ``agent_generalist/`` and one figure per member; per case: each case's checkpoint, log
    and figure). ``per_case``: the agents are the cases' own, and every generalist's file goes."""
    import shutil

    def drop_ensemble() -> None:  # only a folder that holds our manifest, never through a link
        folder = out / "agent_generalist"
        if (folder / ENSEMBLE_MANIFEST).is_file() and not folder.is_symlink():
            shutil.rmtree(folder)

    for fig in (out / "figures").glob("training_generalist_seed*.png"):
        fig.unlink()
    if per_case:
        for old in (out / "agent_generalist.safetensors", out / "figures" / "training_generalist.png",
                    out / "training_generalist.csv"):
            old.unlink(missing_ok=True)
        drop_ensemble()
        return
    for case in SCENARIOS:  # a per-case run's agents
        for old in (out / f"agent_{case}.safetensors", out / f"training_{case}.csv",
                    out / "figures" / f"training_{case}.png"):
            old.unlink(missing_ok=True)
    if ensemble:
        for old in (out / "agent_generalist.safetensors", out / "figures" / "training_generalist.png"):
            old.unlink(missing_ok=True)
    else:
        drop_ensemble()


def recipe_text(recipe: dict) -> str:
    """How the agent was trained, in words, from its recipe's fields."""
    generalists = (f"the generalist's reward (penalty {GENERALIST_VIOLATION_PENALTY:g} per unit of "
                   f"{GENERALIST_VIOLATION_EXCESS} excess, Δ in dm)")
    if not recipe or recipe == asdict(GeneralistRecipe()):
        return f"the paper's way: Algorithm 1 without the layers, the paper's observation, {generalists}"
    parts = ["behind the default layers" if recipe.get("behind_layers") else "without the layers",
             f"the {recipe.get('observation', 'paper')} observation"]
    if recipe.get("nonstationary_fraction"):
        parts.append(f"{recipe['nonstationary_fraction']:.0%} of its trainees non-stationary")
    if recipe.get("cut_cost") or recipe.get("swing_cost"):
        parts.append(f"a cut cost {recipe.get('cut_cost', 0):g} and a swing cost {recipe.get('swing_cost', 0):g}")
    if recipe.get("violation_excess") is not None or recipe.get("violation_penalty") is not None:
        penalty = recipe.get("violation_penalty")
        excess = recipe.get("violation_excess") or GENERALIST_VIOLATION_EXCESS
        parts.append(f"the violation penalty {GENERALIST_VIOLATION_PENALTY if penalty is None else penalty:g} per "
                     f"unit of {excess} excess")
    else:
        parts.append(generalists)
    chosen = "engagement behind the layers" if recipe.get("selection") == "engagement" else "nearness to ω*"
    k = int(recipe.get("members") or 1)
    parts.append(f"its snapshot chosen by {chosen}" if k == 1 else
                 f"each one's snapshot chosen by {chosen}; the median of {k} generalists trained together (seeds "
                 f"{k}·s … {k}·s + {k - 1} for seed s)")
    return ", ".join(parts)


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
        f"Trained {recipe_text(meta.get('recipe') or {})}.",
        "",
        "| case | ε (cm) | target Φ_Δ | measured Φ_Δ | paper ω | ω* | the reward's optimum | agent ω (mean ± sd) | "
        "max abs(ω − ω*) | max abs(ω − the reward's optimum) | final RMSE/ε | violations | violations without agent |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['rmse_limit_cm']:.2f} | {r['target_skill']:.2f} | {r['measured_skill']:.3f} | "
            f"{r['paper_omega']:.2f} | {r['omega_star']:.3f} | {r['reward_optimum']:.3f} | "
            f"{r['agent_omega_mean']:.3f} ± {r['agent_omega_std']:.3f} | "
            f"{r['agent_omega_error']:.3f} | {r['agent_reward_error']:.3f} | {r['final_rmse_over_limit']:.3f} | "
            f"{r['violations']} | {r['violations_without_agent']} |"
        )
    lines += ["", "ω* is the analytic optimum (see the docs) for the case's stationary trainee: the largest constant ω "
              "whose every window stays within ε. The reward's optimum is the constant the reward the agent trained "
              "on pays most for on the same trainee, without the layers (`rl.optimum.reward_optimum`): above ω* "
              "where the trainee's windows spread, because a few windows over ε cost that reward less than every "
              "other window gains. Measured Φ_Δ is the offline assessment (Kalman filter + RTS smoother) of the "
              "synthetic trainee. Figures: `figures/`.", ""]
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
