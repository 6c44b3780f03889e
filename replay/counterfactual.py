"""Counterfactual replay: the recorded session re-driven through a different learner or attention
tracker. While the new learner picks the recorded actions it is fed the recorded inputs; from the
first different action on, the session continues in simulation (environment, oracle, tracker),
all of them kept in step with the recording until then by being fed it."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np

from amps.core.errors import ConfigError
from amps.engine.cores import AttentionNode, EnvironmentNode, LearnerNode, TeacherNode, warm_lanes
from amps.engine.nodes import ORACLE_FIELDS, SENSOR_FIELDS, lane_count, routes
from amps.engine.storage import Recording
from amps.engine.topology import validate_config
from amps.schemas.messages import (
    LaneAction,
    LaneAttention,
    LaneEpisodeEnd,
    LaneFeedback,
    LaneObservation,
    LaneTransition,
    LaneTrueAttention,
    Message,
    SessionConfig,
    SessionEnd,
)

_RANK = {LaneObservation: 0, LaneTrueAttention: 1, LaneAttention: 1, LaneAction: 2, LaneTransition: 3, LaneFeedback: 4}


@dataclass
class Counterfactual:
    """What changed, step by step, and what it did to the returns."""

    changes: dict[str, Any]
    decisions_differ: list[dict[str, Any]] = field(default_factory=list)
    """Steps (before the trajectory changed) where candidates or probabilities differ."""
    diverged_at: tuple[int, int] | None = None
    """(episode, step) of the first different action; None if every action was the same."""
    diverged_lanes: list[int] = field(default_factory=list)
    """The lanes whose action differed there (the session continues in simulation for every lane:
    the lanes that would not have differed go on as recorded, their sources being the simulated ones)."""
    lanes: int = 1
    configured_episodes: int = 0
    """Episodes the session was configured to play (from its first episode)."""
    recorded_returns: list[float] = field(default_factory=list)
    """Returns of the episodes the recording holds, in order from the session's first episode."""
    recorded_drops: list[bool] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    """The counterfactual's returns, to the configured end (simulated after the change)."""
    drops: list[bool] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """Compares like with like: both sides over the episodes the recording holds (all of them for
        a complete recording; a cut one holds fewer than the counterfactual plays)."""
        n = len(self.recorded_returns)
        return {
            "changes": self.changes, "lanes": self.lanes, "diverged_at": self.diverged_at, "diverged_lanes": self.diverged_lanes,
            "decisions_differ": len(self.decisions_differ), "first_decisions_differ": self.decisions_differ[:20],
            "compared_episodes": n, "configured_episodes": self.configured_episodes,
            "recorded_auc": sum(self.recorded_returns), "auc": sum(self.returns[:n]),
            "recorded_dropped": sum(self.recorded_drops), "dropped": sum(self.drops[:n]),
            "recorded_returns": self.recorded_returns, "returns": self.returns,
        }


