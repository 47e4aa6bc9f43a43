"""The ``dualtrain`` commands that check: ``assess`` (a recording's skill), ``validate`` (the safety
campaign, on the built-in cases or your own recordings) and ``rig`` (a rig profile).

Their parsers are built in :mod:`dualtrain.cli`; each imports what it needs when it runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from functools import partial
from pathlib import Path

from shared_control import argtypes

from .executor import engine_from_args, run_cells

__all__ = ["cmd_assess", "cmd_validate", "cmd_rig", "rig_from_args", "names", "NOMINAL_NOISE_M",
           "add_learning_step_arg"]

#: The console noise σ₀ (m) at which ``assess --bandwidth`` is the Kalman filter's corner (an Omega.3's
#: resolution, 10 µm): the motion's model q is set there, and ``--noise`` is the console's own σ.
NOMINAL_NOISE_M = 1e-5


def cmd_assess(args: argparse.Namespace) -> int:
    """``assess FILE``: the paper's skill measures (Eqs. 3b, 4b, 5) and smoothness for a recording."""
    import numpy as np

    from estimation import KinematicsConfig, estimate_kinematics
    from shared_control import assess_skill, ldlj, load_session, sparc
    from shared_control.recording import SessionError

    plot = None if not args.plot else Path(args.plot) if Path(args.plot).suffix else Path(args.plot).with_suffix(".png")
    refused = argtypes.check_outputs([p for p in (args.json_file, plot) if p], args.force)
    if refused:
        print(f"dualtrain assess: {refused}", file=sys.stderr)
        return 2
    try:
        from shared_control.recording import parse_column_map

        rig = rig_from_args(args)
        rate = args.rate if args.rate is not None else (rig.rate_hz if args.rig else None)
        session = load_session(args.file, default_units=args.units or rig.units, rate_hz=rate,
                               columns=parse_column_map(args.columns))
    except (SessionError, FileNotFoundError) as exc:
        print(f"dualtrain assess: {exc}", file=sys.stderr)
        return 2
    out_text = sys.stderr if args.json else sys.stdout  # --json: the summary is stdout's last line
    if not session.is_uniform:
        rate = 1.0 / session.dt
        from shared_control import resample

        try:
            session = resample(session, rate)
        except SessionError as exc:
            print(f"dualtrain assess: {args.file}: {exc}", file=sys.stderr)
            return 2
        print(f"note: time stamps are not uniform; resampled at {rate:.6g} Hz (use --rate to choose)", file=out_text)
    dt = session.dt
    # --noise is the filter's measurement noise R = σ²; --bandwidth the motion's model q, set at the nominal
    # console's σ₀: a noisier console is filtered at a lower corner, f_c (σ₀/σ)^(1/4)
    config = KinematicsConfig(position_noise_std=args.noise, bandwidth_hz=args.bandwidth,
                              bandwidth_noise_std=NOMINAL_NOISE_M)
    missing = int(session.missing.sum())
    if missing:
        print(f"note: {missing} missing trainee samples; the Kalman filter predicts through them", file=out_text)
    ke = estimate_kinematics(session.expert, dt, config=config)
    kt = estimate_kinematics(session.trainee, dt, config=config, method="exact" if missing else "steady")
    a = assess_skill(ke, kt)
    report = {
        "command": "assess",
        "file": str(args.file),
        "samples": int(session.t.size),
        "duration_s": session.duration,
        "rate_hz": 1.0 / dt,
        "position_noise_m": args.noise,
        "bandwidth_hz": args.bandwidth,
        "filter_corner_hz": config.corner_hz,
        "phi_path": a.phi_path,
        "phi_jerk": a.phi_jerk,
        "phi": a.phi,
        "expert": {"path_length_m": a.path_expert, "cumulative_jerk": a.jerk_expert,
                   "sparc": sparc(ke.speed, 1.0 / dt), "ldlj": ldlj(ke)},
        "trainee": {"path_length_m": a.path_trainee, "cumulative_jerk": a.jerk_trainee,
                    "sparc": sparc(kt.speed, 1.0 / dt), "ldlj": ldlj(kt)},
    }
    rms = float(np.sqrt(np.mean(np.sum((session.trainee - session.expert) ** 2, axis=1))))
    report["rmse_trainee_expert_m"] = rms
    report["rig"] = rig.as_dict()
    print(f"{args.file}: {session.t.size} samples, {session.duration:.3f} s at {1.0 / dt:.6g} Hz "
          f"(position noise σ {args.noise * 1e3:.4g} mm: the filter's corner {config.corner_hz:.3g} Hz)",
          file=out_text)
    print(f"  Φ_ϱ (path length, Eq. 3b)     {a.phi_path:.4f}", file=out_text)
    print(f"  Φ_ν (cumulative jerk, Eq. 4b) {a.phi_jerk:.4f}", file=out_text)
    print(f"  Φ_Δ (skill, Eq. 5)            {a.phi:.4f}", file=out_text)
    print(f"  {'':22s}{'expert':>12s}{'trainee':>12s}", file=out_text)
    print(f"  {'path length ϱ (m)':22s}{a.path_expert:12.4f}{a.path_trainee:12.4f}", file=out_text)
    print(f"  {'cumulative jerk ν':22s}{a.jerk_expert:12.4g}{a.jerk_trainee:12.4g}", file=out_text)
    print(f"  {'SPARC':22s}{report['expert']['sparc']:12.3f}{report['trainee']['sparc']:12.3f}", file=out_text)
    print(f"  {'LDLJ':22s}{report['expert']['ldlj']:12.3f}{report['trainee']['ldlj']:12.3f}", file=out_text)
    print(f"  RMSE(X_T − X_E) = {rms * 100:.4f} cm", file=out_text)
    if args.json_file:
        out = Path(args.json_file)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(argtypes.summary_json(report, indent=2))
        print(f"wrote {out}", file=out_text)
    if plot:
        from dualtrain.plotting import plot_trajectories

        path = plot_trajectories(plot, expert=session.expert, trainee=session.trainee, desired=session.desired,
                                 title=f"{Path(args.file).name}: Φ_Δ = {a.phi:.3f}", overwrite=True)
        print(f"wrote {path}", file=out_text)
    if args.json:
        print(argtypes.summary_json(report))
    return 0


