"""What every service core shares (docs/design.md, "The lockstep protocol"): the session's config
and its rules, the Node base (a core takes decoded messages and returns the messages to publish; no
Zenoh, no clock, no files), the checks of a lane message and the one checkpoint form. The cores
themselves are amps.engine.cores; the services wrap them, and replay re-drives them from a recording.
"""

from __future__ import annotations

import dataclasses
import operator
import re
from dataclasses import dataclass
from types import SimpleNamespace

import msgspec
import numpy as np

from amps.core.attention.schedules import check_schedule_fits, validate_schedule
from amps.core.attention.sensor import SensorConfig
from amps.core.errors import ConfigError
from amps.core.lanes import Lane
from amps.core.learner import LearnerConfig, check_tau_floor
from amps.core.shaping import ALGORITHMS
from amps.core.tasks.cup import N_ACTIONS, Table
from amps.core.teacher import OracleConfig
from amps.schemas.messages import (
    MAX_LANES,
    TABLE_ENTRIES,
    Header,
    LaneAction,
    LaneAttention,
    LaneCheckpoint,
    LaneEpisodeEnd,
    LaneFeedback,
    LaneObservation,
    LaneTransition,
    LaneTrueAttention,
    Message,
    SessionConfig,
    SessionEnd,
    validate_session_id,
)

LANE0 = np.array([0])
"""The lanes a single-run session's node carries: lane 0."""


def table_of(cfg: SessionConfig) -> Table:
    return Table(width=cfg.width, depth=cfg.depth, start=tuple(cfg.start), goal=tuple(cfg.goal), max_pushes=cfg.max_pushes)


def learner_config_of(cfg: SessionConfig) -> LearnerConfig:
    return LearnerConfig(alpha=cfg.alpha, gamma=cfg.gamma, tau=cfg.tau, tau_decay=cfg.tau_decay,
                         confidence=cfg.confidence, unseen_prob=cfg.unseen_prob)


def oracle_of(cfg: SessionConfig) -> OracleConfig:
    return OracleConfig(feedback_prob=cfg.feedback_prob, accuracy=cfg.accuracy, confusion=cfg.confusion,
                        reaction_ms=cfg.reaction_ms, silent_cell=cfg.silent_cell)


WEB_FIELDS = ("feedback_window", "step_delay", "away_wait", "away_pace", "show_curve", "show_perceived")
"""Settings of the web teacher's page (the teacher service owns them: amps.engine.topology)."""
ORACLE_FIELDS = tuple(f.name for f in dataclasses.fields(OracleConfig))
"""Settings of the simulated teacher (a person at the web page has none): OracleConfig's fields."""
SENSOR_SETTINGS = tuple(f.name for f in dataclasses.fields(SensorConfig))
"""The noisy sensor's settings, SensorConfig's fields (they need --attention noisy: NEEDS)."""
SENSOR_FIELDS = ("attention", *SENSOR_SETTINGS)
"""The attention kind and the sensor's settings (the attention service owns them)."""


def sensor_of(cfg: SessionConfig) -> SensorConfig | None:
    """The noisy sensor of a config, or None for the scheduled tracker (and the page's)."""
    if cfg.attention != "noisy":
        return None
    return SensorConfig(false_negative=cfg.false_negative, false_positive=cfg.false_positive,
                        latency=cfg.latency, flicker=cfg.flicker)


def lane_of(cfg: SessionConfig) -> Lane:
    """The one lane a session's config describes: algorithm, schedule, run, sensor and oracle."""
    return Lane(cfg.algorithm, cfg.schedule, cfg.run, sensor_of(cfg), oracle_of(cfg))


def continuation(cfg: SessionConfig, parent: str, from_episode: int, parent_started: int = 0, **changes) -> SessionConfig:
    """The config of a session that continues `cfg`'s recording `parent` (whose session started at
    `parent_started`, ns) at `from_episode` (its learner restored from the checkpoint at the end of
    the episode before): `amps resume --live`, and `amps up --restart` after a crash. From episode 0
    there is nothing to continue: a fresh start."""
    return msgspec.structs.replace(cfg, first_episode=from_episode, parent_recording=parent if from_episode else "",
                                   parent_started=parent_started if from_episode else 0, **changes)


def lane_count(cfg: SessionConfig) -> int:
    """The lanes a session carries: its conditions (one if it names none) times its runs (docs/design.md, "Lanes")."""
    return len(cfg.conditions or (None,)) * cfg.runs


