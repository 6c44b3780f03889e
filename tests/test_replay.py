"""Replay: info, verify (and what it catches), counterfactuals, play, resume, export, bad files."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import msgspec
import numpy as np
import pandas as pd
import pytest
from helpers import amps, amps_popen, free_port, read_messages, rewrite, standalone_router, stop_all
from mcap.writer import Writer

from amps.core.simulation import Condition, SimConfig, simulate
from amps.engine.nodes import learner_config_of, learner_state, oracle_of, table_of
from amps.engine.storage import read
from amps.schemas.messages import (
    SCHEMA_VERSION,
    Attention,
    Feedback,
    LaneAttention,
    LaneEpisodeEnd,
    LaneFeedback,
    LaneTransition,
    SessionStart,
    key_expr,
)

SAMPLE = Path(__file__).parent / "data" / "sample-math1-x86_v3.mcap"  # amps up --episodes 12 --seed 4 --session sample


def test_info_human_and_json():
    out = amps("info", SAMPLE)
    assert out.returncode == 0, out.stderr
    assert "session sample: amps on two-sessions, seed 4" in out.stdout and "finished cleanly" in out.stdout
    doc = json.loads(amps("info", SAMPLE, "--json").stdout)
    s = doc["sessions"][0]
    assert doc["finished_cleanly"] and doc["complete"] and not doc["truncated"]
    assert (s["episodes_recorded"], s["seed"], s["schedule"]) == (12, 4, "two-sessions")
    fb = [m.value[0] for _, m, _ in read_messages(SAMPLE) if isinstance(m, LaneFeedback)]
    assert s["feedback"] == {"positive": fb.count(1), "negative": fb.count(-1), "none": fb.count(0)}
    assert s["steps"] == len(fb) and sum(doc["topics"].values()) == doc["messages"]


def test_verify_identical():
    out = amps("replay", "verify", SAMPLE)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.startswith("identical:") and len(out.stdout.strip().splitlines()) == 1


def _steps_with_feedback():
    return [(m.header.episode, m.header.step, m.value[0]) for _, m, _ in read_messages(SAMPLE) if isinstance(m, LaneFeedback) and m.value[0]]


def test_verify_names_an_edited_feedback(tmp_path):
    e, t, v = _steps_with_feedback()[3]
    edited = tmp_path / "edited.mcap"
    rewrite(SAMPLE, edited, lambda topic, m: msgspec.structs.replace(m, value=-v)
            if isinstance(m, Feedback) and (m.header.episode, m.header.step) == (e, t) else m)
    out = amps("replay", "verify", edited)
    assert out.returncode == 1
    assert f"episode {e}, step {t}): feedback: recorded {-v}, recomputed {v}" in out.stdout


def test_verify_names_a_removed_message(tmp_path):
    target = [(m.header.episode, m.header.step) for _, m, _ in read_messages(SAMPLE) if isinstance(m, LaneAttention)][20]
    cut = tmp_path / "cut.mcap"
    rewrite(SAMPLE, cut, lambda topic, m: None if isinstance(m, Attention) and (m.header.episode, m.header.step) == target else m)
    out = amps("replay", "verify", cut)
    assert out.returncode == 1
    assert f"episode {target[0]}, step {target[1]}): Attention message: recorded none" in out.stdout


def test_verify_catches_a_changed_learner_output(tmp_path):
    """An edited action probability is the learner's own output: verify must name that step."""
    bad = tmp_path / "probs.mcap"
    rewrite(SAMPLE, bad, lambda topic, m: msgspec.structs.replace(m, probs=[m.probs[0] + 1e-12, *m.probs[1:]])
            if type(m).__name__ == "Action" and (m.header.episode, m.header.step) == (5, 1) else m)
    out = amps("replay", "verify", bad)
    assert out.returncode == 1 and "episode 5, step 1): action probabilities" in out.stdout


def test_counterfactual_algorithm(tmp_path):
    out = amps("replay", "verify", SAMPLE, "--algorithm", "ps", "--json", tmp_path / "cf.json")
    assert out.returncode == 0, out.stderr
    c = json.loads((tmp_path / "cf.json").read_text())
    assert c["diverged_at"] is not None and "trajectory changes at episode" in out.stdout
    assert len(c["returns"]) == 12 and len(c["recorded_returns"]) == 12
    e = c["diverged_at"][0]
    assert c["returns"][:e] == c["recorded_returns"][:e]
    # every source is simulated and seeded: the counterfactual is exactly run 0 of PS
    sim = simulate([Condition("ps", "two-sessions")], [0], SimConfig(seed=4, episodes=12))
    assert c["returns"] == sim.returns[0].tolist()


