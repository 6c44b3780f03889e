"""Every recording as one lane table (docs/design.md, "One recording model"): the recorded
lane-steps of one session as column arrays in step order (episode, step, lane), one lane or many,
with what is missing named. verify, export, resume, the study's analysis and the datasets read it."""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import chain
from operator import attrgetter

import msgspec
import numpy as np

from amps.engine.cores import conditions_of
from amps.engine.nodes import ARRAYS, OPTIONAL, lane_count
from amps.engine.storage import PLATFORM_RECORD, Entry, Recording
from amps.schemas.messages import (
    Action,
    LaneAction,
    LaneAttention,
    LaneCheckpoint,
    LaneEpisodeEnd,
    LaneFeedback,
    LaneObservation,
    LaneTransition,
    LaneTrueAttention,
    SessionConfig,
    SessionEnd,
    SessionStart,
)

PER_STEP = (LaneAction, LaneTransition, LaneFeedback, LaneAttention, LaneTrueAttention)
NAMES = {LaneAction: "Action", LaneTransition: "Transition", LaneAttention: "Attention", LaneTrueAttention: "TrueAttention",
         LaneFeedback: "Feedback", LaneObservation: "Observation"}
"""What a missing message is called for people: its one-run name."""
KEYED = (LaneAction, LaneTransition, LaneFeedback, LaneTrueAttention)
"""The messages that say a lane-step was played. Not the perceived attention: the tracker perceives a
step ahead, also for a lane (or a step) whose episode ends before it comes."""


@dataclass
class Steps:
    """Column arrays over the K recorded lane-steps of one session, sorted by (episode, step, lane):
    for a session of one lane, its steps."""

    start: SessionStart
    lane: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    x: np.ndarray
    y: np.ndarray
    """The cup's cell each push started from (the transition's; an older schema's action's)."""
    obs_x: np.ndarray
    obs_y: np.ndarray
    """The cell the step's observation said the cup was in (-1 where the step has none)."""
    action: np.ndarray
    applied: np.ndarray
    """The action each transition says the environment applied (the learner's, unless edited)."""
    perceived: np.ndarray
    truth: np.ndarray
    reward: np.ndarray
    next_x: np.ndarray
    next_y: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    fell: np.ndarray
    feedback: np.ndarray
    feedback_source: np.ndarray
    """Who gave each feedback: oracle or web (a person)."""
    reaction_ms: np.ndarray
    """A reaction time per feedback (-1: no click, none stamped, or not recorded)."""
    probs: np.ndarray
    """(K, 5) action probabilities (NaN where not recorded: many lanes record none)."""
    candidates: np.ndarray
    tau: np.ndarray
    checkpoints: dict[int, LaneCheckpoint]
    ends: dict[str, np.ndarray]
    """(lanes, episodes) of the recorded episode ends: ret (NaN where none), steps, dropped, truncated (-1 where none)."""
    missing: tuple[int, int, str] | None
    """A hole: the first (episode, step, type) the recording lacks while later lane-steps are whole."""
    incomplete_from: tuple[int, int] | None
    """Where the recording stops short of the session's end (a cut file, a killed session): the
    first (episode, step) it does not hold whole; None when it holds the session to its end."""
    truncated_file: bool
    """The file itself was cut or corrupt (read up to its last good chunk)."""
    missing_lane: int = 0
    """The lane of `missing`."""
    made_on: dict[str, str] = field(default_factory=dict)
    """Where the recording was made (its `platform` metadata; empty for files from before it)."""
    bad: int = 0
    """Lane messages left out: arrays that disagree with their lanes, lanes out of range."""
    ended_with: SessionEnd | None = None
    """The session's recorded end (its episodes and steps, checked against the rows)."""
    recorder: dict[str, str] = field(default_factory=dict)
    """The recorder's report (metadata `recorder`): messages, complete, ..."""
    metadata_config: SessionConfig | None = None
    """The config the file's metadata says (`session_start`), where it names this session."""
    stamp_disorder: tuple[str, int, int] | None = None
    """The first (service, seq, previous seq) whose publish stamp is earlier than the one before it
    from the same publisher: a publisher's clock runs forward."""

    @property
    def config(self) -> SessionConfig:
        return self.start.config

    @property
    def lanes(self) -> int:
        return lane_count(self.config)

    @property
    def detailed(self) -> bool:
        """Whether the session records every decision's probabilities and tau and the oracle's
        reaction times (one lane does, for a person's page and the study; many lanes record what
        they decide, not how): where not, what is recorded is compared."""
        return self.lanes == 1

    @property
    def episode_ends(self) -> dict[int, list[int]]:
        """The episodes with a recorded end, and the lanes of each."""
        le, ee = np.nonzero(~np.isnan(self.ends["ret"]))
        out: dict[int, list[int]] = {}
        for lane, e in zip(le.tolist(), ee.tolist()):
            out.setdefault(e, []).append(lane)
        return dict(sorted(out.items()))

    def lane_name(self, lane: int) -> str:
        """A lane for people: `run R` for a session of one lane, `lane L: condition, run R` for many."""
        cfg = self.config
        if self.lanes == 1:
            return f"run {cfg.run}"
        return f"lane {lane}: {conditions_of(cfg)[lane // cfg.runs].name}, run {cfg.run + lane % cfg.runs}"

    def of_lane(self, lane: int) -> Steps:
        """The rows of one lane."""
        keep = self.lane == lane
        cut = {k: v[keep] for k, v in self.__dict__.items() if isinstance(v, np.ndarray) and v.shape[:1] == self.lane.shape}
        return Steps(**{**self.__dict__, **cut})

    def __len__(self) -> int:
        return len(self.episode)


