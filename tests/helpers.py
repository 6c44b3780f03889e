"""Test helpers: free loopback ports, running `amps` as a subprocess, reading MCAP back."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader

from amps.schemas.messages import decode


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def amps(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    """Run the `amps` command line in a fresh interpreter."""
    return subprocess.run([sys.executable, "-m", "amps.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL, **kw)


def amps_popen(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "amps.cli", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL, **kw)


def read_messages(path: Path) -> list[tuple[str, object, object]]:
    """(topic, decoded message, mcap Message) of every message, in file order."""
    with open(path, "rb") as f:
        return [(ch.topic, decode(m.data), m) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def up(tmp_path: Path, *args: str, session: str = "t", timeout: float = 120) -> tuple[dict, Path, subprocess.CompletedProcess]:
    """`amps up` on a free port; returns (summary JSON, recording path, process result)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    rec, js = tmp_path / f"{session}.mcap", tmp_path / f"{session}.json"
    out = amps("up", "--session", session, "--router", f"tcp/127.0.0.1:{free_port()}", "--record", rec,
               "--json", js, "--timeout", str(timeout - 10), *args, timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(js.read_text()), rec, out


def rewrite(src: Path, dst: Path, transform) -> None:
    """Copy an MCAP recording, passing each (topic, decoded message) through `transform`, which returns
    the message to write (possibly changed) or None to drop it."""
    from mcap.writer import Writer

    from amps.schemas.messages import encode

    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        header = reader.get_header()
        w = Writer(g)
        w.start(profile=header.profile, library=header.library)
        schemas, channels = {}, {}
        for schema, channel, m in reader.iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, schemas[schema.id])
            msg = transform(channel.topic, decode(m.data))
            if msg is not None:
                w.add_message(channels[channel.id], m.log_time, encode(msg), m.publish_time, m.sequence)
        for meta in reader.iter_metadata():
            w.add_metadata(meta.name, meta.metadata)
        w.finish()
