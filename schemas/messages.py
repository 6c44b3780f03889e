"""Every message on the AMPS bus, its topic, the one codec, and the generated JSON Schemas.

Key expressions are `amps/<session>/<service>/<topic>`; each message type has exactly one
(service, topic). Messages travel (and are recorded in MCAP) as JSON with a `type` tag.
"""

from __future__ import annotations

import re
from typing import Annotated, ClassVar, Literal, Union

import msgspec

from amps.core.attention.sensor import SensorConfig as _S
from amps.core.errors import ConfigError
from amps.core.learner import MAX_EPISODES, TAU_FLOOR
from amps.core.learner import LearnerConfig as _L
from amps.core.randomness import MAX_SEED
from amps.core.tasks.cup import MAX_PUSHES, MAX_SIDE
from amps.core.tasks.cup import Table as _T
from amps.core.teacher import OracleConfig as _O

# Value ranges, checked when a message is decoded (and stated in the JSON Schemas): an out-of-range
# value is malformed input, dropped and counted, never handed to a core.
ActionIndex = Annotated[int, msgspec.Meta(ge=0, le=4)]
Count = Annotated[int, msgspec.Meta(ge=0)]
Index = Annotated[int, msgspec.Meta(ge=-1)]
Probability = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Cell = Annotated[int, msgspec.Meta(ge=0, lt=MAX_SIDE)]
Temperature = Annotated[float, msgspec.Meta(gt=0.0)]
SESSION_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
"""A session id: one key-expression segment (the bus keys, file names); the one rule."""
SESSION_ID = re.compile(SESSION_PATTERN)


def validate_session_id(session: str) -> str:
    """A session id usable as one key-expression segment, or ConfigError."""
    if not SESSION_ID.fullmatch(session):
        raise ConfigError(f"session id {session!r} must be 1-64 characters of letters, digits, '_' or '-'")
    return session


# Every string and array is bounded: a forged 10 MB string is malformed input, not a recorded field.
SessionId = Annotated[str, msgspec.Meta(pattern=SESSION_PATTERN)]
Name = Annotated[str, msgspec.Meta(max_length=64)]
Text = Annotated[str, msgspec.Meta(max_length=4096)]
LANE_CHECKPOINTS = 10
"""Default checkpoint period of a many-lane session (docs/design.md, "Lanes")."""
MAX_LANES = 1024
"""The most lanes one session carries (the paper's set is 600)."""
TABLE_ENTRIES = 1 << 20
"""The most (state, action) entries a checkpoint may carry."""
QTable = Annotated[list[float], msgspec.Meta(max_length=TABLE_ENTRIES)]
CountTable = Annotated[list[int], msgspec.Meta(max_length=TABLE_ENTRIES)]
SeenTable = Annotated[list[bool], msgspec.Meta(max_length=TABLE_ENTRIES)]
"""A checkpoint's tables, (state, action) row-major (many lanes: lane-major first)."""

SCHEMA_VERSION = 6
"""Version of the message definitions below; recorded in every file (amps.engine.storage).
Raise it when a change would make an older reader misread a message. 2: the web teacher (Feedback's
reaction time, Click, PageEvent, the session's feedback window). 3: lanes (the session's runs,
conditions and checkpoint period, the Lane messages) and the parent session's start. 4: one
message family: a one-run session's messages are the Lane messages of one lane (LaneFeedback gains
the source and the reaction times, LaneAction the probabilities and tau; Observation, Action,
Transition, Attention, TrueAttention, Feedback, EpisodeEnd and Checkpoint are legacy: read from
older files, converted on read, never on the bus). 5: one engine: a one-run session runs the lane
cores with one lane, two hops a step (an observation every step, perception a step ahead, feedback
on the action: an older reader would take the perception ahead for a missing step); PageEvent's
count (refusals summed). 6: attribution: SessionStart's logins (each service's Zenoh session id,
from the ready handshake), and a channel per (key, login) with the login in its metadata (readers
leave out what came from another login of a service); the oracle's silent cell; the web teacher's
away pace and what its page shows; Pause."""