FILL = {"x": -1, "y": -1, "action": -1, "candidates": 0, "attending": False, "value": 0, "reaction_ms": -1, "tau": np.nan,
        "reward": np.nan, "next_x": -1, "next_y": -1, "terminated": False, "truncated": False, "fell": False, "ret": np.nan,
        "steps": -1, "dropped": -1}
"""A column's value where the recording holds none."""


def _columns(t: type, msgs: list, lanes_n: int) -> tuple[dict[str, np.ndarray], int]:
    """The messages of one lane type as flat columns, one element per (message, lane): `lane`,
    `episode`, `step`, `order` (the message's place in the file) and its arrays; a message whose
    arrays disagree with its lanes, whose lanes do not ascend or name a lane the session lacks is
    left out (and counted)."""
    fields, optional = ARRAYS[t], OPTIONAL.get(t, ())
    size = len(msgs)
    nl = np.fromiter(map(len, map(attrgetter("lanes"), msgs)), np.int64, size)
    ok = np.ones(size, dtype=bool)
    for f in (*fields, *optional):
        lengths = np.fromiter(map(len, map(attrgetter(f), msgs)), np.int64, size)
        ok &= (lengths == nl) | ((lengths == 0) & (f in optional))
    kept = np.flatnonzero(ok).tolist()
    good = [msgs[i] for i in kept]
    counts = np.array([len(m.lanes) for m in good], dtype=np.int64)
    owner = np.repeat(np.arange(len(good)), counts)
    lanes = np.fromiter(chain.from_iterable(map(attrgetter("lanes"), good)), np.int64, int(counts.sum()))
    wrong = (lanes < 0) | (lanes >= lanes_n)
    wrong[1:] |= (owner[1:] == owner[:-1]) & (lanes[1:] <= lanes[:-1])  # (the lanes of a message ascend)
    bad = np.zeros(len(good), dtype=bool)
    bad[owner[wrong]] = True
    keep = ~bad[owner]
    out = {"lane": lanes[keep], "order": np.array(kept, dtype=np.int64)[owner][keep],
           "episode": np.repeat(np.array([m.header.episode for m in good], dtype=np.int64), counts)[keep],
           "step": np.repeat(np.array([m.header.step for m in good], dtype=np.int64), counts)[keep]}
    for f in fields:
        kind = bool if isinstance(FILL[f], bool) else float if f in ("reward", "ret") else np.int64
        out[f] = np.fromiter(chain.from_iterable(map(attrgetter(f), good)), kind, len(lanes))[keep]
    for f in optional:
        if f == "probs":
            rows = list(chain.from_iterable(m.probs or [[np.nan] * 5] * n for m, n in zip(good, counts.tolist())))
            out[f] = np.array(rows, dtype=np.float64).reshape(-1, 5)[keep]
        else:
            out[f] = np.array(list(chain.from_iterable(getattr(m, f) or [FILL[f]] * n for m, n in zip(good, counts.tolist()))),
                              dtype=np.float64 if f == "tau" else np.int64)[keep]
    return out, len(msgs) - len(good) + int(bad.sum())


