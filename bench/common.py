"""What every benchmark script shares: its command line (--quick, --json) and writing the figures."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable


def bench_main(doc: str, run: Callable[..., dict], report: Callable[[dict], None], extra=None) -> dict:
    """Parse ``--quick``/``--json`` (plus ``extra(parser)``), run, print the report, write JSON if asked."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", help="write the figures as JSON")
    parser.add_argument("--quick", action="store_true", help="fewer samples and repeats")
    if extra is not None:
        extra(parser)
    args = parser.parse_args()
    kwargs = {k: v for k, v in vars(args).items() if k not in ("json",)}
    figures = run(**kwargs)
    report(figures)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(figures, fh, indent=2)
    return figures