class Header(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Where a message belongs in logical time, and who sent it when."""

    session: SessionId
    run: Count
    episode: Index
    step: Index
    seq: Count = 0
    """Per-publisher sequence number (one counter per service, over all its topics)."""
    stamp_ns: int = 0
    """Publish time from the sender's clock (ns since the epoch); not part of any computation."""


MAX_RUN = 2**31 - 1
"""A session's limits on its counts (MAX_EPISODES: amps.core.learner's; MAX_SEED: amps.core.randomness's;
MAX_SIDE and MAX_PUSHES: amps.core.tasks.cup's): every index fits its arrays and files."""
Probability = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Cell = Annotated[int, msgspec.Meta(ge=0, lt=MAX_SIDE)]


class SessionConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The whole resolved configuration of a session: every service gets the same one."""

    session: SessionId = "demo"
    """Session id: the second segment of every key expression."""
    run: Annotated[int, msgspec.Meta(ge=0, le=MAX_RUN)] = 0
    """Run index r: which run of `amps experiment --seed S` this session reproduces."""
    seed: Annotated[int, msgspec.Meta(ge=0, le=MAX_SEED)] = 0
    """Session seed S."""
    algorithm: Name = "amps"
    """q, ps or amps."""
    schedule: Annotated[str, msgspec.Meta(max_length=1024)] = "two-sessions"
    """Attention schedule (true attention per episode)."""
    episodes: Annotated[int, msgspec.Meta(ge=1, le=MAX_EPISODES)] = 100
    """Episodes in the session."""
    # The table, learner and oracle settings; defaults come from the cores (one source of truth),
    # each field documented there (amps.core.tasks.cup.Table, amps.core.learner.LearnerConfig, amps.core.teacher.OracleConfig).
    width: Annotated[int, msgspec.Meta(ge=1, le=MAX_SIDE)] = _T.width
    depth: Annotated[int, msgspec.Meta(ge=1, le=MAX_SIDE)] = _T.depth
    start: tuple[Cell, Cell] = _T.start
    goal: tuple[Cell, Cell] = _T.goal
    max_pushes: Annotated[int, msgspec.Meta(ge=1, le=MAX_PUSHES)] = _T.max_pushes
    alpha: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = _L.alpha
    gamma: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = _L.gamma
    tau: Annotated[float, msgspec.Meta(ge=TAU_FLOOR, le=1e6)] = _L.tau
    tau_decay: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = _L.tau_decay
    confidence: Annotated[float, msgspec.Meta(gt=0.5, lt=1.0)] = _L.confidence
    unseen_prob: Probability = _L.unseen_prob
    feedback_prob: Probability = _O.feedback_prob
    accuracy: Probability = _O.accuracy
    confusion: Probability = _O.confusion
    reaction_ms: Annotated[float, msgspec.Meta(ge=0.0, le=60_000.0)] = _O.reaction_ms
    """Oracle: median reaction time in ms stamped on its feedback (a simulated participant; 0: none)."""
    silent_cell: Annotated[int, msgspec.Meta(ge=-1, le=MAX_SIDE * MAX_SIDE)] = _O.silent_cell
    """Oracle: a cell (y * width + x) it never gives feedback on (a simulated participant; -1: none)."""
    attention: Name = "scheduled"
    """Attention service kind: scheduled (perceived = true), noisy (the sensor below), or page (the web
    teacher's page: perceived from what it shows of the person, true from their toggle)."""
    # Noisy sensor settings (amps.core.attention.sensor.SensorConfig), used when attention is "noisy".
    false_negative: Annotated[float, msgspec.Meta(ge=0.0, lt=1.0)] = _S.false_negative
    false_positive: Annotated[float, msgspec.Meta(ge=0.0, lt=1.0)] = _S.false_positive
    latency: Annotated[int, msgspec.Meta(ge=0, le=10_000)] = _S.latency
    flicker: Annotated[float, msgspec.Meta(ge=0.0, le=1e6)] = _S.flicker
    idle_after: Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)] = 10.0
    """Page attention: seconds without input on the page after which the person is perceived away."""
    teacher: Name = "oracle"
    """Teacher service kind: oracle (simulated) or web (a person at a web page)."""
    feedback_window: Annotated[float, msgspec.Meta(gt=0.0, le=600.0)] = 3.0
    """Web teacher: seconds the Good and Bad buttons are open after each push (no click: feedback 0)."""
    step_delay: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 0.5
    """Web teacher: seconds a push stays on screen before the feedback window opens."""
    away_wait: bool = False
    """Web teacher: keep the feedback window while the person is away (default: answer 0 at once)."""
    show_curve: bool = True
    """Web teacher: the page shows the robot's return per episode (the study hides it: a confound)."""
    show_perceived: bool = True
    """Web teacher: the page shows the attention the robot perceives beside the true one (the study hides it)."""
    away_pace: bool = True
    """Web teacher: while the person is away, keep the pace of a watched step (the announcement, the
    push on screen, the window's length) with no buttons, so an away episode lasts as long as a
    watched one (the study's survey is answered then); false: answer 0 at once, full speed."""
    services: Annotated[tuple[Name, ...], msgspec.Meta(max_length=16)] = ("environment", "attention", "teacher", "learner", "recorder")
    """Services the environment waits for before it starts, and whose reports the recorder awaits."""
    stall_timeout: Annotated[float, msgspec.Meta(gt=0.0, le=86_400.0)] = 10.0
    """Seconds without a step after which every service stops the session, saying what it waits for."""
    runs: Annotated[int, msgspec.Meta(ge=1, le=MAX_LANES)] = 1
    """Lanes per condition: runs `run` .. `run + runs - 1`, each an independent run (docs/design.md, "Lanes")."""
    conditions: Annotated[tuple[Name, ...], msgspec.Meta(max_length=64)] = ()
    """Conditions `algorithm/schedule` of a many-lane session (empty: the one of `algorithm` and `schedule`)."""
    checkpoint_every: Annotated[int, msgspec.Meta(ge=0)] = 0
    """Many lanes: the learner's checkpoint period in episodes, the last episode's always taken (0:
    every LANE_CHECKPOINTS episodes); one lane checkpoints every episode (resume and crash recovery)."""
    first_episode: Annotated[int, msgspec.Meta(ge=0, le=MAX_EPISODES)] = 0
    """A resumed session starts here, with the learner restored from the parent's checkpoint."""
    parent_recording: Text = ""
    """A resumed session's parent recording (the learner reads its checkpoint of first_episode - 1)."""
    parent_started: Annotated[int, msgspec.Meta(ge=0)] = 0
    """When the parent session started (its SessionStart's publish time, ns): which file at that
    path, or beside the child, is the parent, and not another session's recording (0: not checked)."""


