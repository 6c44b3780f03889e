"""A recorded session as per-step arrays, in step order, with what is missing named."""

from __future__ import annotations

from dataclasses import dataclass, field

import msgspec
import numpy as np

from amps.engine.storage import PLATFORM_RECORD, Recording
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


@dataclass
class Steps:
    """Column arrays over the K recorded steps of one session (sorted by episode, step)."""

    start: SessionStart
    episode: np.ndarray
    step: np.ndarray
    x: np.ndarray
    y: np.ndarray
    action: np.ndarray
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
    """A person's reaction time per feedback (-1: no click, or the oracle)."""
    probs: np.ndarray
    candidates: np.ndarray
    tau: np.ndarray
    checkpoints: dict[int, LaneCheckpoint]
    episode_ends: dict[int, LaneEpisodeEnd]
    missing: tuple[int, int, str] | None
    """A hole: the first (episode, step, type) the recording lacks while later steps are whole."""
    incomplete_from: tuple[int, int] | None
    """Where the recording stops short of the session's end (a cut file, a killed session): the
    first (episode, step) it does not hold whole; None when it holds the session to its end."""
    truncated_file: bool
    """The file itself was cut or corrupt (read up to its last good chunk)."""
    made_on: dict[str, str] = field(default_factory=dict)
    """Where the recording was made (its `platform` metadata; empty for files from before it)."""

    @property
    def config(self) -> SessionConfig:
        return self.start.config

    def __len__(self) -> int:
        return len(self.episode)


def steps_of(rec: Recording, session: str | None = None) -> Steps:
    """The per-step table of one session of a recording."""
    start = rec.session(session)
    sid, run = start.config.session, start.config.run
    by: dict[type, dict[tuple[int, int], object]] = {t: {} for t in (*PER_STEP, LaneObservation, LaneCheckpoint, LaneEpisodeEnd)}
    decided_at: dict[tuple[int, int], tuple[int, int]] = {}
    """An older schema's action says the cell it was decided from (today's: its transition's cell)."""
    for e in rec.entries:
        m = e.msg
        t = type(m)
        if t in by and m.header.session == sid and m.header.run == run:  # lane 0's alone (amps.engine.storage.one_lane_only)
            key = (m.header.episode, m.header.step)
            if key not in by[t] and e.upgraded and t is LaneAction:
                old = msgspec.json.decode(e.data, type=Action)
                decided_at[key] = (old.x, old.y)
            by[t].setdefault(key, m)
    # (not the perceived attention: a tracker perceives a step ahead, also one its episode never reaches)
    keys = sorted(set(by[LaneAction]) | set(by[LaneTransition]) | set(by[LaneFeedback]) | set(by[LaneTrueAttention]))
    observed = {kk[0] for kk in by[LaneObservation]}

    def lacks(k: tuple[int, int]) -> list[str]:
        out = [NAMES.get(t, t.__name__) for t in PER_STEP if k not in by[t]]
        return (["Observation"] if k[1] == 0 and k[0] not in observed else []) + out

    missing = incomplete_from = None
    complete_keys = []
    for i, k in enumerate(keys):
        gap = lacks(k)
        if gap:
            # A hole with complete steps after it is a removed message; a gap at the end is where
            # the recording stops (a cut file, a session killed mid-step).
            if any(not lacks(later) for later in keys[i + 1:]):
                missing = (k[0], k[1], gap[0])
            else:
                incomplete_from = k
            break
        complete_keys.append(k)
    cfg = start.config
    ended = any(isinstance(m, SessionEnd) and m.header.session == sid for m in rec.of(SessionEnd))
    if missing is None and incomplete_from is None and not ended:
        if not complete_keys:
            incomplete_from = (cfg.first_episode, 0)
        else:
            e, t = complete_keys[-1]
            last = by[LaneTransition][(e, t)]
            incomplete_from = (e + 1, 0) if last.terminated[0] or last.truncated[0] else (e, t + 1)
    n = len(complete_keys)

    def col(t, f, dtype):  # one lane's value of each complete step
        return np.array([getattr(by[t][k], f)[0] for k in complete_keys], dtype=dtype).reshape(n)

    acts = [by[LaneAction][k] for k in complete_keys]
    probs = np.array([a.probs[0] if a.probs else [np.nan] * 5 for a in acts], dtype=np.float64).reshape(n, -1) if n else np.zeros((0, 5))
    bits = np.array([a.candidates[0] for a in acts], dtype=np.int64)
    cand = (bits[:, None] >> np.arange(5)) & 1 == 1 if n else np.zeros((0, 5), dtype=bool)
    return Steps(
        start=start,
        episode=np.array([k[0] for k in complete_keys], dtype=np.int64), step=np.array([k[1] for k in complete_keys], dtype=np.int64),
        x=np.array([decided_at.get(k, (by[LaneTransition][k].x[0],))[0] for k in complete_keys], dtype=np.int64).reshape(n),
        y=np.array([decided_at.get(k, (0, by[LaneTransition][k].y[0]))[1] for k in complete_keys], dtype=np.int64).reshape(n),
        action=col(LaneAction, "action", np.int64),
        perceived=col(LaneAttention, "attending", bool), truth=col(LaneTrueAttention, "attending", bool),
        reward=col(LaneTransition, "reward", np.float64), next_x=col(LaneTransition, "next_x", np.int64),
        next_y=col(LaneTransition, "next_y", np.int64), terminated=col(LaneTransition, "terminated", bool),
        truncated=col(LaneTransition, "truncated", bool), fell=col(LaneTransition, "fell", bool),
        feedback=col(LaneFeedback, "value", np.int64),
        feedback_source=np.array([by[LaneFeedback][k].source for k in complete_keys], dtype=object).reshape(n),
        reaction_ms=np.array([(by[LaneFeedback][k].reaction_ms or [-1])[0] for k in complete_keys], dtype=np.int64).reshape(n),
        probs=probs, candidates=cand,
        tau=np.array([a.tau[0] if a.tau else np.nan for a in acts], dtype=np.float64).reshape(n),
        checkpoints={k[0]: v for k, v in by[LaneCheckpoint].items()}, episode_ends={k[0]: v for k, v in by[LaneEpisodeEnd].items()},
        missing=missing, incomplete_from=incomplete_from, truncated_file=rec.truncated,
        made_on=rec.metadata.get(PLATFORM_RECORD, {}),
    )
