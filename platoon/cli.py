"""Command line: ``platoon run | compare | sweep | report | paper``."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from platoon import __version__
from platoon.errors import InputError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="platoon",
        description="Vehicle-platoon co-simulation with consensus controllers on Eclipse SUMO.",
    )
    parser.add_argument("--version", action="version", version=f"platoon {__version__}")
    parser.add_subparsers(dest="command", metavar="COMMAND")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command is None:
            parser.print_help()
            return 0
    except InputError as exc:
        print(f"platoon: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