def names(text: str | None, allowed, what: str) -> list[str] | None:
    """The comma-separated names of ``text`` (None when empty), each one of ``allowed`` (any case)."""
    if not text:
        return None
    names = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in names if x.upper() not in allowed and x not in allowed]
    if bad:
        raise ValueError(f"unknown {what} {', '.join(bad)}; choose from {', '.join(allowed)}")
    return [x.upper() if x.upper() in allowed else x for x in names]


def _recorded_cases(args: argparse.Namespace, rig) -> list:
    """The ``--recordings`` file or folder as campaign cases, at the rig's settings (flags win)."""
    from safety.validation import RecordedCase
    from shared_control.recording import parse_column_map, recording_files

    where = Path(args.recordings)
    if not where.exists():
        raise FileNotFoundError(f"no recording or folder at {where}")
    eps_cm = args.rmse_limit if args.rmse_limit is not None else rig.rmse_limit_cm
    if eps_cm is None:
        raise ValueError("--recordings needs ε: --rmse-limit CM, or rmse_limit_cm in the rig profile")
    files = recording_files(where) if where.is_dir() else [where]
    columns = tuple(sorted((parse_column_map(args.columns) or {}).items()))
    return [RecordedCase(str(f), eps_cm / 100.0, rate_hz=rig.rate_hz, window=rig.window_s,
                         units=args.units or rig.units, columns=columns,
                         workspace=args.workspace or rig.workspace_m) for f in files]


