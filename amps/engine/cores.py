"""The service cores (docs/design.md, "The lockstep protocol"): one set, for a session of one lane
and of many. Each does its part of a step for every running lane at once, with the same vectorised
parts of amps.core.lanes that the in-process runner calls, in the same order, so lane (condition, run r)
of a session is run r of `amps experiment` for that condition, bit for bit; a one-run session is
this engine with one lane.

A step message carries the lanes whose episode still runs at (episode, step) and their values;
a lane whose episode ended waits for the slowest. The environment decides which lanes run (from
the transitions); every other core takes the running set from the step's observation and drops
(and counts) a message whose lanes or array lengths disagree with it.

A person teaches one lane: the web teacher (WebTeacherNode) and the page's attention tracker
(PageAttentionNode) are modes of the teacher's and the tracker's core, for one lane.
"""

from __future__ import annotations

import operator
from types import SimpleNamespace
from typing import Iterable

import msgspec
import numpy as np

from amps.core.lanes import Agent, Lane, Oracle, Tracker, candidate_bits
from amps.core.simulation import Condition, SimConfig, lanes_of
from amps.core.tasks.cup import Push, push
from amps.engine.nodes import (
    Node,
    aligned,
    check_config,
    checkpoint_of,
    lane_count,
    lane_view,
    learner_config_of,
    learner_state,
    oracle_of,
    sensor_of,
    table_of,
    window,
)
from amps.schemas.messages import (
    LANE_CHECKPOINTS,
    LaneAction,
    LaneAttention,
    LaneCheckpoint,
    LaneEpisodeEnd,
    LaneFeedback,
    LaneObservation,
    LaneTransition,
    LaneTrueAttention,
    Message,
    PageSignal,
    Pause,
    SessionConfig,
    SessionEnd,
    SessionStart,
)


def conditions_of(cfg: SessionConfig) -> list[Condition]:
    """The session's conditions, in order (its own algorithm and schedule if it names none)."""
    names = cfg.conditions or (f"{cfg.algorithm}/{cfg.schedule}",)
    return [Condition(*name.split("/", 1), sensor_of(cfg)) for name in names]


def session_lanes(cfg: SessionConfig) -> list[Lane]:
    """The lanes of a session, condition-major as the in-process runner orders them: lane
    c * runs + i is condition c, run cfg.run + i."""
    sim = SimConfig(seed=cfg.seed, episodes=cfg.episodes, table=table_of(cfg), oracle=oracle_of(cfg),
                    learner=learner_config_of(cfg))
    return lanes_of(conditions_of(cfg), range(cfg.run, cfg.run + cfg.runs), sim)


def checkpointed(cfg: SessionConfig, episode: int) -> bool:
    """Whether the learner checkpoints after `episode`: every `checkpoint_every` episodes (0: every
    episode for one lane, whose resume continues from any, every LANE_CHECKPOINTS for many), and the last."""
    period = cfg.checkpoint_every or (1 if lane_count(cfg) == 1 else LANE_CHECKPOINTS)
    return (episode + 1) % period == 0 or episode == cfg.episodes - 1


KEPT = 4
"""Messages a core keeps for one (kind, episode, step) before it reaches it."""

WHAT = {LaneAction: "the learner's action", LaneObservation: "the environment's observation",
        LaneTransition: "the environment's transition", LaneAttention: "the attention service's perceived attention",
        LaneTrueAttention: "the attention service's true attention", LaneFeedback: "the teacher's feedback"}
"""What a core waits for, for people (the watchdog says it)."""


def warm_lanes(tracker: Tracker, truths: Iterable[LaneTrueAttention], lane: int | None = None) -> None:
    """Bring every lane's sensor to its state after the recorded true attention (in step order): a
    continued session perceives as the uninterrupted one would have. `lane`: the history of that
    recorded lane alone, for every lane of the tracker (the runs of a continuation of one lane)."""
    if tracker.sensor is None:
        return
    every = np.arange(len(tracker.sensor.fn))
    for m in sorted(truths, key=lambda m: (m.header.episode, m.header.step)):
        if lane is None:
            tracker.perceive(m.header.episode, m.header.step, np.asarray(m.attending), np.asarray(m.lanes, dtype=np.int64))
        elif lane in m.lanes:
            tracker.perceive(m.header.episode, m.header.step, np.full(len(every), bool(m.attending[m.lanes.index(lane)])), every)


