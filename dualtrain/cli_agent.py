"""The agent's commands: ``train`` (Algorithm 1), ``regulate`` (Algorithm 2) and ``reproduce`` (the main job:
the paper's seven cases, their table and figures), and the environment flags they share.

Each command imports what it needs when it runs, so ``dualtrain --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from shared_control import argtypes
from shared_control.settings import DEFAULT_SETTINGS

from .cli_checks import names, rig_from_args
from .executor import engine_from_args

__all__ = ["cmd_train", "cmd_regulate", "cmd_reproduce", "add_env_args", "add_observation_arg", "add_recipe_args",
           "recipe_from_args"]


def _env_from_args(args: argparse.Namespace, safety: bool, rig=None):
    from dataclasses import replace

    from rl.env import TRAINEE_KINDS, EngagementEnv
    from shared_control import get_scenario

    rig = rig or rig_from_args(args)
    # ε: the flag (cm, converted here at the edge), else the rig's, else a built-in trainee's own
    eps = args.rmse_limit / 100.0 if args.rmse_limit is not None else rig.rmse_limit
    builtin = args.trainee in TRAINEE_KINDS or args.trainee.startswith("nonstationary:")
    if eps is None and builtin:
        eps = get_scenario(args.scenario).rmse_limit
    settings = None if eps is None else replace(rig.settings, rmse_limit=eps,
                                                workspace=tuple(args.workspace or rig.workspace_m))
    kw = dict(scenario=args.scenario, trainee=args.trainee, slave=args.slave or rig.slave, safety=safety,
              settings=settings, units=args.units or rig.units, columns=args.columns, holdout=args.holdout,
              split=args.split, feedback=getattr(args, "feedback", "decision"),
              observation=getattr(args, "observation", "paper"))
    if args.rig:  # the rig's reward
        kw.update(violation_penalty=rig.violation_penalty, reward_length_unit=rig.length_unit_m,
                  violation_excess=rig.violation_excess)
    elif args.trainee == "distribution":  # the generalist's reward settings, as `reproduce` trains it
        from rl.reproduce import GENERALIST_LENGTH_UNIT, GENERALIST_VIOLATION_EXCESS, GENERALIST_VIOLATION_PENALTY

        kw.update(violation_penalty=GENERALIST_VIOLATION_PENALTY, reward_length_unit=GENERALIST_LENGTH_UNIT,
                  violation_excess=GENERALIST_VIOLATION_EXCESS)
    if args.violation_penalty is not None:  # a flag wins
        kw["violation_penalty"] = args.violation_penalty
    if args.reward_unit is not None:
        kw["reward_length_unit"] = args.reward_unit
    kw.update(cut_cost=args.cut_cost, swing_cost=args.swing_cost)
    if args.violation_excess is not None:  # a flag wins
        kw["violation_excess"] = args.violation_excess
    return EngagementEnv(**kw)


def _rate_notes(env, agent_meta: dict | None = None) -> list[str]:
    """What a user must know about rates: a recording made at another rate than the run's (it is resampled), and an
    agent trained at another rate than it now decides at (its skill input is assessed at another rate)."""
    run = 1.0 / env.config.dt
    notes = [f"note: {Path(f).name} was recorded at {r:.6g} Hz and runs resampled to {run:.6g} Hz (a rig profile "
             f"with rate_hz = {r:.6g} runs it at its own rate)"
             for f, r in zip(getattr(env, "recording_files", []), env.recording_rates_hz) if abs(r - run) > 1e-6 * run]
    rig = (agent_meta or {}).get("rig")
    try:
        trained = float((json.loads(rig) if rig else {}).get("rate_hz", DEFAULT_SETTINGS.rate_hz))  # built-in: 1 kHz
    except (ValueError, TypeError, AttributeError):
        trained = None
    if trained is not None and abs(trained - run) > 1e-6 * run:
        notes.append(f"warning: the agent was trained at {trained:.6g} Hz and decides here at {run:.6g} Hz: its "
                     "skill input Φ_Δ is assessed at another rate than it learned; train it at this rate")
    return notes


def _trainee_source(args: argparse.Namespace, env) -> dict:
    """What a summary or checkpoint records of the trainee: the built-in case (only when the trainee is one of the
    built-in kinds: a recording has none), the ``--trainee`` given, and what it was (the case, the file, the kind)."""
    from rl.env import TRAINEE_KINDS

    builtin = args.trainee in TRAINEE_KINDS or args.trainee.startswith("nonstationary:")
    return {"scenario": args.scenario if builtin else None, "trainee": args.trainee,
            "trainee_label": _trainee_label(args, env)}


def _trainee_label(args: argparse.Namespace, env) -> str:
    """What the figures call the trainee: the case, the recording's file name, or the kind of trainee drawn."""
    if args.trainee in ("stationary", "learning"):
        return f"case {env.scenario.name}" + (" (learning trainee)" if args.trainee == "learning" else "")
    if args.trainee == "distribution" or args.trainee.startswith("nonstationary"):
        return f"a {args.trainee} trainee (seed {args.seed})"
    return Path(args.trainee).name