def check_limits(cfg: SessionConfig) -> None:
    """The limits written on SessionConfig's fields (msgspec's, the same a decoder applies), also
    for a config made in Python (`SessionConfig(...)` applies none): NaN, infinities, negative or
    huge values name their flag, in one line."""
    try:
        msgspec.convert(msgspec.to_builtins(cfg), SessionConfig)
    except msgspec.ValidationError as e:
        m = re.search(r"at `\$\.(\w+)", str(e))
        field = m.group(1) if m else None
        got = getattr(cfg, field) if field else None
        what = str(e).split(" - at ")[0].replace("Expected `float`", "expected a number").replace("Expected `int`",
                                                                                                    "expected a whole number")
        raise ConfigError(f"--{field.replace('_', '-')} {got!r}: {what}" if field else f"bad session config: {e}") from None


def check_config(cfg: SessionConfig) -> SessionConfig:
    """Check every field but the names of services and kinds, which the topology holds (its
    validate_config adds them): ConfigError with one clear sentence, or the config."""
    validate_session_id(cfg.session)  # (its own sentence, before the generic limits)
    check_limits(cfg)
    check_tau_floor(cfg.tau, cfg.tau_decay, cfg.episodes)
    validate_schedule(cfg.schedule)
    check_schedule_fits(cfg.schedule, cfg.episodes)
    if cfg.algorithm not in ALGORITHMS:
        raise ConfigError(f"unknown algorithm {cfg.algorithm!r}; choose from {', '.join(ALGORITHMS)}")
    if cfg.seed < 0 or cfg.run < 0 or cfg.episodes < 1:
        raise ConfigError("seed and run must be >= 0 and episodes >= 1")
    if not 0 < cfg.stall_timeout < float("inf"):
        raise ConfigError(f"stall timeout must be a positive number of seconds, got {cfg.stall_timeout}")
    if not 0 <= cfg.first_episode < cfg.episodes:
        raise ConfigError(f"first episode {cfg.first_episode} must be in 0..{cfg.episodes - 1}")
    if cfg.first_episode > 0 and not cfg.parent_recording:
        raise ConfigError("a session that starts after episode 0 needs the parent recording of its checkpoint")
    if cfg.parent_recording and cfg.first_episode == 0:
        raise ConfigError("--parent-recording goes with --first-episode N > 0 (a session resumed at episode N)")
    if cfg.parent_started and not cfg.parent_recording:
        raise ConfigError("--parent-started goes with --parent-recording (when the parent session started)")
    if cfg.silent_cell >= cfg.width * cfg.depth:
        raise ConfigError(f"--silent-cell {cfg.silent_cell}: the table has cells 0..{cfg.width * cfg.depth - 1} "
                          "(y * width + x), or -1 for none")
    lanes, k = lane_count(cfg), len(cfg.conditions or (None,))
    if not 1 <= cfg.runs or lanes > MAX_LANES:
        raise ConfigError(f"{lanes} lanes ({k} condition{'s' * (k != 1)} x {cfg.runs} run{'s' * (cfg.runs != 1)}): a session "
                          f"carries 1 to {MAX_LANES}")
    for c in cfg.conditions:
        algorithm, _, schedule = c.partition("/")
        if algorithm not in ALGORITHMS or not schedule:
            raise ConfigError(f"condition {c!r}: write algorithm/schedule, e.g. amps/two-sessions (algorithms: "
                              f"{', '.join(ALGORITHMS)})")
        validate_schedule(schedule)
        check_schedule_fits(schedule, cfg.episodes)
    if len(set(cfg.conditions)) != len(cfg.conditions):
        raise ConfigError(f"--conditions names a condition twice: {','.join(cfg.conditions)}")
    if cfg.checkpoint_every < 0:
        raise ConfigError(f"--checkpoint-every {cfg.checkpoint_every}: a number of episodes, or 0 for the default")
    if lanes == 1 and cfg.checkpoint_every not in (0, 1):
        raise ConfigError(f"--checkpoint-every {cfg.checkpoint_every}: one lane checkpoints every episode (resume and "
                          "crash recovery continue from them); the period is for many lanes")
    if lanes * cfg.width * cfg.depth * N_ACTIONS > TABLE_ENTRIES:
        raise ConfigError(f"{lanes} lanes of a {cfg.width}x{cfg.depth} table: a checkpoint would hold more than "
                          f"{TABLE_ENTRIES:,} entries")
    if lanes > 1:
        if cfg.reaction_ms != SessionConfig().reaction_ms:
            raise ConfigError(f"--reaction-ms {cfg.reaction_ms:g}: the simulated participant's reaction time is recorded for "
                              f"one lane (a study's); {lanes} lanes record none")
        if cfg.teacher == "web" or cfg.attention == "page":
            raise ConfigError(f"a person teaches one run at a time: --teacher web and --attention page need one lane, not {lanes}")
    if cfg.attention == "page" and cfg.teacher != "web":
        raise ConfigError("--attention page perceives the person at the web teacher's page: it needs --teacher web")
    if cfg.teacher == "web" and cfg.stall_timeout <= cfg.step_delay + cfg.feedback_window + 1:
        raise ConfigError(f"--stall-timeout {cfg.stall_timeout:g} must exceed the web teacher's step delay and feedback "
                          f"window ({cfg.step_delay:g} + {cfg.feedback_window:g} s) by more than a second")
    for flags, why in ignored_settings(cfg):
        raise ConfigError(f"{', '.join(flags)}: {why}")
    table_of(cfg), learner_config_of(cfg), oracle_of(cfg)
    SensorConfig(cfg.false_negative, cfg.false_positive, cfg.latency, cfg.flicker)
    return cfg


