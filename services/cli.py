"""`amps service NAME ...`: parse a service's flags and run it (also `python -m amps.services.NAME`)."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from amps.core.errors import AmpsError, ConfigError
from amps.engine.bus import BusError, config_from_args, refused
from amps.engine.flags import Parser, add_bus_flags, output_file, port_number, seconds
from amps.engine.storage import holds_start, read
from amps.engine.topology import SERVICES, TOPOLOGY
from amps.services.access import check_identity
from amps.services.recorder import record
from amps.services.runtime import die_with_parent, log_for, serve, versions
from amps.services.session import add_session_flags, session_config

READY_TIMEOUT = 60.0
"""Seconds the environment waits for the other services of its session (--ready-timeout)."""


def service_parser(name: str) -> argparse.ArgumentParser:
    p = Parser(prog=f"amps service {name}", description=f"Run the AMPS {name} service.")
    add_session_flags(p)
    add_bus_flags(p)
    if name == "recorder":
        p.add_argument("--record", type=output_file(".mcap"), required=True, help="MCAP file to write")
    if name == "environment":
        p.add_argument("--ready-timeout", type=seconds, default=READY_TIMEOUT,
                       help=f"seconds to wait for the other services (default {READY_TIMEOUT:g})")
    if name == "teacher":
        p.add_argument("--web-host", default="127.0.0.1", help="--teacher web: address of the page (default 127.0.0.1)")
        p.add_argument("--web-port", type=port_number, default=0, help="--teacher web: port of the page (default 0: any free one)")
    if name in ("learner", "attention"):
        p.add_argument("--parent", type=Path, metavar="PATH",
                       help="a resumed session's parent recording, where it is not at the path the session names")
    return p


def run_service(name: str, argv: list[str]) -> int:
    """Parse `argv` for service `name` and run it until the session ends."""
    if name not in SERVICES:
        print(f"amps service: error: unknown service {name!r}; choose from {', '.join(SERVICES)}", file=sys.stderr)
        return 2
    die_with_parent()
    args = service_parser(name).parse_args(argv)
    try:
        cfg = session_config(args)
        if getattr(args, "parent", None) is not None and cfg.first_episode == 0:
            raise ConfigError("--parent goes with a resumed session (--first-episode N > 0)")
        conf = config_from_args(args)
        if args.zenoh_config is not None:
            check_identity(json.loads(conf.get_json("transport/auth/usrpwd/user")), name, cfg.session)
        if name == "recorder":
            return record(cfg, conf, args.record)
        service = TOPOLOGY[name]  # its core, by the session's kind and lanes (amps.engine.topology)
        if name == "environment":
            others = [s for s in cfg.services if s != "environment"]
            return serve(service.core(cfg, versions=versions()), conf, wait_for=others, ready_timeout=args.ready_timeout)
        if name == "teacher" and (args.web_host != "127.0.0.1" or args.web_port != 0) and cfg.teacher != "web":
            raise ConfigError("--web-host and --web-port go with --teacher web")
        node = service.core(cfg)
        k = cfg.first_episode
        if k > 0 and service.restores:  # resumed or restarted: from the parent's checkpoint
            parent = read(parent_path(cfg.parent_recording, args.parent))
            if not holds_start(parent, cfg.parent_started):
                raise AmpsError(f"{parent.path} is not the parent recording of this session: it holds session "
                                f"{', '.join(parent.sessions) or 'none'}, not the one that started at {cfg.parent_started} ns")
            service.restore(node, parent, k)
        if name == "teacher" and cfg.teacher == "web":
            from amps.services.web import TOKEN_ENV, WebTeacher  # lazy: aiohttp, only for the web teacher

            page = WebTeacher(node, args.web_host, args.web_port, os.environ.get(TOKEN_ENV), log_for("teacher"))
            return serve(node, conf, frontend=page)
        return serve(node, conf)
    except AmpsError as e:
        if isinstance(e, BusError) and str(e).startswith("cannot open the Zenoh session") and args.connect:
            e = refused(e, args.connect[0], args.zenoh_config is not None)
        print(f"amps service {name}: error: {e}", file=sys.stderr)
        return 2


def leave(code: int) -> None:
    """End a service's process with `code`, without the interpreter's teardown: its session is
    closed and its files are finished by then, and tearing down the interpreter (modules, Zenoh's
    runtime) took 40-80 ms, which the end of every session waited for (the launcher waits for every
    service). What is buffered for stdout and stderr, and the logs, are flushed first."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed, or the reader left
            pass
    os._exit(code)


def parent_path(stored: str, override: Path | None) -> Path:
    """A resumed session's parent recording: --parent, else the path its config names."""
    path = override or Path(stored)
    if not path.is_file():
        raise AmpsError(f"the parent recording {path} of this resumed session is missing; point at it with --parent PATH")
    return path


def main_for(name: str):
    """The `main()` of a service module, so `python -m amps.services.NAME` works."""

    def main(argv: list[str] | None = None) -> int:
        return run_service(name, sys.argv[1:] if argv is None else argv)

    return main
