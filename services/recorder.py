"""Recorder service: every message of `amps/<session>/**` into an MCAP file, one channel per key.

JSON message encoding with the JSON Schema generated from each Struct; log time at receipt (when
the recorder takes the message from its queue), publish time from the sender's header; the session
start also as a metadata record. A chunk is flushed to the OS at the session start and at every episode
end and checkpoint (what a restart after a crash continues from; a kill -9 loses at most the
episode being played); SIGINT/SIGTERM finish the
file cleanly. At session end it waits until every service's report matches what it recorded from
that service.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections import defaultdict
from pathlib import Path

import msgspec
import zenoh

from amps.engine.bus import LIVELINESS, READY, open_session, stop_on_signals, warn_if_alone
from amps.engine.nodes import own_end
from amps.engine.storage import RecordingWriter, parent_reference
from amps.schemas.messages import (
    LaneCheckpoint,
    LaneEpisodeEnd,
    ServiceReport,
    SessionConfig,
    SessionEnd,
    SessionStart,
)
from amps.services.runtime import (
    EXIT_CANNOT_WRITE,
    EXIT_INTERRUPTED,
    EXIT_PEER_LEFT,
    Inbox,
    Outbox,
    Watch,
    cpu_seconds,
    log_for,
    login_of,
)

POLL = 0.005
"""Seconds the recorder sleeps when its queue is empty: it takes what arrived in one burst rather
than waking for every message. Log time is when a message is taken from the queue: within ~POLL of
its arrival while the recorder keeps up."""
CAPACITY = 1 << 20
"""Messages the recorder's queue holds before Zenoh holds back the publishers (it never drops)."""
NICE = 10
"""The recorder, Zenoh's threads in it included, runs at a lower CPU priority: it yields a CPU to a
service on the step's path; the queues absorb the delay, it catches up when the session ends, and
the services stay until it has left (amps.services.runtime.RECORDER_WAIT), so nothing is lost.
Measured (400-episode sessions, median of 4, same run): +10% steps/s at nice 19; niceing only the
thread that writes gained nothing, nor did the queue alone. Nice 10, not 19: beside a CPU-bound
process at nice 0 (a loaded machine), a nice-19 recorder got so little CPU (weight 15 of 1039) that
it could not finish its file before `amps up` gave up on it."""
SIGNAL_DRAIN = 4.0
"""Seconds the recorder keeps taking messages after SIGINT/SIGTERM, until it has the report of every
service still up, before it finishes the file (the services wait RECORDER_WAIT_STOPPED for it)."""
STRAYS_SAID = 5
"""Strays the recorder logs one by one; after these, one line every 1,000 and the total at the end."""
LEAVE_GRACE = 4.0
"""Seconds at most the recorder keeps taking messages after a service left before the session
ended, until it has the reports of the services still up (a lagging recorder also hears of the
leaving before it has read all that service sent)."""


def missing_from(expected: list[str], reports: dict[str, ServiceReport], seqs: dict[str, set[int]]) -> dict[str, object]:
    """Per expected service: 'no report', or how many of the messages it reported sending were not recorded."""
    out: dict[str, object] = {}
    for s in expected:
        if s not in reports:
            out[s] = "no report"
            continue
        sent = sum(reports[s].sent.values())
        lost = sent - sum(1 for q in seqs[s] if q < sent)
        if lost:
            out[s] = lost
    return out