@dataclass(frozen=True)
class Needs:
    """Settings that matter only when `field` is one of `values`: given otherwise, they would be
    ignored, so the config is refused (a flag is never accepted and ignored)."""

    settings: tuple[str, ...]
    field: str
    values: tuple[str, ...]
    why: str


NEEDS = (
    Needs(SENSOR_SETTINGS, "attention", ("noisy",), "noisy-sensor settings need --attention noisy"),
    Needs(("idle_after",), "attention", ("page",), "the page's idle limit goes with --attention page"),
    Needs(ORACLE_FIELDS, "teacher", ("oracle",), "settings of the simulated teacher; with --teacher web a person gives the feedback"),
    Needs(WEB_FIELDS, "teacher", ("web",), "settings of the web teacher's page: they go with --teacher web"),
)
"""The rules of settings that need another (validate_config applies them, at every entry)."""


def ignored_settings(cfg: SessionConfig) -> list[tuple[list[str], str]]:
    """Per rule of NEEDS that `cfg` breaks: the settings it gives away from their defaults, as
    flags, and why they would be ignored."""
    default, out = SessionConfig(), []
    for rule in NEEDS:
        if getattr(cfg, rule.field) not in rule.values:
            given = [f"--{f.replace('_', '-')} {getattr(cfg, f)}" for f in rule.settings if getattr(cfg, f) != getattr(default, f)]
            if given:
                out.append((given, rule.why))
    return out


ARRAYS = {LaneObservation: ("x", "y"), LaneAttention: ("attending",), LaneTrueAttention: ("attending",),
          LaneAction: ("action", "candidates"), LaneFeedback: ("value",),
          LaneTransition: ("x", "y", "action", "reward", "next_x", "next_y", "terminated", "truncated", "fell"),
          LaneEpisodeEnd: ("ret", "steps", "dropped", "truncated")}
"""The arrays of each lane message: one value per listed lane."""
OPTIONAL = {LaneFeedback: ("reaction_ms",), LaneAction: ("probs", "tau")}
"""Arrays a lane message may leave empty (none for any lane)."""


def aligned(msg: Message) -> bool:
    """Every array of a lane step message has one value per listed lane, and the lanes ascend."""
    lanes = msg.lanes
    n = len(lanes)
    return (all(len(getattr(msg, f)) == n for f in ARRAYS.get(type(msg), ()))
            and all(len(getattr(msg, f)) in (0, n) for f in OPTIONAL.get(type(msg), ()))
            and all(map(operator.lt, lanes, lanes[1:])))


def one_lane(msg: Message) -> bool:
    """A lane message of the one lane of a one-run session: lane 0, one value per array."""
    return msg.lanes == [0] and aligned(msg)


def lane_view(msg: Message, lane: int = 0) -> SimpleNamespace:
    """The values of one lane of a lane message as scalars (with `header`, and the message as `msg`):
    what a one-run core, and a page showing one lane, read."""
    i = msg.lanes.index(lane)
    out = {"header": msg.header, "msg": msg}
    for f in msg.__struct_fields__:
        v = getattr(msg, f)
        if f != "lanes" and isinstance(v, list):
            out[f] = v[i] if v else None
    return SimpleNamespace(**out)