def cmd_train(args: argparse.Namespace) -> int:
    """``train``: Algorithm 1 on the chosen trainee; writes the checkpoint, the log, its figure and the summary."""
    from dataclasses import asdict

    out = Path(args.out)
    ckpt = out / "agent.safetensors"
    args.partial_outputs = argtypes.outputs("train", out)
    refused = argtypes.check_outputs(args.partial_outputs, args.force)  # before anything heavy is imported
    if refused:
        print(f"dualtrain train: {refused}", file=sys.stderr)
        return 2
    from dualtrain.figures import plot_training
    from rl.ddpg import DDPGConfig
    from rl.reproduce import TRAINING_CONFIG
    from rl.training import train

    rig = rig_from_args(args)
    env = _env_from_args(args, safety=args.safety, rig=rig)
    for note in _rate_notes(env):
        print(note, file=sys.stderr)
    cfg = DDPGConfig(**{**asdict(TRAINING_CONFIG), "seed": args.seed, "device": args.device, "bf16": args.bf16,
                        "updates_per_step": args.updates_per_step,
                        "fused_step": args.learning_step == "compiled"})
    res = train(env, cfg, episodes=args.episodes, steps=args.steps, seed=args.seed, log_csv=out / "training.csv",
                tensorboard=args.tensorboard, progress=not args.no_progress)
    source = _trainee_source(args, env)
    res.agent.save(ckpt, {**{k: v for k, v in source.items() if v is not None}, "episodes": str(len(res.episodes)),
                          "seed": str(args.seed), "rig": json.dumps(rig.as_dict()),
                          "reward": json.dumps(asdict(env.config.reward))}, overwrite=True)
    star = env.omega_star if args.trainee == "stationary" else None
    plot_training(out / "training.png", res.episodes, f"training on {_trainee_label(args, env)}", star)
    last = res.episodes[-1]
    print(f"{len(res.episodes)} episodes: last return {last.episode_return:.2f}, mean decision {last.mean_decision:.3f}"
          + (f" (ω* = {star:.3f})" if star else ""))
    print(f"env {res.env_seconds:.1f} s, learning {res.learn_seconds:.1f} s")
    summary = {"command": "train", **source, "episodes": len(res.episodes),
               "steps": last.steps, "steps_requested": args.steps, "last_return": last.episode_return,
               "last_mean_decision": last.mean_decision,
               "omega_star": star, "violations_last_episode": last.violations, "env_seconds": res.env_seconds,
               "learn_seconds": res.learn_seconds, "seed": args.seed, "checkpoint": str(ckpt),
               "updates_per_step": cfg.updates_per_step, "env_share": res.env_seconds / max(
                   res.env_seconds + res.learn_seconds, 1e-12),
               "rmse_limit_m": env.config.rmse_limit or env.scenario.rmse_limit, "dt": env.config.dt,
               "window": env.config.window, "violation_penalty": env.config.violation_penalty,
               "violation_excess": env.config.reward.violation_excess,
               "reward_length_unit_m": env.config.reward_length_unit, "safety": env.config.safety,
               "observation": env.config.observation, "cut_cost": env.config.cut_cost,
               "swing_cost": env.config.swing_cost,
               "workspace_m": list(env.config.workspace), "rig": rig.as_dict()}
    _summary(out / "summary.json", summary, args.json)
    print(f"wrote {ckpt}, {out / 'training.csv'}, {out / 'training.png'} and {out / 'summary.json'}",
          file=sys.stderr if args.json else sys.stdout)  # with --json the summary is stdout's last line
    return 0


