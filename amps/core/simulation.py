"""The in-process runner: many independent lanes (condition x run) stepped together with numpy.

This is the one step loop (docs/design.md, "One step loop"): it calls the parts of amps.core.lanes in
the order of a step; the bus nodes call the same parts, so lane (condition, run r) is exactly what
a bus session of run r does.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np

from amps.core.attention.sensor import SensorConfig
from amps.core.errors import ConfigError
from amps.core.lanes import Agent, Lane, Oracle, Tracker, candidate_bits
from amps.core.learner import MAX_EPISODES, LearnerConfig, check_tau_floor
from amps.core.progress import progress_bar
from amps.core.randomness import MAX_SEED
from amps.core.tasks.cup import Outcomes, Table
from amps.core.teacher import OracleConfig


@dataclass(frozen=True)
class Condition:
    """An algorithm under an attention schedule, optionally seen through a noisy sensor."""

    algorithm: str
    """One of q, ps, amps."""
    schedule: str
    """A schedule name or custom ranges (see amps.core.attention.schedules)."""
    sensor: SensorConfig | None = None
    """Noisy attention sensor; None: the learner perceives the true attention."""
    accuracy: float | None = None
    """Oracle label accuracy for this condition; None: the SimConfig's."""

    @property
    def name(self) -> str:
        return f"{self.algorithm}/{self.schedule}"


@dataclass(frozen=True)
class SimConfig:
    """Everything a simulated run depends on besides its condition and run index."""

    seed: int = 0
    """Session seed S (docs/design.md, "Randomness")."""
    episodes: int = 100
    """Episodes per run."""
    table: Table = field(default_factory=Table)
    """The cup table."""
    oracle: OracleConfig = field(default_factory=OracleConfig)
    """The simulated teacher."""
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    """Learner hyper-parameters."""

    def __post_init__(self) -> None:
        if not 1 <= self.episodes <= MAX_EPISODES:
            raise ConfigError(f"episodes must be in 1..{MAX_EPISODES:,}, got {self.episodes}")
        if not 0 <= self.seed <= MAX_SEED:
            raise ConfigError(f"--seed {self.seed}: expected a whole number in 0..{MAX_SEED}")
        check_tau_floor(self.learner.tau, self.learner.tau_decay, self.episodes)


@dataclass
class SimResult:
    """Per-lane outcomes; lanes are ordered condition-major: lane = c * len(runs) + i."""

    conditions: list[Condition]
    runs: list[int]
    returns: np.ndarray
    """Episode returns, (lanes, episodes)."""
    attended: np.ndarray
    """True attention per episode, (lanes, episodes)."""
    dropped: np.ndarray
    """Whether the cup fell in each episode, (lanes, episodes)."""
    actions: np.ndarray
    """Action per step, -1 after the episode ended, (lanes, episodes, max_pushes) int8."""
    feedback: np.ndarray
    """Feedback per step (+1, -1, 0), (lanes, episodes, max_pushes) int8."""
    q: np.ndarray
    """Final Q-tables, (lanes, states, actions)."""
    steps: int
    """Total environment steps taken over all lanes."""
    state: dict[str, np.ndarray] = field(default_factory=dict)
    """The learners' final state (Learner.state_dict), all lanes."""
    first_episode: int = 0
    """Episode index of column 0 of the per-episode arrays (non-zero when resumed)."""
    perceived: np.ndarray | None = None
    """Perceived attention per step, (lanes, episodes, max_pushes) bool (False after the episode ended)."""
    candidates: np.ndarray | None = None
    """The learner's candidate set per step as bits (lanes.candidate_bits), (lanes, episodes, max_pushes) int8."""
    snapshots: dict[int, dict[str, np.ndarray]] = field(default_factory=dict)
    """The learners' state (Learner.state_dict) after each episode asked for (`snapshot_after`)."""

    def lanes_of(self, condition: Condition) -> slice:
        """Slice of the lanes that belong to `condition`."""
        c = self.conditions.index(condition)
        n = len(self.runs)
        return slice(c * n, (c + 1) * n)