class Node:
    """A service core: `start()` once, then `handle(msg)` per input; `finished` when done."""

    name = "node"
    inputs: tuple[type[Message], ...] = ()

    def __init__(self, cfg: SessionConfig):
        self.cfg = check_config(cfg)
        self.finished = False
        self.dropped = 0
        """Inputs ignored: stale, duplicate, from another session or run, or impossible in this session."""

    def header(self, episode: int, step: int) -> Header:
        return Header(session=self.cfg.session, run=self.cfg.run, episode=episode, step=step)

    def start(self) -> list[Message]:
        return []

    def possible(self, h: Header) -> bool:
        """Whether a header could belong to this session: its id and run, an episode it plays and a
        step within the push limit (a core never sees one that is not)."""
        c = self.cfg
        return (h.session == c.session and h.run == c.run and c.first_episode <= h.episode < c.episodes
                and 0 <= h.step < c.max_pushes)

    def handle(self, msg: Message) -> list[Message]:
        if isinstance(msg, SessionEnd):
            if own_end(msg, self.cfg, self.last_done):
                self.finished = True
            elif own_end(msg, self.cfg, self.cfg.episodes - 1) and self.last_done >= self.cfg.episodes - 2:
                # Its own end, heard while its last episode still runs here: an input of that episode
                # came after it (seen once under 5% packet loss). Kept: it ends the node with the episode.
                self.end_heard = True
            else:  # another session's end, or an end the protocol cannot be at yet
                self.dropped += 1
            return []
        if not self.possible(msg.header) or (hasattr(msg, "lanes") and not self.admits(msg)):
            self.dropped += 1
            return []
        return self.on(msg)

    def admits(self, msg: Message) -> bool:
        """Whether a lane message could be this session's: one lane's (a lane core checks its own)."""
        return one_lane(msg)

    @property
    def last_done(self) -> int:
        """The last episode this node saw end."""
        return getattr(self, "_last_done", self.cfg.first_episode - 1)

    end_heard = False
    """The session's own end came while its last episode still ran here (see handle)."""

    def episode_done(self, episode: int) -> None:
        self._last_done = max(self.last_done, episode)
        if self.end_heard and self._last_done >= self.cfg.episodes - 1:
            self.finished = True

    def on(self, msg: Message) -> list[Message]:
        raise NotImplementedError

    def waiting_for(self) -> str:
        """What this node waits for next, for people (the watchdog says it)."""
        return "its next input"


def own_end(msg: SessionEnd, cfg: SessionConfig, last_done: int) -> bool:
    """Whether `msg` is the session's own end: its id, run and episode count, once its last episode
    has ended (`last_done`: the last episode seen end). Nodes and the recorder judge ends by it."""
    h = msg.header
    return (h.session, h.run, msg.episodes) == (cfg.session, cfg.run, cfg.episodes) and last_done >= cfg.episodes - 1


def window(cursor: tuple[int, int]) -> tuple[tuple[int, int], ...]:
    """The (episode, step) keys whose inputs can come while a node is at `cursor`: its own, the next
    step's, and the next episode's first (their senders answer the same transition in parallel)."""
    e, t = cursor
    return (cursor, (e, t + 1), (e + 1, 0))


def checkpoint_of(header: Header, state: dict[str, np.ndarray], n_states: int, seed: int) -> LaneCheckpoint:
    """A Learner.state_dict of every lane as the checkpoint the learner publishes (one form for one
    lane and many: lane-major, state-major, plain lists)."""
    n = len(state["tau"])
    return LaneCheckpoint(header=header, lanes=list(range(n)), n_states=n_states, q=state["q"].ravel().tolist(),
                          positive=state["positive"].ravel().tolist(), negative=state["negative"].ravel().tolist(),
                          seen=state["seen"].ravel().tolist(), tau=state["tau"].tolist(), next_episode=int(state["episode"][0]),
                          seed=seed)


def learner_state(cp: LaneCheckpoint, lanes: int = 1) -> dict[str, np.ndarray]:
    """A checkpoint of `lanes` lanes as their Learner.state_dict (one of another lane count has other
    shapes, which Learner.load_state_dict refuses)."""
    shape = (lanes, cp.n_states, -1)
    return {"q": np.array(cp.q, dtype=np.float64).reshape(shape), "positive": np.array(cp.positive, dtype=np.int64).reshape(shape),
            "negative": np.array(cp.negative, dtype=np.int64).reshape(shape), "seen": np.array(cp.seen, dtype=bool).reshape(shape),
            "tau": np.array(cp.tau, dtype=np.float64), "episode": np.full(lanes, cp.next_episode, dtype=np.int64)}


def routes(nodes) -> dict[type[Message], list]:
    """Which of `nodes` consume each message type, from their declared inputs (in-process wiring)."""
    out: dict[type[Message], list] = {}
    for node in nodes:
        for t in node.inputs:
            out.setdefault(t, []).append(node)
    return out
