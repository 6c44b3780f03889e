"""`amps watch --foxglove`: a live session (or a played recording) served over the Foxglove
WebSocket protocol with the Foxglove SDK's own server, on 127.0.0.1 by default: the channels of
amps.engine.scene, drawn as the session's messages come, read-only (the server offers clients nothing to
publish). On a secured router it joins with the observer identity, which may hear all of its
session and say nothing but that it watches (its liveliness token, for `replay play --wait-for watch`)."""

from __future__ import annotations

import json
import sys
import threading
import time

import zenoh

from amps.core.errors import ConfigError
from amps.engine.bus import LIVELINESS, open_session, stop_on_signals
from amps.engine.scene import TOPICS, Drawer, schemas
from amps.schemas.messages import SessionConfig, SessionStart
from amps.services.runtime import Inbox, log_for

AGAIN = 2.0
"""Seconds between two sends of the table and its frame (a client that joins later draws them too)."""


def serve(sid: str, conf: zenoh.Config, host: str, port: int, lane: int = 0) -> int:
    """Serve session `sid` to Foxglove until SIGINT/SIGTERM; return an exit code."""
    try:
        import foxglove  # lazy: the Foxglove SDK, only for this server
    except ImportError:
        raise ConfigError("--foxglove needs the Foxglove SDK: pip install -c constraints.txt -e '.[foxglove]' "
                          "(make installs it)") from None
    log = log_for("foxglove")
    done = threading.Event()
    stop_on_signals(done)
    ctx = foxglove.Context()
    channels = {k: foxglove.Channel(TOPICS[k], schema=foxglove.Schema(name=name, encoding="jsonschema",
                                                                      data=json.dumps(schema).encode()),
                                    message_encoding="json", context=ctx)
                for k, (name, schema) in schemas().items()}
    lock = threading.Lock()
    drawer: list[Drawer | None] = [None]
    sent = [0]

    def emit(pairs, t: int) -> None:
        for kind, m in pairs:
            channels[kind].log(json.dumps(m, separators=(",", ":")).encode(), log_time=t)
            sent[0] += 1

    with open_session(conf) as session:
        inbox = Inbox(log)

        def on_sample(sample: zenoh.Sample) -> None:
            msg = inbox.decode(sample)
            if msg is None or msg.header.session != sid:
                return
            t = time.time_ns()
            with lock:
                if isinstance(msg, SessionStart):
                    drawer[0] = Drawer(msg.config, lane)
                    emit(drawer[0].begin(t), t)
                    return
                if drawer[0] is None:  # joined a session under way: its start is past, so the default table
                    log.warning("joined session %s under way: drawing it on the default table (its start, which "
                                "names the table, came before this watcher)", sid)
                    drawer[0] = Drawer(SessionConfig(session=sid), lane)
                    emit(drawer[0].begin(t), t)
                emit(drawer[0].on(msg, t), t)

        sub = session.declare_subscriber(f"amps/{sid}/**", on_sample)
        token = session.liveliness().declare_token(LIVELINESS.format(session=sid, service="watch"))
        try:
            server = foxglove.start_server(name=f"amps session {sid}", host=host, port=port, context=ctx)
        except Exception as e:  # noqa: BLE001 (the SDK raises its own error types for a port in use)
            log.error("cannot serve Foxglove on %s:%s: %s", host, port, str(e).splitlines()[0])
            return 2
        print(f"amps watch: session {sid} for Foxglove at ws://{host}:{server.port} (read-only; open it in Foxglove: "
              "Open connection, Foxglove WebSocket)", file=sys.stderr, flush=True)
        while not done.wait(AGAIN):
            with lock:
                if drawer[0] is not None:
                    t = time.time_ns()
                    emit(drawer[0].begin(t), t)
        server.stop()
        sub.undeclare()
        token.undeclare()
    log.info("sent %d Foxglove messages of session %s; dropped %d inputs", sent[0], sid, inbox.dropped)
    return 0