class LaneNode(Node):
    """What every lane core shares: the lane count, the running set per step, the checks."""

    def __init__(self, cfg: SessionConfig):
        super().__init__(cfg)
        self.table = table_of(cfg)
        self.lanes = session_lanes(cfg)
        self.n = len(self.lanes)
        self.mismatched = 0
        """Messages dropped because their lanes or arrays disagreed with the step (also in `dropped`)."""

    def admits(self, msg: Message) -> bool:
        return True  # checked against the step's running lanes: fits, take

    def keep(self, store: dict, slot, msg: Message) -> bool:
        """Keep `msg` for `slot` until the core reaches it (a few per slot: a forged one must not
        take the place of the real one); False if it is not worth keeping."""
        kept = store.setdefault(slot, [])
        if len(kept) >= KEPT or not self.fits(msg, None):
            self.dropped += 1
            return False
        kept.append(msg)
        return True

    def take(self, store: dict, slot, live: np.ndarray, ok=None):
        """The first message kept for `slot` that lists exactly the running lanes `live` (and passes
        `ok`, where the core can check what it says; the others are dropped and counted), or None:
        the core waits on for one that does."""
        kept, want = store.pop(slot, []), live.tolist()
        for i, msg in enumerate(kept):
            if msg.lanes == want and (ok is None or ok(msg)):
                self.mismatched += i
                self.dropped += len(kept) - 1
                return msg
        self.mismatched += len(kept)
        self.dropped += len(kept)
        return None

    def at_start(self, msg: LaneObservation) -> bool:
        """An episode's first observation says every lane is at the table's start."""
        return set(msg.x) == {self.table.start[0]} and set(msg.y) == {self.table.start[1]}

    def fits(self, msg: Message, lanes: np.ndarray | None) -> bool:
        """`msg` is aligned and lists exactly `lanes` (the step's running set; None: not known yet)."""
        ok = aligned(msg) and msg.lanes[-1] < self.n and (lanes is None or msg.lanes == lanes.tolist())
        if not ok:
            self.mismatched += 1
        return ok