def _summary(path: Path, summary: dict, to_stdout: bool) -> None:
    """Write a command's summary as JSON (non-finite numbers as null), and print it as one line if asked."""
    path.write_text(argtypes.summary_json(summary, indent=2) + "\n")
    if to_stdout:
        print(argtypes.summary_json(summary))


def cmd_regulate(args: argparse.Namespace) -> int:
    """``regulate``: Algorithm 2 with a checkpoint (and the baselines) on the chosen trainee, from random starts."""
    import csv

    import numpy as np

    out = Path(args.out)
    args.partial_outputs = argtypes.outputs("regulate", out)
    refused = argtypes.check_outputs(args.partial_outputs, args.force)  # before anything heavy is imported
    if refused:
        print(f"dualtrain regulate: {refused}", file=sys.stderr)
        return 2
    from dualtrain.figures import plot_regulation
    from rl.baselines import compare, trace_metrics
    from rl.training import load_policy, regulate

    agent = load_policy(args.checkpoint, args.allow_unverified)  # missing or corrupt: exit 2 with its reason (main)
    rig = rig_from_args(args)
    env = _env_from_args(args, safety=args.safety, rig=rig)
    notes = _rate_notes(env, agent.metadata)  # an ensemble's: its first member's (the members share the rig)
    for note in notes:
        print(note, file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    traces = []
    for r in range(args.runs):
        w0 = args.initial_omega if args.initial_omega is not None else None
        traces.append(regulate(agent, env, args.steps, initial_omega=w0, seed=args.seed + 1000 * r))
    conv = np.array([t.converged for t in traces])
    star = env.omega_star
    with open(out / "regulation.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["run", "step", "initial_omega", "decision", "applied", "deviation_m", "skill", "reward",
                    "bound", "guard_samples", "intervened"])
        b = env.window_bounds
        for i, t in enumerate(traces):
            for k in range(len(t.proposed)):
                bk = f"{b[k]:.6f}" if b is not None and k < b.size else ""
                w.writerow([i, k + 1, f"{t.initial_omega:.6f}", f"{t.proposed[k]:.6f}", f"{t.omega[k]:.6f}",
                            f"{t.deviation[k]:.8f}", f"{t.skill[k]:.6f}", f"{t.reward[k]:.6f}", bk,
                            int(t.guard_samples[k]), int(t.intervened[k])])
    label = _trainee_label(args, env)
    plot_regulation(out / "regulation.png", {label: traces}, {label: star}, f"Algorithm 2 on {label}")
    metrics = [trace_metrics(t, env.window_bounds) for t in traces]
    baselines = compare(None, env, args.steps, args.seed, traces[0].initial_omega)
    settled = [t.settled() for t in traces]
    swing = np.array([float(np.std(t.proposed[-max(1, len(t.proposed) // 4):])) for t in traces])
    variability = float(np.mean([m.decision_variability for m in metrics]))
    tail = np.concatenate([t.proposed[-max(1, len(t.proposed) // 4):] for t in traces])
    if all(settled):
        print(f"converged decision {conv.mean():.4f} (sd across {args.runs} runs {conv.std():.4f}, within a run "
              f"{swing.mean():.4f})" + ("" if np.isnan(star) else f"; analytic ω* = {star:.4f}"))
    else:
        print(f"the decisions did not converge ({sum(settled)} of {args.runs} runs settled): over each run's last "
              f"quarter they range {tail.min():.3f}–{tail.max():.3f} (mean {conv.mean():.4f}, sd within a run "
              f"{swing.mean():.4f}, window-to-window variability {variability:.4f})")
    eff = {"agent": float(np.nanmean([m.efficiency for m in metrics]))}
    eff.update({name: met.efficiency for name, (_, met) in baselines.items()})
    print(f"mean applied ω {np.mean([t.omega.mean() for t in traces]):.4f}; "
          f"violations: {sum(t.violations for t in traces)}")
    if np.isfinite(list(eff.values())).all():
        print("engagement efficiency η = Σω / Σ min(ζ, ε/d_k), behind the same layers: "
              + ", ".join(f"{k} {v:.3f}" for k, v in eff.items())
              + f" (mean clairvoyant bound {metrics[0].bound_mean:.3f})")
    windows = [len(t.omega) for t in traces]
    summary = {"command": "regulate", "checkpoint": str(args.checkpoint), **_trainee_source(args, env),
               "runs": args.runs, "steps": max(windows, default=0), "steps_requested": args.steps,
               "truncated": min(windows, default=0) < args.steps,
               "omega_star": star, "converged": all(settled), "settled_runs": int(sum(settled)),
               "decision_mean": float(conv.mean()), "decision_sd_across_runs": float(conv.std()),
               "decision_sd_within_runs": float(swing.mean()), "decision_variability": variability,
               "mean_applied": float(np.mean([t.omega.mean() for t in traces])),
               "violations": int(sum(t.violations for t in traces)), "seed": args.seed,
               "feedback": args.feedback, "efficiency": eff["agent"], "bound_mean": metrics[0].bound_mean,
               "guard_samples": int(sum(m.guard_samples for m in metrics)),
               "interventions": int(sum(m.interventions for m in metrics)),
               "baselines": {name: met.as_dict() for name, (_, met) in baselines.items()},
               "per_run": [{"initial_omega": t.initial_omega, "decision": t.converged, "windows": len(t.omega),
                            "violations": t.violations, "settled": s, "efficiency": m.efficiency}
                           for t, s, m in zip(traces, settled, metrics)],
               "rmse_limit_m": env.config.rmse_limit or env.scenario.rmse_limit, "safety": env.config.safety,
               "observation": env.config.observation,
               "workspace_m": list(env.config.workspace), "rig": rig.as_dict(), "rate_hz": 1.0 / env.config.dt,
               "recording_rates_hz": env.recording_rates_hz, "notes": notes}
    _summary(out / "summary.json", summary, args.json)
    print(f"wrote {out / 'regulation.csv'}, {out / 'regulation.png'} and {out / 'summary.json'}",
          file=sys.stderr if args.json else sys.stdout)
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    """``reproduce``: the main job (:func:`dualtrain.reproduce.reproduce`), its table printed, ``--seeds`` beside it."""
    from dualtrain.reproduce import reproduce
    from shared_control.scenarios import SCENARIOS

    cases = names(args.cases, list(SCENARIOS), "case")
    engine = engine_from_args(args)  # a bad engine setting is refused before the main job runs
    args.partial_outputs = [Path(args.out)]  # Ctrl-C: what the main job wrote so far is marked partial
    try:
        res = reproduce(args.out, quick=args.quick, per_case=args.per_case, cases=cases, seed=args.seed,
                        progress=not args.no_progress, force=args.force, episodes=args.episodes,
                        workers=engine.workers, recipe=recipe_from_args(args), learning_step=args.learning_step)
    except (FileExistsError, ValueError) as exc:
        print(f"dualtrain reproduce: {exc}", file=sys.stderr)
        return 2
    text = sys.stderr if args.json else sys.stdout
    print(Path(args.out, "results.md").read_text(), file=text)
    print(f"wrote {Path(args.out) / 'results.json'}, results.md, checkpoints and figures/ "
          f"in {res['meta']['seconds']:.0f} s", file=text)
    if args.seeds:
        import shutil

        from .cli_sweep import across_seeds

        where = Path(args.out) / "across_seeds"
        if where.exists():  # the main job was replaced (--force): so are its seeds
            shutil.rmtree(where)
        rows = res["cases"]
        paths = across_seeds(Path(args.out), args.seeds, [r["case"] for r in rows], res["meta"]["episodes"],
                             rows[0]["runs"], rows[0]["steps"], engine, not args.no_progress,
                             recipe=recipe_from_args(args), learning_step=args.learning_step)
        print(paths["md"].read_text(), file=text)
        print("wrote " + ", ".join(str(p) for p in paths.values()), file=text)
    if args.json:
        keys = ("case", "omega_star", "agent_omega_mean", "agent_omega_error", "violations", "efficiency")
        print(argtypes.summary_json({"command": "reproduce", "out": str(args.out), "mode": res["meta"]["mode"],
                          "seed": res["meta"]["seed"], "episodes": res["meta"]["episodes"],
                          "recipe": res["meta"]["recipe"],
                          "seconds": round(res["meta"]["seconds"], 1),
                          "cases": [{k: r.get(k) for k in keys} for r in res["cases"]],
                          "heldout": res.get("nonstationary", {}).get("summary"),
                          "files": [str(Path(args.out) / f) for f in ("results.json", "results.md")]}))
    return 0


def add_observation_arg(p) -> None:
    """``--observation``: what the agent trained observes (``train`` and ``reproduce``)."""
    from shared_control.contracts import OBSERVATIONS

    p.add_argument("--observation", choices=list(OBSERVATIONS), default="paper",
                   help="what the agent observes: paper, the paper's (skill, ω, Δ/ε) (default); forecast, those "
                        "and the last three windows' bounds, the last window's trend and the share of it the layers "
                        "cut (8 inputs); worst, those and the worst window bound of the session so far (9 "
                        "inputs; for a stationary trainee it tends to ω*); or worst-age, those, that bound's age and "
                        "the last 10 windows' worst bound (11 inputs). regulate and serve read which from the "
                        "checkpoint")


def _add_cost_args(p, main_job: bool = False) -> None:
    """``--cut-cost``, ``--swing-cost`` and ``--violation-excess``: the reward's costs and how it measures a
    window's excess (``rl.reward.RewardConfig``; the choices are ``rl.reward.VIOLATION_EXCESS``, named here so
    that building the parser imports no torch)."""
    p.add_argument("--violation-excess", choices=["relative", "authority", "session"], default=None,
                   help="how the violation penalty measures a window's excess over ε: relative to ε (the paper's; "
                        "the default but for the distribution trainee); in authority, ω̄·(1 − ε/Δ), the authority "
                        "above the window's bound, the same price for every trainee's windows; or session, ω̄ − ω*, "
                        "the authority above the session's ω* (known for a simulated trainee; the reward's optimum "
                        "is then ω* itself; the generalist's default)")
    p.add_argument("--cut-cost", type=argtypes.non_negative, default=0.0, metavar="C",
                   help="reward cost per unit of the share of a window's samples the layers cut (default 0, the "
                        "paper's Eq. (8))")
    p.add_argument("--swing-cost", type=argtypes.non_negative, default=None if main_job else 0.0, metavar="C",
                   help="reward cost per unit of the proposal's change from the last window's (default "
                        + ("0.5 for the generalists; 0 per case, the paper's Eq. (8))" if main_job else
                           "0, the paper's Eq. (8))"))


def add_recipe_args(p: argparse.ArgumentParser) -> None:
    """How the generalist is trained and selected (``rl.reproduce.GeneralistRecipe``; default the paper's way)."""
    g = p.add_argument_group("training recipe (default: the paper's way)")
    add_observation_arg(g)
    g.add_argument("--train-behind-layers", action="store_true",
                   help="train behind the default safety layers the agent is deployed with (default: without, as "
                        "the paper's Algorithm 1)")
    g.add_argument("--nonstationary-fraction", type=argtypes.unit_interval, default=0.0, metavar="F",
                   help="the share of training trainees drawn non-stationary (training kinds and seeds; default 0). "
                        "The generalist's reward prices against the session's ω*, for a changing trainee its worst "
                        "window: pair it with --violation-excess authority to price each window against its own bound")
    _add_cost_args(g, main_job=True)
    g.add_argument("--violation-penalty", dest="recipe_violation_penalty", type=argtypes.non_negative, default=None,
                   metavar="P", help="the reward's violation penalty per unit of excess (default: the "
                                     "generalist's, 4 per unit of authority above the session's ω*, Δ in dm)")
    g.add_argument("--selection", choices=["omega", "engagement"], default="omega",
                   help="keep the snapshot nearest ω* on the validation trainees (default), or the one with the most "
                        "engagement less the layers' cuts behind the default layers")
    g.add_argument("--members", type=argtypes.members, default=None, metavar="K",
                   help="train K generalists together (seeds K·seed … K·seed + K − 1, one batched learning step), "
                        "each keeping its own validated snapshot, and deploy the median of their proposals "
                        "(saved as the folder agent_generalist/; default 5; 1: one agent, saved as "
                        "agent_generalist.safetensors; --per-case: one agent per case)")


def recipe_from_args(args: argparse.Namespace):
    """The :class:`rl.reproduce.GeneralistRecipe` of :func:`add_recipe_args`' flags."""
    from rl.reproduce import GeneralistRecipe

    return GeneralistRecipe(observation=args.observation, behind_layers=args.train_behind_layers,
                            nonstationary_fraction=args.nonstationary_fraction, cut_cost=args.cut_cost,
                            swing_cost=_main_job_default(args, "swing_cost"), selection=args.selection,
                            violation_excess=args.violation_excess,
                            violation_penalty=getattr(args, "recipe_violation_penalty", None),
                            members=_main_job_default(args, "members"))


def _main_job_default(args: argparse.Namespace, name: str):
    """The flag of recipe field ``name`` where it was given, else the main job's default for it
    (:func:`rl.reproduce.main_job_recipe`: the generalists', or per case the paper's way)."""
    from rl.reproduce import main_job_recipe

    given = getattr(args, name, None)
    if given is not None:
        return given
    return getattr(main_job_recipe(getattr(args, "per_case", False)), name)


def add_env_args(p: argparse.ArgumentParser, out: str) -> None:
    """The environment flags ``train`` and ``regulate`` share (trainee, units, rig, slave, reward, ε, seed, output)."""
    p.add_argument("--scenario", default="I-1", help="built-in case (default I-1)")
    p.add_argument("--trainee", default="stationary",
                   help="stationary | learning | distribution | nonstationary (a model drawn per episode, or "
                        "nonstationary:KIND, KIND one of jumps, segments, bursts, drift, fatigue, learning, lagging) "
                        "| a recorded session file | a folder of them (default stationary)")
    p.add_argument("--units", choices=["m", "cm", "mm"], default=None,
                   help="units of a recorded trainee file without a '# units:' line")
    p.add_argument("--holdout", type=argtypes.unit_interval, default=0.0, metavar="F",
                   help="--trainee FOLDER: the share of its recordings held out of training (the last by name)")
    p.add_argument("--split", choices=["train", "holdout"], default="train",
                   help="--trainee FOLDER: draw from the training recordings (default) or the held-out ones")
    p.add_argument("--columns", metavar="MAP", default=None,
                   help="a recorded trainee file's column names, e.g. t=time,expert_x=ex,... (CSV)")
    p.add_argument("--slave", default=None, choices=["none", "linear", "pinocchio"],
                   help="slave robot model (default: the rig's, else none: X_out = X_R)")
    p.add_argument("--rig", metavar="FILE", help="a rig profile (rig.toml: rate, units, ε, limits, reward; "
                                                 "dualtrain rig init writes one); flags override it")
    p.add_argument("--workspace", type=argtypes.workspace, default=None, metavar="M",
                   help="the consoles' workspace box, half-widths in m: one for all axes or X,Y,Z (default: the "
                        "rig's, else ±0.12 m); a sample outside it stops the session")
    p.add_argument("--violation-penalty", type=argtypes.non_negative,
                   default=None, metavar="P", help="reward penalty per unit of excess over ε (default: the "
                                                   "rig's, else 20; 4 for the distribution trainee, whose excess is "
                                                   "the authority above the session's ω*)")
    p.add_argument("--reward-unit", type=argtypes.positive, default=None, metavar="M",
                   help="Δ's length unit in the reward, Eq. (8), in m (default: the rig's, else 0.01 = cm; 0.1 = dm "
                        "for the distribution trainee)")
    _add_cost_args(p)
    p.add_argument("--rmse-limit", type=argtypes.positive, default=None, metavar="CM",
                   help="ε in cm (default: the case's; required for a recorded session)")
    p.add_argument("--seed", type=argtypes.count, default=0, help="seed (default 0)")
    p.add_argument("--out", default=out, metavar="DIR", help=f"output folder (default {out})")
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


