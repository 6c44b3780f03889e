"""Recordings for Foxglove (#28 items 1-2): `amps export REC --foxglove OUT.mcap` adds the channels
Foxglove draws without an extension; every message of them validates against Foxglove's own JSON
Schema (amps/foxglove/, from @foxglove/schemas 2.1.0), the schema names are exact, times never go
back, the file reads whole by its index, the cup is drawn in the recorded cell at every step, and
the source is never changed."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import jsonschema
import pytest
from helpers import amps, free_port, run_async

from amps.engine.scene import FOXGLOVE, TOPICS, foxglove_schema
from amps.engine.storage import read
from amps.schemas.messages import LaneTransition

DATA = Path(__file__).resolve().parent / "data"


def channels_of(path: Path) -> dict[str, dict]:
    """Per topic of the file: its schema name and encoding, and its messages (log time, decoded)."""
    from mcap.reader import make_reader

    out: dict[str, dict] = {}
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        for schema, channel, m in r.iter_messages(log_time_order=False):
            c = out.setdefault(channel.topic, {"schema": schema.name if schema else "", "encoding": schema.encoding if schema else "",
                                               "messages": []})
            c["messages"].append((m.log_time, m.data))
    assert summary is not None and summary.statistics.message_count == sum(len(c["messages"]) for c in out.values())
    return out


@pytest.mark.parametrize("source, lane", [("sample.mcap", None), ("lanes", 1)])
def test_a_foxglove_export_draws_the_recording(tmp_path, source, lane):
    if source == "lanes":
        rec = tmp_path / "lanes.mcap"
        up = amps("up", "--session", "fx", "--runs", 3, "--episodes", 5, "--record", rec, "--router", f"tcp/127.0.0.1:{free_port()}",
                  timeout=300)
        assert up.returncode == 0, up.stderr[-2000:]
    else:
        rec = DATA / source
    before = hashlib.sha256(rec.read_bytes()).hexdigest()
    out = tmp_path / "fx.mcap"
    args = ["--lane", lane] if lane is not None else []
    r = amps("export", rec, "--foxglove", out, *args)
    assert r.returncode == 0, r.stderr
    assert hashlib.sha256(rec.read_bytes()).hexdigest() == before  # the source is only read
    got, src = channels_of(out), channels_of(rec)
    for topic, c in src.items():  # the recording's own messages, as they were
        assert got[topic]["messages"] == c["messages"] and got[topic]["schema"] == c["schema"]
    kinds = {v: k for k, v in TOPICS.items()}
    for topic in TOPICS.values():
        c = got[topic]
        kind = kinds[topic]
        assert c["encoding"] == "jsonschema"
        times = [t for t, _ in c["messages"]]
        assert times == sorted(times) and c["messages"], topic
        if kind in FOXGLOVE:
            assert c["schema"] == FOXGLOVE[kind]  # the name Foxglove draws by
            validator = jsonschema.validators.validator_for(schema := foxglove_schema(FOXGLOVE[kind]))(schema)
            validator.check_schema(schema)
            for _, data in c["messages"]:  # (one validator for every message: jsonschema.validate builds one a call)
                validator.validate(json.loads(data))
    # The cup is drawn, after every push, in the cell the recorded transition says.
    recording = read(rec)
    k = lane or 0
    pushes = sorted((e.log_time, m.next_x[m.lanes.index(k)], m.next_y[m.lanes.index(k)]) for e in recording.entries
                    if isinstance(m := e.msg, LaneTransition) and k in m.lanes)
    drawn = {}
    for t, data in got["/scene"]["messages"]:
        for ent in json.loads(data)["entities"]:
            if ent["id"] == "cup":
                p = ent["spheres"][0]["pose"]["position"]
                drawn[t] = (p["x"] - 0.5, p["y"] - 0.5)
    assert [drawn[t] for t, _, _ in pushes] == [(float(x), float(y)) for _, x, y in pushes]
    # amps reads the copy as the recording: the same session, verified bit for bit.
    v, v0 = amps("replay", "verify", out), amps("replay", "verify", rec)
    assert v.returncode == v0.returncode == 0 and v.stdout.split(" (verified")[0] == v0.stdout.split(" (verified")[0], v.stdout
    assert "messages on channels outside amps/" in amps("info", out).stdout
    again = tmp_path / "again.mcap"  # a copy of the copy: its Foxglove channels replaced, not doubled
    assert amps("export", out, "--foxglove", again, *args).returncode == 0
    twice = channels_of(again)
    assert {t: len(c["messages"]) for t, c in twice.items()} == {t: len(c["messages"]) for t, c in got.items()}


def test_bad_foxglove_exports_are_one_line(tmp_path):
    rec = DATA / "sample.mcap"
    for args, why in ((["--foxglove", rec], "is the recording itself"), (["--foxglove", tmp_path / "x.txt"], ".mcap"),
                      (["--foxglove", tmp_path / "x.mcap", "--lane", 0], "holds one lane"),
                      (["--foxglove", tmp_path / "x.mcap", "--out", tmp_path / "o"], "not tables"),
                      (["--foxglove", tmp_path / "x.mcap", "--minari", "a/b-v0"], "one export at a time")):
        r = amps("export", rec, *args)
        assert r.returncode == 2 and why in r.stderr and len(r.stderr.strip().splitlines()) <= 2, (args, r.stderr)


def test_the_layout_names_the_channels_an_export_writes():
    layout = json.loads((Path(__file__).resolve().parent.parent / "docs" / "foxglove-layout.json").read_text())
    text = json.dumps(layout)
    for topic in TOPICS.values():
        assert topic in text, topic
    assert set(layout) >= {"configById", "layout"}


def test_a_played_recording_is_served_live_to_a_foxglove_client():
    """#28 item 3: `amps watch --foxglove` serves the session over the Foxglove WebSocket protocol
    (the SDK's server); a client speaking it (its subprotocol foxglove.sdk.v1: serverInfo, advertise,
    subscribe, binary messageData) receives, for each step of a recording `amps replay play` puts
    on the bus, the cup's scene in the recorded cell; the server advertises no client publishing."""
    import asyncio
    import struct

    import aiohttp
    from helpers import Lines, amps_popen, standalone_router

    sample = DATA / "sample.mcap"
    recording = read(sample)
    pushes = {(m.header.episode, m.header.step): (m.next_x[0], m.next_y[0]) for m in recording.of(LaneTransition)}
    with standalone_router() as (_, bus):
        w = amps_popen("watch", "--foxglove", "--session", "shown", *bus)
        try:
            err = Lines(w.stderr)
            url = err.wait_for("for Foxglove at ws://").split(" at ")[1].split(" ")[0]

            async def client() -> tuple[dict, list[dict], dict]:
                async with aiohttp.ClientSession() as http, http.ws_connect(url, protocols=["foxglove.sdk.v1"]) as ws:
                    info, channels = None, {}
                    while info is None or "/scene" not in channels:  # serverInfo, then the advertised channels
                        m = json.loads((await ws.receive(timeout=60)).data)
                        if m["op"] == "serverInfo":
                            info = m
                        elif m["op"] == "advertise":
                            channels.update({c["topic"]: c for c in m["channels"]})
                    await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channels["/scene"]["id"]}]}))
                    play = await asyncio.create_subprocess_exec(*amps_args("replay", "play", sample, "--as-fast-as-possible",
                                                                           "--session", "shown", *bus, "--wait-for", "watch"))
                    drawn: dict = {}
                    while len(drawn) < len(pushes):
                        frame = await ws.receive(timeout=60)
                        if frame.type != aiohttp.WSMsgType.BINARY or frame.data[0] != 1:
                            continue
                        sub, _ = struct.unpack_from("<IQ", frame.data, 1)
                        assert sub == 7
                        for ent in json.loads(frame.data[13:])["entities"]:
                            meta = {kv["key"]: int(kv["value"]) for kv in ent["metadata"]}
                            if ent["id"] == "cup" and meta["step"] >= 0:
                                p = ent["spheres"][0]["pose"]["position"]
                                drawn[(meta["episode"], meta["step"])] = (p["x"] - 0.5, p["y"] - 0.5)
                    assert await play.wait() == 0
                    return info, channels, drawn

            info, channels, drawn = run_async(client())
        finally:
            w.terminate()
            w.wait(30)
    assert drawn == {k: (float(x), float(y)) for k, (x, y) in pushes.items()}
    assert "clientPublish" not in info.get("capabilities", [])  # read-only
    assert {channels[t]["schemaName"] for t in ("/table", "/scene", "/log", "/tf")} == {
        "foxglove.Grid", "foxglove.SceneUpdate", "foxglove.Log", "foxglove.FrameTransform"}