class EnvironmentNode(LaneNode):
    """The table of every lane and the episode loop; ends the session after the last checkpoint."""

    name = "environment"
    inputs = (LaneAction, LaneCheckpoint)

    def __init__(self, cfg: SessionConfig, versions: dict[str, str] | None = None):
        super().__init__(cfg)
        self.versions = dict(versions or {})
        self.logins: dict[str, str] = {}
        """Each service's Zenoh session id, set by the runtime at the ready handshake (SessionStart.logins)."""
        self.episode, self.step, self.total_steps = cfg.first_episode, 0, 0
        self._new_episode()

    def _new_episode(self) -> None:
        self.live = np.arange(self.n)
        self.x = np.full(self.n, self.table.start[0], dtype=np.int64)
        self.y = np.full(self.n, self.table.start[1], dtype=np.int64)
        self.ret = np.zeros(self.n)
        self.steps = np.zeros(self.n, dtype=np.int64)
        self.dropped_cup = np.zeros(self.n, dtype=bool)
        self.cut = np.zeros(self.n, dtype=bool)

    def adopt(self, fields: tuple[str, ...], cfg: SessionConfig) -> None:
        """Take `fields` (the settings a service owns: amps.engine.topology's OWNED) from that
        service's own config, so the session start records what really ran."""
        self.cfg = check_config(msgspec.structs.replace(self.cfg, **{f: getattr(cfg, f) for f in fields}))

    def start(self) -> list[Message]:
        c = self.cfg
        return [SessionStart(header=self.header(self.episode, 0), config=c, versions=self.versions, logins=self.logins,
                             parent_recording=c.parent_recording, parent_episode=c.first_episode if c.parent_recording else -1),
                self._observation()]

    def _observation(self) -> LaneObservation:
        return LaneObservation(header=self.header(self.episode, self.step), lanes=self.live.tolist(),
                               x=self.x[self.live].tolist(), y=self.y[self.live].tolist())

    def on(self, msg: Message) -> list[Message]:
        match msg:
            case LaneAction(header=h) if (h.episode, h.step) == (self.episode, self.step) and self.fits(msg, self.live):
                return self._act(np.asarray(msg.action, dtype=np.int64))
            case LaneCheckpoint(header=h) if h.episode == self.cfg.episodes - 1 and self.episode == self.cfg.episodes:
                self.finished = True
                return [SessionEnd(header=self.header(self.cfg.episodes, 0), episodes=self.cfg.episodes,
                                   steps=self.total_steps)]
            case LaneCheckpoint(header=h) if h.episode < self.episode:
                return []
        self.dropped += 1
        return []

    def waiting_for(self) -> str:
        if self.episode >= self.cfg.episodes:
            return f"the learner's last checkpoint (episode {self.cfg.episodes - 1})"
        return f"the learner's actions for episode {self.episode}, step {self.step} ({len(self.live)} lanes)"

    def _act(self, actions: np.ndarray) -> list[Message]:
        live, t = self.live, self.step
        x, y = self.x[live], self.y[live]
        p = push(self.table, x, y, actions, t)
        h = self.header(self.episode, t)
        out: list[Message] = [LaneTransition(
            header=h, lanes=live.tolist(), x=x.tolist(), y=y.tolist(), action=actions.tolist(), reward=p.reward.tolist(),
            next_x=p.x.tolist(), next_y=p.y.tolist(), terminated=p.terminated.tolist(), truncated=p.truncated.tolist(),
            fell=p.fell.tolist())]
        self.ret[live] += p.reward
        self.steps[live] += 1
        self.dropped_cup[live] |= p.fell
        self.cut[live] |= p.truncated
        self.total_steps += len(live)
        going = ~(p.terminated | p.truncated)
        self.x[live], self.y[live] = p.x, p.y
        self.live = live[going]
        if len(self.live):
            self.step += 1
            return [*out, self._observation()]
        every = np.arange(self.n)
        out.append(LaneEpisodeEnd(header=h, lanes=every.tolist(), ret=self.ret.tolist(), steps=self.steps.tolist(),
                                  dropped=self.dropped_cup.tolist(), truncated=self.cut.tolist()))
        self.episode, self.step = self.episode + 1, 0
        self._new_episode()
        if self.episode < self.cfg.episodes:
            out.append(self._observation())
        return out


