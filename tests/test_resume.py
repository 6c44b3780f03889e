"""Resume and counterfactuals reproduce every recording they accept: the whole recorded config
(algorithm, schedule, sensor, run, oracle, table, learner) reaches the continuation."""

from __future__ import annotations

import json

import pytest
from helpers import amps, free_port, read_messages, up

from amps.core.attention.sensor import SensorConfig
from amps.core.simulation import Condition, SimConfig, simulate
from amps.core.teacher import OracleConfig
from amps.engine.storage import read
from amps.replay.counterfactual import counterfactual
from amps.replay.resume import resume
from amps.replay.steps import steps_of
from amps.replay.verify import verify
from amps.schemas.messages import LaneEpisodeEnd, SessionStart

EPISODES = 16
NOISY = ("--attention", "noisy", "--false-negative", "0.2", "--false-positive", "0.1", "--latency", "1", "--flicker", "3")
SENSOR = SensorConfig(0.2, 0.1, 1, 3.0)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Three real sessions over the bus: a noisy sensor, run 3 with its own oracle, and a plain one."""
    base = tmp_path_factory.mktemp("rec")
    out = {}
    out["noisy"] = up(base / "noisy", "--episodes", EPISODES, "--seed", 5, "--schedule", "half", *NOISY, session="noisy")[1]
    out["run3"] = up(base / "run3", "--episodes", EPISODES, "--seed", 5, "--run", 3, "--accuracy", "0.8",
                     "--feedback-prob", "0.7", session="run3")[1]
    out["plain"] = up(base / "plain", "--episodes", EPISODES, "--seed", 6, "--algorithm", "ps", session="plain")[1]
    return out


def recorded_returns(rec, session=None) -> list[float]:
    sid = rec.session(session).config.session
    return rec.returns(sid)


def test_resume_of_a_noisy_recording_continues_it_exactly(recordings):
    rec = read(recordings["noisy"])
    doc, _ = resume(rec, 6, EPISODES, 3)
    assert doc["attention"] == "noisy" and doc["sensor"]["false_negative"] == 0.2
    assert doc["returns"][0] == recorded_returns(rec)[6:]
    # and the uninterrupted run is run 0 of the same noisy condition
    sim = simulate([Condition("amps", "half", SENSOR)], [0], SimConfig(seed=5, episodes=EPISODES))
    assert recorded_returns(rec) == sim.returns[0].tolist()


def test_resume_of_run_3_draws_run_3(recordings):
    rec = read(recordings["run3"])
    doc, _ = resume(rec, 5, EPISODES, 2)
    assert doc["run_ids"] == [3, 4]
    assert doc["returns"][0] == recorded_returns(rec)[5:]
    sim = simulate([Condition("amps", "two-sessions")], [3],
                   SimConfig(seed=5, episodes=EPISODES, oracle=OracleConfig(feedback_prob=0.7, accuracy=0.8)))
    assert recorded_returns(rec) == sim.returns[0].tolist()


def test_resume_names_what_the_caller_overrides(recordings, tmp_path):
    out = amps("resume", recordings["run3"], "--from-episode", 5, "--episodes", 30, "--runs", 2, "--schedule", "never",
               "--no-progress", "--json", tmp_path / "r.json")
    assert out.returncode == 0, out.stderr
    assert "overridden: schedule never" in out.stdout and "run 3" in out.stdout
    assert f"wrote {tmp_path / 'r.json'}" in out.stdout and (tmp_path / "r.json").exists()  # it says what it wrote


def test_replaced_counterfactual_keeps_the_rest_of_the_recorded_config(recordings):
    """--replace accuracy on a run-3 recording with its own oracle: every other setting (run,
    feedback probability) is the recorded one, so it is run 3 of the changed condition."""
    rec = read(recordings["run3"])
    c = counterfactual(rec, {"accuracy": 0.6})
    sim = simulate([Condition("amps", "two-sessions", accuracy=0.6)], [3],
                   SimConfig(seed=5, episodes=EPISODES, oracle=OracleConfig(feedback_prob=0.7, accuracy=0.8)))
    assert c.diverged_at is not None
    assert c.returns == sim.returns[0].tolist()


def test_replaced_sensor_counterfactual_of_a_noisy_recording(recordings):
    rec = read(recordings["noisy"])
    c = counterfactual(rec, {"false_positive": 0.4})
    sim = simulate([Condition("amps", "half", SensorConfig(0.2, 0.4, 1, 3.0))], [0], SimConfig(seed=5, episodes=EPISODES))
    assert c.returns == sim.returns[0].tolist()


def test_a_change_that_alters_no_decision_reproduces_the_recording(recordings):
    """PS ignores AMPS's unseen-action probability: re-driven with another one, every decision and
    return is the recorded one (the counterfactual machinery adds nothing of its own)."""
    rec = read(recordings["plain"])
    c = counterfactual(rec, {"unseen_prob": 0.2})
    assert c.diverged_at is None and c.decisions_differ == [] and c.returns == recorded_returns(rec)
    changed = counterfactual(rec, {"unseen_prob": 0.2, "algorithm": "amps"})
    assert changed.diverged_at is not None


@pytest.fixture(scope="module")
def two_sessions(recordings, tmp_path_factory):
    """One file holding two sessions: the plain and the run-3 recordings merged, as a recorder of
    both would write them."""
    path = tmp_path_factory.mktemp("two") / "two.mcap"
    merge([recordings["plain"], recordings["run3"]], path)
    return path


def merge(sources, dst) -> None:
    from mcap.reader import make_reader
    from mcap.writer import Writer

    from amps.engine.storage import FORMAT_VERSION, LIBRARY, PROFILE, VERSION_RECORD
    from amps.schemas.messages import SCHEMA_VERSION

    with open(dst, "wb") as g:
        w = Writer(g)
        w.start(profile=PROFILE, library=LIBRARY)
        w.add_metadata(VERSION_RECORD, {"format_version": str(FORMAT_VERSION), "schema_version": str(SCHEMA_VERSION)})
        schemas, channels = {}, {}
        for src in sources:
            with open(src, "rb") as f:
                for schema, channel, m in make_reader(f).iter_messages(log_time_order=False):
                    if schema.name not in schemas:
                        schemas[schema.name] = w.register_schema(schema.name, schema.encoding, schema.data)
                    if channel.topic not in channels:
                        channels[channel.topic] = w.register_channel(channel.topic, channel.message_encoding,
                                                                     schemas[schema.name])
                    w.add_message(channels[channel.topic], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()


def test_a_file_with_two_sessions_resumes_and_verifies_each(two_sessions, recordings):
    rec = read(two_sessions)
    assert set(rec.sessions) == {"plain", "run3"}
    with pytest.raises(Exception, match="choose one with --session"):
        resume(rec, 5, EPISODES, 1)
    for sid in ("plain", "run3"):
        doc, _ = resume(rec, 5, EPISODES, 1, session=sid)
        assert doc["returns"][0] == recorded_returns(rec, sid)[5:]
        assert verify(steps_of(rec, sid)).identical
    out = amps("replay", "verify", two_sessions, "--session", "run3")
    assert out.returncode == 0 and out.stdout.startswith("identical: session run3"), out.stdout + out.stderr


def test_live_resume_of_a_noisy_recording_is_the_uninterrupted_session(recordings, tmp_path):
    """The attention service of a live resume brings its sensor to where the parent's was."""
    rec_path = tmp_path / "cont.mcap"
    out = amps("resume", recordings["noisy"], "--from-episode", 7, "--episodes", EPISODES, "--live", "--record", rec_path,
               "--new-session", "cont", "--router", f"tcp/127.0.0.1:{free_port()}", "--json", tmp_path / "cont.json")
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads((tmp_path / "cont.json").read_text())["returns"] == recorded_returns(read(recordings["noisy"]))[7:]
    start = next(m for _, m, _ in read_messages(rec_path) if isinstance(m, SessionStart))
    assert (start.config.attention, start.config.false_positive, start.config.first_episode) == ("noisy", 0.1, 7)
    v = amps("replay", "verify", rec_path)
    assert v.returncode == 0 and v.stdout.startswith("identical:"), v.stdout + v.stderr


