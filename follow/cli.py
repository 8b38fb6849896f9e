"""The ``follow`` command line.

Each sub-command lives in its own module under ``follow.commands`` and exposes
``configure(parser)`` (adds its arguments) and ``run(args) -> int`` (the exit code).
"""

from __future__ import annotations

import os

# One BLAS/OpenMP thread for the whole process, before numpy is first imported (through a
# sub-command): on a loaded 2-core companion computer OpenBLAS's default threads make small
# matrix work 20x slower (performance-notes.md, "Threads"). A user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402

from follow import __version__  # noqa: E402

__all__ = ["main", "build_parser"]

# name → (module, one-line help). Order is the order shown in --help.
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("follow.commands.sim", "run the whole follow loop against the built-in simulator"),
    "run": ("follow.commands.run", "follow a person with a real vehicle (video source + MAVLink)"),
    "replay": ("follow.commands.replay", "re-run tracker and controller offline on a recorded flight"),
    "track": ("follow.commands.track", "evaluate trackers on OTB-layout sequences or videos"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="follow",
        description="Vision-based follow-me for PX4 and ArduPilot multicopters.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(
            name,
            help=help_text,
            description=getattr(module, "DESCRIPTION", help_text),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.configure(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``follow`` command; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.command is None:
        parser.print_help()
        return 2
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args._run(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