class AttentionNode(LaneNode):
    """The attention tracker of every lane: true attention from each lane's schedule, perceived as
    it is or through each lane's noisy sensor, step by step in order (a sensor has state).

    It perceives each step one step ahead, for the lanes of the step before (docs/design.md,
    "Lanes"): the learner has a step's perceived attention before the step comes, so a step waits
    for two hops, not three. A lane's sensor advances only when the step's observation shows the
    lane runs; the perception of a lane whose episode ended is never used."""

    name = "attention"
    inputs: tuple[type[Message], ...] = (LaneObservation, LaneTransition)
    """The transitions too: an episode's first observation is taken only after the push that ended
    the episode before (one for the next episode, forged or stray, sent while this one runs, would
    otherwise end it here and stall the session)."""

    def __init__(self, cfg: SessionConfig, recorded_truth: dict[tuple[int, int], dict[int, bool]] | None = None):
        super().__init__(cfg)
        self.tracker = Tracker(cfg.seed, cfg.episodes, cfg.max_pushes, self.lanes)
        self.observed: list[int] | None = None
        """The lanes of the last step observed (at the cursor's step before)."""
        self.ending: dict[tuple[int, int], LaneTransition] = {}
        """Transitions of this episode after which no lane runs, by step (come in any order)."""
        self.held: list[LaneObservation] = []
        """The next episode's first observation, come before the push that ends this episode."""
        self.recorded_truth = recorded_truth or {}
        """Replay: the true attention a recording holds per (episode, step) and lane, used where it has one."""
        self.cursor = (cfg.first_episode, 0)
        self.ahead: tuple[np.ndarray, object] | None = None
        """(lanes, their sensors' state after the step at the cursor): perceived ahead, not advanced yet."""

    def waiting_for(self) -> str:
        return f"the environment's observation of episode {self.cursor[0]}, step {self.cursor[1]}"

    def truth(self, e: int, t: int, lanes: np.ndarray) -> np.ndarray:
        """The true attention of the running `lanes` at step (e, t)."""
        scheduled = self.tracker.truth(e)[lanes]
        if (e, t) in self.recorded_truth:
            recorded = self.recorded_truth[(e, t)]
            return np.array([recorded.get(int(lane), s) for lane, s in zip(lanes, scheduled)], dtype=bool)
        return scheduled

    def on(self, msg: Message) -> list[Message]:
        key = (msg.header.episode, msg.header.step)
        e, t = self.cursor
        if isinstance(msg, LaneTransition):
            if key[0] == e and key[1] < t + 1 and self.fits(msg, None) and all(map(operator.or_, msg.terminated, msg.truncated)):
                self.ending[key] = msg
                if self.held and self._ended():
                    held, self.held = self.held[0], []
                    return self.observe(held)
            elif key[0] != e or not self.fits(msg, None):
                self.dropped += 1
            return []
        # The environment's observations come in step order: the next step's, or the next episode's
        # first once this one ended (every lane's episode every lane starts at the table's start).
        if key == self.cursor and self.fits(msg, None):
            return self.observe(msg)
        if key == (e + 1, 0) and self.fits(msg, np.arange(self.n)) and self.at_start(msg):
            if self._ended():
                return self.observe(msg)
            if len(self.held) < KEPT:
                self.held.append(msg)
                return []
        self.dropped += 1
        return []

    def _ended(self) -> bool:
        """Whether the episode at the cursor ended at the step last observed (its push ended every
        running lane's episode)."""
        e, t = self.cursor
        m = self.ending.get((e, t - 1))
        return m is not None and m.lanes == self.observed

    def _taken(self, msg: LaneObservation) -> None:
        """An observation is taken: the cursor at the step after it (an episode's first: what was
        kept of the episode before is gone)."""
        e, t = msg.header.episode, msg.header.step
        if t == 0:
            self.ending, self.held = {}, []
        self.observed, self.cursor = msg.lanes, (e, t + 1)

    def observe(self, msg: LaneObservation) -> list[Message]:
        """The perception and true attention of an observed step (taken in order)."""
        e, t = msg.header.episode, msg.header.step
        lanes = np.asarray(msg.lanes, dtype=np.int64)
        truth = self.truth(e, t, lanes)
        out: list[Message] = []
        if t == 0:  # every lane runs: perceived now
            perceived = self.tracker.perceive(e, t, truth, lanes)
            out.append(LaneAttention(header=self.header(e, t), lanes=msg.lanes, attending=perceived.tolist()))
        else:  # perceived ahead for the lanes of the step before: the ones still running advance
            ahead, state = self.ahead
            at = np.minimum(np.searchsorted(ahead, lanes), len(ahead) - 1)
            if not np.array_equal(ahead[at], lanes):  # a lane that did not run at the step before
                self.mismatched += 1
                self.dropped += 1
                return []
            self.tracker.advance(lanes, None if state is None else tuple(a[at] for a in state))
        self._taken(msg)
        out.append(LaneTrueAttention(header=self.header(e, t), lanes=msg.lanes, attending=truth.tolist()))
        if t + 1 < self.cfg.max_pushes:
            perceived, state = self.tracker.peek(e, t + 1, truth, lanes)
            self.ahead = (lanes, state)
            out.append(LaneAttention(header=self.header(e, t + 1), lanes=msg.lanes, attending=perceived.tolist()))
        if e == self.cfg.episodes - 1:
            self.episode_done(e)  # its last observation may end it; the end is judged by the session's end
        return out


