"""The recording format: one MCAP file per session (or several), written by the recorder and read
by every replay tool. One storage layer under both, versioned (docs/design.md, "Recordings").

A file has profile `amps`, a metadata record `amps` naming the format and schema versions, one
channel per key expression (and login: the Zenoh session id the messages came from, in the
channel's metadata) with JSON messages and the JSON Schema of their Struct, and metadata
records `session_start`, `recorder` and `platform` (where the file was made: the math, numpy and
its SIMD dispatch, CPU, Python, OS and C library; amps.core.ieeemath.machine). Readers refuse a newer or unknown version in one line;
files written before versions were recorded (format 0) read as they always did.
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import msgspec

from amps.core.errors import AmpsError
from amps.core.ieeemath import machine
from amps.engine.nodes import lane_count, one_lane
from amps.schemas.messages import (
    LEGACY_TYPES,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    LaneCheckpoint,
    LaneEpisodeEnd,
    LaneTrueAttention,
    ServiceReport,
    SessionStart,
    json_schema,
    key_expr,
    type_for_key,
    upgrade,
)

PROFILE = "amps"
"""MCAP profile of every AMPS recording."""
LIBRARY = "amps-recorder"
FORMAT_VERSION = 1
"""Layout of the file (records, channels, metadata). 0: files from before versions were recorded."""
VERSION_RECORD = "amps"
"""Name of the metadata record holding format_version and schema_version, written first."""
PLATFORM_RECORD = "platform"
"""Name of the metadata record saying where the file was made (amps.core.ieeemath.machine)."""
_DECODERS = {t: msgspec.json.Decoder(t) for t in (*MESSAGE_TYPES, *LEGACY_TYPES)}


def decode_recorded(topic: str, data: bytes, today: bool = True):
    """A recorded message of channel `topic`, decoded as its channel's type (also a legacy type of an
    older schema), in today's form (`today`) or as written; None for a topic that is not AMPS's;
    msgspec.DecodeError/ValidationError for bytes that are not that type."""
    t = type_for_key(topic, legacy=True)
    if t is None:
        return None
    msg = _DECODERS[t].decode(data)
    return upgrade(msg) if today else msg


def _corrupt() -> tuple[type[Exception], ...]:
    """What the MCAP stream reader raises on a cut or corrupt file (RuntimeError: a bad LZ4 frame)."""
    import zstandard  # lazy: MCAP's modules cost a service that writes and reads no file 30 ms at start
    from mcap.exceptions import McapError  # lazy: as above

    return McapError, struct.error, EOFError, ValueError, KeyError, OSError, zstandard.ZstdError, RuntimeError


class RecordingError(AmpsError):
    """A file that cannot be read as an AMPS recording; the message is one line for people."""


class RecordingWriter:
    """An MCAP file being written: schemas per message type, channels per key expression."""

    def __init__(self, path: Path):
        from mcap.writer import CompressionType, Writer  # lazy: see _corrupt

        self.path = path
        self._file = open(path, "wb")
        self.writer = Writer(self._file, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library=LIBRARY)
        self.writer.add_metadata(VERSION_RECORD, {"format_version": str(FORMAT_VERSION),
                                                  "schema_version": str(SCHEMA_VERSION)})
        self.writer.add_metadata(PLATFORM_RECORD, machine())
        self.schemas = {
            t.__name__: self.writer.register_schema(name=f"amps.{t.__name__}", encoding="jsonschema",
                                                    data=json.dumps(json_schema(t)).encode())
            for t in MESSAGE_TYPES
        }
        self.channels: dict[tuple[str, str], int] = {}
        self.count = 0
        self.finished = False
        self._file.flush()


    def write(self, key: str, msg, data: bytes, log_time: int, login: str = "") -> None:
        """One message of channel `key`, from Zenoh session `login` (its source's id; "" unknown):
        a channel per (key, login), so a reader can tell a service's own messages from another
        login's on the same key (own_messages)."""
        name = type(msg).__name__
        if (key, login) not in self.channels:
            self.channels[key, login] = self.writer.register_channel(
                topic=key, message_encoding="json", schema_id=self.schemas[name], metadata={"login": login} if login else {})
        self.writer.add_message(channel_id=self.channels[key, login], log_time=log_time, data=data,
                                publish_time=msg.header.stamp_ns or log_time, sequence=msg.header.seq & 0xFFFFFFFF)
        self.count += 1

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self.writer.add_metadata(name, data)

    def flush(self) -> None:
        """End the chunk and hand it to the OS: a process killed after this loses none of it."""
        self.writer.flush()
        self._file.flush()

    def finish(self) -> None:
        if not self.finished:
            self.writer.finish()
            self._file.close()
            self.finished = True


@dataclass
class Extra:
    """A channel to add to a copy of a recording (copy_with): its topic, schema and messages."""

    topic: str
    schema_name: str
    schema: dict
    messages: list[tuple[int, bytes]]
    """(log time ns, JSON bytes), in time order."""


def copy_with(src: Path, dst: Path, extra: list[Extra]) -> int:
    """Write `dst`: every record of recording `src` as it is (its header, schemas, channels with their
    metadata, messages, metadata records), then the `extra` channels (JSON with a JSON Schema of
    the given name), which replace any of `src`'s on the same topics; `src` is only read. Returns
    the messages written."""
    from mcap.reader import make_reader  # lazy: see _corrupt
    from mcap.writer import CompressionType, Writer  # lazy: as above

    if Path(src).resolve() == Path(dst).resolve():
        raise RecordingError(f"{dst} is the recording itself: write the copy to another file")
    n = 0
    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        head = r.get_header()
        w = Writer(g, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        w.start(profile=head.profile, library=head.library)
        for meta in r.iter_metadata():
            w.add_metadata(meta.name, dict(meta.metadata))
        schemas, channels = {}, {}
        replaced = {x.topic for x in extra}  # (a copy of a copy: its old extra channels give way to the new)
        for schema, channel, m in r.iter_messages(log_time_order=False):
            if channel.topic in replaced:
                continue
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas.get(schema.id, 0) if schema else 0, dict(channel.metadata))
            w.add_message(channels[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
            n += 1
        for x in extra:
            sid = w.register_schema(x.schema_name, "jsonschema", json.dumps(x.schema).encode())
            cid = w.register_channel(x.topic, "json", sid)
            for k, (t, data) in enumerate(x.messages):
                w.add_message(cid, t, data, t, k)
                n += 1
        w.finish()
    return n


@dataclass
class Entry:
    """One recorded message."""

    topic: str
    log_time: int
    publish_time: int
    msg: object
    data: bytes
    upgraded: bool = False
    """`msg` is an older schema's message in today's form (`topic` is today's key; `data`, as written)."""
    login: str = ""
    """The Zenoh session id it came from, as the recorder had it ("" in a file from before schema 6)."""


@dataclass
class Recording:
    """Everything read from one recording file, in file order."""

    path: Path
    entries: list[Entry] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    format_version: int = 0
    schema_version: int = 0
    finished: bool = False
    """The file ends with a footer: the writer finished it."""
    truncated: bool = False
    recovered_bytes: int = 0
    total_bytes: int = 0
    bad_messages: int = 0
    """Messages whose JSON did not decode as their channel's type (dropped)."""
    foreign: int = 0
    """Messages on channels outside `amps/` (another tool's, e.g. the Foxglove channels of an export): not read."""
    strays: int = 0
    """Messages left out as not their publisher's own (see own_messages)."""
    contested: list[str] = field(default_factory=list)
    """Sequence numbers of a publisher recorded twice with different content, for people (see
    own_messages): which of the two the session used cannot be told, so verify fails on it."""
    warnings: list[str] = field(default_factory=list)

    @property
    def sessions(self) -> dict[str, SessionStart]:
        """Each session's start (the first, if the file holds more than one for an id)."""
        out: dict[str, SessionStart] = {}
        for e in self.entries:
            if isinstance(e.msg, SessionStart):
                out.setdefault(e.msg.config.session, e.msg)
        return out

    def session(self, session: str | None = None) -> SessionStart:
        """The session start of `session`, or of the only session; RecordingError naming the choices."""
        sessions = self.sessions
        if session is None:
            if len(sessions) > 1:
                raise RecordingError(f"{self.path}: holds sessions {', '.join(sessions)}; choose one with --session")
            return next(iter(sessions.values()))
        if session not in sessions:
            raise RecordingError(f"{self.path}: no session {session!r} (it holds {', '.join(sessions)})")
        return sessions[session]

    def of(self, *types: type) -> list:
        return [e.msg for e in self.entries if isinstance(e.msg, types)]

    def episode_ends(self, session: str) -> list[LaneEpisodeEnd]:
        """The session's episode ends in episode order (one form for one lane and many; an older
        file's one-run EpisodeEnd is converted on read)."""
        return sorted((m for m in self.of(LaneEpisodeEnd) if m.header.session == session), key=lambda m: m.header.episode)

    def returns(self, session: str, lane: int = 0) -> list[float]:
        """The recorded return of each episode of a session's lane (the only one of a one-run session),
        in episode order."""
        return [m.ret[m.lanes.index(lane)] for m in self.episode_ends(session) if lane in m.lanes]

    def checkpoints(self, session: str | None = None) -> dict[int, LaneCheckpoint]:
        """A session's learner checkpoints by the episode each was taken after (one form for one lane
        and many; an older file's one-run Checkpoint is converted on read)."""
        sid = self.session(session).config.session
        return {m.header.episode: m for m in self.of(LaneCheckpoint) if m.header.session == sid}

    def checkpoint_before(self, episode: int, session: str | None = None) -> LaneCheckpoint:
        """The learner checkpoint taken at the end of episode `episode - 1` of a session."""
        start = self.session(session)
        cps = self.checkpoints(session)
        if episode - 1 not in cps:
            raise RecordingError(no_checkpoint(self.path, episode, sorted(cps), start.config))
        return cps[episode - 1]

    def sensor_history(self, before_episode: int, session: str | None = None,
                       parent: Recording | None = None) -> list[LaneTrueAttention]:
        """The true attention messages (one lane's, or every lane's) of a session before
        `before_episode`. A noisy sensor has state, so for a session that continued another
        (first_episode > 0) the history goes on in its parent before the episode it took over, and
        so on up the chain (docs/design.md, "Crash recovery"); RecordingError if a parent is missing.
        `parent`: this recording's parent, already read (--parent), instead of looking for it."""
        out: list = []
        rec, upto, sid, seen = self, before_episode, session, set()
        while True:
            cfg = rec.session(sid).config
            out += [m for m in rec.of(LaneTrueAttention)
                    if m.header.session == cfg.session and m.header.run == cfg.run and m.header.episode < upto]
            if cfg.first_episode == 0 or cfg.attention != "noisy":  # a scheduled tracker has no state to carry
                return out
            seen.add(rec.path.resolve())
            # --parent names only the first parent, which the caller has read already: further up, no flag can.
            hint = f"a noisy sensor's history runs through every recording of the chain: put it back there or beside {rec.path}"
            up = parent if parent is not None else read_parent(rec, rec.session(sid), hint=hint)
            if up.path.resolve() in seen:
                raise RecordingError(f"{rec.path}: its chain of parent recordings comes back to {up.path}")
            rec, upto, sid, parent = up, cfg.first_episode, None, None
            _covers(rec, upto)

    @property
    def complete(self) -> bool:
        """Finished cleanly and the recorder saw every message the services reported sending."""
        return self.finished and self.metadata.get("recorder", {}).get("complete") == "true"


def _what(e: Exception) -> str:
    """What went wrong reading a file, in a few words."""
    if isinstance(e, (struct.error, EOFError)):
        return "the file ends mid-record"
    return type(e).__name__


def _version(path: Path, meta: dict[str, str], name: str, newest: int) -> int:
    raw = meta.get(name, "")
    try:
        v = int(raw)
    except ValueError:
        raise RecordingError(f"{path}: unknown recording {name.replace('_', ' ')} {raw!r} (this amps reads 0..{newest})") from None
    if not 0 <= v <= newest:
        raise RecordingError(f"{path}: recording {name.replace('_', ' ')} {v} is newer than this amps reads "
                             f"(0..{newest}); upgrade amps to read it")
    return v


def read(path: str | Path) -> Recording:
    """Read `path`; RecordingError (one clear line) if it is missing, not MCAP, not from AMPS, or of
    a newer format. A cut or corrupt file is read up to its last good record, with a warning."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such file")
    if path.is_dir():
        raise RecordingError(f"{path}: is a directory, not an MCAP file")
    rec = Recording(path=path, total_bytes=path.stat().st_size)
    channels: dict[int, tuple[str, str]] = {}
    profile = None
    try:
        f = open(path, "rb")
    except OSError as e:  # no permission, a broken link
        raise RecordingError(f"{path}: cannot be read ({e.strerror})") from None
    with f:
        head = f.read(8)
        if head[:5] != b"\x89MCAP":
            raise RecordingError(f"{path}: not an MCAP file")
        f.seek(0)
        from mcap.records import Channel, DataEnd, Footer, Message, Metadata  # lazy: see _corrupt
        from mcap.records import Header as McapHeader  # lazy: see _corrupt
        from mcap.stream_reader import StreamReader  # lazy: see _corrupt

        reader = StreamReader(f, validate_crcs=True)
        try:
            for record in reader.records:
                match record:
                    case McapHeader():
                        profile = record.profile
                        if profile != PROFILE:
                            raise RecordingError(
                                f"{path}: an MCAP file, but not an AMPS recording (profile {profile!r}, library {record.library!r})")
                    case Channel():
                        channels[record.id] = (record.topic, record.metadata.get("login", ""))
                    case Message():
                        topic, login = channels.get(record.channel_id, ("?", ""))
                        if not topic.startswith("amps/"):  # another tool's channel (an export's Foxglove ones): not ours
                            rec.foreign += 1
                            continue
                        try:
                            written = decode_recorded(topic, record.data, today=False)
                        except (msgspec.DecodeError, msgspec.ValidationError):
                            written = None
                        if written is None:
                            rec.bad_messages += 1
                            continue
                        msg = upgrade(written)  # an older schema's message in today's form, on today's key
                        if msg is not written:
                            topic = key_expr(msg.header.session, type(msg), topic.split("/")[2])
                        rec.entries.append(Entry(topic, record.log_time, record.publish_time, msg, record.data,
                                                 msg is not written, login))
                    case Metadata():
                        rec.metadata[record.name] = dict(record.metadata)
                        if record.name == VERSION_RECORD:
                            rec.format_version = _version(path, record.metadata, "format_version", FORMAT_VERSION)
                            rec.schema_version = _version(path, record.metadata, "schema_version", SCHEMA_VERSION)
                    case DataEnd():
                        rec.recovered_bytes = f.tell()
                    case Footer():
                        rec.finished = True
                rec.recovered_bytes = max(rec.recovered_bytes, f.tell())
        except RecordingError:
            raise
        except _corrupt() as e:
            if profile is None:
                raise RecordingError(f"{path}: not a readable MCAP file ({type(e).__name__})") from None
            rec.truncated = True
            rec.warnings.append(
                f"{path}: truncated or corrupt after {rec.recovered_bytes:,} of {rec.total_bytes:,} bytes "
                f"({_what(e)}); recovered {len(rec.entries):,} messages up to the last good chunk")
    if profile is None:
        raise RecordingError(f"{path}: not a readable MCAP file (no header)")
    rec.entries, rec.strays, rec.contested = own_messages(rec.entries)
    if rec.strays:
        rec.warnings.append(f"{path}: left out {rec.strays} stray messages (from another login of a service, a repeated "
                            "publisher sequence number, or one past what the publisher reported sending)")
    if rec.contested:
        rec.warnings.append(f"{path}: contested: {len(rec.contested)} sequence number(s) recorded twice with different "
                            f"content, first {rec.contested[0]}")
    rec.entries, mixed = one_lane_only(rec.entries, rec.sessions)
    if mixed:
        rec.bad_messages += mixed
        rec.warnings.append(f"{path}: left out {mixed} lane message(s) of a one-run session not of lane 0 alone "
                            "(other lanes, or arrays that disagree with their lanes)")
    if not rec.sessions:
        if rec.truncated:
            raise RecordingError(f"{path}: truncated or corrupt after {rec.recovered_bytes:,} of {rec.total_bytes:,} bytes, "
                                 "before any session start (nothing to replay)")
        raise RecordingError(f"{path}: an MCAP file from AMPS, but it holds no session start (nothing to replay)")
    if rec.bad_messages:
        rec.warnings.append(f"{path}: {rec.bad_messages} messages did not decode and were skipped")
    if not rec.finished and not rec.truncated:
        rec.truncated = True
        rec.warnings.append(f"{path}: the file was not finished (no footer); read {len(rec.entries):,} messages")
    return rec


def one_lane_only(entries: list[Entry], sessions: dict[str, SessionStart]) -> tuple[list[Entry], int]:
    """The entries without a lane message of a one-run session that is not lane 0's alone (its
    services would have dropped it: amps.engine.nodes.one_lane), and how many were left out."""
    single = {sid for sid, start in sessions.items() if lane_count(start.config) == 1}
    out = [e for e in entries if not (hasattr(e.msg, "lanes") and e.msg.header.session in single and not one_lane(e.msg))]
    return out, len(entries) - len(out)


def own_messages(entries: list[Entry]) -> tuple[list[Entry], int, list[str]]:
    """Each session's messages as its services sent them, and what the bus carried besides: the
    messages, how many were left out (strays), and the contested sequence numbers.

    A message on service X's key is X's own when it came from X's login (the Zenoh session id its
    session start names for X; a file whose channels name no login attributes by key alone);
    a report counts only from X's own login and when it names X itself. Of X's own, every (session,
    X, seq) is taken once, the first recorded, and none past the count X's report gives. A stray
    (another login's message, a copy, one past the count) is counted and left out, so the
    summaries count the protocol, not the bus. A second message of one (session, X, seq) with other
    content is also contested: which of the two X sent cannot be told from the file, so verify
    fails naming it (a copy of the same bytes is a harmless duplicate)."""
    logins = {e.msg.config.session: e.msg.logins for e in entries if isinstance(e.msg, SessionStart)}
    # A file whose channels name no login at all (before schema 6, or rewritten by a tool that
    # drops channel metadata) is attributed by key alone; in one that names logins, a message on a
    # channel without one came from a sender Zenoh could not name: not the service's.
    attributed = any(e.login for e in entries)

    def own(e: Entry, who: tuple[str, str]) -> bool:
        want = logins.get(who[0], {}).get(who[1])
        return not attributed or want is None or e.login == want

    limit: dict[tuple[str, str], int] = {}
    for e in entries:
        who = (e.msg.header.session, e.topic.split("/")[2])
        if isinstance(e.msg, ServiceReport) and e.msg.service == who[1] and own(e, who):
            limit.setdefault(who, sum(e.msg.sent.values()))
    out, first, strays, contested = [], {}, 0, []
    for e in entries:
        who = (e.msg.header.session, e.topic.split("/")[2])
        key = (*who, e.msg.header.seq)
        if not own(e, who) or (isinstance(e.msg, ServiceReport) and e.msg.service != who[1]):
            strays += 1
            continue
        if key in first:
            strays += 1
            if e.data != first[key]:
                contested.append(f"{who[1]} seq {key[2]} of session {who[0]} ({type(e.msg).__name__} on {e.topic})")
            continue
        if not isinstance(e.msg, ServiceReport) and who in limit and e.msg.header.seq >= limit[who]:
            strays += 1
            continue
        first[key] = e.data
        out.append(e)
    return out, strays, contested


def lineage(rec: Recording, session: str | None = None) -> list[Path]:
    """The files of a recording and its chain of parents, nearest first, as far as they are found
    (a new session must not overwrite one: `amps resume --live --record`)."""
    out, start = [rec.path.resolve()], rec.session(session)
    while start.config.first_episode > 0:
        try:
            rec = read_parent(rec, start)
            start = rec.session()
        except RecordingError:  # missing, or not readable: the chain is known up to here
            break
        if rec.path.resolve() in out:
            break
        out.append(rec.path.resolve())
    return out


def _covers(rec: Recording, upto: int) -> None:
    """A recording up the chain holds the end of every episode it played before `upto`, where its
    child took over (its true attention of those episodes, the sensor's history, is whole); else
    RecordingError: a file cut short there would warm the sensor wrongly, and silently."""
    cfg = rec.session().config
    ends = {m.header.episode for m in rec.of(LaneEpisodeEnd) if m.header.session == cfg.session}
    lost = [e for e in range(cfg.first_episode, upto) if e not in ends]
    if lost:
        raise RecordingError(f"{rec.path}: holds no end of episode {lost[0]} (cut short?), which the recording continued "
                             f"from it needs: the noisy sensor's history before episode {upto} is not whole")


def parent_reference(parent: Path, child: Path) -> str:
    """How a child recording names its parent besides the absolute path: relative to the child's
    folder, so that the two can move together."""
    return os.path.relpath(parent.resolve(), child.resolve().parent)


def parent_of(child: Recording, start: SessionStart, override: Path | None = None,
              hint: str = "point at it with --parent PATH") -> Path:
    """The parent recording of a resumed session: `override` (--parent), else the path the session
    recorded, else the same file relative to the child's folder (where the recorder noted it);
    RecordingError saying that it is the parent that is missing, and `hint`."""
    if override is not None:
        if not override.is_file():
            raise RecordingError(f"--parent {override}: no such file")
        return override
    for p in _places(child, start):
        return p
    raise _missing(child, start, hint)


def _places(child: Recording, start: SessionStart):
    """The files where a child's parent may be, in order, each once: the path the session recorded,
    the same file relative to the child's folder (where the recorder noted it), beside the child."""
    stored = start.config.parent_recording
    here = child.path.resolve().parent
    rel = child.metadata.get("session_start", {}).get("parent_relative", "")
    seen = set()
    for p in (Path(stored), here / rel if rel else None, here / Path(stored).name):
        if p is not None and p.is_file() and p.resolve() not in seen:
            seen.add(p.resolve())
            yield p


def _missing(child: Recording, start: SessionStart, hint: str) -> RecordingError:
    return RecordingError(f"{child.path}: its parent recording {start.config.parent_recording} is missing "
                          f"(also looked beside it); {hint}")


def no_checkpoint(path: Path, episode: int, have: list[int], cfg) -> str:
    """Why a recording cannot continue at `episode`: the checkpoints it has (a range, a period, or
    a list), and for a part that took over from a parent after that episode, where earlier ones are."""
    if not have:
        listed = "none"
    elif len(have) > 2 and len({b - a for a, b in zip(have, have[1:])}) == 1:
        step = have[1] - have[0]
        listed = f"episodes {have[0]}..{have[-1]}" + (f" every {step}" if step > 1 else "")
    else:
        listed = "episodes " + ", ".join(map(str, have))
    line = f"{path}: no checkpoint at the end of episode {episode - 1} (checkpoints: {listed})"
    if cfg.first_episode and episode <= cfg.first_episode:
        line += (f"; this part starts at episode {cfg.first_episode}: an earlier episode is continued from its parent, "
                 f"{cfg.parent_recording}")
    return line


def holds_start(rec: Recording, started: int) -> bool:
    """Whether `rec` holds the session that started at `started` (a SessionStart's publish time,
    ns; 0: any: a config from before parents were named so)."""
    return not started or any(s.header.stamp_ns == started for s in rec.sessions.values())


def _when(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9).isoformat(sep=" ", timespec="seconds")


def read_parent(child: Recording, start: SessionStart, override: Path | None = None,
                hint: str = "point at it with --parent PATH") -> Recording:
    """The parent recording of a continued session, read, where parent_of finds it. A file there
    that holds another session (not the one that started at the child's `parent_started`: a later
    session recorded to the same path, a copy of the chain elsewhere) is not the parent: the next
    place is tried, and RecordingError names it if none holds the parent."""
    started = start.config.parent_started
    if override is not None:
        rec = read(parent_of(child, start, override))
        if not holds_start(rec, started):
            raise RecordingError(f"--parent {override} is not the parent of {child.path}: it holds session "
                                 f"{', '.join(rec.sessions) or 'none'}, not the one started {_when(started)}")
        return rec
    other = None
    for p in _places(child, start):
        rec = read(p)
        if holds_start(rec, started):
            return rec
        other = other or p
    if other is not None:
        raise RecordingError(f"{child.path}: {other} is not its parent recording (it holds another session than the one "
                             f"started {_when(started)}); {hint}")
    raise _missing(child, start, hint)
