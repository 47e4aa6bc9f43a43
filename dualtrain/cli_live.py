"""The live subcommands of ``dualtrain``: ``serve`` (the window-rate server), ``station`` and ``keygen``.

The application's command line (:mod:`dualtrain.cli`) adds them to the parser; the policy a server
decides with is loaded there and handed in (this package never imports ``rl``).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from shared_control import argtypes

__all__ = ["add_parsers"]


def _cmd_serve(args: argparse.Namespace) -> int:
    """``serve``: decisions once per window for a dualtrain-station (docs/server.md, docs/protocol.md)."""
    from live.protocol import KeyFileError, read_key
    from live.server import DecisionServer, default_filter, rig_check
    from shared_control import ConstantPolicy

    out = Path(args.out) if args.out else None
    refused = None if out is None else argtypes.check_outputs(argtypes.outputs("serve", out), args.force)
    if refused:
        print(f"dualtrain serve: {refused}", file=sys.stderr)
        return 2
    try:
        key = read_key(args.key)
    except KeyFileError as exc:
        print(f"dualtrain serve: {exc}", file=sys.stderr)
        return 2
    if args.agent:
        load_agent = getattr(args, "load_agent", None)
        if load_agent is None:
            print("dualtrain serve: --agent needs the application's command line (python -m dualtrain)",
                  file=sys.stderr)
            return 2
        policy = load_agent(args.agent, args.allow_unverified)  # missing or corrupt: exit 2 with its reason
    else:
        policy = ConstantPolicy(args.constant)
    check, rig = None, None
    if args.rig:
        from shared_control.rig import load_rig

        rig = load_rig(args.rig)  # a bad profile: exit 2 naming the table and key (main)
        check = rig_check(rig)  # every setting of the block, ε too when the rig fixes it
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    hub = controls = dashboard = None
    if args.dashboard is not None:
        try:
            hub, controls, dashboard = _dashboard(args, out)
        except OSError as exc:
            print(f"dualtrain serve: cannot serve the dashboard on {args.dashboard_host}:{args.dashboard}: {exc}",
                  file=sys.stderr)
            return 2
    try:
        server = DecisionServer(key, policy, port=args.port, host=args.host,
                                make_filter=None if args.no_filter else default_filter,
                                log=None if out is None else out / "decisions.csv", check_hello=check, hub=hub,
                                controls=controls)
    except OSError as exc:
        print(f"dualtrain serve: cannot listen on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2
    server.warm_up()  # every import and the policy's first call now: a HELLO is then taken in milliseconds
    host, port = server.address
    print(f"dualtrain serve: listening on udp://{host}:{port}; the station's HELLO sets the settings block"
          + (f" (which must be the rig's, {rig.name})" if rig is not None else ""),
          flush=True)
    # a SIGTERM at any time from here on is a clean stop: the handler stays until server.json is written
    previous = signal.signal(signal.SIGTERM, lambda *_: server.stop())
    try:
        return _serve_and_report(args, server, rig, out, dashboard, controls)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _serve_and_report(args, server, rig, out, dashboard, controls) -> int:
    """Serve until the session ends, then write server.json (before the dashboard's last frames) and say what ran."""
    try:
        st = server.serve(timeout=args.duration, idle_timeout=args.idle_timeout)
    except KeyboardInterrupt:
        st = server.stats
    finally:
        server.close()
    summary = st.summary(rig)
    if out is not None:
        (out / "server.json").write_text(argtypes.summary_json(summary, indent=2) + "\n")
    if dashboard is not None:
        dashboard.stop()
        controls.close()
    if args.json:
        print(argtypes.summary_json(summary))
    else:
        print(f"served {st.sessions} session(s): {st.telemetry} telemetry datagrams, {st.decisions_sent} decisions "
              f"({st.resends} re-sent, {st.acks['applied']} applied, {st.acks['expired']} expired), "
              f"{sum(st.dropped.values())} datagrams dropped"
              + ("" if st.bye is None else f"; the station said BYE after {st.bye.ticks} ticks"))
        for why in st.refused:
            print(f"refused a station: {why}")
    if out is not None:
        print(f"wrote {out}/server.json, decisions.csv", file=sys.stderr if args.json else sys.stdout)
    return 0


def _dashboard(args: argparse.Namespace, out: Path | None):
    """The hub, the controls and the started dashboard of ``serve --dashboard``."""
    from live.controls import InstructorControls, new_token

    try:
        import starlette  # noqa: F401
        import uvicorn  # noqa: F401

        from live.dashboard import Dashboard, DashboardHub
    except ImportError:
        raise OSError("the dashboard needs starlette and uvicorn: pip install -e .[dashboard]") from None

    token = new_token()  # the dashboard's own secret, per run: never the station's key, nor derived from it
    if out is not None and (out / "controls.csv").exists() and not args.force:
        raise OSError(f"{out / 'controls.csv'} exists; use --force to replace it")
    if out is not None and args.force:
        (out / "controls.csv").unlink(missing_ok=True)
    controls = InstructorControls(token, log=None if out is None else out / "controls.csv")
    hub = DashboardHub()
    dash = Dashboard(hub, controls, host=args.dashboard_host, port=args.dashboard, certfile=args.dashboard_cert,
                     keyfile=args.dashboard_cert_key).start()
    print(f"dualtrain serve: dashboard at {dash.url}", flush=True)
    return hub, controls, dash


def _cmd_station(args: argparse.Namespace) -> int:
    from live.station import StationBuildError, build_station, settings_args

    try:
        exe = build_station()
    except StationBuildError as exc:
        print(f"dualtrain station: {exc}", file=sys.stderr)
        return 2
    if args.build:
        print(exe)
        return 0
    rest = [a for a in args.station_args if a != "--"]
    if args.rig:  # the rig's whole settings block as the program's flags; flags given after them win
        from shared_control.rig import load_rig

        rig = load_rig(args.rig)  # a bad profile: exit 2 naming the table and key (main)
        rest = settings_args(rig.settings, rmse_limit=rig.fixes_rmse_limit) + rest
    os.execv(str(exe), [str(exe), *rest])  # the station owns the process from here (signals, exit status)
    return 0  # pragma: no cover


def _cmd_keygen(args: argparse.Namespace) -> int:
    from live.protocol import KeyFileError, write_key

    if args.tls:
        return _tls_pair(Path(args.file), args.force)
    try:
        path = write_key(args.file, force=args.force)
    except KeyFileError as exc:
        print(f"dualtrain keygen: {exc}", file=sys.stderr)
        return 2
    print(f"wrote a new 32-byte long-term key to {path} (mode 0600); give the station and the server the same file "
          "(each session's keys are derived from it at the handshake)")
    return 0


def _tls_pair(folder: Path, force: bool) -> int:
    """``keygen --tls DIR``: a self-signed certificate (P-256, a year) and its key (mode 0600) for the dashboard."""
    import shutil
    import socket
    import subprocess

    crt, key = folder / "dashboard.crt", folder / "dashboard.key"
    if not force and (crt.exists() or key.exists()):
        print(f"dualtrain keygen: {crt} or {key} exists; use --force to replace them", file=sys.stderr)
        return 2
    openssl = shutil.which("openssl")
    if openssl is None:
        print("dualtrain keygen: --tls needs the openssl program (apt-get install openssl)", file=sys.stderr)
        return 2
    folder.mkdir(parents=True, exist_ok=True)
    key.unlink(missing_ok=True)
    os.close(os.open(key, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))  # owner-only before a byte is written
    names = f"DNS:localhost,IP:127.0.0.1,DNS:{socket.gethostname()}"
    res = subprocess.run([openssl, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
                          "-nodes", "-keyout", str(key), "-out", str(crt), "-days", "365", "-subj",
                          "/CN=dualtrain dashboard", "-addext", f"subjectAltName={names}"],
                         capture_output=True, text=True, timeout=60)
    if res.returncode != 0:
        print(f"dualtrain keygen: openssl failed: {res.stderr.strip()[-300:]}", file=sys.stderr)
        return 2
    os.chmod(key, 0o600)
    print(f"wrote a self-signed certificate {crt} ({names}) and its key {key} (mode 0600): serve --dashboard-host "
          f"HOST --dashboard-cert {crt} --dashboard-cert-key {key}")
    return 0



def _regular_file(text: str) -> str:
    """An argparse type: the path of an existing regular file (a certificate, a key)."""
    if not os.path.isfile(text):
        raise argparse.ArgumentTypeError(f"{text!r} is not an existing regular file")
    return text


def add_parsers(sub, load_agent=None) -> None:
    """Add ``serve``, ``station`` and ``keygen``; ``load_agent(path)`` → the policy of a checkpoint (``--agent``)."""
    s = sub.add_parser(
        "serve", help="decide the trainee's authority once per window for a dualtrain-station (UDP, authenticated)",
        description="Run the window-rate engagement server: a dualtrain-station streams telemetry over UDP "
                    "(protocol v4, docs/protocol.md); at each window's end the server assesses the trainee's skill, "
                    "asks the policy (an agent checkpoint or a constant) for ω̂ and sends the predictive filter's "
                    "ω target for the next window. A handshake gives each session its own keys, derived from the "
                    "long-term key file; every datagram is authenticated. The "
                    "per-sample safety is the station's; if the server pauses or dies the station goes "
                    "expert-only. Listens on loopback by default.",
    )
    s.add_argument("--key", required=True,
                   help="the long-term key file, the station's (make one with dualtrain keygen)")
    pol = s.add_mutually_exclusive_group()
    pol.add_argument("--agent", help="a DDPG checkpoint (agent.safetensors) to decide ω̂, or an ensemble's folder "
                                     "(the median of its members' proposals)")
    s.add_argument("--allow-unverified", action="store_true",
                   help="read a format-1 checkpoint, which carries no SHA-256 of its tensors (only if you trust it)")
    pol.add_argument("--constant", type=argtypes.unit_interval, default=1.0,
                     help="a constant ω̂ in [0, 1] instead (default 1.0)")
    s.add_argument("--rig", metavar="FILE", help="a rig profile: a station whose HELLO disagrees with any of its "
                                                 "settings (rate, window, ε if it sets one, ζ, rate limit, contract, "
                                                 "workspace box, time-outs) is refused, each disagreement named, and "
                                                 "told why")
    s.add_argument("--no-filter", action="store_true",
                   help="send the proposal ζ·ω̂ without the predictive filter (the station's guard still bounds it)")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")
    s.add_argument("--port", type=argtypes.port, default=47000, help="UDP port (0: any free port; default 47000)")
    s.add_argument("--protocol", type=int, choices=[4], default=4,
                   help="the protocol (4, the only one; an older station's HELLO is refused and named)")
    s.add_argument("--duration", type=argtypes.seconds, help="stop after this many seconds")
    s.add_argument("--idle-timeout", type=argtypes.seconds, help="stop when no datagram arrived for this many seconds")
    s.add_argument("--out", help="write decisions.csv (as the session runs) and server.json (at the end) here")
    s.add_argument("--force", "--overwrite", dest="force", action="store_true", help="replace existing files in --out")
    s.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    s.add_argument("--dashboard", type=argtypes.port, nargs="?", const=8050, default=None, metavar="PORT",
                   help="serve the instructor's live dashboard in the browser (default port 8050; 0: any free "
                        "port); its address, with the control token, is printed at start")
    s.add_argument("--dashboard-host", default="127.0.0.1", metavar="HOST",
                   help="the dashboard's interface (default loopback; any other only over TLS: --dashboard-cert)")
    s.add_argument("--dashboard-cert", metavar="FILE", type=_regular_file,
                   help="the dashboard's TLS certificate (PEM; dualtrain keygen --tls DIR makes a self-signed one)")
    s.add_argument("--dashboard-cert-key", metavar="FILE", type=_regular_file,
                   help="the certificate's private key (PEM)")
    s.set_defaults(func=_cmd_serve, load_agent=load_agent)

    st = sub.add_parser(
        "station", help="run dualtrain-station, the 1 kHz loop in C (built on first use)",
        description="Build (when missing or out of date) and run dualtrain-station, the C program that runs the "
                    "1 kHz loop on the real-time core: consoles from a source (synthetic or a recorded CSV), the "
                    "command to a sink, a per-sample log, a JSON summary. Everything after 'station' goes to the "
                    "program; 'dualtrain station -- --help' lists its options.",
    )
    st.add_argument("--build", action="store_true", help="only build it and print its path")
    st.add_argument("--rig", metavar="FILE", help="a rig profile (rig.toml): its whole settings block (rate, window, "
                                                  "ε if it sets one, ζ, rate limit, continuity contract, workspace "
                                                  "box, time-outs) as the program's flags; flags after it win")
    st.add_argument("station_args", nargs=argparse.REMAINDER, help="the program's own options")
    st.set_defaults(func=_cmd_station)

    k = sub.add_parser("keygen", help="write a new long-term key file (protocol v4), or a dashboard's TLS pair",
                       description="Write a new random 32-byte key as 64 hex digits, readable by its owner only "
                                   "(mode 0600). The station and the server read the same file (--key FILE); "
                                   "each session's keys are derived from it at the handshake. With --tls, FILE is "
                                   "a folder: a self-signed certificate and its key for serve --dashboard-host.")
    k.add_argument("file", help="the key file to create (with --tls: the folder for dashboard.crt and dashboard.key)")
    k.add_argument("--tls", action="store_true", help="write a self-signed TLS certificate and key instead (openssl)")
    k.add_argument("--force", action="store_true", help="replace an existing key file")
    k.set_defaults(func=_cmd_keygen)