def record(cfg: SessionConfig, conf: zenoh.Config, path: Path, report_timeout: float = 10.0) -> int:
    """Record session `cfg.session` to `path` until its end (or a signal); return an exit code."""
    log = log_for("recorder")
    if hasattr(os, "nice"):  # POSIX; before Zenoh starts its threads, so they run at this priority too
        os.nice(NICE)
    sid = cfg.session
    done = threading.Event()
    stop_on_signals(done)
    try:
        rec = RecordingWriter(path)
    except OSError as e:  # cannot open or start the file: a verdict a restart would repeat
        log.error("cannot write %s: %s; stopping", path, e)
        return EXIT_CANNOT_WRITE
    # Sequence numbers seen per publishing service: a stray message on a service's key (it is still
    # recorded) cannot make a lost one look delivered unless it also copies a missing seq.
    seqs: dict[str, set[int]] = defaultdict(set)
    reports: dict[str, ServiceReport] = {}
    ended, left = threading.Event(), threading.Event()
    failed: list[OSError] = []
    expected = [s for s in cfg.services if s != "recorder"]
    strays = [0]
    """Messages on a service's key from another login (recorded, counted for nothing)."""
    last_end = [cfg.first_episode - 1]
    """The last episode end recorded."""
    started: list[SessionStart | None] = [None]
    """The session's start (the environment's: what really ran, and each service's login)."""

    with open_session(conf) as session:
        inbox, out = Inbox(log), Outbox(session, sid, "recorder")

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            data = sample.payload.to_bytes()
            now = time.time_ns()
            msg = inbox.decode(sample)
            if msg is None:
                return
            login = login_of(sample.source_info.source_id) if sample.source_info is not None else ""
            try:
                rec.write(key, msg, data, now, login)
                if isinstance(msg, (SessionStart, LaneEpisodeEnd, LaneCheckpoint)):  # what a restart continues from
                    rec.flush()
            except OSError as e:  # disk full, file gone: stop the session loudly, not silently
                failed.append(e)
                log.error("cannot write %s: %s; stopping", path, e)
                return
            publisher = key.split("/")[2]
            # What came from another login of the key's service is recorded (on a channel of that
            # login: amps.engine.storage.own_messages leaves it out) but counts for nothing here.
            want = started[0].logins.get(publisher) if started[0] is not None else None
            if (want is not None and login != want) or (isinstance(msg, ServiceReport) and msg.service != publisher):
                inbox.dropped += 1
                strays[0] += 1
                if strays[0] <= STRAYS_SAID or strays[0] % 1000 == 0:  # counted each, said a few times (a flood is not logged whole)
                    log.warning("a %s on %s's key from %s, not its login %s: recorded as a stray, counted for nothing "
                                "(%d so far%s)", type(msg).__name__, publisher,
                                f"login {login}" if login else "an unattributed sender", want or "(not declared)", strays[0],
                                "; more are said every 1,000" if strays[0] == STRAYS_SAID else "")
                return
            match msg:
                case ServiceReport():
                    reports.setdefault(publisher, msg)
                case _:
                    seqs[publisher].add(msg.header.seq)
            match msg:
                case SessionStart():
                    # Its own: this session's, sent by the login it names for the environment.
                    if msg.config.session == sid and started[0] is None and msg.logins.get("environment", login) == login:
                        started[0] = msg
                        last_end[0] = msg.config.first_episode - 1
                    rec.metadata("session_start", {
                        "config": msgspec.json.encode(msg.config).decode(),
                        "versions": json.dumps(msg.versions),
                        "parent_recording": msg.parent_recording, "parent_episode": str(msg.parent_episode),
                        "parent_relative": parent_reference(Path(msg.parent_recording), path) if msg.parent_recording else "",
                    })
                case LaneEpisodeEnd() if msg.header.session == sid:
                    last_end[0] = max(last_end[0], msg.header.episode)
                case SessionEnd():
                    # Only the session's own end: its id, run and episode count (as its start says: the
                    # session's config, which may be a replayed one), after its last episode. A forged
                    # end is kept in the file, as the bus carried it, but ends nothing.
                    own = started[0].config if started[0] is not None else cfg
                    if own_end(msg, own, last_end[0]):
                        ended.set()
                    else:
                        inbox.dropped += 1
                        log.warning("a session end that cannot be this session's (episode %d of %d seen): not ending",
                                    last_end[0], own.episodes)

        sub = session.declare_subscriber(f"amps/{sid}/**", zenoh.handlers.FifoChannel(CAPACITY))
        token = session.liveliness().declare_token(LIVELINESS.format(session=sid, service="recorder"))
        watch = Watch(session, sid, expected, None, left, ended.is_set)
        log.info("recording session %s to %s", sid, path)
        warn_if_alone(session, log)
        ready = None  # declared in the loop below once every expected service has been seen up
        deadline = give_up = stop_by = None
        # This one loop takes every message and makes every decision, and decides only when its
        # queue is empty: a recorder that lags (it runs at a lower priority) records everything
        # that arrived before it acts on the session's end or on a service leaving, and what is
        # queued for up to SIGNAL_DRAIN seconds after a signal.

        def reported_by_all_still_up() -> bool:
            return all(s in reports or s in watch.gone for s in expected)

        while not failed:
            if ready is None and set(expected) <= watch.seen:  # see amps.engine.bus.READY
                ready = session.liveliness().declare_token(READY.format(session=sid, service="recorder"))
            sample = sub.try_recv()
            if sample is not None:
                on_sample(sample)
                if not done.is_set():
                    continue
            now = time.monotonic()
            if done.is_set():  # stopped: take the reports of the services still up, for SIGNAL_DRAIN at most
                stop_by = stop_by or now + SIGNAL_DRAIN
                if (sample is None and reported_by_all_still_up()) or now > stop_by:
                    break
                if sample is None:
                    time.sleep(POLL)
                continue
            if ended.is_set() and not missing_from(expected, reports, seqs):
                break
            if ended.is_set():
                deadline = deadline or now + report_timeout
                if now > deadline:
                    break
            elif left.is_set():  # a service left early: take the reports of those still up, LEAVE_GRACE at most
                give_up = give_up or now + LEAVE_GRACE
                if reported_by_all_still_up() or now > give_up:
                    log.error("service %s left the session before it ended; stopping", ", ".join(watch.left))
                    break
            time.sleep(POLL)
        watch.ending = True
        if failed:
            del sub, token, ready, watch
            return EXIT_CANNOT_WRITE
        missing = missing_from(expected, reports, seqs)
        complete = ended.is_set() and not missing
        if missing:
            log.warning("incomplete: per service, messages reported sent but not recorded: %s", missing)
        if strays[0]:
            log.warning("recorded %d stray messages from other logins of the session's services (readers leave them out)",
                        strays[0])
        rec.metadata("recorder", {
            "messages": str(rec.count), "dropped_inputs": str(inbox.dropped),
            "complete": "true" if complete else "false",
            "session_ended": "true" if ended.is_set() else "false",
        })
        rec.finish()
        log.info("wrote %d messages to %s (%s), %.2f s of CPU", rec.count, path, "complete" if complete else "INCOMPLETE",
                 cpu_seconds())
        out.report(inbox.dropped, recorded=rec.count)  # for whoever watches the bus: closing the session sends it
        del sub, token, ready
    # The recorder's exit code says what its file holds (docker-compose's --exit-code-from uses it):
    # whole; the session ended but messages are missing; a service left first; a signal came first.
    if complete:
        return 0
    if ended.is_set():
        return 1
    return EXIT_PEER_LEFT if left.is_set() else EXIT_INTERRUPTED