def counterfactual(rec: Recording, changes: dict[str, Any], session: str | None = None,
                   parent: Recording | None = None) -> Counterfactual:
    """Re-drive the recording with `changes` applied to its SessionConfig (a resumed session's
    learner starts from its `parent` recording's checkpoint).

    The four nodes are wired by their declared inputs (amps.engine.nodes.routes). Each recorded message goes
    to its consumers, except those of a source the change replaces: another sensor or schedule
    perceives for the learner itself, another schedule also decides what the teacher truly sees, and
    a changed oracle (or schedule) gives its own feedback; those sources' own messages stand in. The
    environment steps with each recorded action and its own observations and transitions stand in
    for the recorded ones (the same, as it is deterministic; an older file has fewer observations)."""
    start = rec.session(session)
    cfg0: SessionConfig = start.config
    named = sorted({"algorithm", "schedule"} & set(changes))
    if cfg0.conditions and named:  # (they would change nothing: a condition names its own)
        raise ConfigError(f"{' and '.join(named)}: the session's conditions ({', '.join(cfg0.conditions)}) name each lane's "
                          "algorithm and schedule; a counterfactual of them is amps experiment's")
    cfg = validate_config(msgspec.structs.replace(cfg0, **changes))
    new_schedule = cfg.schedule != cfg0.schedule
    if cfg0.teacher != "oracle" and (new_schedule or any(getattr(cfg, f) != getattr(cfg0, f) for f in ORACLE_FIELDS)):
        raise ConfigError(f"the recorded teacher is {cfg0.teacher!r}: what it would have answered under another "
                          "schedule or oracle is not in the recording")
    replaced: set[type] = {LaneObservation, LaneTransition}  # the environment's own, from the actions taken
    if new_schedule or any(getattr(cfg, f) != getattr(cfg0, f) for f in SENSOR_FIELDS):
        replaced.add(LaneAttention)
    if new_schedule:
        replaced.add(LaneTrueAttention)
    if new_schedule or any(getattr(cfg, f) != getattr(cfg0, f) for f in ORACLE_FIELDS):
        replaced.add(LaneFeedback)
    out = Counterfactual(changes=changes, lanes=lane_count(cfg0))
    mine = [e.msg for e in rec.entries
            if type(e.msg) in _RANK and e.msg.header.session == cfg0.session and e.msg.header.run == cfg0.run]
    # Under the recorded schedule a replaced tracker sees the recorded true attention (a person's, a
    # sensor's: whatever ran); under another schedule, that schedule's.
    truth = {} if new_schedule else {(m.header.episode, m.header.step): dict(zip(m.lanes, m.attending))
                                     for m in mine if isinstance(m, LaneTrueAttention)}
    env, teacher, learner = EnvironmentNode(cfg), TeacherNode(cfg), LearnerNode(cfg)  # the simulated teacher
    att = AttentionNode(cfg, recorded_truth=truth)
    if cfg.first_episode > 0:
        if parent is None:
            raise ValueError("a resumed session's counterfactual starts from its parent recording")
        learner.restore(parent.checkpoint_before(cfg.first_episode))
        warm_lanes(att.tracker, parent.sensor_history(cfg.first_episode))
    mine.sort(key=lambda m: (m.header.episode, m.header.step, _RANK[type(m)]))
    ends = rec.episode_ends(cfg0.session)
    out.configured_episodes = cfg0.episodes - cfg0.first_episode
    out.recorded_returns = [mean_return(m) for m in ends]
    out.recorded_drops = [int(sum(m.dropped)) for m in ends]
    to = routes((env, att, teacher, learner))
    pending: list[LaneAction] = []  # the new learner's actions, compared with the recorded ones
    held: list[Message] = []
    """What the sources the recording supplies answered, for steps not reached yet: the tracker's
    perception a step ahead goes on once the session continues in simulation."""

    def deliver(msg: Message, consumers) -> None:
        """`msg` to `consumers`; of what they answer, only the new learner's actions and the
        replaced sources' messages go on (the recording supplies the rest, which is held)."""
        for node in consumers:
            for m in node.handle(msg):
                if isinstance(m, LaneAction):
                    pending.append(m)
                elif type(m) in replaced:
                    deliver(m, to.get(type(m), ()))
                else:
                    held.append(m)

    for msg in env.start():
        if type(msg) in replaced:
            deliver(msg, to.get(type(msg), ()))
    for msg in mine:
        if type(msg) in replaced:
            continue
        if not isinstance(msg, LaneAction):
            deliver(msg, to.get(type(msg), ()))
            continue
        key = (msg.header.episode, msg.header.step)
        held[:] = [m for m in held if (m.header.episode, m.header.step) > key]
        mine_action = next((a for a in pending if (a.header.episode, a.header.step) == key), None)
        pending[:] = [a for a in pending if a is not mine_action]
        if mine_action is None:
            break  # the new learner is waiting for an input the recording lacks
        if mine_action.candidates != msg.candidates or mine_action.probs != msg.probs:
            for i, lane in enumerate(msg.lanes):
                recorded, mine = _decision(msg, i), _decision(mine_action, i)
                if recorded != mine:
                    out.decisions_differ.append({"episode": key[0], "step": key[1], "lane": lane, "recorded": recorded,
                                                 "counterfactual": mine})
        if mine_action.action != msg.action:
            out.diverged_at = key
            out.diverged_lanes = [lane for lane, a, b in zip(msg.lanes, msg.action, mine_action.action) if a != b]
            out.returns = [mean_return(m) for m in ends if m.header.episode < key[0]]
            out.drops = [int(sum(m.dropped)) for m in ends if m.header.episode < key[0]]
            _simulate_from([*held, mine_action], to, out)
            return out
        deliver(msg, to[LaneAction])  # the environment and the teacher take the recorded action
    out.returns, out.drops = list(out.recorded_returns), list(out.recorded_drops)
    return out


def mean_return(m: LaneEpisodeEnd) -> float:
    """An episode's return over its lanes (of one lane, its return), as `amps up` reports it."""
    return float(np.mean(m.ret))


def _decision(a: LaneAction, i: int = 0) -> dict:
    """The decision of the `i`th lane of an action message, for people: its candidate actions
    (indices), probabilities and push."""
    return {"candidates": [k for k in range(5) if a.candidates[i] >> k & 1], "probs": a.probs[i] if a.probs else None,
            "action": a.action[i]}


def _simulate_from(first: list[Message], to, out: Counterfactual) -> None:
    """Continue the session in simulation from the new learner's first different action (after
    what was held for the steps after it)."""
    queue: deque[Message] = deque(first)
    while queue:
        msg = queue.popleft()
        if isinstance(msg, LaneEpisodeEnd):
            out.returns.append(mean_return(msg))
            out.drops.append(int(sum(msg.dropped)))
            continue
        if isinstance(msg, SessionEnd):
            break
        for node in to.get(type(msg), ()):
            queue.extend(node.handle(msg))
