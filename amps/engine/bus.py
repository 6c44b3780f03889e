"""The Zenoh bus as every process opens it: the session config, publishers, signals, waiting for
peers. The one place a zenoh.Config is built; services, replay play and the launcher share it."""

from __future__ import annotations

import argparse
import functools
import json
import logging
import re
import resource
import signal
import socket
import threading
import time
from pathlib import Path

import zenoh

from amps.core.errors import AmpsError

LIVELINESS = "amps/{session}/{service}/alive"
"""Liveliness token of a running service (declared once its subscribers are up)."""
READY = "amps/{session}/{service}/ready"
"""Liveliness token of a service that has seen every other service's `alive` token, so it knows
their subscribers (declared before those tokens) and nothing it publishes can miss one."""


class BusError(AmpsError):
    """The Zenoh session could not open (endpoint in use, bad config), or a peer never came."""


ROUTER_LIMITS = {"accept_timeout": 5000, "accept_pending": 10_000}
"""Zenoh's limits (transport/unicast) on the links a router accepts: one that has not finished its
handshake within accept_timeout ms is closed, and accept_pending of them may wait at once. With
Zenoh's defaults (10 s, 100), about 100 idle TCP connections, which need no credentials, blocked
every new session on the router (issue #25); 500 held open are now harmless (tests/test_security.py)."""
OPEN_FILES = 65_536
"""The open files (sockets) a router raises its soft limit to, up to the hard limit."""


def raise_open_files() -> None:
    """A router's soft limit of open files up to OPEN_FILES (the hard limit at most): each link is one."""

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = OPEN_FILES if hard == resource.RLIM_INFINITY else min(OPEN_FILES, hard)
    if soft != resource.RLIM_INFINITY and soft < want:
        resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))


def bus_config(connect: list[str], listen: list[str], mode: str | None = "peer", config_file: Path | None = None) -> zenoh.Config:
    """A Zenoh Config: `config_file`'s (if any), with `mode` (None: the file's) and the endpoints;
    with explicit endpoints, multicast scouting is off; a router's link limits are ROUTER_LIMITS."""
    try:
        conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
        if mode is not None:
            conf.insert_json5("mode", json.dumps(mode))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if connect or listen:
            conf.insert_json5("scouting/multicast/enabled", "false")
        if mode == "router":
            for k, v in ROUTER_LIMITS.items():
                conf.insert_json5(f"transport/unicast/{k}", json.dumps(v))
    except zenoh.ZError as e:
        raise BusError(f"bad Zenoh configuration: {_first_line(e)}") from None
    return conf


def clients_only(conf: zenoh.Config) -> zenoh.Config:
    """A router whose every session is a client (authenticated: amps.services.access) need not wait
    Zenoh's `scouting/delay` (500 ms) for scouted peers before zenoh.open returns: every `amps up`
    started half a second later for it. With peers (`--open-bus`) the delay stays: without it a
    peer's first puts were sometimes routed nowhere (1 run in 5 of the open-bus attack test)."""
    conf.insert_json5("scouting/delay", "0")
    return conf


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The Config of parsed bus flags (amps.engine.flags.add_bus_flags)."""
    return bus_config(args.connect, args.listen, args.mode, args.zenoh_config)


def _first_line(e: Exception) -> str:
    return str(e).split(" at /")[0].split("\n")[0]


@functools.cache
def _zenoh_log() -> None:
    """Zenoh's own errors (a link lost, a message it could not send) to stderr, once per process;
    RUST_LOG=warn or =debug shows more."""
    zenoh.init_log_from_env_or("error")


_STARTED: list[bool] = []
"""Non-empty once this process has opened a Zenoh session: Zenoh's runtime threads run from then on."""


def zenoh_started() -> bool:
    """Whether this process has opened a Zenoh session (then it must not fork a child that uses Zenoh:
    the child would have Zenoh's state without its threads)."""
    return bool(_STARTED)


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """zenoh.open, with a failure (endpoint in use, bad config) as a BusError of one short line."""
    _zenoh_log()
    _STARTED.append(True)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        raise BusError(f"cannot open the Zenoh session: {_first_line(e)}") from None


def why_refused(endpoint: str, with_credentials: bool) -> str:
    """Why a client could not open to `endpoint`, for people: nothing listens there, or a router is
    there and refused this login (Zenoh closes the link at once; it does not say why)."""

    m = re.match(r"^(tcp|tls|ws)/\[?([^\]]+?)\]?:(\d+)$", endpoint)
    if m is None:
        return f"no router answered at {endpoint}"
    try:
        socket.create_connection((m.group(2), int(m.group(3))), timeout=5).close()
    except OSError as e:
        return f"nothing answers at {endpoint} ({e.strerror or e})"
    if with_credentials:
        return (f"the router at {endpoint} refused this login: it does not know these credentials (another router's "
                f"`amps keys`?), this service is connected already (one session per Zenoh id: is it running twice?), "
                f"or, over TLS, this client does not trust its certificate")
    return f"the router at {endpoint} refused a login without credentials: give --credentials DIR/SESSION of `amps keys`"


