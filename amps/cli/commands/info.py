"""`amps info`: what a recording holds."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from amps.cli.commands.recordings import read_recording
from amps.replay.info import describe, render


def add(name: str, p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The flags of `amps info`."""
    info = p
    info.add_argument("recording", type=Path)
    info.add_argument("--json", action="store_true", help="print JSON for machines")
    return {"info": info}


def cmd_info(args) -> int:
    doc = describe(read_recording(args.recording))
    print(json.dumps(doc, indent=2) if args.json else render(doc))
    return 0


def run(name: str, args, parsers) -> int:
    return cmd_info(args)