def test_a_moved_parent_is_found_beside_the_child_or_named(recordings, tmp_path):
    """A resumed session's parent is looked up where it was, then beside the child; a missing
    parent is named as the parent, and --parent points at it."""
    parent = tmp_path / "p" / "parent.mcap"
    parent.parent.mkdir()
    parent.write_bytes(recordings["plain"].read_bytes())
    child = tmp_path / "p" / "child.mcap"
    out = amps("resume", parent, "--from-episode", 4, "--episodes", 8, "--live", "--record", child, "--new-session", "child",
               "--router", f"tcp/127.0.0.1:{free_port()}")
    assert out.returncode == 0, out.stderr[-2000:]
    moved = tmp_path / "moved"
    moved.mkdir()
    for p in (parent, child):
        p.rename(moved / p.name)
    ok = amps("replay", "verify", moved / "child.mcap")
    assert ok.returncode == 0 and "identical" in ok.stdout, ok.stdout + ok.stderr
    (moved / "parent.mcap").rename(tmp_path / "elsewhere.mcap")
    lost = amps("replay", "verify", moved / "child.mcap")
    assert lost.returncode == 2 and "its parent recording" in lost.stderr and "--parent" in lost.stderr, lost.stderr
    found = amps("replay", "verify", moved / "child.mcap", "--parent", tmp_path / "elsewhere.mcap")
    assert found.returncode == 0 and "identical" in found.stdout, found.stdout + found.stderr