class PageAttentionNode(AttentionNode):
    """The attention tracker of a person at the web teacher's page (one lane): the truth is their own
    toggle; perceived attention is what the page shows of them: visible, focused, and an input within
    `idle_after` seconds, as of the latest signal it had when the step's observation came. It
    perceives a step when the step comes, not ahead (a person's next signal cannot be known before).
    Which signal that is depends on live timing, so replay takes this attention as recorded."""

    inputs = (LaneObservation, LaneTransition, PageSignal)

    def __init__(self, cfg: SessionConfig, recorded_truth: dict[tuple[int, int], dict[int, bool]] | None = None):
        super().__init__(cfg, recorded_truth)
        self.signal: PageSignal | None = None

    def on(self, msg: Message) -> list[Message]:
        if isinstance(msg, PageSignal):
            self.signal = msg
            return []
        return super().on(msg)

    def observe(self, msg: LaneObservation) -> list[Message]:
        e, t = msg.header.episode, msg.header.step
        self._taken(msg)
        s, h = self.signal, self.header(e, t)
        truth = s.watching if s else True  # the session starts when they open the page
        seen = bool(s and s.visible and s.focused and s.idle_ms <= self.cfg.idle_after * 1000)
        if e == self.cfg.episodes - 1:
            self.episode_done(e)
        return [LaneAttention(header=h, lanes=[0], attending=[seen]), LaneTrueAttention(header=h, lanes=[0], attending=[truth])]


class TeacherNode(LaneNode):
    """The oracle of every lane: feedback on each running lane's push as the learner makes it, beside
    the environment's answer to it, from the lane's true attention and the cell the environment
    observed. A step's action, observation and true attention must list the same lanes."""

    name = "teacher"
    inputs: tuple[type[Message], ...] = (LaneObservation, LaneTrueAttention, LaneAction)
    needs: tuple[type[Message], ...] = (LaneAction, LaneObservation, LaneTrueAttention)
    """What it judges a step from, the action first: every one for the same lanes."""

    def __init__(self, cfg: SessionConfig):
        super().__init__(cfg)
        self.oracle = Oracle(cfg.seed, self.table, self.lanes)
        self.cursor = (cfg.first_episode, 0)
        self.stores: dict[type, dict[tuple[int, int], list[Message]]] = {t: {} for t in self.needs}

    def waiting_for(self) -> str:
        e, t = self.cursor
        lacks = [WHAT[k] for k in self.needs if self.cursor not in self.stores[k]]
        return f"{' and '.join(lacks) or 'agreeing lanes'} of episode {e}, step {t}"

    def on(self, msg: Message) -> list[Message]:
        key = (msg.header.episode, msg.header.step)
        if key not in self.expected() or type(msg) not in self.stores:
            self.dropped += 1
            return []
        self.keep(self.stores[type(msg)], key, msg)
        return self.drain()

    def drain(self) -> list[Message]:
        """Judge every step whose inputs have come, in order, until one lacks some (or waits on a person)."""
        out: list[Message] = []
        while self.cursor[0] < self.cfg.episodes:
            e, t = self.cursor
            found = self.agreeing((e, t))
            if found is None and t > 0:  # every lane's episode ended at the step before: the next one's start
                found = self.agreeing((e + 1, 0))
                if found is not None:
                    self.episode_done(e)
                    for store in self.stores.values():  # what was kept for steps this episode never reached
                        for k in [k for k in store if k[0] <= e]:
                            del store[k]
                    e, t = self.cursor = (e + 1, 0)
            if found is None:
                return out
            fb = self.judge(e, t, found)
            if fb is None:  # a window opened: a person answers it (WebTeacherNode.answer)
                return out
            out.append(self.answered(fb))
        return out

    def judge(self, e: int, t: int, found: dict[type, Message]) -> LaneFeedback | None:
        """The feedback on step (e, t), from its action, observation and true attention."""
        act, obs, truth = found[LaneAction], found[LaneObservation], found[LaneTrueAttention]
        lanes = np.asarray(act.lanes, dtype=np.int64)
        states = self.table.state(np.asarray(obs.x), np.asarray(obs.y))
        fb = self.oracle.answer(e, t, states, np.asarray(act.action, dtype=np.int64), np.asarray(truth.attending), lanes)
        # One lane records the simulated participant's reaction time too (many do not, to keep files small).
        reaction = np.where(fb != 0, self.oracle.reaction(e, t, lanes), -1).tolist() if self.n == 1 else []
        return LaneFeedback(header=self.header(e, t), lanes=act.lanes, value=fb.tolist(), reaction_ms=reaction)

    def answered(self, fb: LaneFeedback) -> LaneFeedback:
        """Move on past the step `fb` answers."""
        e, t = fb.header.episode, fb.header.step
        if e == self.cfg.episodes - 1:
            self.episode_done(e)  # the end is judged by the session's end
        self.cursor = (e, t + 1)
        return fb

    def expected(self) -> tuple[tuple[int, int], ...]:
        """The steps whose messages can come now. The learner acts only once this teacher has judged its
        action before, so the next action is of the cursor's step or, if the episode ended at the step
        before (which a teacher that hears no transitions cannot tell), of the next episode's first;
        observations and true attention come up to one step after either (two one-push episodes in a
        row: the one after next's first)."""
        e, t = self.cursor
        return (*window(self.cursor), (e + 1, 1), (e + 2, 0))

    def agreeing(self, slot: tuple[int, int]) -> dict[type, Message] | None:
        """For `slot`, the first kept action with one of each other input it needs that lists the same
        lanes (the others kept for the slot are dropped and counted), or None: wait for them."""
        actions = self.stores[LaneAction].get(slot, [])
        for a in actions:
            found = {LaneAction: a}
            for k in self.needs[1:]:
                m = next((m for m in self.stores[k].get(slot, []) if m.lanes == a.lanes
                          and (k is not LaneObservation or slot[1] > 0 or self.at_start(m))), None)
                if m is None:
                    break
                found[k] = m
            else:
                for store in self.stores.values():
                    others = len(store.pop(slot)) - 1
                    self.mismatched += others
                    self.dropped += others
                return found
        return None


