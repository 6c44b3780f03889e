"""Shared Zenoh bus flags and session opening (the only place a Config is built)."""

from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path

import zenoh

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


def add_bus_flags(parser: argparse.ArgumentParser) -> None:
    """--connect/--listen/--mode/--config, as in zenoh-python's examples."""
    g = parser.add_argument_group("bus")
    g.add_argument("--connect", "-e", action="append", default=[], metavar="ENDPOINT",
                   help=f"Zenoh endpoint to connect to, e.g. {DEFAULT_ROUTER} (repeatable)")
    g.add_argument("--listen", "-l", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:0 (repeatable)")
    g.add_argument("--mode", "-m", choices=("peer", "client", "router"), default="peer", help="Zenoh mode")
    g.add_argument("--config", dest="zenoh_config", type=Path, metavar="FILE", help="a Zenoh JSON5 config file")


def bus_config(connect: list[str], listen: list[str], mode: str = "peer", config_file: Path | None = None) -> zenoh.Config:
    """A Zenoh Config; with explicit endpoints, multicast scouting is off."""
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect or listen:
        conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The Config of parsed bus flags."""
    return bus_config(args.connect, args.listen, args.mode, args.zenoh_config)


def bus_argv(args: argparse.Namespace) -> list[str]:
    """The bus flags of parsed args as a command line (to start child services)."""
    out: list[str] = []
    for e in args.connect:
        out += ["--connect", e]
    for e in args.listen:
        out += ["--listen", e]
    if args.mode != "peer":
        out += ["--mode", args.mode]
    if args.zenoh_config:
        out += ["--config", str(args.zenoh_config)]
    return out


@functools.cache
def _zenoh_log() -> None:
    """Zenoh's own errors (a link lost, a message it could not send) to stderr, once per process;
    RUST_LOG=warn or =debug shows more."""
    zenoh.init_log_from_env_or("error")


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """zenoh.open, with a failure (endpoint in use, bad config) as an OSError of one short line."""
    _zenoh_log()
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        first = str(e).split(" at /")[0].split("\n")[0]
        raise OSError(f"cannot open the Zenoh session: {first}") from None


def warn_if_alone(session: zenoh.Session, log, after: float = 5.0) -> None:
    """Log once, from a timer thread, if no router or peer is connected `after` seconds from now."""
    import threading

    def check() -> None:
        try:
            info = session.info
            if not list(info.routers_zid()) and not list(info.peers_zid()):
                log.warning("not connected to any Zenoh router or peer after %.0f s; still trying", after)
        except Exception:  # the session may already be closed
            pass

    t = threading.Timer(after, check)
    t.daemon = True
    t.start()