def cmd_validate(args: argparse.Namespace) -> int:
    """``validate``: the safety campaign; exit 1 when a window broke ε with the layers on."""
    import time

    from safety.validation import FAULTS, POLICIES, run_campaign, write_report
    from shared_control.scenarios import SCENARIOS

    scenarios = names(args.scenarios, list(SCENARIOS), "scenario")
    faults = names(args.faults, list(FAULTS), "fault")
    policies = names(args.policies, list(POLICIES), "policy")
    out = Path(args.out)
    refused = argtypes.check_outputs(argtypes.outputs("validate", out), args.force)
    if refused:
        print(f"dualtrain validate: {refused}", file=sys.stderr)
        return 2
    rig = rig_from_args(args)
    recordings = _recorded_cases(args, rig) if args.recordings else []
    if recordings:  # each is loaded and checked now, before any cell runs
        from shared_control.recording import load_session

        for case in recordings:
            load_session(case.path, default_units=case.units, rate_hz=case.rate_hz,
                         columns=dict(case.columns) or None)
    agent = None
    if args.agent:
        from rl.training import load_policy

        agent = load_policy(args.agent, args.allow_unverified)
    t0 = time.perf_counter()
    engine = engine_from_args(args)
    results = run_campaign(scenarios, quick=args.quick, policies=policies, faults=faults, seed=args.seed,
                           agent=agent, progress=not args.no_progress, recordings=recordings,
                           runner=partial(run_cells, config=engine, progress=not args.no_progress,
                                          desc="validation cells"))
    meta = {"rig": rig.as_dict(), "recordings": [c.path for c in recordings], "seed": args.seed,
            "engine": engine.engine}
    paths = write_report(results, out, overwrite=args.force, meta=meta)
    filt = [r for r in results if r["filtered"]]
    unf = [r for r in results if not r["filtered"]]
    summary = {"command": "validate", "cells": len(results), "seconds": round(time.perf_counter() - t0, 1),
               "filtered_violations": sum(r["violations"] for r in filt),
               "filtered_worst_rmse_over_limit": max(r["worst_rmse_over_limit"] for r in filt),
               "unfiltered_violations": sum(r["violations"] for r in unf),
               "unfiltered_worst_rmse_over_limit": max(r["worst_rmse_over_limit"] for r in unf),
               "nan_commands": sum(r["nan_commands"] for r in results),
               "infeasible_windows": sum(r["infeasible_windows"] for r in results), **meta,
               "files": [str(p) for p in paths.values()]}
    if args.json:
        print(argtypes.summary_json(summary))
    else:
        print(f"{len(results)} cells in {summary['seconds']:.1f} s")
        print(f"  with filter and guard:    {summary['filtered_violations']} violations, "
              f"worst RMSE/ε {summary['filtered_worst_rmse_over_limit']:.3f}")
        print(f"  without filter and guard: {summary['unfiltered_violations']} violations, "
              f"worst RMSE/ε {summary['unfiltered_worst_rmse_over_limit']:.3f}")
        print(f"  NaN commands: {summary['nan_commands']}; "
              f"infeasible windows (expert alone > ε): {summary['infeasible_windows']}")
        for p in paths.values():
            print(f"wrote {p}")
    broken = summary["filtered_violations"]
    if broken:
        print(f"dualtrain validate: {broken} windows broke ε with the filter and guard on", file=sys.stderr)
        return 1  # a check failed (2 is bad input)
    return 0


def rig_from_args(args: argparse.Namespace):
    """The rig profile of ``--rig`` (the built-in rig without one)."""
    from shared_control.rig import RigProfile, load_rig

    return load_rig(args.rig) if getattr(args, "rig", None) else RigProfile()


def cmd_rig(args: argparse.Namespace) -> int:
    """``rig init|show FILE``: write a commented profile, or check one and print what it resolves to."""
    from shared_control.rig import load_rig, write_rig_template

    if args.action == "init":
        path = write_rig_template(args.file, force=args.force)  # an existing file: exit 2 (main)
        print(f"wrote {path}: edit it, then pass --rig {path} to assess, train and regulate")
        return 0
    print(json.dumps(load_rig(args.file).as_dict(), indent=2))
    return 0


def add_learning_step_arg(p) -> None:
    """``--learning-step``: which implementation of Algorithm 1's learning step trains (``train``, ``reproduce``,
    ``sweep``)."""
    p.add_argument("--learning-step", choices=["compiled", "torch"], default="compiled",
                   help="compiled: the fused C step (rl.fused, the default where the networks have one hidden layer); "
                        "torch: torch's closed-form step. The same arithmetic summed in another order, so a different "
                        "draw of the same training; recorded in the checkpoint and the summaries")
