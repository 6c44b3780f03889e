"""Reading AMPS recordings: any MCAP file in, clear errors out, truncated files recovered up to
their last complete record."""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
from mcap.exceptions import McapError
from mcap.records import Channel, DataEnd, Footer, Header as McapHeader, Message, Metadata
from mcap.stream_reader import StreamReader

from schemas.messages import MESSAGE_TYPES, EpisodeEnd, SessionStart, type_for_key

PROFILE = "amps"
_DECODERS = {t: msgspec.json.Decoder(t) for t in MESSAGE_TYPES}


class RecordingError(Exception):
    """A file that cannot be read as an AMPS recording; the message is one line for people."""


@dataclass
class Entry:
    """One recorded message."""

    topic: str
    log_time: int
    publish_time: int
    msg: object
    data: bytes


@dataclass
class Recording:
    """Everything read from one file, in file order."""

    path: Path
    entries: list[Entry] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    finished: bool = False
    """The file ends with a footer: the writer finished it."""
    truncated: bool = False
    recovered_bytes: int = 0
    total_bytes: int = 0
    bad_messages: int = 0
    """Messages whose JSON did not decode as their channel's type (dropped)."""
    warnings: list[str] = field(default_factory=list)

    @property
    def sessions(self) -> dict[str, SessionStart]:
        return {e.msg.config.session: e.msg for e in self.entries if isinstance(e.msg, SessionStart)}

    def of(self, *types: type) -> list:
        return [e.msg for e in self.entries if isinstance(e.msg, types)]

    def episode_ends(self, session: str) -> list[EpisodeEnd]:
        """The session's episode ends in episode order."""
        return sorted((m for m in self.of(EpisodeEnd) if m.header.session == session), key=lambda m: m.header.episode)

    @property
    def complete(self) -> bool:
        """Finished cleanly and the recorder saw every message the services reported sending."""
        return self.finished and self.metadata.get("recorder", {}).get("complete") == "true"


def read(path: str | Path) -> Recording:
    """Read `path`; RecordingError (one clear line) if it is missing, not MCAP, or not from AMPS."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"{path}: no such file")
    if path.is_dir():
        raise RecordingError(f"{path}: is a directory, not an MCAP file")
    rec = Recording(path=path, total_bytes=path.stat().st_size)
    channels: dict[int, tuple[str, type | None]] = {}
    profile = None
    with open(path, "rb") as f:
        head = f.read(8)
        if head[:5] != b"\x89MCAP":
            raise RecordingError(f"{path}: not an MCAP file")
        f.seek(0)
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
                        channels[record.id] = (record.topic, type_for_key(record.topic))
                    case Message():
                        topic, t = channels.get(record.channel_id, ("?", None))
                        if t is None:
                            rec.bad_messages += 1
                            continue
                        try:
                            msg = _DECODERS[t].decode(record.data)
                        except (msgspec.DecodeError, msgspec.ValidationError):
                            rec.bad_messages += 1
                            continue
                        rec.entries.append(Entry(topic, record.log_time, record.publish_time, msg, record.data))
                    case Metadata():
                        rec.metadata[record.name] = dict(record.metadata)
                    case DataEnd():
                        rec.recovered_bytes = f.tell()
                    case Footer():
                        rec.finished = True
                rec.recovered_bytes = max(rec.recovered_bytes, f.tell())
        except RecordingError:
            raise
        except (McapError, struct.error, EOFError, ValueError, KeyError, OSError) as e:
            if profile is None:
                raise RecordingError(f"{path}: not a readable MCAP file ({type(e).__name__})") from None
            rec.truncated = True
            rec.warnings.append(
                f"{path}: truncated or corrupt after {rec.recovered_bytes:,} of {rec.total_bytes:,} bytes; "
                f"recovered {len(rec.entries):,} messages up to the last complete chunk")
    if profile is None:
        raise RecordingError(f"{path}: not a readable MCAP file (no header)")
    if not rec.sessions:
        raise RecordingError(f"{path}: an MCAP file from AMPS, but it holds no session start (nothing to replay)")
    if rec.bad_messages:
        rec.warnings.append(f"{path}: {rec.bad_messages} messages did not decode and were skipped")
    if not rec.finished and not rec.truncated:
        rec.truncated = True
        rec.warnings.append(f"{path}: the file was not finished (no footer); read {len(rec.entries):,} messages")
    return rec


def config_json(start: SessionStart) -> dict:
    return json.loads(msgspec.json.encode(start.config))