def test_resumed_learner_starts_exactly_at_the_checkpoint():
    """The checkpoint after episode 5 is the state of the uninterrupted run 0 after six episodes,
    and run 0 continued from it on the recorded schedule plays the recorded episodes 6..11."""
    rec = read(SAMPLE)
    cp = rec.checkpoint_before(6)
    cfg = rec.sessions["sample"].config
    sim = SimConfig(seed=4, episodes=6, table=table_of(cfg), oracle=oracle_of(cfg), learner=learner_config_of(cfg))
    state = learner_state(cp)
    first_six = simulate([Condition("amps", "two-sessions")], [0], sim)
    for k, v in state.items():
        assert np.array_equal(first_six.state[k], v), k
    cont = simulate([Condition("amps", "two-sessions")], [0], dataclasses.replace(sim, episodes=12),
                    learner_state=state, first_episode=6)
    recorded = rec.returns("sample")[6:]
    assert cont.returns[0].tolist() == recorded


def test_resume_cli_writes_json_and_plot(tmp_path):
    out = amps("resume", SAMPLE, "--from-episode", 8, "--episodes", 30, "--runs", 6, "--schedule", "never",
               "--json", tmp_path / "r.json", "--plot", tmp_path / "r.png", "--no-progress")
    assert out.returncode == 0, out.stderr
    doc = json.loads((tmp_path / "r.json").read_text())
    assert len(doc["recorded_returns"]) == 8 and np.shape(doc["returns"]) == (6, 22)
    assert doc["checkpoint"]["episode"] == 7 and (tmp_path / "r.png").read_bytes()[:4] == b"\x89PNG"
    bad = amps("resume", SAMPLE, "--from-episode", 40, "--episodes", 50)
    assert bad.returncode == 2 and "no checkpoint at the end of episode 39" in bad.stderr


def test_resume_live_continues_on_the_bus(tmp_path):
    rec_path = tmp_path / "live.mcap"
    out = amps("resume", SAMPLE, "--from-episode", 6, "--episodes", 12, "--live", "--record", rec_path,
               "--new-session", "cont", "--router", f"tcp/127.0.0.1:{free_port()}", "--json", tmp_path / "live.json")
    assert out.returncode == 0, out.stderr[-2000:]
    msgs = read_messages(rec_path)
    start = next(m for _, m, _ in msgs if isinstance(m, SessionStart))
    assert start.parent_recording.endswith(SAMPLE.name) and start.parent_episode == 6
    recorded = read(SAMPLE).returns("sample")[6:]
    assert json.loads((tmp_path / "live.json").read_text())["returns"] == recorded
    v = amps("replay", "verify", rec_path)  # the learner is rebuilt from the parent's checkpoint
    assert v.returncode == 0 and "identical" in v.stdout, v.stdout + v.stderr


def test_play_onto_the_bus_and_record_it_again(tmp_path):
    copy = tmp_path / "copy.mcap"
    with standalone_router() as (_, bus):
        rec = amps_popen("service", "recorder", "--session", "again", "--record", copy, *bus)
        try:
            out = amps("replay", "play", SAMPLE, "--as-fast-as-possible", "--session", "again", "--wait-for", "recorder",
                       *bus, "--require-listener")
            assert out.returncode == 0, out.stderr
            assert rec.wait(30) == 0
        finally:
            stop_all({"recorder": rec})
    # Played in today's form: an older schema's checkpoint as the one checkpoint form, on its topic.
    original = [(key_expr("again", type(m), t.split("/")[2]), msgspec.structs.replace(m, header=msgspec.structs.replace(m.header, session="again")))
                for t, m, _ in read_messages(SAMPLE)]
    for _, m in original:
        if isinstance(m, SessionStart):
            original[original.index((_, m))] = (_, msgspec.structs.replace(m, config=msgspec.structs.replace(m.config, session="again")))
    again = [(t, m) for t, m, _ in read_messages(copy)]
    assert again == original