class Message(msgspec.Struct, frozen=True, forbid_unknown_fields=True, tag=True, tag_field="type"):
    """Base of every bus message: a `type` tag and a header."""

    header: Header
    topic: ClassVar[tuple[str, str]]


class SessionStart(Message, frozen=True):
    """The session begins: its resolved config, the package versions, and where it came from."""

    topic = ("environment", "session_start")
    config: SessionConfig
    versions: Annotated[dict[Name, Name], msgspec.Meta(max_length=32)] = {}
    parent_recording: Text = ""
    """For a resumed session: the recording it continues (empty otherwise)."""
    parent_episode: int = -1
    """For a resumed session: the first episode taken over from the parent."""
    logins: Annotated[dict[Name, Name], msgspec.Meta(max_length=16)] = {}
    """Each service's Zenoh session id (hex), as its config reply at the ready handshake came
    from it (the environment's own too): what a message on a service's key must come from
    (docs/design.md, "Security"). Empty in a session not run on the bus."""


class Click(Message, frozen=True):
    """A person's click at the web teacher's page, taken or refused (header: the step it was for)."""

    topic = ("teacher", "click")
    value: Literal[-1, 1]
    accepted: bool
    reason: Name = ""
    """Why it was refused: late (after the window), stale (for an old step), no window open."""
    reaction_ms: Annotated[int, msgspec.Meta(ge=-1, le=3_600_000)] = -1


class PageSignal(Message, frozen=True):
    """What the web teacher's page shows of the person (header: the step on screen): the raw signals
    the `page` attention tracker perceives attention from, and their own toggle (true attention)."""

    topic = ("teacher", "signal")
    visible: bool
    focused: bool
    idle_ms: Annotated[int, msgspec.Meta(ge=0, le=86_400_000)]
    """Milliseconds since the person's last input on the page."""
    watching: bool
    """The person's "I'm watching / I'm away" toggle."""


