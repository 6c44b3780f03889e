"""Contract tests: every message type round-trips, has a topic and a JSON Schema it validates against."""

import jsonschema
import msgspec
import pytest

from amps.schemas.messages import (
    LEGACY_TYPES,
    MESSAGE_TYPES,
    Action,
    Attention,
    Checkpoint,
    Click,
    EpisodeEnd,
    Feedback,
    Header,
    LaneAction,
    LaneAttention,
    LaneCheckpoint,
    LaneEpisodeEnd,
    LaneFeedback,
    LaneObservation,
    LaneTransition,
    LaneTrueAttention,
    Observation,
    PageEvent,
    PageSignal,
    Pause,
    ServiceReport,
    SessionConfig,
    SessionEnd,
    SessionStart,
    Transition,
    TrueAttention,
    decode,
    encode,
    json_schema,
    key_expr,
    type_for_key,
    upgrade,
)

H = Header(session="s1", run=2, episode=3, step=4, seq=5, stamp_ns=1_700_000_000_000_000_000)
SAMPLES = {
    SessionStart: SessionStart(header=H, config=SessionConfig(session="s1"), versions={"amps": "0.1.0"}),
    Click: Click(header=H, value=1, accepted=False, reason="late", reaction_ms=3456),
    PageEvent: PageEvent(header=H, event="connect", pages=1),
    PageSignal: PageSignal(header=H, visible=True, focused=False, idle_ms=1234, watching=True),
    Pause: Pause(header=H, paused=True),
    SessionEnd: SessionEnd(header=H, episodes=100, steps=1234),
    ServiceReport: ServiceReport(header=H, service="learner", sent={"amps/s1/learner/lane_action": 10}, dropped=1),
    LaneObservation: LaneObservation(header=H, lanes=[0, 3], x=[2, 4], y=[1, 1]),
    LaneAttention: LaneAttention(header=H, lanes=[0, 3], attending=[True, False]),
    LaneTrueAttention: LaneTrueAttention(header=H, lanes=[0, 3], attending=[True, True]),
    LaneAction: LaneAction(header=H, lanes=[0, 3], action=[4, 0], candidates=[17, 31], probs=[[0.25, 0.0, 0.0, 0.0, 0.75], [0.2] * 5], tau=[0.5, 1 / 3]),
    LaneTransition: LaneTransition(header=H, lanes=[1], x=[5], y=[3], action=[2], reward=[-125.0], next_x=[6], next_y=[3],
                                   terminated=[True], truncated=[False], fell=[True]),
    LaneFeedback: LaneFeedback(header=H, lanes=[0, 1, 2], value=[1, 0, -1], source="web", reaction_ms=[640, -1, 1200]),
    LaneEpisodeEnd: LaneEpisodeEnd(header=H, lanes=[0, 1], ret=[96.0, -131.5], steps=[6, 20], dropped=[False, True],
                                   truncated=[False, False]),
    LaneCheckpoint: LaneCheckpoint(header=H, lanes=[0, 1], n_states=1, q=[0.1, -0.2, 1 / 3, 0.0, 1e-300] * 2,
                                   positive=[1, 0, 0, 0, 0] * 2, negative=[0, 2, 0, 0, 0] * 2,
                                   seen=[True, True, False, False, False] * 2, tau=[0.25, 0.25], next_episode=4, seed=9),
}


def test_every_type_has_a_sample():
    assert set(SAMPLES) == set(MESSAGE_TYPES)


@pytest.mark.parametrize("t", MESSAGE_TYPES, ids=lambda t: t.__name__)
def test_round_trip_bit_for_bit(t):
    msg = SAMPLES[t]
    assert decode(encode(msg)) == msg
    assert encode(decode(encode(msg))) == encode(msg)


@pytest.mark.parametrize("t", MESSAGE_TYPES, ids=lambda t: t.__name__)
def test_topic_and_key(t):
    key = key_expr("s1", t, "learner")
    assert key.startswith("amps/s1/") and len(key.split("/")) == 4
    assert type_for_key(key) is t


@pytest.mark.parametrize("t", MESSAGE_TYPES, ids=lambda t: t.__name__)
def test_validates_against_generated_schema(t):
    schema = json_schema(t)
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(msgspec.json.decode(encode(SAMPLES[t])), schema)
    bad = msgspec.json.decode(encode(SAMPLES[t])) | {"surprise": 1}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)


@pytest.mark.parametrize(
    "payload",
    [b"not json", b'{"type":"Nope","header":{}}', b'{"type":"LaneFeedback","header":{"session":"s","run":0,"episode":0,"step":0},"lanes":[0],"value":[7]}',
     b'{"type":"LaneObservation","header":{"session":"s","run":0,"episode":0,"step":0},"lanes":[0],"x":[1],"y":[1],"extra":0}',
     b'{"type":"LaneAction","header":{"session":"s","run":0,"episode":0,"step":0},"lanes":[0],"action":[9],"candidates":[1]}',
     b'{"type":"LaneAction","header":{"session":"s","run":0,"episode":0,"step":0},"lanes":[0],"action":[0],"candidates":[1],'
     b'"probs":[[1.5,0,0,0,0]],"tau":[0.5]}',
     b'{"type":"LaneAction","header":{"session":"s","run":0,"episode":0,"step":0},"lanes":[0],"action":[0],"candidates":[1],'
     b'"probs":[[1,0,0,0]],"tau":[0.5]}',
     b'{"type":"LaneAction","header":{"session":"s","run":0,"episode":0,"step":0},"lanes":[0],"action":[0],"candidates":[1],'
     b'"probs":[[1,0,0,0,0]],"tau":[0]}',
     b'{"type":"LaneObservation","header":{"session":"s","run":-1,"episode":0,"step":0},"lanes":[0],"x":[1],"y":[1]}'],
)
def test_bad_payloads_are_rejected(payload):
    with pytest.raises((msgspec.DecodeError, msgspec.ValidationError)):
        decode(payload)