def test_export_tables_and_heatmap(tmp_path):
    out = amps("export", SAMPLE, "--out", tmp_path / "x")
    assert out.returncode == 0, out.stderr
    steps = pd.read_parquet(tmp_path / "x" / "steps.parquet")
    episodes = pd.read_parquet(tmp_path / "x" / "episodes.parquet")
    feedback = pd.read_parquet(tmp_path / "x" / "feedback.parquet")
    msgs = [m for _, m, _ in read_messages(SAMPLE)]
    assert len(steps) == sum(isinstance(m, LaneTransition) for m in msgs)
    assert len(episodes) == 12 and episodes["return"].tolist() == [m.ret[0] for m in msgs if isinstance(m, LaneEpisodeEnd)]
    assert len(feedback) == sum(isinstance(m, LaneFeedback) and m.value[0] != 0 for m in msgs)
    assert {"p_north", "p_end", "perceived_attention", "true_attention", "reward", "feedback"} <= set(steps.columns)
    assert np.allclose(steps[[c for c in steps.columns if c.startswith("p_")]].sum(axis=1), 1.0)
    assert (tmp_path / "x" / "feedback.png").read_bytes()[:4] == b"\x89PNG"
    out = amps("export", SAMPLE, "--out", tmp_path / "c", "--csv")
    assert out.returncode == 0 and len(pd.read_csv(tmp_path / "c" / "steps.csv")) == len(steps)


def _foreign(path: Path) -> None:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="someone else")
        sid = w.register_schema("std_msgs/String", "jsonschema", b"{}")
        cid = w.register_channel("/chatter", "json", sid)
        w.add_message(cid, 1, b'{"data": "hi"}', 1)
        w.finish()


@pytest.mark.parametrize("command", [["info"], ["replay", "verify"], ["resume", "--from-episode", "2", "--episodes", "4"], ["export", "--out", "/tmp/x"]])
@pytest.mark.parametrize("case, needle", [("missing", "no such file"), ("text", "not an MCAP file"),
                                          ("foreign", "not an AMPS recording"), ("empty", "not an MCAP file")])
def test_bad_files_one_line_exit_2(tmp_path, command, case, needle):
    path = tmp_path / f"{case}.mcap"
    if case == "text":
        path.write_text("hello, I am not a recording\n")
    elif case == "foreign":
        _foreign(path)
    elif case == "empty":
        path.write_bytes(b"")
    args = [command[0], *command[1:2], path, *command[2:]] if command[0] == "replay" else [command[0], path, *command[1:]]
    out = amps(*args)
    assert out.returncode == 2, out.stdout + out.stderr
    assert needle in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_truncated_recording_is_recovered(tmp_path):
    data = SAMPLE.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.35)])  # past the data of episode 6 of 12
    out = amps("info", cut, "--json")
    assert out.returncode == 0
    doc = json.loads(out.stdout)
    assert doc["truncated"] and not doc["finished_cleanly"] and 0 < doc["messages"] < len(read_messages(SAMPLE))
    assert "truncated or corrupt" in out.stderr and "recovered" in out.stderr
    v = amps("replay", "verify", cut)
    assert v.returncode == 3 and v.stdout.startswith("identical for what is recorded:"), v.stdout + v.stderr
    assert "incomplete from episode" in v.stdout and "truncated or corrupt file" in v.stdout
    full = read(SAMPLE)
    assert f"of {len(full.episode_ends('sample'))} episodes recorded" in v.stdout
    cf = amps("replay", "verify", cut, "--algorithm", "ps", "--json", tmp_path / "cf.json")
    assert cf.returncode == 0, cf.stderr
    c = json.loads((tmp_path / "cf.json").read_text())
    kept = len(read(cut).episode_ends("sample"))
    assert c["compared_episodes"] == kept < 12 and f"so both cover episodes 0..{kept - 1}" in cf.stdout
    assert c["auc"] == sum(c["returns"][:kept])
    r = amps("resume", cut, "--from-episode", 2, "--episodes", 6, "--runs", 2, "--no-progress")
    assert r.returncode == 0, r.stderr


def test_counterfactual_through_a_noisy_sensor(tmp_path):
    out = amps("replay", "verify", SAMPLE, "--replace", "attention=noisy", "--replace", "false-positive=0.5",
               "--replace", "flicker=2", "--json", tmp_path / "cf.json")
    assert out.returncode == 0, out.stderr
    c = json.loads((tmp_path / "cf.json").read_text())
    from amps.core.attention.sensor import SensorConfig

    sim = simulate([Condition("amps", "two-sessions", SensorConfig(0.0, 0.5, 0, 2.0))], [0], SimConfig(seed=4, episodes=12))
    assert c["returns"] == sim.returns[0].tolist()
    assert c["decisions_differ"] >= 1
    bad = amps("replay", "verify", SAMPLE, "--replace", "colour=blue")
    assert bad.returncode == 2 and "--replace colour: not a setting a counterfactual can change" in bad.stderr