class PageEvent(Message, frozen=True):
    """The web teacher's page: a connect, a disconnect, a refused request or a dropped message."""

    topic = ("teacher", "page")
    event: Literal["connect", "disconnect", "forbidden", "malformed"]
    pages: Count = 0
    """Pages connected after the event."""
    detail: Name = ""
    count: Count = 1
    """How many it stands for: refused requests and dropped page messages are summed, one event of
    each kind a second at most (`detail` says their kinds: token, host, origin, sockets; malformed,
    binary)."""


class Pause(Message, frozen=True):
    """The experimenter paused (or went on with) a person's session: the web teacher opens no new
    window while paused, and every service's watchdog waits rather than stopping the session."""

    topic = ("teacher", "pause")
    paused: bool


class SessionEnd(Message, frozen=True):
    """The environment finished the session."""

    topic = ("environment", "session_end")
    episodes: int
    steps: int
    reason: Name = "done"


class ServiceReport(Message, frozen=True):
    """A service's account at exit: messages it sent per topic, and inputs it dropped."""

    topic = ("*", "report")
    """Published by every service on its own `amps/<session>/<service>/report`."""
    service: Name
    sent: Annotated[dict[Text, int], msgspec.Meta(max_length=64)]
    dropped: int = 0
    recorded: int = -1
    """Recorder only: messages written to the MCAP file."""


# --- many lanes in one session (docs/design.md, "Lanes") ------------------------------------------
# Each step message carries the values of the lanes whose episode still runs at (episode, step):
# `lanes` lists them (ascending lane indices), every other array is aligned with it.
LaneIds = Annotated[list[Annotated[int, msgspec.Meta(ge=0, lt=MAX_LANES)]], msgspec.Meta(min_length=1, max_length=MAX_LANES)]
Ints = Annotated[list[int], msgspec.Meta(max_length=MAX_LANES)]
Floats = Annotated[list[float], msgspec.Meta(max_length=MAX_LANES)]
Bools = Annotated[list[bool], msgspec.Meta(max_length=MAX_LANES)]
Actions = Annotated[list[ActionIndex], msgspec.Meta(max_length=MAX_LANES)]


class LaneObservation(Message, frozen=True):
    """The cup of every running lane at the start of a step."""

    topic = ("environment", "lane_observation")
    lanes: LaneIds
    x: Ints
    y: Ints


class LaneAttention(Message, frozen=True):
    """What the learner perceives per running lane."""

    topic = ("attention", "lane_attention")
    lanes: LaneIds
    attending: Bools


class LaneTrueAttention(Message, frozen=True):
    """Whether the teacher truly watches, per running lane."""

    topic = ("attention", "lane_true_attention")
    lanes: LaneIds
    attending: Bools


class LaneAction(Message, frozen=True):
    """The learner's push per running lane, with the candidate set (bit a: action a) it drew from."""

    topic = ("learner", "lane_action")
    lanes: LaneIds
    action: Actions
    candidates: Annotated[list[Annotated[int, msgspec.Meta(ge=0, le=31)]], msgspec.Meta(max_length=MAX_LANES)]
    probs: Annotated[list[Annotated[list[Probability], msgspec.Meta(min_length=5, max_length=5)]], msgspec.Meta(max_length=MAX_LANES)] = []
    """Per lane, the probability of every action (zero outside the candidates); empty: not recorded
    (many lanes record the pushes and candidate sets only; one lane records these and tau)."""
    tau: Annotated[list[Temperature], msgspec.Meta(max_length=MAX_LANES)] = []
    """Per lane, the softmax temperature it decided with; empty: not recorded."""


class LaneTransition(Message, frozen=True):
    """The outcome of every running lane's push."""

    topic = ("environment", "lane_transition")
    lanes: LaneIds
    x: Ints
    y: Ints
    action: Actions
    reward: Floats
    next_x: Ints
    next_y: Ints
    terminated: Bools
    truncated: Bools
    fell: Bools