class WebTeacherNode(TeacherNode):
    """A person as the teacher of one lane: each push the person was watching opens a feedback
    window once its transition has come (the page shows the push, then asks); `answer()` closes it
    with their click (or 0 when the window ran out). While the person is away (true attention
    false) the window is a pause (`away_pace`: the page takes no click and it closes with 0 when it
    runs out), or kept open (`away_wait`), or answered 0 at once; with no page open, 0 at once. The timing lives in the service (amps.services.web); this core owns the open
    window and orders answers: exactly one per step, in order."""

    inputs = (LaneObservation, LaneTrueAttention, LaneAction, LaneTransition, SessionStart)
    """The transition too (the page shows the push before it asks), and the session's start, whose
    config (the attention service's kind among it) the page shows."""
    needs = (LaneAction, LaneObservation, LaneTrueAttention, LaneTransition)

    def __init__(self, cfg: SessionConfig):
        super().__init__(cfg)
        self.pending: SimpleNamespace | None = None
        """The step whose feedback window is open: lane 0 of its transition (`.msg` the message)."""
        self.present = False
        """Whether a page is open (the service sets it): with none, there is nobody to give feedback."""
        self.paused = False
        """The open window is a pause: the person is away, the robot keeps a watched step's pace."""
        self.held = False
        """The experimenter paused the session: a step that comes waits, its window not opened."""

    def on(self, msg: Message) -> list[Message]:
        if isinstance(msg, SessionStart):
            return []
        return super().on(msg)

    def judge(self, e: int, t: int, found: dict[type, Message]) -> LaneFeedback | None:
        truth = found[LaneTrueAttention].attending[0]
        away = not truth and not self.cfg.away_wait
        if (away and not self.cfg.away_pace) or not self.present:
            return LaneFeedback(header=self.header(e, t), lanes=[0], value=[0], source="web", reaction_ms=[-1])
        self.pending, self.paused = lane_view(found[LaneTransition]), away
        return None

    def pause(self, value: bool) -> list[Message]:
        """The experimenter pauses (True) or goes on (False): the Pause message, once per change."""
        if value == self.held:
            return []
        self.held = value
        if hasattr(self, "set_paused"):  # the runtime's watchdog (this service hears none of its own messages)
            self.set_paused(value)
        e, t = self.open_key or (self.cfg.first_episode, 0)
        return [Pause(header=self.header(e, t), paused=value)]

    @property
    def open_key(self) -> tuple[int, int] | None:
        """(episode, step) of the open window, if one is."""
        return None if self.pending is None else (self.pending.header.episode, self.pending.header.step)

    def answer(self, value: int, reaction_ms: int = -1) -> list[Message]:
        """Close the open window with `value` (+1, -1, or 0 for no click), and judge on as far as
        the inputs allow; nothing if no window is open."""
        if self.pending is None:
            return []
        if self.paused and value != 0:  # nobody is there to click: a pause closes with 0
            return []
        h, self.pending, self.paused = self.pending.header, None, False
        fb = LaneFeedback(header=self.header(h.episode, h.step), lanes=[0], value=[value], source="web", reaction_ms=[reaction_ms])
        return [self.answered(fb), *self.drain()]

    def drain(self) -> list[Message]:
        return [] if self.pending is not None else super().drain()

    def waiting_for(self) -> str:
        if self.pending is not None:
            h = self.pending.header
            if self.paused:
                return f"the end of the pause of episode {h.episode}, step {h.step} (the person is away)"
            return f"the person's feedback (web page) of episode {h.episode}, step {h.step}"
        return super().waiting_for()