def test_play_selection_by_topic_and_episode():
    from amps.replay.play import renamed, select

    rec = read(SAMPLE)
    only = select(rec, ["learner/*"])
    assert only and all(e.topic.startswith("amps/sample/learner/") for e in only)
    late = select(rec, [], start_episode=8)
    assert isinstance(late[0].msg, SessionStart)
    assert all(e.msg.header.episode >= 8 or e.msg.header.episode < 0 or isinstance(e.msg, SessionStart) for e in late)
    assert len(select(rec, ["amps/sample/environment/lane_episode_end"])) == 12
    m = renamed(late[0].msg, "other")
    assert m.header.session == "other" and m.config.session == "other"


def test_verify_names_an_edited_reaction_time(tmp_path):
    """A simulated participant's reaction times come from a stream of their own: verify re-derives them."""
    from helpers import up

    _, rec, _ = up(tmp_path, "--episodes", "8", "--seed", "2", "--reaction-ms", "640", session="rt")
    assert amps("replay", "verify", rec).returncode == 0
    given = [(m.header.episode, m.header.step, m.reaction_ms[0]) for _, m, _ in read_messages(rec) if isinstance(m, LaneFeedback) and m.value[0]]
    e, t, ms = given[2]
    assert ms > 0
    edited = tmp_path / "edited.mcap"
    rewrite(rec, edited, lambda topic, m: msgspec.structs.replace(m, reaction_ms=[ms + 1])
            if isinstance(m, LaneFeedback) and (m.header.episode, m.header.step) == (e, t) else m)
    out = amps("replay", "verify", edited)
    assert out.returncode == 1
    assert f"episode {e}, step {t}): feedback reaction time (ms): recorded {ms + 1}, recomputed {ms}" in out.stdout


def test_an_older_schemas_action_keeps_the_cell_it_was_decided_from(tmp_path):
    """Schema 3 and before: an action names the cell it was decided from; converted on read, it still
    does, so an action edited to another cell diverges (as it did before the conversion)."""
    bad = tmp_path / "x.mcap"
    hit = []

    def move(topic, m):
        if type(m).__name__ == "Action" and len(hit) == 10:
            hit.append(m)
            return msgspec.structs.replace(m, x=m.x + 1)
        if type(m).__name__ == "Action":
            hit.append(m)
        return m

    rewrite(SAMPLE, bad, move)
    out = amps("replay", "verify", bad)
    assert out.returncode == 1 and "diverges at" in out.stdout, out.stdout + out.stderr


def test_a_one_run_files_lane_message_of_another_lane_or_bad_arrays_is_left_out_and_said(tmp_path):
    """A LaneAction of lane 1, or of lane 0 with no candidates, in a one-run session's file: its
    services would have dropped it; a reader leaves it out, counts and says it, and verify names the
    step it lacks, never a traceback."""
    from helpers import up

    _, rec, _ = up(tmp_path, "--episodes", "4", "--seed", "2", session="mix")
    for name, change in (("lane1", {"lanes": [1]}), ("empty", {"candidates": []})):
        bad, hit = tmp_path / f"{name}.mcap", []

        def edit(topic, m, change=change, hit=hit):
            if type(m).__name__ == "LaneAction":
                hit.append(m)
                if len(hit) == 5:
                    return msgspec.structs.replace(m, **change)
            return m

        rewrite(rec, bad, edit)
        assert read(bad).bad_messages == 1
        for cmd in (("replay", "verify", bad), ("export", bad, "--out", tmp_path / name)):
            out = amps(*cmd)
            assert "Traceback" not in out.stderr and "left out 1 lane message(s)" in out.stderr, (cmd, out.stderr)
            if cmd[0] == "replay":
                assert out.returncode == 1 and "Action message: recorded none" in out.stdout, out.stdout


SCHEMA4 = Path(__file__).parent / "data" / "sample-schema4-noisy.mcap"
"""amps up --episodes 12 --seed 4 --session sample --attention noisy --false-negative 0.2 --flicker 2,
made with schema 4 (a one-run session's own cores, three hops a step: an observation only at an
episode's start, perception when the step comes)."""


