"""The live subcommands of ``dualtrain``: ``station``, ``keygen`` and the protocol-2 server behind ``serve``.

The application's command line (:mod:`dualtrain.cli`) adds them to the parser; the policy a server
decides with is loaded there and handed in (this package never imports ``rl``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

__all__ = ["add_parsers", "serve_v2"]


def serve_v2(args: argparse.Namespace, policy, out: Path | None) -> int:
    """``serve --protocol 2``: decisions once per window for a dualtrain-station (docs/protocol.md)."""
    from dataclasses import asdict

    from live.protocol import KeyFileError, read_key
    from live.server import DecisionServer, default_filter

    if not args.key:
        print("dualtrain serve: --protocol 2 needs --key FILE (make one with dualtrain keygen)", file=sys.stderr)
        return 2
    try:
        key = read_key(args.key)
    except KeyFileError as exc:
        print(f"dualtrain serve: {exc}", file=sys.stderr)
        return 2
    server = DecisionServer(key, policy, port=args.port, host=args.host,
                            make_filter=default_filter)
    host, port = server.address
    print(f"dualtrain serve: protocol 2, listening on udp://{host}:{port}; the station's HELLO sets ε, ζ and "
          "the window", flush=True)
    try:
        st = server.serve(timeout=args.duration, idle_timeout=args.idle_timeout)
    except KeyboardInterrupt:
        st = server.stats
    finally:
        server.close()
    summary = {"session": None if st.session is None else f"{st.session:016x}", "telemetry": st.telemetry,
               "decisions_sent": st.decisions_sent, "resends": st.resends, "acks": st.acks, "dropped": st.dropped,
               "bye": None if st.bye is None else asdict(st.bye), "decide_seconds": round(st.decide_seconds, 4)}
    print(json.dumps(summary))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "server.json").write_text(json.dumps(summary, indent=2) + "\n")
    return 0


def _cmd_station(args: argparse.Namespace) -> int:
    from live.station import StationBuildError, build_station

    try:
        exe = build_station()
    except StationBuildError as exc:
        print(f"dualtrain station: {exc}", file=sys.stderr)
        return 2
    if args.build:
        print(exe)
        return 0
    rest = [a for a in args.station_args if a != "--"]
    os.execv(str(exe), [str(exe), *rest])  # the station owns the process from here (signals, exit status)
    return 0  # pragma: no cover


def _cmd_keygen(args: argparse.Namespace) -> int:
    from live.protocol import KeyFileError, write_key

    try:
        path = write_key(args.file, force=args.force)
    except KeyFileError as exc:
        print(f"dualtrain keygen: {exc}", file=sys.stderr)
        return 2
    print(f"wrote a new 32-byte session key to {path} (mode 0600); give the station and the server the same file")
    return 0



def add_parsers(sub) -> None:
    """Add ``station`` and ``keygen``, and give ``serve`` its protocol-2 server."""
    if "serve" in sub.choices:
        sub.choices["serve"].set_defaults(serve_v2=serve_v2)
    st = sub.add_parser(
        "station", help="run dualtrain-station, the 1 kHz loop in C (built on first use)",
        description="Build (when missing or out of date) and run dualtrain-station, the C program that runs the "
                    "1 kHz loop on the real-time core: consoles from a source (synthetic or a recorded CSV), the "
                    "command to a sink, a per-sample log, a JSON summary. Everything after 'station' goes to the "
                    "program; 'dualtrain station -- --help' lists its options.",
    )
    st.add_argument("--build", action="store_true", help="only build it and print its path")
    st.add_argument("station_args", nargs=argparse.REMAINDER, help="the program's own options")
    st.set_defaults(func=_cmd_station)

    k = sub.add_parser("keygen", help="write a new session key file (protocol v2)",
                       description="Write a new random 32-byte key as 64 hex digits, readable by its owner only "
                                   "(mode 0600). The station and the server read the same file (--key FILE).")
    k.add_argument("file", help="the key file to create")
    k.add_argument("--force", action="store_true", help="replace an existing key file")
    k.set_defaults(func=_cmd_keygen)
