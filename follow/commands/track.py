"""`follow track` — evaluate trackers on OTB-layout sequences."""

from __future__ import annotations

import argparse

from follow.commands._unavailable import not_built_yet

DESCRIPTION = "evaluate trackers on OTB-layout sequences (not available yet: issue 3)."


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    return not_built_yet("track", 3, "the tracking evaluation toolkit")