def lanes_of(conditions: Sequence[Condition], runs: Sequence[int], config: SimConfig) -> list[Lane]:
    """The lanes of a batch, condition-major: lane = c * len(runs) + i."""
    return [Lane(c.algorithm, c.schedule, int(r), c.sensor,
                 config.oracle if c.accuracy is None else replace(config.oracle, accuracy=c.accuracy))
            for c in conditions for r in runs]


def simulate(
    conditions: Sequence[Condition], runs: Sequence[int], config: SimConfig, progress: bool = False,
    learner_state: dict[str, np.ndarray] | None = None, first_episode: int = 0,
    warm: Callable[[Tracker], None] | None = None, snapshot_after: Sequence[int] = (), with_candidates: bool = False,
) -> SimResult:
    """Run every condition for every run index, all lanes at once.

    `learner_state` (one lane's Learner.state_dict, e.g. a recorded checkpoint) starts every lane
    from that state, playing episodes `first_episode` .. config.episodes - 1; `warm` brings the
    attention tracker to its state at that episode (a noisy sensor carries state across episodes);
    the learners' state after each episode of `snapshot_after` is kept, and with `with_candidates` the
    candidate set of every step (replay verify's checkpoints and candidates; off the runner's hot path otherwise).
    """
    conditions = list(conditions)
    runs = [int(r) for r in runs]
    table, episodes, steps = config.table, config.episodes, config.table.max_pushes
    if not 0 <= first_episode <= episodes:
        raise ValueError(f"first episode {first_episode} is outside 0..{episodes}")
    lanes = lanes_of(conditions, runs, config)
    n = len(lanes)
    tracker = Tracker(config.seed, episodes, steps, lanes)
    oracle = Oracle(config.seed, table, lanes)
    agent = Agent(config.seed, table, config.learner, lanes)
    if learner_state is not None:
        agent.learner.load_state_dict({k: np.broadcast_to(v, getattr(agent.learner, k).shape)
                                       for k, v in learner_state.items()})
    if warm is not None:
        warm(tracker)
    n_eps = episodes - first_episode
    perceived_log = np.zeros((n, n_eps, steps), dtype=bool)
    returns = np.zeros((n, n_eps))
    dropped = np.zeros((n, n_eps), dtype=bool)
    actions = np.full((n, n_eps, steps), -1, dtype=np.int8)
    feedback = np.zeros((n, n_eps, steps), dtype=np.int8)
    candidates = np.zeros((n, n_eps, steps) if with_candidates else (0, 0, 0), dtype=np.int8)
    total_steps = 0

    bar = progress_bar(n_eps, f"{n} lanes", "episode") if progress else None
    snapshots: dict[int, dict[str, np.ndarray]] = dict.fromkeys(snapshot_after)
    outcomes = Outcomes(table)
    start = table.state(np.array(table.start[0]), np.array(table.start[1]))
    for e in range(first_episode, episodes):
        i = e - first_episode
        truth_e = tracker.truth(e)
        live = np.arange(n)  # the lanes whose episode still runs; the others wait for the slowest
        s = np.full(n, start, dtype=np.int64)
        for t in range(steps):
            truth = truth_e[live]
            perceived = tracker.perceive(e, t, truth, live)
            d = agent.decide(e, t, s, perceived, live)
            p = outcomes.at(s, d.actions, t)
            fb = oracle.answer(e, t, s, d.actions, truth, live)
            agent.learn(s, d.actions, p, fb, live)
            returns[live, i] += p.reward
            dropped[live, i] |= p.fell
            actions[live, i, t] = d.actions
            feedback[live, i, t] = fb
            perceived_log[live, i, t] = perceived
            if with_candidates:
                candidates[live, i, t] = candidate_bits(d.candidates)
            total_steps += len(live)
            going = np.flatnonzero(~(p.terminated | p.truncated))
            live, s = live[going], p.state[going]
            if not len(live):
                break
        agent.end_episode()
        if e in snapshots:
            snapshots[e] = agent.learner.state_dict()
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return SimResult(
        conditions=conditions, runs=runs, returns=returns, attended=tracker.truth_table[:, first_episode:],
        dropped=dropped, actions=actions, feedback=feedback, q=agent.learner.q, steps=total_steps,
        state=agent.learner.state_dict(), first_episode=first_episode, perceived=perceived_log,
        candidates=candidates if with_candidates else None,
        snapshots={e: st for e, st in snapshots.items() if st is not None},
    )
