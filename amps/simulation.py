"""In-process runner: many independent lanes (condition x run) stepped together with numpy.

It calls the same cores the services call (cup.push, Learner, teacher.feedback_for), with the
same counter-based uniforms, so lane (condition, run r) is exactly what a bus session of run r does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Sequence

import numpy as np

from amps.attention import attended_episodes
from amps.cup import Table, push
from amps.learner import Learner, LearnerConfig
from amps.randomness import Uniforms, purpose
from amps.sensor import NoisySensor, SensorConfig
from amps.shaping import algorithm_code
from amps.teacher import OracleConfig, feedback_for, true_label


@dataclass(frozen=True)
class Condition:
    """An algorithm under an attention schedule, optionally seen through a noisy sensor."""

    algorithm: str
    """One of q, ps, amps."""
    schedule: str
    """A schedule name or custom ranges (see amps.attention)."""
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
    """Session seed S of SPEC section 8."""
    episodes: int = 100
    """Episodes per run."""
    table: Table = field(default_factory=Table)
    """The cup table."""
    oracle: OracleConfig = field(default_factory=OracleConfig)
    """The simulated teacher."""
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    """Learner hyper-parameters."""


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

    def lanes_of(self, condition: Condition) -> slice:
        """Slice of the lanes that belong to `condition`."""
        c = self.conditions.index(condition)
        n = len(self.runs)
        return slice(c * n, (c + 1) * n)


def simulate(
    conditions: Sequence[Condition], runs: Sequence[int], config: SimConfig, progress: bool = False,
    learner_state: dict[str, np.ndarray] | None = None, first_episode: int = 0,
) -> SimResult:
    """Run every condition for every run index, all lanes at once.

    `learner_state` (one lane's Learner.state_dict, e.g. a recorded checkpoint) starts every lane
    from that state, playing episodes `first_episode` .. config.episodes - 1.
    """
    conditions = list(conditions)
    runs = [int(r) for r in runs]
    table, episodes, steps = config.table, config.episodes, config.table.max_pushes
    n_runs = len(runs)
    lanes = len(conditions) * n_runs
    algorithms = np.repeat([algorithm_code(c.algorithm) for c in conditions], n_runs)
    truth_by_episode = np.repeat(np.stack([attended_episodes(c.schedule, episodes) for c in conditions]), n_runs, axis=0)
    row = np.tile(np.arange(n_runs), len(conditions))  # lane -> row of the per-run uniforms

    learner = Learner(algorithms, table.n_states, config.learner)
    if learner_state is not None:
        learner.load_state_dict({k: np.broadcast_to(v, getattr(learner, k).shape) for k, v in learner_state.items()})
    if not 0 <= first_episode <= episodes:
        raise ValueError(f"first episode {first_episode} is outside 0..{episodes}")
    n_eps = episodes - first_episode
    learner_u = Uniforms(config.seed, runs, "learner", steps)
    teacher_u = Uniforms(config.seed, runs, "teacher", steps)
    noisy = any(c.sensor is not None for c in conditions)
    sensor = NoisySensor([c.sensor or SensorConfig() for c in conditions for _ in runs]) if noisy else None
    sensor_u = Uniforms(config.seed, runs, "sensor", steps) if noisy else None
    # Per-lane oracle parameters (a sweep of the teacher's accuracy runs as one batch).
    oracle = SimpleNamespace(
        feedback_prob=np.full(lanes, config.oracle.feedback_prob),
        accuracy=np.repeat([config.oracle.accuracy if c.accuracy is None else c.accuracy for c in conditions], n_runs),
    )
    coin, draw = purpose("learner", "amps_coin"), purpose("learner", "action")
    give, flip = purpose("teacher", "give"), purpose("teacher", "flip")

    perceived_log = np.zeros((lanes, n_eps, steps), dtype=bool)
    returns = np.zeros((lanes, n_eps))
    dropped = np.zeros((lanes, n_eps), dtype=bool)
    actions = np.full((lanes, n_eps, steps), -1, dtype=np.int8)
    feedback = np.zeros((lanes, n_eps, steps), dtype=np.int8)
    total_steps = 0

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_eps, desc=f"{lanes} lanes", unit="episode", leave=False)
    for e in range(first_episode, episodes):
        i = e - first_episode
        ul = learner_u.episode(e)[row]
        ut = teacher_u.episode(e)[row]
        us = sensor_u.episode(e)[row] if sensor is not None else None
        truth = truth_by_episode[:, e]
        x = np.full(lanes, table.start[0], dtype=np.int64)
        y = np.full(lanes, table.start[1], dtype=np.int64)
        active = np.ones(lanes, dtype=bool)
        for t in range(steps):
            s = table.state(x, y)
            perceived = sensor.perceive(truth, us[:, t, 0], active) if sensor is not None else truth & active
            d = learner.decide(s, perceived, ul[:, t, coin], ul[:, t, draw])
            p = push(table, x, y, d.actions)
            label = true_label(table, x, y, d.actions, p.x, p.y, p.fell)
            fb = feedback_for(oracle, label, truth & active, ut[:, t, give], ut[:, t, flip])
            learner.learn(s, d.actions, p.reward, table.state(p.x, p.y), p.terminated, active)
            learner.hear(s, d.actions, fb)
            returns[:, i] += np.where(active, p.reward, 0.0)
            dropped[:, i] |= p.fell & active
            actions[active, i, t] = d.actions[active]
            feedback[:, i, t] = fb
            perceived_log[:, i, t] = perceived
            total_steps += int(active.sum())
            active &= ~p.terminated
            x, y = p.x, p.y
            if not active.any():
                break
        learner.end_episode()
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return SimResult(
        conditions=conditions, runs=runs, returns=returns, attended=truth_by_episode[:, first_episode:],
        dropped=dropped, actions=actions, feedback=feedback, q=learner.q, steps=total_steps,
        state=learner.state_dict(), first_episode=first_episode, perceived=perceived_log,
    )
