"""`follow run` — follow a person with a real vehicle."""

from __future__ import annotations

import argparse

from follow.commands._unavailable import not_built_yet

DESCRIPTION = "follow a person with a real vehicle (not available yet: issue 6)."


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    return not_built_yet("run", 6, "the follow application")
