"""``dualtrain``, the command line: the training and safety commands of :mod:`rl.cli`, the live path's
(:mod:`live.cli`: ``serve``, ``station``, ``keygen``), ``report`` (:mod:`dualtrain.report`) and ``bench``, in
one parser.

The application is the one place that knows both the agent and the live path: it loads a checkpoint's
policy for ``serve --agent`` and hands it in.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from live import cli as live_cli
from rl import cli as rl_cli

__all__ = ["build_parser", "main"]

BENCH_DESCRIPTION = ("Run every benchmark in bench/ (estimation, shared control, safety, the real-time core and "
                     "path, the station and server under faults, training) and print the figures, with the peers' "
                     "ratios; --write-docs replaces docs/benchmarks.md with the report, --out FILE writes it "
                     "elsewhere.")


def load_agent(path: str, allow_unverified: bool = False):
    """The numpy policy of a DDPG checkpoint (refused, without running code, when corrupt; a format-1 file only with
    ``allow_unverified``)."""
    from rl.ddpg import DDPG

    return DDPG.load(path, allow_unverified=allow_unverified).numpy_policy()  # a CheckpointError is a ValueError


def _cmd_bench(args: argparse.Namespace) -> int:
    script = Path(__file__).resolve().parent.parent / "bench" / "run_all.py"
    if not script.exists():
        print("dualtrain bench: bench/run_all.py is part of the source tree; run it from a checkout",
              file=sys.stderr)
        return 2
    argv = [sys.executable, str(script)] + (["--quick"] if args.quick else [])
    argv += (["--json", args.json] if args.json else []) + (["--out", args.out] if args.out else [])
    argv += ["--write-docs"] if args.write_docs else []
    return subprocess.run(argv).returncode


def _cmd_report(args: argparse.Namespace) -> int:
    from shared_control import argtypes as A

    from .report import write_report

    out = Path(args.out)
    refused = A.check_outputs([out], args.force)
    if refused:
        print(f"dualtrain report: {refused}", file=sys.stderr)
        return 2
    path = write_report(args.folders, out, title=args.title)  # a folder with nothing to report: exit 2 (main)
    print(f"wrote {path} ({path.stat().st_size // 1024} KiB, self-contained: open it in any browser, or print it)")
    return 0


def _add_parsers(sub) -> None:
    live_cli.add_parsers(sub, load_agent=load_agent)
    b = sub.add_parser("bench", help="run every benchmark (docs/benchmarks.md only with --write-docs)",
                       description=BENCH_DESCRIPTION)
    for flag, what in (("--quick", "shorter runs (under 3 minutes)"),
                       ("--write-docs", "replace the committed docs/benchmarks.md")):
        b.add_argument(flag, action="store_true", help=what)
    b.add_argument("--json", help="also write the figures as JSON here")
    b.add_argument("--out", help="write the markdown report to this file")
    b.set_defaults(func=_cmd_bench)
    r = sub.add_parser("report", help="one self-contained HTML report of sessions (served, regulated, trained)",
                       description="Write one HTML file for a session or a trainee's series of sessions: skill "
                                   "Φ_Δ, authority and deviation against ε per window (with the filter's "
                                   "interventions), their trend across sessions, the summary numbers and every "
                                   "figure of the folders. Each DIR is what serve --out, regulate, train, "
                                   "validate or reproduce wrote. No external requests; printable.")
    r.add_argument("folders", nargs="+", metavar="DIR", help="output folders, in the order of the sessions")
    r.add_argument("--out", default="report.html", metavar="FILE", help="the report (default report.html)")
    r.add_argument("--title", default=None, help="the report's title")
    r.add_argument("--force", action="store_true", help="replace an existing report")
    r.set_defaults(func=_cmd_report)


def build_parser() -> argparse.ArgumentParser:
    """The whole command line's parser."""
    return rl_cli.build_parser(extra=_add_parsers)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dualtrain`` console script."""
    return rl_cli.main(argv, parser=build_parser())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
