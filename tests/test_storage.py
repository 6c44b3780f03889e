"""The recording format is versioned: today's and earlier committed samples read, newer or
unknown versions are refused in one line, corrupt chunks are a warning, not a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers import amps, rewrite
from mcap.reader import make_reader
from mcap.writer import Writer

from amps.engine.storage import FORMAT_VERSION, VERSION_RECORD, RecordingError, decode_recorded, read
from amps.replay.steps import steps_of
from amps.replay.verify import verify
from amps.schemas.messages import SCHEMA_VERSION

DATA = Path(__file__).parent / "data"
SAMPLE = DATA / "sample.mcap"  # amps up --episodes 12 --seed 4 --session sample (format 1)
FORMAT0 = DATA / "sample-format0.mcap"  # the same session, recorded before files named their version


def test_todays_file_names_its_format_and_schema_version(tmp_path):
    from amps.engine.storage import RecordingWriter

    w = RecordingWriter(tmp_path / "new.mcap")
    w.finish()
    with open(tmp_path / "new.mcap", "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta[VERSION_RECORD] == {"format_version": str(FORMAT_VERSION), "schema_version": str(SCHEMA_VERSION)}
    rec = read(SAMPLE)  # recorded with schema 1, before the web teacher: still read as such
    assert (rec.format_version, rec.schema_version) == (FORMAT_VERSION, 1) and SCHEMA_VERSION == 6


@pytest.mark.parametrize("path", [SAMPLE, FORMAT0], ids=["format1", "format0"])
def test_committed_samples_stay_readable_and_verify(path):
    rec = read(path)
    assert verify(steps_of(rec)).identical
    out = amps("info", path)
    assert out.returncode == 0 and f"format {rec.format_version}" in out.stdout, out.stderr


@pytest.mark.parametrize("versions, needle", [
    ({"format_version": str(FORMAT_VERSION + 1), "schema_version": "1"}, f"format version {FORMAT_VERSION + 1} is newer"),
    ({"format_version": "1", "schema_version": str(SCHEMA_VERSION + 1)}, f"schema version {SCHEMA_VERSION + 1} is newer"),
    ({"format_version": "two", "schema_version": "1"}, "unknown recording format version 'two'"),
])
@pytest.mark.parametrize("command", [["info"], ["replay", "verify"], ["export", "--out", "x"]])
def test_newer_or_unknown_versions_are_refused_in_one_line(tmp_path, versions, needle, command):
    bad = tmp_path / "future.mcap"
    rewrite(SAMPLE, bad, metadata={VERSION_RECORD: versions})
    with pytest.raises(RecordingError, match=needle.replace("(", r"\(")):
        read(bad)
    args = [*command[:2], bad] if command[0] == "replay" else [command[0], bad, *command[1:]]
    out = amps(*args, cwd=tmp_path)
    assert out.returncode == 2 and needle in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_a_corrupt_compressed_chunk_is_a_warning_not_a_traceback(tmp_path):
    """Flip bytes inside the first zstd chunk: the reader keeps what came before and says so."""
    data = bytearray(SAMPLE.read_bytes())
    i = data.index(b"\x28\xb5\x2f\xfd")  # the zstd frame magic of the first compressed chunk
    data[i + 40:i + 80] = b"\x00" * 40
    bad = tmp_path / "damaged.mcap"
    bad.write_bytes(bytes(data))
    for args in (["info", bad], ["replay", "verify", bad], ["export", bad, "--out", tmp_path / "x"]):
        out = amps(*args)
        assert "Traceback" not in out.stderr, out.stderr
        assert out.returncode in (0, 2), out.stderr
        assert "truncated or corrupt" in out.stderr and len(out.stderr.strip().splitlines()) <= 2, out.stderr


def _rewritten(src, dst, extra) -> None:
    """Copy recording `src` to `dst`, adding after each message what `extra(channel, message, msg)`
    gives: (data, sequence) pairs on the same channel."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        r = make_reader(f)
        w = Writer(g)
        w.start(profile=r.get_header().profile, library="test")
        schemas, channels = {}, {}
        for schema, channel, m in r.iter_messages(log_time_order=False):
            schemas.setdefault(schema.id, w.register_schema(schema.name, schema.encoding, schema.data))
            channels.setdefault(channel.id, w.register_channel(channel.topic, channel.message_encoding, schemas[schema.id],
                                                               dict(channel.metadata)))
            w.add_message(channels[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
            for data in extra(channel, m, decode_recorded(channel.topic, m.data, today=False)):
                w.add_message(channels[channel.id], m.log_time, data, m.publish_time, m.sequence)
        for meta in r.iter_metadata():
            w.add_metadata(meta.name, meta.metadata)
        w.finish()


def test_summaries_count_the_protocol_not_the_bus(tmp_path):
    """Forged episode ends one past what the environment reported sending are strays: left out of
    info, export and verify, and counted; the file still verifies."""
    import msgspec

    from amps.schemas.messages import EpisodeEnd, encode  # the sample's own (schema 1) form

    def past_the_count(channel, m, msg):
        if not isinstance(msg, EpisodeEnd):
            return []
        return [encode(msgspec.structs.replace(msg, ret=1e6, header=msgspec.structs.replace(msg.header, seq=99_999 + i)))
                for i in range(2)]

    forged = tmp_path / "forged.mcap"
    _rewritten(SAMPLE, forged, past_the_count)
    rec = read(forged)
    assert rec.strays == 24 and not rec.contested and any("left out 24 stray messages" in w for w in rec.warnings)
    out = amps("info", forged, "--json")
    doc = json.loads(out.stdout)
    s = doc["sessions"][0]
    assert (s["episodes_recorded"], doc["strays"]) == (12, 24)
    assert s["auc"] == sum(read(SAMPLE).returns("sample"))
    assert verify(steps_of(rec)).identical


def test_a_sequence_number_recorded_twice_with_other_content_is_contested(tmp_path):
    """A copy of an episode end's sequence number with another return: which one the environment
    sent cannot be told from the file. The recording is contested: info says so, verify fails
    naming the first such number (exit 1); a byte-for-byte copy is a harmless duplicate."""
    import msgspec

    from amps.schemas.messages import EpisodeEnd, encode

    def copies(channel, m, msg):
        if not isinstance(msg, EpisodeEnd):
            return []
        return [m.data] + ([encode(msgspec.structs.replace(msg, ret=1e6))] if msg.header.episode == 3 else [])

    forged = tmp_path / "contested.mcap"
    _rewritten(SAMPLE, forged, copies)
    rec = read(forged)
    assert rec.strays == 13 and len(rec.contested) == 1 and "environment seq" in rec.contested[0], rec.contested
    out = amps("replay", "verify", forged)
    assert out.returncode == 1, out.stdout + out.stderr
    assert "contested" in out.stdout and rec.contested[0] in out.stdout, out.stdout
    doc = json.loads(amps("info", forged, "--json").stdout)
    assert doc["contested"] == rec.contested
    for export in (["--out", tmp_path / "x"], ["--foxglove", tmp_path / "f.mcap"], ["--minari", "amps/contested-v0",
                                                                                    "--minari-root", tmp_path / "m"]):
        out = amps("export", forged, *export)  # (no copy is taken: none is exported)
        assert out.returncode == 2 and "contested" in out.stderr and "Traceback" not in out.stderr, (export, out.stderr)
        assert not (tmp_path / "x").exists() and not (tmp_path / "f.mcap").exists()
    dup = tmp_path / "duplicates.mcap"
    _rewritten(SAMPLE, dup, lambda channel, m, msg: [m.data] if isinstance(msg, EpisodeEnd) else [])
    assert amps("replay", "verify", dup).returncode == 0 and not read(dup).contested


@pytest.mark.parametrize("flips", [100, 1000])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_flipped_bits_give_one_line_or_a_warning_never_a_traceback(tmp_path, flips, seed):
    import numpy as np

    data = bytearray(SAMPLE.read_bytes())
    rng = np.random.default_rng(seed)
    for i in rng.integers(8, len(data), flips):  # the magic stays, so it is still an MCAP file
        data[i] ^= 1 << int(rng.integers(8))
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    for args in (["info", bad], ["replay", "verify", bad], ["export", bad, "--out", tmp_path / "x"]):
        out = amps(*args)
        assert "Traceback" not in out.stderr, out.stderr[-3000:]
        assert out.returncode in (0, 1, 2, 3), out.stderr
        if out.returncode == 2:
            assert len(out.stderr.strip().splitlines()) == 1, out.stderr
        if args[0] == "replay" and out.returncode in (0, 3):  # whatever it says, it says how much it held
            assert ("identical for what is recorded" in out.stdout) == (out.returncode == 3), out.stdout


def test_amps_up_reads_its_recording_back(tmp_path):
    """`amps up` exits 0 only when its file reads back whole: a cut one is named."""
    from amps.services.launcher import read_back

    assert read_back(SAMPLE) == (None, int(read(SAMPLE).metadata["recorder"]["messages"]), "")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(SAMPLE.read_bytes()[:20_000])
    assert "is incomplete" in read_back(cut)[0] and "truncated or corrupt" in read_back(cut)[0]
    (tmp_path / "text.mcap").write_text("not a recording")
    assert "cannot be read back" in read_back(tmp_path / "text.mcap")[0]
