"""``dualtrain``, the command line: the training and safety commands of :mod:`rl.cli` and the live
path's (:mod:`live.cli`: ``station``, ``keygen``, ``serve --protocol 2``), in one parser."""

from __future__ import annotations

import sys

from live import cli as live_cli
from rl import cli as rl_cli

__all__ = ["build_parser", "main"]


def build_parser():
    """The whole command line's parser."""
    return rl_cli.build_parser(extra=live_cli.add_parsers)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dualtrain`` console script."""
    return rl_cli.main(argv, parser=build_parser())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