def test_a_schema4_recording_verifies_and_continues_on_todays_engine(tmp_path):
    """A recording of the engine before one engine (schema 4) verifies bit for bit, and continued
    live from episode 6 on today's engine (the noisy sensor warmed from its recorded history) gives
    its recorded returns and verifies too."""
    assert read(SCHEMA4).schema_version == 4
    v = amps("replay", "verify", SCHEMA4)
    assert v.returncode == 0 and v.stdout.startswith("identical: session sample, 71 steps") and "bit for bit" in v.stdout, v.stdout
    rec_path = tmp_path / "live.mcap"
    out = amps("resume", SCHEMA4, "--from-episode", 6, "--episodes", 12, "--live", "--record", rec_path, "--new-session", "cont",
               "--router", f"tcp/127.0.0.1:{free_port()}", "--json", tmp_path / "live.json")
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads((tmp_path / "live.json").read_text())["returns"] == read(SCHEMA4).returns("sample")[6:]
    assert read(rec_path).schema_version == SCHEMA_VERSION
    v = amps("replay", "verify", rec_path)
    assert v.returncode == 0 and "identical" in v.stdout, v.stdout + v.stderr


def test_verify_exit_code_says_what_was_checked(tmp_path):
    """0: the whole session recomputed and matching; 3: identical for what the file holds, which
    stops short of the end (here a file of the session's start alone: 0 steps checked); 1: diverges."""
    from amps.schemas.messages import SessionStart as Start

    empty = tmp_path / "empty.mcap"
    rewrite(SAMPLE, empty, lambda topic, m: m if isinstance(m, Start) else None)
    v = amps("replay", "verify", empty)
    assert v.returncode == 3 and v.stdout.startswith("identical for what is recorded: session sample, 0 steps"), v.stdout + v.stderr
    whole = amps("replay", "verify", SAMPLE)
    assert whole.returncode == 0 and whole.stdout.startswith("identical: ")


def _meta(path: Path) -> dict[str, dict[str, str]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


@pytest.mark.parametrize("what, named", [
    ("episode return", "episode end return: recorded"),
    ("episode steps", "episode end steps: recorded"),
    ("episode dropped", "episode end dropped: recorded"),
    ("observation", "observation: recorded"),
    ("feedback source", "feedback source (the session's teacher): recorded \"web\", recomputed \"oracle\""),
    ("session end steps", "session end steps: recorded"),
    ("recorder", "the recorder's report: recorded incomplete"),
    ("metadata config", "metadata config (seed)"),
    ("stamps", "stamps (seq"),
    ("checkpoint seed", "checkpoint seed: recorded 5, recomputed 4"),
])
def test_verify_names_every_field_a_result_is_read_from(tmp_path, what, named):
    """#34 item 1 (begun): the fields info, the exports and the analysis read, each edited alone in
    the sample, are named by verify (exit 1), not called identical."""
    from amps.schemas.messages import Checkpoint, EpisodeEnd, Observation, SessionEnd

    meta = _meta(SAMPLE)

    def transform(topic, m):
        if what == "episode return" and isinstance(m, EpisodeEnd) and m.header.episode == 3:
            return msgspec.structs.replace(m, ret=m.ret + 10)
        if what == "episode steps" and isinstance(m, EpisodeEnd) and m.header.episode == 3:
            return msgspec.structs.replace(m, steps=m.steps + 1)
        if what == "episode dropped" and isinstance(m, EpisodeEnd) and m.header.episode == 3:
            return msgspec.structs.replace(m, dropped=not m.dropped)
        if what == "observation" and isinstance(m, Observation) and m.header.episode == 3:
            return msgspec.structs.replace(m, x=m.x + 1)
        if what == "feedback source" and isinstance(m, Feedback) and m.header.episode == 3 and m.header.step == 0:
            return msgspec.structs.replace(m, source="web")
        if what == "session end steps" and isinstance(m, SessionEnd):
            return msgspec.structs.replace(m, steps=m.steps + 5)
        if what == "checkpoint seed" and isinstance(m, Checkpoint) and m.header.episode == 4:
            return msgspec.structs.replace(m, seed=m.seed + 1)
        if what == "stamps" and isinstance(m, Feedback) and m.header.episode == 5 and m.header.step == 0:
            return msgspec.structs.replace(m, header=msgspec.structs.replace(m.header, stamp_ns=1))
        return m

    metadata = {}
    if what == "recorder":
        metadata = {"recorder": {**meta["recorder"], "complete": "false"}}
    if what == "metadata config":
        cfg = json.loads(meta["session_start"]["config"])
        metadata = {"session_start": {**meta["session_start"], "config": json.dumps({**cfg, "seed": cfg["seed"] + 1})}}
    edited = tmp_path / "edited.mcap"
    rewrite(SAMPLE, edited, transform, metadata=metadata)
    out = amps("replay", "verify", edited)
    assert out.returncode == 1 and named in out.stdout, (out.returncode, out.stdout, out.stderr)