def test_episode_ends_of_resumed_counterfactual_count_from_its_first_episode(recordings, tmp_path):
    """A counterfactual of a resumed recording starts from the parent's checkpoint and compares
    the episodes the child holds."""
    child = tmp_path / "c.mcap"
    out = amps("resume", recordings["plain"], "--from-episode", 6, "--episodes", EPISODES, "--live", "--record", child,
               "--new-session", "cf", "--router", f"tcp/127.0.0.1:{free_port()}")
    assert out.returncode == 0, out.stderr[-2000:]
    rec, parent = read(child), read(recordings["plain"])
    same = counterfactual(rec, {"confidence": 0.9}, parent=parent)
    assert same.diverged_at is None and same.returns == recorded_returns(rec)
    c = counterfactual(rec, {"algorithm": "amps"}, parent=parent).summary()
    assert c["compared_episodes"] == EPISODES - 6 and len(c["returns"]) == EPISODES - 6
    assert [m.header.episode for m in rec.of(LaneEpisodeEnd)][0] == 6


def test_a_continuation_starts_only_from_a_checkpoint_the_recording_proves(tmp_path):
    """#25: a checkpoint forged on the bus (another login of the learner's own identity) is never
    continued from. One whose tables differ from what the recorded inputs give is named by verify
    and refused by resume; one of an episode the session never played is named by verify, and a
    crash restart continues from the last checkpoint the recording proves instead."""
    from pathlib import Path

    import msgspec
    from helpers import amps, rewrite

    from amps.engine.storage import read
    from amps.replay.resume import proven_episodes
    from amps.schemas.messages import LaneCheckpoint, SessionEnd
    from amps.services.launcher import Part, checkpointed, restart_from

    sample = Path(__file__).parent / "data" / "sample-schema4-noisy.mcap"  # (its messages as written: today's family)
    forged = tmp_path / "forged.mcap"
    rewrite(sample, forged, lambda t, m: msgspec.structs.replace(m, q=[m.q[0] + 50.0, *m.q[1:]])
            if isinstance(m, LaneCheckpoint) and m.header.episode == 5 else m)
    v = amps("replay", "verify", forged)
    assert v.returncode == 1 and "episode 5" in v.stdout and "checkpoint" in v.stdout, v.stdout
    r = amps("resume", forged, "--from-episode", 6, "--episodes", 12, "--runs", 2, "--no-progress")
    assert r.returncode == 2 and "the checkpoint of episode 5 is not the one this session's learner made" in r.stderr, r.stderr
    assert amps("resume", forged, "--from-episode", 5, "--episodes", 12, "--runs", 2, "--no-progress").returncode == 0
    assert proven_episodes(read(forged)) == [0, 1, 2, 3, 4]

    # Killed during episode 6, with a checkpoint for episode 10 on the bus beside the real ones.
    cut = tmp_path / "cut.mcap"
    rewrite(sample, cut, lambda t, m: None if isinstance(m, SessionEnd) or (
        m.header.episode >= 6 and not (isinstance(m, LaneCheckpoint) and m.header.episode == 10)) else m)
    v = amps("replay", "verify", cut)
    assert v.returncode == 1 and "checkpoint: recorded one of episode 10, recomputed none: the session never played" in v.stdout
    cfg = read(cut).session().config
    for prove in (None, proven_episodes):  # the launcher's own rule (its episode end recorded), and the proof
        assert checkpointed(Part(cfg, cut), prove)[1] == [0, 1, 2, 3, 4, 5]
        assert restart_from(Part(cfg, cut), 1, cfg.episodes, prove=prove).cfg.first_episode == 6
