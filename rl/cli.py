"""The ``dualtrain`` command line.

Each subcommand imports what it needs when it runs, so ``dualtrain --help``
stays fast.  Subcommands: ``assess``, ``validate``; ``train``, ``regulate``,
``reproduce``, ``serve`` and ``bench`` are added with the work that builds them.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["main", "build_parser"]


def _cmd_assess(args: argparse.Namespace) -> int:
    import numpy as np

    from estimation import KinematicsConfig, estimate_kinematics
    from shared_control import assess_skill, ldlj, load_session, sparc
    from shared_control.recording import SessionError

    try:
        session = load_session(args.file, units=args.units, rate_hz=args.rate)
    except (SessionError, FileNotFoundError) as exc:
        print(f"dualtrain assess: {exc}", file=sys.stderr)
        return 2
    if not session.is_uniform:
        rate = 1.0 / session.dt
        print(f"note: time stamps are not uniform; resampled at {rate:.6g} Hz (use --rate to choose)")
        from shared_control import resample

        session = resample(session, rate)
    dt = session.dt
    config = KinematicsConfig(position_noise_std=args.noise, bandwidth_hz=args.bandwidth)
    ke = estimate_kinematics(session.expert, dt, config=config)
    kt = estimate_kinematics(session.trainee, dt, config=config)
    a = assess_skill(ke, kt)
    report = {
        "file": str(args.file),
        "samples": int(session.t.size),
        "duration_s": session.duration,
        "rate_hz": 1.0 / dt,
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
    print(f"{args.file}: {session.t.size} samples, {session.duration:.3f} s at {1.0 / dt:.6g} Hz")
    print(f"  Φ_ϱ (path length, Eq. 3b)     {a.phi_path:.4f}")
    print(f"  Φ_ν (cumulative jerk, Eq. 4b) {a.phi_jerk:.4f}")
    print(f"  Φ_Δ (skill, Eq. 5)            {a.phi:.4f}")
    print(f"  {'':22s}{'expert':>12s}{'trainee':>12s}")
    print(f"  {'path length ϱ (m)':22s}{a.path_expert:12.4f}{a.path_trainee:12.4f}")
    print(f"  {'cumulative jerk ν':22s}{a.jerk_expert:12.4g}{a.jerk_trainee:12.4g}")
    print(f"  {'SPARC':22s}{report['expert']['sparc']:12.3f}{report['trainee']['sparc']:12.3f}")
    print(f"  {'LDLJ':22s}{report['expert']['ldlj']:12.3f}{report['trainee']['ldlj']:12.3f}")
    print(f"  RMSE(X_T − X_E) = {rms * 100:.4f} cm")
    if args.json:
        out = Path(args.json)
        if out.exists() and not args.force:
            print(f"dualtrain assess: {out} exists; use --force to replace it", file=sys.stderr)
            return 2
        out.write_text(json.dumps(report, indent=2))
        print(f"wrote {out}")
    if args.plot:
        from shared_control.plotting import plot_trajectories

        try:
            path = plot_trajectories(
                args.plot, expert=session.expert, trainee=session.trainee, desired=session.desired,
                title=f"{Path(args.file).name}: Φ_Δ = {a.phi:.3f}", overwrite=args.force,
            )
        except FileExistsError as exc:
            print(f"dualtrain assess: {exc}; use --force to replace it", file=sys.stderr)
            return 2
        print(f"wrote {path}")
    return 0


def _names(text: str | None, allowed, what: str) -> list[str] | None:
    if not text:
        return None
    names = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in names if x.upper() not in allowed and x not in allowed]
    if bad:
        raise ValueError(f"unknown {what} {', '.join(bad)}; choose from {', '.join(allowed)}")
    return [x.upper() if x.upper() in allowed else x for x in names]


def _cmd_validate(args: argparse.Namespace) -> int:
    import time

    from safety.validation import FAULTS, POLICIES, run_campaign, write_report
    from shared_control.scenarios import SCENARIOS

    scenarios = _names(args.scenarios, list(SCENARIOS), "scenario")
    faults = _names(args.faults, list(FAULTS), "fault")
    policies = _names(args.policies, list(POLICIES), "policy")
    out = Path(args.out)
    for ext in ("json", "md", "png"):
        if (out / f"validation.{ext}").exists() and not args.force:
            print(f"dualtrain validate: {out / f'validation.{ext}'} exists; use --force to replace it",
                  file=sys.stderr)
            return 2
    agent = None
    if args.agent:
        from rl.agent_io import load_policy

        agent = load_policy(args.agent)
    t0 = time.perf_counter()
    results = run_campaign(scenarios, quick=args.quick, policies=policies, faults=faults, seed=args.seed,
                           workers=args.workers, agent=agent, progress=not args.no_progress)
    paths = write_report(results, out, overwrite=args.force)
    filt = [r for r in results if r["filtered"]]
    print(f"{len(results)} cells in {time.perf_counter() - t0:.1f} s")
    print(f"  with filter and guard:    {sum(r['violations'] for r in filt)} violations, "
          f"worst RMSE/ε {max(r['worst_rmse_over_limit'] for r in filt):.3f}")
    unf = [r for r in results if not r["filtered"]]
    print(f"  without filter and guard: {sum(r['violations'] for r in unf)} violations, "
          f"worst RMSE/ε {max(r['worst_rmse_over_limit'] for r in unf):.3f}")
    print(f"  NaN commands: {sum(r['nan_commands'] for r in results)}; "
          f"infeasible windows (expert alone > ε): {sum(r['infeasible_windows'] for r in results)}")
    for p in paths.values():
        print(f"wrote {p}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``dualtrain`` (for documentation and tests)."""
    parser = argparse.ArgumentParser(
        prog="dualtrain",
        description=(
            "dualtrain: safe, adaptive dual-user shared-control training. An expert and a trainee "
            "drive one robot; an agent sets the trainee's authority, a safety filter bounds it."
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser(
        "assess",
        help="assess a trainee against the expert from a recorded session",
        description=(
            "Assess a recorded session (CSV or NPZ: time, expert xyz, trainee xyz, optional desired xyz). "
            "Prints the paper's skill measures, path-length similarity Φ_ϱ (Eq. 3b), jerk similarity Φ_ν "
            "(Eq. 4b) and skill Φ_Δ = Φ_ϱ·Φ_ν (Eq. 5), plus SPARC and LDLJ smoothness for both operators. "
            "Derivatives come from a constant-jerk Kalman filter and RTS smoother."
        ),
    )
    p.add_argument("file", help="recorded session, .csv or .npz")
    p.add_argument("--units", choices=["m", "cm", "mm"], default=None,
                   help="unit of positions in the file when the file does not declare it (default m)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="resample to this rate before assessing (default: the file's own rate)")
    p.add_argument("--noise", type=float, default=1e-5, metavar="M",
                   help="console position noise σ in metres (default 1e-5, Omega.3 resolution)")
    p.add_argument("--bandwidth", type=float, default=8.0, metavar="HZ",
                   help="bandwidth of the human motion kept by the filter (default 8 Hz)")
    p.add_argument("--plot", metavar="PNG", help="write a Fig. 4-style trajectory comparison (3-D and 2-D)")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.set_defaults(func=_cmd_assess)

    v = sub.add_parser(
        "validate",
        help="scripted safety validation: scenarios x faults x policies, with and without the safety layers",
        description=(
            "Run the safety validation campaign: each of the paper's scenarios, under each fault of the library "
            "(NaN bursts, dropped samples, a stale console, timestamp jumps, a lunge towards the workspace edge, "
            "tremor x10, a skill collapse, an expert pause), with each authority policy (always-maximum, random, "
            "constant, and a trained agent if given), once with the predictive filter and budget guard and once "
            "without. Writes DIR/validation.json, validation.md and validation.png. Cells run in parallel "
            "processes; results are deterministic by seed."
        ),
    )
    v.add_argument("--quick", action="store_true", help="30 s per cell instead of 200 s (every fault and policy)")
    v.add_argument("--scenarios", metavar="LIST", help="comma-separated cases, e.g. I-1,II-2 (default all seven)")
    v.add_argument("--faults", metavar="LIST", help="comma-separated faults (default all)")
    v.add_argument("--policies", metavar="LIST", help="comma-separated policies (default all built-in)")
    v.add_argument("--agent", metavar="CKPT", help="a trained agent checkpoint to validate as the 'agent' policy")
    v.add_argument("--out", default="out/validation", metavar="DIR", help="output folder (default out/validation)")
    v.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    v.add_argument("--workers", type=int, default=None, help="parallel processes (default: the CPU count)")
    v.add_argument("--force", action="store_true", help="replace existing report files")
    v.add_argument("--no-progress", action="store_true", help="no progress bar")
    v.set_defaults(func=_cmd_validate)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dualtrain`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args))
    except ValueError as exc:
        print(f"dualtrain {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