class LearnerNode(LaneNode):
    """The learner of every lane: acts on a step's observation and perceived attention, learns from
    its transition and feedback, checkpoints every `checkpoint_every` episodes and the last."""

    name = "learner"
    inputs = (LaneObservation, LaneAttention, LaneTransition, LaneFeedback)

    def __init__(self, cfg: SessionConfig):
        super().__init__(cfg)
        self.agent = Agent(cfg.seed, self.table, learner_config_of(cfg), self.lanes)
        self.agent.learner.episode[:] = cfg.first_episode
        self.cursor, self.live = (cfg.first_episode, 0), np.arange(self.n)
        self.before: np.ndarray | None = None
        """The lanes of the step before in this episode (None at its start): a step's perceived
        attention lists them (AttentionNode perceives one step ahead)."""
        self.unplayed: tuple[int, int] | None = None
        """The step after the last episode's last: the tracker perceived it ahead, and it never came."""
        self.outstanding: LaneAction | None = None
        self.next_cells: tuple[list[int], list[int]] = ([], [])
        """Where the last transition left the lanes still running: the next observation's cells."""
        self.states: np.ndarray | None = None
        self.inbox: dict[tuple[type, tuple[int, int]], list[Message]] = {}

    def waiting_for(self) -> str:
        e, t = self.cursor
        need = (LaneTransition, LaneFeedback) if self.outstanding is not None else (LaneObservation, LaneAttention)
        lacks = [WHAT[k] for k in need if (k, self.cursor) not in self.inbox]
        return f"{' and '.join(lacks) or 'nothing'} of episode {e}, step {t}"

    def on(self, msg: Message) -> list[Message]:
        key = (msg.header.episode, msg.header.step)
        e, t = self.cursor
        ahead = ((e, t + 2), (e + 1, 1)) if isinstance(msg, LaneAttention) else ()  # perceived a step ahead
        # A transition or feedback answers the action it has out, and no other: one for a step it
        # has not acted on yet cannot be the protocol's (both are sent only after its action).
        answers = isinstance(msg, (LaneTransition, LaneFeedback))
        if answers and (self.outstanding is None or key != self.cursor):
            self.dropped += 1
            return []
        if key not in window(self.cursor) and key not in ahead:
            if key != self.unplayed or not isinstance(msg, LaneAttention):  # else expected, and of no use: not a drop
                self.dropped += 1
            return []
        self.keep(self.inbox, (type(msg), key), msg)
        return list(self.advance())

    def advance(self) -> Iterable[Message]:
        while True:
            key = self.cursor
            if key[0] >= self.cfg.episodes:
                return
            first, second = (LaneObservation, LaneAttention) if self.outstanding is None else (LaneTransition, LaneFeedback)
            if (first, key) not in self.inbox or (second, key) not in self.inbox:
                return
            listed = self.live if self.outstanding is not None or self.before is None else self.before
            a = self.take(self.inbox, (first, key), self.live, self.observed_as_expected if first is LaneObservation else None)
            b = self.take(self.inbox, (second, key), listed)
            if a is None or b is None:
                for m in (a, b):
                    if m is not None:
                        self.inbox[(type(m), key)] = [m]
                return
            if self.outstanding is None:
                yield self._act(key, a, b)
            elif a.action != self.outstanding.action:  # a transition of another push than the one it made
                self.mismatched += 1
                self.dropped += 1
                self.inbox[(LaneFeedback, key)] = [b]
                return
            else:
                yield from self._learn(key, a, b)

    def observed_as_expected(self, obs: LaneObservation) -> bool:
        """A step's observation says the cells its transition before left the running lanes in (an
        episode's first: the table's start), which the learner knows: another is not the protocol's."""
        if self.cursor[1] == 0:
            return self.at_start(obs)
        return (obs.x, obs.y) == self.next_cells

    def _act(self, key: tuple[int, int], obs: LaneObservation, att: LaneAttention) -> LaneAction:
        lanes = np.asarray(obs.lanes, dtype=np.int64)
        self.states = self.table.state(np.asarray(obs.x), np.asarray(obs.y))
        perceived = np.asarray(att.attending)
        if self.before is not None:  # perceived for the lanes of the step before: the running ones' rows
            perceived = perceived[np.searchsorted(self.before, lanes)]
        d = self.agent.decide(*key, self.states, perceived, lanes)
        # One lane records its probabilities and temperature too (many do not, to keep files small).
        probs, tau = ([d.probs[0].tolist()], [float(self.agent.learner.tau[0])]) if self.n == 1 else ([], [])
        self.outstanding = LaneAction(header=self.header(*key), lanes=obs.lanes, action=d.actions.tolist(),
                                      candidates=candidate_bits(d.candidates).tolist(), probs=probs, tau=tau)
        return self.outstanding

    def _learn(self, key: tuple[int, int], t: LaneTransition, fb: LaneFeedback) -> Iterable[Message]:
        lanes = np.asarray(t.lanes, dtype=np.int64)
        nx, ny = np.asarray(t.next_x), np.asarray(t.next_y)
        terminated, truncated = np.asarray(t.terminated), np.asarray(t.truncated)
        p = Push(x=nx, y=ny, reward=np.asarray(t.reward), terminated=terminated, fell=np.asarray(t.fell),
                 truncated=truncated, state=self.table.state(nx, ny))
        self.agent.learn(self.states, np.asarray(t.action, dtype=np.int64), p, np.asarray(fb.value, dtype=np.int64), lanes)
        self.outstanding = None
        e, step = key
        going = ~(terminated | truncated)
        if not going.any():
            self.agent.end_episode()
            self.episode_done(e)
            self.cursor, self.live, self.before, self.unplayed = (e + 1, 0), np.arange(self.n), None, (e, step + 1)
            for k in [k for k in self.inbox if k[1][0] <= e]:  # perceived ahead for the step the episode never reached
                del self.inbox[k]
            if checkpointed(self.cfg, e):
                yield self.checkpoint(e)
        else:
            self.cursor, self.live, self.before = (e, step + 1), self.live[going], self.live
            self.next_cells = (nx[going].tolist(), ny[going].tolist())

    def restore(self, cp: LaneCheckpoint) -> None:
        """Continue from a checkpoint of every lane (a restart after a crash)."""
        self.agent.learner.load_state_dict(learner_state(cp, self.n))
        self.cursor = (cp.next_episode, 0)

    def checkpoint(self, episode: int) -> LaneCheckpoint:
        return checkpoint_of(self.header(episode, 0), self.agent.learner.state_dict(), self.table.n_states, self.cfg.seed)
