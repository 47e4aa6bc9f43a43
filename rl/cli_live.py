"""``dualtrain serve`` and ``dualtrain bench``: the live-use subcommands of the command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["add_live_parsers"]


def _cmd_serve(args: argparse.Namespace) -> int:
    from shared_control import ConstantPolicy, get_scenario
    from shared_control.recording import SessionError

    from .server import EngagementServer, ServerConfig, live_session

    out = Path(args.out) if args.out else None
    if out is not None:
        clash = [out / n for n in ("server.json", "session.csv", "windows.csv") if (out / n).exists()]
        if clash and not args.overwrite:
            print(f"dualtrain serve: {clash[0]} exists; use --overwrite to replace it", file=sys.stderr)
            return 2
    sc = get_scenario(args.scenario)
    eps = sc.rmse_limit if args.rmse_limit is None else args.rmse_limit / 100.0
    zeta = sc.max_authority if args.max_authority is None else args.max_authority
    if args.agent:
        from .ddpg import DDPG, CheckpointError

        try:
            policy = DDPG.load(args.agent).numpy_policy()
        except (FileNotFoundError, CheckpointError) as exc:
            print(f"dualtrain serve: {exc}", file=sys.stderr)
            return 2
    else:
        policy = ConstantPolicy(args.constant)
    slave = None
    if args.slave == "iiwa":
        from shared_control.robot import SlaveRobot

        slave = SlaveRobot()
    elif args.slave == "linear":
        from shared_control.robot import LinearSlaveModel

        slave = LinearSlaveModel(0.2)
    if args.protocol == 2:  # the live package's server, injected by the application's command line
        serve_v2 = getattr(args, "serve_v2", None)
        if serve_v2 is None:
            print("dualtrain serve: --protocol 2 is served by the dualtrain command (dualtrain.cli)", file=sys.stderr)
            return 2
        return serve_v2(args, policy, out)
    sess = live_session(eps, policy, max_authority=zeta, dt=sc.dt, window=sc.window, slave=slave,
                        reference="desired" if args.reference == "desired" else "expert",
                        budget_margin=args.budget_margin, record=not args.no_record)
    cfg = ServerConfig(host=args.host, port=args.port, peers=tuple(args.peer or ["127.0.0.1"]),
                       max_wait=args.max_wait / 1000.0)
    server = EngagementServer(sess, cfg)
    host, port = server.bind()
    print(f"dualtrain serve: listening on udp://{host}:{port} (ε = {eps * 100:.3g} cm, ζ = {zeta:.3g}, "
          f"consoles: {', '.join(c for c in ('expert', 'trainee', 'desired')[: len(server.required)])})", flush=True)

    def progress(st) -> None:
        if not args.quiet:
            print(f"  ticks {st.ticks}  replies {st.replies}  trainee fallbacks {st.trainee_fallbacks}  "
                  f"expert holds {st.expert_holds}  late {st.late}  malformed {st.malformed}", flush=True)

    try:
        stats = server.serve(duration=args.duration, idle_timeout=args.idle_timeout, progress=progress)
    except KeyboardInterrupt:
        stats = server.summary()
    summary = stats.as_dict()
    t = summary["tick_us"]
    print(f"served {stats.ticks} ticks, {stats.windows} windows, {stats.violations} violations; "
          f"{stats.trainee_fallbacks} trainee fallbacks, {stats.expert_holds} expert holds, {stats.late} late, "
          f"{stats.duplicates} duplicates, {stats.malformed} malformed, {stats.unknown_peer} from unknown peers"
          + (f"; receipt-to-reply p99 {t['p99_us']:.0f} µs" if t.get("count") else "")
          + (f"; stopped: {stats.stop_reason}" if stats.stop_reason else ""))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "server.json").write_text(json.dumps(summary, indent=2))
        if not args.no_record and sess.sample:
            try:
                sess.save(out / "session.csv", overwrite=True)
            except SessionError as exc:
                print(f"dualtrain serve: the session log was not saved: {exc}", file=sys.stderr)
            _write_windows(out / "windows.csv", sess.windows)
        print(f"wrote {out}/server.json" + ("" if args.no_record else ", session.csv, windows.csv"))
    return 0


def _write_windows(path: Path, windows) -> None:
    import csv

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["window", "proposed", "omega_target", "omega_mean", "deviation_m", "violation", "skill",
                    "intervened", "guard_samples", "trainee_faults"])
        for r in windows:
            w.writerow([r.index, f"{r.proposed:.6f}", f"{r.omega_target:.6f}", f"{r.omega_mean:.6f}",
                        f"{r.delta:.8f}", int(r.violation), f"{r.skill:.6f}", int(r.intervened), r.guard_samples,
                        r.trainee_faults])


def _cmd_bench(args: argparse.Namespace) -> int:
    import runpy

    script = Path(__file__).resolve().parent.parent / "bench" / "run_all.py"
    if not script.exists():
        print("dualtrain bench: bench/run_all.py is part of the source tree; run it from a checkout",
              file=sys.stderr)
        return 2
    argv = [str(script)] + (["--quick"] if args.quick else []) + (["--json", args.json] if args.json else [])
    argv += ["--out", args.out] if args.out else []
    argv += ["--write-docs"] if args.write_docs else []
    old, sys.argv = sys.argv, argv
    sys.path.insert(0, str(script.parent))
    try:
        runpy.run_path(str(script), run_name="__main__")
    finally:
        sys.argv = old
        sys.path.remove(str(script.parent))
    return 0


def add_live_parsers(sub) -> None:
    """Add ``serve`` and ``bench`` to the subcommand parsers."""
    s = sub.add_parser(
        "serve", help="run the engagement server for two haptic consoles over UDP",
        description="Run the engagement server: receive both consoles' samples over UDP (the packet format is in "
                    "docs/server.md), run the session loop at each sample (estimation, skill, agent, QP filter, "
                    "budget guard, fusion, slave) and answer each sample with the fused command, ω and status. "
                    "Loopback and localhost peers only by default.",
    )
    s.add_argument("--scenario", default="I-1", help="case whose ε, ζ and rates to use (default I-1)")
    s.add_argument("--rmse-limit", type=float, help="ε in cm (overrides the case's)")
    s.add_argument("--max-authority", type=float, help="ζ in [0, 1] (overrides the case's)")
    s.add_argument("--reference", choices=["expert", "desired"], default="expert",
                   help="reference for the deviation; 'desired' expects a third console (id 2)")
    pol = s.add_mutually_exclusive_group()
    pol.add_argument("--agent", help="a DDPG checkpoint (agent.safetensors) to decide ω̂")
    pol.add_argument("--constant", type=float, default=1.0, help="a constant ω̂ instead of an agent (default 1.0)")
    s.add_argument("--slave", choices=["iiwa", "linear", "none"], default="iiwa",
                   help="slave in the loop: the Pinocchio iiwa (default), its linear model, or none")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")
    s.add_argument("--port", type=int, default=47000, help="UDP port (0: any free port; default 47000)")
    s.add_argument("--peer", action="append", help="accept datagrams from this host (repeatable; default 127.0.0.1)")
    s.add_argument("--max-wait", type=float, default=2.0, help="ms a tick waits for a missing console (default 2)")
    s.add_argument("--budget-margin", type=float, default=0.02,
                   help="fraction of each window's RMSE budget the guard keeps back (default 0.02)")
    s.add_argument("--protocol", type=int, choices=[1, 2], default=1,
                   help="1: answer every sample (this page's format); 2: decide once per window for a "
                        "dualtrain-station, authenticated (docs/protocol.md; needs --key)")
    s.add_argument("--key", help="protocol 2: the session key file (dualtrain keygen)")
    s.add_argument("--duration", type=float, help="stop after this many seconds")
    s.add_argument("--idle-timeout", type=float, help="stop when no datagram arrived for this many seconds")
    s.add_argument("--out", help="write server.json, session.csv and windows.csv here at the end")
    s.add_argument("--overwrite", action="store_true", help="replace existing files in --out")
    s.add_argument("--no-record", action="store_true", help="keep no per-sample log")
    s.add_argument("--quiet", action="store_true", help="no progress lines")
    s.set_defaults(func=_cmd_serve)

    b = sub.add_parser(
        "bench", help="run every benchmark (docs/benchmarks.md only with --write-docs)",
        description="Run every benchmark in bench/ (estimation, shared control, safety, the real-time core and "
                    "path, server load test, training) and print the figures, with the peers' ratios; "
                    "--write-docs replaces docs/benchmarks.md with the report, --out FILE writes it elsewhere.",
    )
    b.add_argument("--quick", action="store_true", help="shorter runs (under 3 minutes)")
    b.add_argument("--json", help="also write the figures as JSON here")
    b.add_argument("--out", help="write the markdown report to this file")
    b.add_argument("--write-docs", action="store_true", help="replace the committed docs/benchmarks.md")
    b.set_defaults(func=_cmd_bench)

