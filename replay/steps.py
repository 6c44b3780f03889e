"""A recorded session as per-step arrays, in step order, with what is missing named."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from replay.recording import Recording, RecordingError
from schemas.messages import (
    Action, Attention, Checkpoint, EpisodeEnd, Feedback, Observation, SessionConfig, SessionStart, Transition,
    TrueAttention,
)

PER_STEP = (Action, Transition, Feedback, Attention, TrueAttention)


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
    probs: np.ndarray
    candidates: np.ndarray
    tau: np.ndarray
    checkpoints: dict[int, Checkpoint]
    episode_ends: dict[int, EpisodeEnd]
    missing: tuple[int, int, str] | None
    """First (episode, step, type) a complete session would have and the recording lacks."""
    cut: bool
    """Steps after a gap at the end of a truncated recording were left out."""

    @property
    def config(self) -> SessionConfig:
        return self.start.config

    def __len__(self) -> int:
        return len(self.episode)


def session_of(rec: Recording, session: str | None) -> SessionStart:
    sessions = rec.sessions
    if session is None:
        if len(sessions) > 1:
            raise RecordingError(f"{rec.path}: holds sessions {', '.join(sessions)}; choose one with --session")
        return next(iter(sessions.values()))
    if session not in sessions:
        raise RecordingError(f"{rec.path}: no session {session!r} (it holds {', '.join(sessions)})")
    return sessions[session]


def steps_of(rec: Recording, session: str | None = None) -> Steps:
    """The per-step table of one session of a recording."""
    start = session_of(rec, session)
    sid, run = start.config.session, start.config.run
    by: dict[type, dict[tuple[int, int], object]] = {t: {} for t in (*PER_STEP, Observation, Checkpoint, EpisodeEnd)}
    for e in rec.entries:
        m = e.msg
        t = type(m)
        if t in by and m.header.session == sid and m.header.run == run:
            by[t].setdefault((m.header.episode, m.header.step), m)
    keys = sorted(set(by[Action]) | set(by[Transition]) | set(by[Feedback]) | set(by[Attention]))
    missing = None
    complete_keys = []
    observed = {kk[0] for kk in by[Observation]}
    for k in keys:
        lacks = [t.__name__ for t in PER_STEP if k not in by[t]]
        if k[1] == 0 and k[0] not in observed:
            lacks.insert(0, "Observation")
        if lacks:
            missing = (k[0], k[1], lacks[0])
            break
        complete_keys.append(k)
    cut = False
    if missing is not None and rec.truncated:
        # A truncated file ends mid-step: verify what was recovered, up to the first gap.
        cut, missing = True, None
    n = len(complete_keys)

    def col(t, f, dtype):
        return np.array([getattr(by[t][k], f) for k in complete_keys], dtype=dtype).reshape(n)

    acts = [by[Action][k] for k in complete_keys]
    probs = np.array([a.probs for a in acts], dtype=np.float64).reshape(n, -1) if n else np.zeros((0, 5))
    cand = np.zeros(probs.shape, dtype=bool)
    for i, a in enumerate(acts):
        cand[i, a.candidates] = True
    return Steps(
        start=start,
        episode=np.array([k[0] for k in complete_keys], dtype=np.int64), step=np.array([k[1] for k in complete_keys], dtype=np.int64),
        x=col(Action, "x", np.int64), y=col(Action, "y", np.int64), action=col(Action, "action", np.int64),
        perceived=col(Attention, "attending", bool), truth=col(TrueAttention, "attending", bool),
        reward=col(Transition, "reward", np.float64), next_x=col(Transition, "next_x", np.int64),
        next_y=col(Transition, "next_y", np.int64), terminated=col(Transition, "terminated", bool),
        truncated=col(Transition, "truncated", bool), fell=col(Transition, "fell", bool),
        feedback=col(Feedback, "value", np.int64), probs=probs, candidates=cand, tau=col(Action, "tau", np.float64),
        checkpoints={k[0]: v for k, v in by[Checkpoint].items()}, episode_ends={k[0]: v for k, v in by[EpisodeEnd].items()},
        missing=missing, cut=cut,
    )
