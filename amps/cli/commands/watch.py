"""`amps watch`: a live (or played) session in the browser, the teacher's page without the buttons."""

from __future__ import annotations

import argparse

from amps.core.errors import ConfigError
from amps.engine.bus import config_from_args
from amps.engine.flags import add_bus_flags, non_negative_int, port_number, session_id
from amps.services.web import watch


def add(name: str, p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The flags of `amps watch`."""
    p.add_argument("--session", type=session_id, required=True, metavar="ID", help="the session to watch")
    add_bus_flags(p)
    p.add_argument("--web-host", default="127.0.0.1", help="address of the page (default 127.0.0.1)")
    p.add_argument("--web-port", type=port_number, default=0, help="port of the page (default 0: any free one)")
    p.add_argument("--foxglove", action="store_true",
                   help="serve the session to Foxglove (the Foxglove WebSocket protocol, read-only) instead of the page: "
                        "on --web-host, --web-port")
    p.add_argument("--lane", type=non_negative_int, help="with --foxglove, the lane drawn of a many-lane session (default 0)")
    return {name: p}


def cmd_watch(args) -> int:
    if args.foxglove:
        from amps.services.foxglove_live import serve  # lazy: the Foxglove SDK, only for this server

        return serve(args.session, config_from_args(args), args.web_host, args.web_port, args.lane or 0)
    if args.lane is not None:
        raise ConfigError("--lane goes with --foxglove (the page shows one lane, lane 0)")
    return watch(args.session, config_from_args(args), args.web_host, args.web_port)


def run(name: str, args, parsers) -> int:
    return cmd_watch(args)