def refused(e: Exception, endpoint: str, with_credentials: bool) -> str:
    """A failed client open, for people: Zenoh's line, then why (why_refused)."""
    return f"{str(e).rstrip('!. ')}: {why_refused(endpoint, with_credentials)}"


def warn_if_alone(session: zenoh.Session, log: logging.Logger, after: float = 5.0) -> None:
    """Log once, from a timer thread, if no router or peer is connected `after` seconds from now."""

    def check() -> None:
        try:
            info = session.info
            if not list(info.routers_zid()) and not list(info.peers_zid()):
                log.warning("not connected to any Zenoh router or peer after %.0f s; still trying (a router that "
                            "authenticates refuses a service without its --config of `amps keys`)", after)
        except Exception:  # noqa: BLE001 (best effort: the session may be closing or closed under this timer)
            pass

    t = threading.Timer(after, check)
    t.daemon = True
    t.start()


def declare_ready(session: zenoh.Session, sid: str, name: str, others: list[str], log: logging.Logger,
                  stop: threading.Event, timeout: float = float("inf"), then=None):
    """Wait until every other service of the session is up, then declare this one ready (a READY
    token, returned). The environment starts the session only when every service is ready: then
    every publisher knows every subscriber, the recorder's included, before the first message (a
    service that published before it knew the recorder's subscriber lost its first messages to it
    on a loaded machine). `then()` runs between the two (the web teacher waits for its page)."""
    wait_for_services(session, sid, others, timeout, log, stop=stop)
    if then is not None:
        then()
    return session.liveliness().declare_token(READY.format(session=sid, service=name))


def publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Reliable, blocking (never drops under load), express (no batching delay on the lockstep path),
    remote only (a service never hears itself)."""
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE, express=True,
                                     allowed_destination=zenoh.Locality.REMOTE)


def stop_on_signals(event: threading.Event) -> None:
    """SIGINT/SIGTERM set `event` so the process finishes cleanly.

    The handler hands the set to another thread: a handler runs in the main thread between two
    bytecodes, and one that took the event's lock itself deadlocked a service for good when a
    second SIGTERM came while the first was still inside `event.set()`."""

    def on_signal(*_) -> None:
        if not event.is_set():
            threading.Thread(target=event.set, name="stop", daemon=True).start()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)


def wait_for_services(session: zenoh.Session, sid: str, names: list[str], timeout: float, log: logging.Logger,
                      stop: threading.Event | None = None, every: float = 5.0, token: str = LIVELINESS) -> None:
    """Block until every named service of session `sid` has declared its liveliness `token`
    (LIVELINESS: it is up; READY: it has seen everyone else up).

    Says what it still waits for every `every` seconds; a set `stop` (a signal) or `timeout` seconds
    end the wait with a BusError naming the missing services."""
    deadline = time.monotonic() + timeout
    next_note = time.monotonic() + every
    want = {token.format(session=sid, service=n) for n in names}
    stop = stop or threading.Event()
    have: set[str] = set()
    changed = threading.Event()
    lock = threading.Lock()

    def on_token(sample: zenoh.Sample) -> None:  # the tokens up now (history), then each one declared or gone
        with lock:
            (have.add if sample.kind == zenoh.SampleKind.PUT else have.discard)(str(sample.key_expr))
        changed.set()

    # Woken by each token as it comes (a poll of 50 ms made every session start up to 0.1 s later).
    # Waiting for READY, the ALIVE tokens too: a service that is up but never ready waits for one
    # of its own --services list, and is not the one to blame.
    kinds = [token] + ([LIVELINESS] if token == READY else [])
    subs = [session.liveliness().declare_subscriber(k.format(session=sid, service="*"), on_token, history=True) for k in kinds]
    alive = {n: LIVELINESS.format(session=sid, service=n) for n in names}

    def missing_now() -> str:
        with lock:
            missing = sorted(k.split("/")[2] for k in want - have)
            up = [n for n in missing if token == READY and alive[n] in have]
        return ", ".join(f"{n} (up, but not ready: it waits for a service of its own --services list, which must be "
                         f"the same for every service)" if n in up else n for n in missing)

    try:
        while True:
            changed.clear()
            missing = missing_now()
            if not missing:
                return
            now = time.monotonic()
            if stop.is_set():
                raise BusError(f"stopped while waiting for {missing} of session {sid}")
            if now > deadline:
                raise BusError(f"services of session {sid} did not come up within {timeout:g} s: {missing}")
            if now >= next_note:
                left = f" ({deadline - now:.0f} s left)" if timeout != float("inf") else ""
                log.info("waiting for %s of session %s%s", missing, sid, left)
                next_note = now + every
            changed.wait(0.05)  # or a signal (stop), looked at as often
    finally:
        for sub in subs:
            sub.undeclare()