def amps_args(*args) -> list[str]:
    import sys

    return [sys.executable, "-m", "amps.cli", *map(str, args)]


def test_a_live_session_on_a_secured_router_is_drawn_for_a_watcher_that_joins_under_way(tmp_path):
    """`amps watch --foxglove` as the observer of a secured `amps up` (its monitor credentials),
    joining after the session started: every step it draws has the cup in the recorded cell."""
    import struct

    import aiohttp
    from helpers import Lines, amps_popen

    rec = tmp_path / "sec.mcap"
    port = free_port()
    up = amps_popen("up", "--session", "sec", "--episodes", 600, "--router", f"tcp/127.0.0.1:{port}", "--record", rec)
    err = Lines(up.stderr)
    w = None
    try:
        config = err.wait_for("observe with").split("--config ")[1].split()[0]
        w = amps_popen("watch", "--foxglove", "--session", "sec", "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}",
                       "--config", config)
        url = Lines(w.stderr).wait_for("for Foxglove at ws://").split(" at ")[1].split(" ")[0]

        async def client() -> dict:
            async with aiohttp.ClientSession() as http, http.ws_connect(url, protocols=["foxglove.sdk.v1"]) as ws:
                channels = {}
                while "/scene" not in channels:
                    m = json.loads((await ws.receive(timeout=60)).data)
                    if m["op"] == "advertise":
                        channels.update({c["topic"]: c for c in m["channels"]})
                await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channels["/scene"]["id"]}]}))
                drawn = {}
                while len(drawn) < 20:
                    frame = await ws.receive(timeout=60)
                    if frame.type != aiohttp.WSMsgType.BINARY or frame.data[0] != 1:
                        continue
                    assert struct.unpack_from("<I", frame.data, 1)[0] == 1
                    for ent in json.loads(frame.data[13:])["entities"]:
                        meta = {kv["key"]: int(kv["value"]) for kv in ent["metadata"]}
                        if ent["id"] == "cup" and meta["step"] >= 0:
                            p = ent["spheres"][0]["pose"]["position"]
                            drawn[(meta["episode"], meta["step"])] = (p["x"] - 0.5, p["y"] - 0.5)
                return drawn

        drawn = run_async(client())
        assert up.wait(300) == 0, err.text()[-3000:]
    finally:
        for p in (w, up):
            if p is not None and p.poll() is None:
                p.terminate()
                p.wait(30)
    pushes = {(m.header.episode, m.header.step): (float(m.next_x[0]), float(m.next_y[0])) for m in read(rec).of(LaneTransition)}
    assert len(drawn) >= 20 and all(pushes[k] == v for k, v in drawn.items())
