"""`amps export REC --foxglove OUT.mcap`: the recording's own messages, copied as they are, plus the
channels Foxglove draws (amps.engine.scene), at the recording's log times. The source is only read."""

from __future__ import annotations

import json
from pathlib import Path

from amps.engine.scene import TOPICS, Drawer, schemas
from amps.engine.storage import Extra, Recording, copy_with


def channels(rec: Recording, session: str | None = None, lane: int = 0) -> list[Extra]:
    """The Foxglove channels of one lane of a session, from its recorded messages."""
    start = rec.session(session)
    sid = start.config.session
    mine = sorted((e for e in rec.entries if e.msg.header.session == sid), key=lambda e: e.log_time)
    draw = Drawer(start.config, lane)
    out: dict[str, list] = {k: [] for k in TOPICS}
    for kind, m in draw.begin(mine[0].log_time):
        out[kind].append((mine[0].log_time, m))
    for e in mine:
        for kind, m in draw.on(e.msg, e.log_time):
            out[kind].append((e.log_time, m))
    return [Extra(TOPICS[k], name, schema, [(t, json.dumps(v, separators=(",", ":")).encode()) for t, v in out[k]])
            for k, (name, schema) in schemas().items()]


def export(rec: Recording, out: Path, session: str | None = None, lane: int = 0) -> int:
    """Write `out`: the recording `rec` (its file, copied as it is) with the Foxglove channels of
    lane `lane`; the messages written."""
    return copy_with(rec.path, out, channels(rec, session, lane))
