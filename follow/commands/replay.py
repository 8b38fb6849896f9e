"""`follow replay` — offline replay of a recorded flight."""

from __future__ import annotations

import argparse

from follow.commands._unavailable import not_built_yet

DESCRIPTION = "offline replay of a recorded flight (not available yet: issue 7)."


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    return not_built_yet("replay", 7, "log replay")