def steps_of(rec: Recording, session: str | None = None) -> Steps:
    """The lane table of one session of a recording (lane 0 alone for a session of one lane:
    amps.engine.storage.one_lane_only). The first recorded message of a lane-step is the one taken."""
    start = rec.session(session)
    cfg = start.config
    sid, run = cfg.session, cfg.run
    n, e_n, t_n = lane_count(cfg), cfg.episodes, cfg.max_pushes
    shape = (n, e_n, t_n)
    by: dict[type, list] = {t: [] for t in (*PER_STEP, LaneObservation, LaneEpisodeEnd)}
    decided: list[tuple[Entry, object]] = []
    """An older schema's action says the cell it was decided from (today's: its transition's cell)."""
    checkpoints: dict[int, LaneCheckpoint] = {}
    for entry in rec.entries:
        m = entry.msg
        t = type(m)
        if t not in by and t is not LaneCheckpoint:
            continue
        h = m.header
        if h.session != sid or h.run != run or not 0 <= h.episode < e_n:
            continue
        if t is LaneCheckpoint:
            checkpoints.setdefault(h.episode, m)
        elif 0 <= h.step < t_n:
            by[t].append(m)
            if entry.upgraded and t is LaneAction:
                decided.append((entry, m))
    a = {k: np.full(shape, FILL[f], dtype=d) for k, f, d in (
        ("action", "action", np.int64), ("candidates", "candidates", np.int64), ("feedback", "value", np.int64),
        ("reaction_ms", "reaction_ms", np.int64), ("perceived", "attending", bool), ("truth", "attending", bool),
        ("x", "x", np.int64), ("y", "y", np.int64), ("obs_x", "x", np.int64), ("obs_y", "y", np.int64), ("reward", "reward", float),
        ("next_x", "next_x", np.int64), ("next_y", "next_y", np.int64), ("terminated", "terminated", bool),
        ("truncated", "truncated", bool), ("fell", "fell", bool), ("tau", "tau", float), ("applied", "action", np.int64))}
    a["source"] = np.zeros(shape, dtype=np.int64)  # the feedback's source, an index into `sources`
    probs: np.ndarray | None = None
    present = {t: np.zeros(shape, dtype=bool) for t in (*PER_STEP, LaneObservation)}
    ends = {k: np.full((n, e_n), FILL[k], dtype=float if k == "ret" else np.int64) for k in ("ret", "steps", "dropped", "truncated")}
    sources = ["oracle"]
    bad = 0
    into = {LaneObservation: {"x": "obs_x", "y": "obs_y"}, LaneAttention: {"attending": "perceived"},
            LaneTrueAttention: {"attending": "truth"}, LaneAction: {"action": "action", "candidates": "candidates", "tau": "tau"},
            LaneFeedback: {"value": "feedback", "reaction_ms": "reaction_ms"},
            LaneTransition: {"x": "x", "y": "y", "action": "applied", "reward": "reward", "next_x": "next_x", "next_y": "next_y",
                             "terminated": "terminated", "truncated": "truncated", "fell": "fell"}}
    for t, msgs in by.items():
        if not msgs:
            continue
        c, left_out = _columns(t, msgs, n)
        bad += left_out
        if t is LaneEpisodeEnd:
            flat, first = np.unique(c["lane"] * e_n + c["episode"], return_index=True)  # (the first of each)
            for k in ends:
                ends[k].flat[flat] = c[k][first]
            continue
        flat, first = np.unique((c["lane"] * e_n + c["episode"]) * t_n + c["step"], return_index=True)
        present[t].flat[flat] = True
        for f, name in into.get(t, {}).items():
            a[name].flat[flat] = c[f][first]
        if t is LaneAction and "probs" in c and not np.isnan(c["probs"][first]).all():
            probs = np.full((n * e_n * t_n, 5), np.nan)
            probs[flat] = c["probs"][first]
            probs = probs.reshape(*shape, 5)
        if t is LaneFeedback:
            names = [m.source for m in msgs]
            sources += [x for x in dict.fromkeys(names) if x not in sources]
            code = {x: i for i, x in enumerate(sources)}
            per = np.array([code[m.source] for m in msgs], dtype=np.int64)
            a["source"].flat[flat] = per[c["order"][first]]
    for entry, m in reversed(decided):  # an older schema's action: the cell it was decided from (the first one's)
        old = msgspec.json.decode(entry.data, type=Action)
        a["x"][0, m.header.episode, m.header.step], a["y"][0, m.header.episode, m.header.step] = old.x, old.y
    # The lane-steps the recording says were played, in step order (episode, step, lane).
    played = np.zeros(shape, dtype=bool)
    for t in KEYED:
        played |= present[t]
    order = lambda arr: arr.transpose(1, 2, 0)  # noqa: E731  (lanes, episodes, steps) -> (episodes, steps, lanes)
    observed = present[LaneObservation].any(axis=2)  # (lane, episode): the episode's start was observed
    lacking = np.stack([played & ~present[t] for t in PER_STEP])
    no_start = played.copy()
    no_start[:, :, 1:] = False
    no_start &= ~observed[:, :, None]
    whole = played & ~lacking.any(axis=0) & ~no_start
    e_k, t_k, l_k = np.nonzero(order(played))
    whole_k = order(whole)[e_k, t_k, l_k]
    gaps = np.flatnonzero(~whole_k)
    first_gap = int(gaps[0]) if len(gaps) else len(e_k)
    missing = incomplete_from = None
    missing_lane = 0
    if len(gaps):
        e, t, lane = int(e_k[first_gap]), int(t_k[first_gap]), int(l_k[first_gap])
        # A hole with whole lane-steps after it is a removed message; a gap at the end is where the
        # recording stops (a cut file, a session killed mid-step).
        if whole_k[first_gap:].any():
            what = "Observation" if no_start[lane, e, t] else next(NAMES[kind] for i, kind in enumerate(PER_STEP) if lacking[i, lane, e, t])
            missing, missing_lane = (e, t, what), lane
        else:
            incomplete_from = (e, t)
    rows = slice(0, first_gap)
    lane_k, e_k, t_k = l_k[rows], e_k[rows], t_k[rows]
    at = (lane_k, e_k, t_k)
    ends_of = [m for m in rec.of(SessionEnd) if m.header.session == sid]
    ended = bool(ends_of)
    if missing is None and incomplete_from is None and not ended:
        if not len(e_k):
            incomplete_from = (cfg.first_episode, 0)
        else:
            e, t, lane = int(e_k[-1]), int(t_k[-1]), int(lane_k[-1])
            incomplete_from = (e + 1, 0) if a["terminated"][lane, e, t] or a["truncated"][lane, e, t] else (e, t + 1)
    k = len(e_k)
    cand = (a["candidates"][at][:, None] >> np.arange(5)) & 1 == 1 if k else np.zeros((0, 5), dtype=bool)
    return Steps(
        start=start, lane=lane_k, episode=e_k, step=t_k,
        **{f: a[f][at] for f in ("x", "y", "obs_x", "obs_y", "action", "applied", "perceived", "truth", "reward", "next_x", "next_y",
                                  "terminated", "truncated", "fell", "feedback", "reaction_ms", "tau")},
        feedback_source=np.array(sources, dtype=object)[a["source"][at]],
        probs=probs[at] if probs is not None else np.full((k, 5), np.nan), candidates=cand,
        checkpoints=dict(sorted(checkpoints.items())), ends=ends, missing=missing, missing_lane=missing_lane,
        incomplete_from=incomplete_from, truncated_file=rec.truncated, made_on=rec.metadata.get(PLATFORM_RECORD, {}), bad=bad,
        ended_with=ends_of[0] if ends_of else None, recorder=dict(rec.metadata.get("recorder", {})),
        metadata_config=_metadata_config(rec, sid), stamp_disorder=_stamp_disorder(rec, sid),
    )


def _metadata_config(rec: Recording, sid: str) -> SessionConfig | None:
    """The config of the file's `session_start` metadata, if it is this session's (a file of several
    keeps the last one's)."""
    text = rec.metadata.get("session_start", {}).get("config")
    if not text:
        return None
    try:
        cfg = msgspec.json.decode(text.encode(), type=SessionConfig)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return SessionConfig(session="")  # unreadable: not the session's (verify names it)
    return cfg if cfg.session == sid else None


def _stamp_disorder(rec: Recording, sid: str) -> tuple[str, int, int] | None:
    """The first publisher of the session whose stamps go back in its sequence order."""
    last: dict[str, tuple[int, int]] = {}
    for e in sorted((e for e in rec.entries if e.msg.header.session == sid),
                    key=lambda e: (e.topic.split("/")[2], e.msg.header.seq)):
        who, h = e.topic.split("/")[2], e.msg.header
        before = last.get(who)
        if before is not None and h.stamp_ns < before[1]:
            return who, h.seq, before[0]
        last[who] = (h.seq, h.stamp_ns)
    return None