class LaneFeedback(Message, frozen=True):
    """The teacher's feedback (+1, -1, 0) per running lane."""

    topic = ("teacher", "lane_feedback")
    lanes: LaneIds
    value: Annotated[list[Literal[-1, 0, 1]], msgspec.Meta(max_length=MAX_LANES)]
    source: Name = "oracle"
    """Who gave it: oracle, or web (a person)."""
    reaction_ms: Annotated[list[Annotated[int, msgspec.Meta(ge=-1, le=3_600_000)]], msgspec.Meta(max_length=MAX_LANES)] = []
    """Per lane, milliseconds from the push shown to the click (a person), or the simulated
    participant's reaction (the oracle's `reaction_ms`); -1: none. Empty: none for any lane."""


class LaneEpisodeEnd(Message, frozen=True):
    """Every lane's episode ended (the slowest last): return, steps, cup dropped, truncated per lane."""

    topic = ("environment", "lane_episode_end")
    lanes: LaneIds
    ret: Floats
    steps: Ints
    dropped: Bools
    truncated: Bools


class LaneCheckpoint(Message, frozen=True):
    """The learner of every lane after an episode (every `checkpoint_every` episodes and the last):
    per lane, the Q-table, the counts and A_seen (lane-major, state-major), and tau."""

    topic = ("learner", "lane_checkpoint")
    lanes: LaneIds
    n_states: Count
    q: QTable
    positive: CountTable
    negative: CountTable
    seen: SeenTable
    tau: Floats
    next_episode: int
    seed: int


# --- legacy: in recordings of older schema versions only, converted on read (upgrade) ------------
class Checkpoint(Message, frozen=True):
    """Schema 3 and before: one run's learner after an episode (header.episode just ended). Now a
    LaneCheckpoint of one lane; `upgrade` converts it."""

    topic = ("learner", "checkpoint")
    algorithm: Name
    n_states: Count
    q: QTable
    positive: CountTable
    negative: CountTable
    seen: SeenTable
    tau: float
    next_episode: int
    """Episode the learner plays next; with (seed, run) this is the whole generator state."""
    seed: int


class EpisodeEnd(Message, frozen=True):
    """Schema 3 and before: one run's episode finished. Now a LaneEpisodeEnd of one lane."""

    topic = ("environment", "episode_end")
    ret: float
    """Episode return."""
    steps: int
    dropped: bool
    """The cup fell off the table."""
    truncated: bool


class Attention(Message, frozen=True):
    """Schema 3 and before: what one run's learner perceives for (episode, step). Now a LaneAttention of one lane."""

    topic = ("attention", "perceived")
    attending: bool


class TrueAttention(Message, frozen=True):
    """Schema 3 and before: whether one run's teacher truly attends. Now a LaneTrueAttention of one lane."""

    topic = ("attention", "true")
    attending: bool


class Feedback(Message, frozen=True):
    """Schema 3 and before: one run's teacher's label of a transition. Now a LaneFeedback of one lane."""

    topic = ("teacher", "feedback")
    value: Literal[-1, 0, 1]
    source: Name = "oracle"
    """Who gave it: oracle, or web (a person)."""
    reaction_ms: Annotated[int, msgspec.Meta(ge=-1, le=3_600_000)] = -1
    """Web teacher: milliseconds from the push shown to the click (-1: no click, or the oracle)."""


class Observation(Message, frozen=True):
    """Schema 3 and before: one run's new cup at step 0. Now a LaneObservation of one lane."""

    topic = ("environment", "observation")
    x: int
    y: int


class Action(Message, frozen=True):
    """Schema 3 and before: one run's action. Now a LaneAction of one lane, with its probabilities and tau."""

    topic = ("learner", "action")
    x: int
    y: int
    action: ActionIndex
    attending: bool
    """Perceived attention it decided with."""
    candidates: Annotated[list[ActionIndex], msgspec.Meta(max_length=5)]
    """Candidate action indices."""
    probs: Annotated[list[Probability], msgspec.Meta(min_length=5, max_length=5)]
    """Probability of every action (zero outside the candidates)."""
    tau: Temperature


class Transition(Message, frozen=True):
    """Schema 3 and before: one run's transition. Now a LaneTransition of one lane."""

    topic = ("environment", "transition")
    x: int
    y: int
    action: ActionIndex
    reward: float
    next_x: int
    next_y: int
    terminated: bool
    truncated: bool
    fell: bool


