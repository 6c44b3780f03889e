"""Shared Zenoh bus flags and session opening (the only place a Config is built)."""

from __future__ import annotations

import argparse
import json
import logging
import threading
from pathlib import Path

import zenoh

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
LOW_LATENCY = {"transport/unicast/lowlatency": "true", "transport/unicast/qos/enabled": "false"}
"""Zenoh's low-latency unicast transport: a put writes to the socket in the caller's thread instead
of handing over to a batching task, about half the CPU and latency per message here (see the
README). It cannot fragment: a message must stay under MAX_PAYLOAD. It needs QoS off. A peer
without it still connects (the transport falls back)."""
MAX_PAYLOAD = 32 * 1024
"""Largest message the services publish, in bytes. Measured here: the low-latency transport
delivers 45,000 bytes, loses 50,000 silently and then the link; 32 KiB leaves a margin."""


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
    """A Zenoh Config; with explicit endpoints, multicast scouting is off. Without a config file,
    the low-latency transport is on (a config file is taken as it is)."""
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    import os
    if not config_file and not os.environ.get('NOLL'):
        for key, value in LOW_LATENCY.items():
            conf.insert_json5(key, value)
    conf.insert_json5("mode", json.dumps(mode))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect or listen:
        conf.insert_json5("scouting/multicast/enabled", "false")
    # Two peers that learn of each other connect once (the one with the greater id dials), not
    # both at once: with the low-latency transport, the loser of that race could leave a pair
    # of services deaf to each other (seen here in 3 of 6 sessions).
    conf.insert_json5("scouting/gossip/autoconnect_strategy", '{ peer: { to_router: "always", to_peer: "greater-zid" } }')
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


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """zenoh.open, with a failure (endpoint in use, bad config) as an OSError of one short line.
    Zenoh's own log goes to stderr at level error, or as RUST_LOG says."""
    zenoh.init_log_from_env_or("error")
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        first = str(e).split(" at /")[0].split("\n")[0]
        raise OSError(f"cannot open the Zenoh session: {first}") from None


def pump(handler, on_item, name: str) -> threading.Thread:
    """Call `on_item` on every sample (or query) of a FIFO `handler`, in a thread of our own, until
    the channel closes (undeclared, or the session closing). Services take input this way rather
    than by Zenoh callbacks: a callback runs on Zenoh's receiving task, where a put on the
    low-latency transport can deadlock."""

    def loop() -> None:
        while True:
            try:
                item = handler.recv()
            except zenoh.ZError:  # channel closed
                return
            try:
                on_item(item)
            except Exception:  # keep taking input; the handler's owner decides what a failure means
                logging.getLogger("amps.bus").exception("failed on an input of %s", name)
            del item  # a query sends its final reply when dropped: not when the next one arrives

    t = threading.Thread(target=loop, name=name, daemon=True)
    t.start()
    return t


def subscribe(session: zenoh.Session, key: str, on_sample, capacity: int = 1 << 16):
    """A subscriber whose samples `on_sample` gets, one at a time and in order, in its own thread
    (see `pump`). The FIFO blocks Zenoh when full (back-pressure to a BLOCK publisher): it never drops."""
    sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))
    pump(sub.handler, on_sample, f"sub {key}")
    return sub


def warn_if_alone(session: zenoh.Session, log, after: float = 5.0) -> None:
    """Log once, from a timer thread, if no router or peer is connected `after` seconds from now."""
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
