"""`follow sim` — the whole follow loop against the built-in simulator."""

from __future__ import annotations

import argparse

from follow.commands._unavailable import not_built_yet

DESCRIPTION = "the whole follow loop against the built-in simulator (not available yet: issue 6)."


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)


def run(args: argparse.Namespace) -> int:
    return not_built_yet("sim", 6, "the simulator and the follow loop")
