"""What the commands share: the restart count, the refusal of a flag that would be ignored, the
session id type, JSON out, and the running command's name for its warnings."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

RESTARTS = 3
"""How often `amps up` and `amps resume --live` recover a session from a dying service (--restart)."""


PROG = "amps"
"""The running command's name, for its warnings (`amps replay verify: warning: ...`): main sets it."""


def warn(text: str) -> None:
    print(f"{PROG}: warning: {text}", file=sys.stderr)


def given(args, *names: str) -> list[str]:
    """The flags among `names` the user gave (their defaults are None)."""
    return ["--" + n.replace("_", "-") for n in names if getattr(args, n, None) not in (None, False, [])]


def refuse(parser: argparse.ArgumentParser, flags: list[str], why: str) -> None:
    """A flag that would be ignored is an error: one line, exit 2."""
    if flags:
        parser.error(f"{' '.join(flags)}: {why}")


def write_json(path: Path, doc) -> None:
    """A document as JSON at `path`, its folder made (flags.output_file checked it may be)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))
