"""The ``dualtrain`` command line.

Each subcommand imports what it needs when it runs, so ``dualtrain --help``
stays fast.  Subcommands: ``assess`` (today); ``train``, ``regulate``,
``validate``, ``reproduce``, ``serve`` and ``bench`` are added with the work
that builds them.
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
