"""`amps service NAME ...`: parse a service's flags and run it (also `python -m services.NAME`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

SERVICES = ("environment", "attention", "teacher", "learner", "recorder")


def service_parser(name: str) -> argparse.ArgumentParser:
    from amps.cli import Parser
    from services.bus import add_bus_flags
    from services.session import add_session_flags

    p = Parser(prog=f"amps service {name}", description=f"Run the AMPS {name} service.")
    add_session_flags(p)
    add_bus_flags(p)
    if name == "recorder":
        p.add_argument("--record", type=Path, required=True, help="MCAP file to write")
    if name == "environment":
        p.add_argument("--ready-timeout", type=float, default=60.0, help="seconds to wait for the other services")
    return p


def run_service(name: str, argv: list[str]) -> int:
    """Parse `argv` for service `name` and run it until the session ends."""
    if name not in SERVICES:
        print(f"amps service: error: unknown service {name!r}; choose from {', '.join(SERVICES)}", file=sys.stderr)
        return 2
    parser = service_parser(name)
    args = parser.parse_args(argv)
    from services.bus import config_from_args
    from services.session import session_config

    try:
        cfg = session_config(args)
        conf = config_from_args(args)
    except Exception as e:  # bad flag values, bad Zenoh config: one line, exit 2
        print(f"amps service {name}: error: {e}", file=sys.stderr)
        return 2
    try:
        return _run(name, cfg, conf, args)
    except OSError as e:  # the Zenoh session could not open, the recording cannot be written, ...
        print(f"amps service {name}: error: {e}", file=sys.stderr)
        return 2


def _run(name: str, cfg, conf, args) -> int:
    if name == "recorder":
        from services.recorder import record

        return record(cfg, conf, args.record)
    from amps.lockstep import NODES
    from services.runtime import serve, versions

    if name == "environment":
        node = NODES[name](cfg, versions=versions())
        others = [s for s in cfg.services if s != "environment"]
        return serve(node, conf, wait_for=others, ready_timeout=args.ready_timeout)
    node = NODES[name](cfg)
    if name == "learner" and cfg.first_episode > 0:
        from replay.recording import RecordingError
        from replay.resume import checkpoint_before

        try:
            node.restore(checkpoint_before(cfg.parent_recording, cfg.first_episode))
        except RecordingError as e:
            print(f"amps service learner: error: {e}", file=sys.stderr)
            return 2
    return serve(node, conf)


def main_for(name: str):
    """The `main()` of a service module, so `python -m services.NAME` works."""

    def main(argv: list[str] | None = None) -> int:
        return run_service(name, sys.argv[1:] if argv is None else argv)

    return main
