"""`amps replay play`: publish a recording back onto the bus in recorded order, at a chosen rate."""

from __future__ import annotations

import fnmatch
import logging
import threading
import time
from typing import Sequence

import msgspec
import zenoh

from amps.core.progress import progress_bar
from amps.engine.bus import open_session, publisher, stop_on_signals, wait_for_services
from amps.engine.storage import Entry, Recording
from amps.schemas.messages import Message, SessionStart, encode, key_expr

log = logging.getLogger("amps.play")


def _say_waits() -> None:
    """`amps replay play` says what it waits for (the services' log format)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")


def select(rec: Recording, topics: Sequence[str] = (), start_episode: int = 0) -> list[Entry]:
    """Entries in recorded order, filtered by topic patterns (fnmatch on the key or its last two
    segments, e.g. `learner/*`) and by episode (the session start is always kept)."""
    out = []
    for e in rec.entries:
        if topics:
            short = "/".join(e.topic.split("/")[2:])
            if not any(fnmatch.fnmatchcase(e.topic, p) or fnmatch.fnmatchcase(short, p) for p in topics):
                continue
        if e.msg.header.episode < start_episode and not isinstance(e.msg, SessionStart) and e.msg.header.episode >= 0:
            continue
        out.append(e)
    return out


def renamed(msg: Message, session: str) -> Message:
    """The message as it would have been in session `session`."""
    msg = msgspec.structs.replace(msg, header=msgspec.structs.replace(msg.header, session=session))
    if isinstance(msg, SessionStart):
        msg = msgspec.structs.replace(msg, config=msgspec.structs.replace(msg.config, session=session))
    return msg


def play(entries: list[Entry], conf: zenoh.Config, rate: float | None, session: str | None = None,
         loop: bool = False, wait_for: Sequence[str] = (), ready_timeout: float = 30.0) -> tuple[int, bool]:
    """Publish `entries`; rate None is as fast as possible, else log-time gaps are divided by `rate`.
    Returns the number of messages published and whether any subscriber matched any of them."""
    done = threading.Event()
    stop_on_signals(done)
    sent = 0
    heard = threading.Event()

    def on_matching(status) -> None:
        if status.matching:
            heard.set()

    with open_session(conf) as z:
        if wait_for:
            _say_waits()
            sid = session or entries[0].msg.header.session
            wait_for_services(z, sid, list(wait_for), ready_timeout, log, stop=done)
        pubs: dict[str, zenoh.Publisher] = {}
        listeners = []
        bar = progress_bar(len(entries), "play", "msg")
        while not done.is_set():
            t0_log, t0 = entries[0].log_time, time.monotonic()
            for e in entries:
                if done.is_set():
                    break
                if rate:
                    delay = (e.log_time - t0_log) / 1e9 / rate - (time.monotonic() - t0)
                    if delay > 0:
                        done.wait(delay)
                if session or e.upgraded:  # renamed, or an older schema's message: in today's form
                    msg = renamed(e.msg, session) if session else e.msg
                    key, data = key_expr(msg.header.session, type(msg), e.topic.split("/")[2]), encode(msg)
                else:
                    key, data = e.topic, e.data
                if key not in pubs:
                    pubs[key] = publisher(z, key)
                    listeners.append(pubs[key].declare_matching_listener(on_matching))
                pubs[key].put(data)
                sent += 1
                bar.update(1)
            if not loop:
                break
        bar.close()
        time.sleep(0.2)  # let the last messages leave
        heard_any = heard.is_set() or any(p.matching_status.matching for p in pubs.values())
        del listeners
    return sent, heard_any