def test_foreign_keys_have_no_type():
    assert type_for_key("amps/s1/learner/nope") is None and type_for_key("other/s1/learner/action") is None


def test_every_string_array_and_map_of_every_message_is_bounded():
    """A forged message cannot carry an unbounded string, list or map past the decoder."""
    import msgspec

    from amps.schemas.messages import MESSAGE_TYPES

    unbounded = []

    def walk(node, where):
        if isinstance(node, dict):
            kind = node.get("type")
            if kind == "string" and not ({"maxLength", "pattern", "enum", "const"} & node.keys()):
                unbounded.append(where)
            if kind == "array" and "maxItems" not in node and "prefixItems" not in node:
                unbounded.append(where)
            if kind == "object" and isinstance(node.get("additionalProperties"), dict) and "maxProperties" not in node:
                unbounded.append(where)
            for k, v in node.items():
                walk(v, f"{where}.{k}")
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, f"{where}[{i}]")

    for t in MESSAGE_TYPES:
        walk(msgspec.json.schema(t), t.__name__)
    assert not unbounded, unbounded


OLD_CHECKPOINT = Checkpoint(header=H, algorithm="amps", n_states=1, q=[0.1, -0.2, 1 / 3, 0.0, 1e-300], positive=[1, 0, 0, 0, 0],
                            negative=[0, 2, 0, 0, 0], seen=[True, True, False, False, False], tau=0.25, next_episode=4, seed=9)


def test_a_legacy_message_is_read_from_a_file_upgraded_and_refused_on_the_bus():
    """Schema 3's one-run Checkpoint: a recording's reader decodes it on its old topic and upgrades it
    to the one checkpoint form (a LaneCheckpoint of one lane, values bit for bit); the bus's decoder
    refuses it, and its topic is no topic of the bus."""
    assert Checkpoint in LEGACY_TYPES and Checkpoint not in MESSAGE_TYPES
    data = encode(OLD_CHECKPOINT)
    with pytest.raises(msgspec.ValidationError):
        decode(data)
    key = "amps/s1/learner/checkpoint"
    assert type_for_key(key) is None and type_for_key(key, legacy=True) is Checkpoint
    new = upgrade(msgspec.json.decode(data, type=Checkpoint))
    assert new == LaneCheckpoint(header=H, lanes=[0], n_states=1, q=OLD_CHECKPOINT.q, positive=OLD_CHECKPOINT.positive,
                                 negative=OLD_CHECKPOINT.negative, seen=OLD_CHECKPOINT.seen, tau=[0.25], next_episode=4, seed=9)
    assert decode(encode(new)) == new
    assert upgrade(new) is new


def test_schema_3s_episode_end_is_upgraded_to_a_one_lane_episode_end():
    old = EpisodeEnd(header=H, ret=96.0, steps=6, dropped=False, truncated=True)
    assert EpisodeEnd in LEGACY_TYPES and EpisodeEnd not in MESSAGE_TYPES
    with pytest.raises(msgspec.ValidationError):
        decode(encode(old))
    assert upgrade(old) == LaneEpisodeEnd(header=H, lanes=[0], ret=[96.0], steps=[6], dropped=[False], truncated=[True])


def test_schema_3s_attention_is_upgraded_to_one_lanes_attention():
    for old, new in ((Attention, LaneAttention), (TrueAttention, LaneTrueAttention)):
        assert old in LEGACY_TYPES and old not in MESSAGE_TYPES
        assert upgrade(old(header=H, attending=True)) == new(header=H, lanes=[0], attending=[True])


def test_schema_3s_feedback_is_upgraded_to_one_lanes_feedback():
    old = Feedback(header=H, value=-1, source="web", reaction_ms=812)
    assert Feedback in LEGACY_TYPES and Feedback not in MESSAGE_TYPES
    assert upgrade(old) == LaneFeedback(header=H, lanes=[0], value=[-1], source="web", reaction_ms=[812])


def test_schema_3s_step_messages_are_upgraded_to_one_lanes():
    obs = Observation(header=H, x=2, y=1)
    act = Action(header=H, x=2, y=1, action=4, attending=True, candidates=[0, 4], probs=[0.25, 0.0, 0.0, 0.0, 0.75], tau=0.5 * 0.99**3)
    tr = Transition(header=H, x=5, y=3, action=2, reward=-125.0, next_x=6, next_y=3, terminated=True, truncated=False, fell=True)
    for old in (obs, act, tr):
        assert type(old) in LEGACY_TYPES and type(old) not in MESSAGE_TYPES
        with pytest.raises(msgspec.ValidationError):
            decode(encode(old))
    assert upgrade(obs) == LaneObservation(header=H, lanes=[0], x=[2], y=[1])
    assert upgrade(act) == LaneAction(header=H, lanes=[0], action=[4], candidates=[0b10001], probs=[act.probs], tau=[act.tau])
    assert upgrade(tr) == LaneTransition(header=H, lanes=[0], x=[5], y=[3], action=[2], reward=[-125.0], next_x=[6], next_y=[3],
                                         terminated=[True], truncated=[False], fell=[True])
