"""Shared helper for sub-commands that are not built yet: say so plainly, exit 2."""

from __future__ import annotations

import sys


def not_built_yet(command: str, issue: int, what: str) -> int:
    print(
        f"follow {command}: not available yet ({what}: issue {issue}, still being built). "
        "Nothing was run.",
        file=sys.stderr,
    )
    return 2