LEGACY_TYPES: tuple[type[Message], ...] = (Checkpoint, EpisodeEnd, Attention, TrueAttention, Feedback, Observation, Action,
                                           Transition)
"""Messages older recordings hold and no service publishes any more: readers decode them and
`upgrade` them to today's form; the bus refuses them (not in AnyMessage)."""


def upgrade(msg):
    """A message of an older schema in today's form (any other message as it is)."""
    if isinstance(msg, Checkpoint):
        return LaneCheckpoint(header=msg.header, lanes=[0], n_states=msg.n_states, q=msg.q, positive=msg.positive,
                              negative=msg.negative, seen=msg.seen, tau=[msg.tau], next_episode=msg.next_episode, seed=msg.seed)
    if isinstance(msg, (Attention, TrueAttention)):
        return (LaneAttention if isinstance(msg, Attention) else LaneTrueAttention)(header=msg.header, lanes=[0], attending=[msg.attending])
    if isinstance(msg, Observation):
        return LaneObservation(header=msg.header, lanes=[0], x=[msg.x], y=[msg.y])
    if isinstance(msg, Action):
        return LaneAction(header=msg.header, lanes=[0], action=[msg.action], candidates=[sum(1 << a for a in set(msg.candidates))],
                          probs=[msg.probs], tau=[msg.tau])
    if isinstance(msg, Transition):
        return LaneTransition(header=msg.header, lanes=[0], x=[msg.x], y=[msg.y], action=[msg.action], reward=[msg.reward],
                              next_x=[msg.next_x], next_y=[msg.next_y], terminated=[msg.terminated], truncated=[msg.truncated],
                              fell=[msg.fell])
    if isinstance(msg, Feedback):
        return LaneFeedback(header=msg.header, lanes=[0], value=[msg.value], source=msg.source, reaction_ms=[msg.reaction_ms])
    if isinstance(msg, EpisodeEnd):
        return LaneEpisodeEnd(header=msg.header, lanes=[0], ret=[msg.ret], steps=[msg.steps], dropped=[msg.dropped],
                              truncated=[msg.truncated])
    return msg


LANE_TYPES = (LaneObservation, LaneAttention, LaneTrueAttention, LaneAction, LaneTransition, LaneFeedback, LaneEpisodeEnd,
              LaneCheckpoint)


MESSAGE_TYPES: tuple[type[Message], ...] = (
    SessionStart, Click, PageEvent, PageSignal, Pause,
    SessionEnd, ServiceReport, *LANE_TYPES,
)
"""Every message today's bus carries, the one list: the decoder's union and the topics follow from it."""
AnyMessage = Union[MESSAGE_TYPES]  # noqa: UP007 - the union of the one list above


ENCODER = msgspec.json.Encoder()
DECODER = msgspec.json.Decoder(AnyMessage)


def encode(msg: Message) -> bytes:
    """JSON bytes of a message (with its `type` tag)."""
    return ENCODER.encode(msg)


def decode(data: bytes) -> AnyMessage:
    """A message from JSON bytes; msgspec.ValidationError/DecodeError on anything else."""
    return DECODER.decode(data)


def key_expr(session: str, msg_type: type[Message], service: str | None = None) -> str:
    """amps/<session>/<service>/<topic> of a message type (ServiceReport: per reporting service)."""
    svc, topic = msg_type.topic
    if msg_type is ServiceReport:
        svc, topic = (service or "unknown"), "report"
    return f"amps/{session}/{svc}/{topic}"


def type_for_key(key: str, legacy: bool = False) -> type[Message] | None:
    """Message type of a key expression, or None if it is not an AMPS topic (`legacy`: also the
    topics of LEGACY_TYPES, which only older recordings hold)."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != "amps":
        return None
    if parts[3] == "report":
        return ServiceReport
    return _BY_TOPIC.get((parts[2], parts[3])) or (_LEGACY_BY_TOPIC.get((parts[2], parts[3])) if legacy else None)


_BY_TOPIC = {t.topic: t for t in MESSAGE_TYPES if t is not ServiceReport}
_LEGACY_BY_TOPIC = {t.topic: t for t in LEGACY_TYPES}


def json_schema(msg_type: type[Message]) -> dict:
    """The JSON Schema of a message type, generated from its Struct."""
    return msgspec.json.schema(msg_type)


