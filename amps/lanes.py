"""The four parts of a step, each vectorised over lanes (docs/design.md, "One step loop").

A lane is one independent run of one condition. Each part holds the state and the random streams
of its lanes and does one phase of the step for all of them at once:

    Tracker.perceive    attention: the truth of the schedule, through the sensor if there is one
    Agent.decide        learner: candidates, probabilities, the draw; marks what the teacher saw
    cup.push            environment: the push, its reward, termination and truncation
    Oracle.answer       teacher: the label of the push and the feedback coin
    Agent.learn         learner: the Q update, then the feedback counts
    Agent.end_episode   learner: tau decays

The in-process runner (amps.simulation) calls them in that order for many lanes; each bus node
(amps.nodes) calls its own part for the lanes it carries when the messages of a step have come;
replay verify and resume call the same parts on recorded inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Sequence

import numpy as np

from amps.attention import attended_episodes
from amps.cup import Push, Table
from amps.learner import Decision, Learner, LearnerConfig
from amps.randomness import Uniforms, purpose
from amps.sensor import NoisySensor, SensorConfig
from amps.shaping import algorithm_code
from amps.teacher import OracleConfig, feedback_for, true_label

COIN, DRAW = purpose("learner", "amps_coin"), purpose("learner", "action")
GIVE, FLIP = purpose("teacher", "give"), purpose("teacher", "flip")
NOISE = purpose("sensor", "noise")


@dataclass(frozen=True)
class Lane:
    """What one lane runs: a condition and a run index."""

    algorithm: str
    """q, ps or amps."""
    schedule: str
    """The attention schedule (true attention per episode)."""
    run: int = 0
    """Run index r: the lane draws the random numbers of run r."""
    sensor: SensorConfig | None = None
    """Noisy attention sensor; None: the learner perceives the true attention."""
    oracle: OracleConfig = OracleConfig()
    """The simulated teacher of this lane."""


class LaneUniforms:
    """The per-step uniforms of one stream for each lane (lanes of the same run share a row)."""

    def __init__(self, seed: int, runs: Sequence[int], stream: str, steps: int):
        unique = sorted(set(int(r) for r in runs))
        self.uniforms = Uniforms(seed, unique, stream, steps)
        self.row = np.searchsorted(unique, np.asarray(runs, dtype=np.int64))
        self._episode, self._data = -1, np.empty((0,))

    def at(self, episode: int, step: int) -> np.ndarray:
        """Uniforms of (episode, step) per lane, shape (lanes, purposes)."""
        if episode != self._episode:
            self._data, self._episode = self.uniforms.episode(episode)[self.row], episode
        return self._data[:, step]

    def gather(self, episodes: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """Lane 0's uniforms at many (episode, step) pairs, shape (pairs, purposes) (replay)."""
        return self.uniforms.gather(episodes, steps)[self.row[0]]


class Tracker:
    """The attention tracker of every lane: true attention per episode from the schedule; the
    perceived attention is the truth, or the truth through the lane's noisy sensor."""

    def __init__(self, seed: int, episodes: int, steps: int, lanes: Sequence[Lane]):
        self.truth_table = np.stack([attended_episodes(ln.schedule, episodes) for ln in lanes])
        """(lanes, episodes): whether the teacher truly attends each episode."""
        noisy = any(ln.sensor is not None for ln in lanes)
        self.sensor = NoisySensor([ln.sensor or SensorConfig() for ln in lanes]) if noisy else None
        self.uniforms = LaneUniforms(seed, [ln.run for ln in lanes], "sensor", steps) if noisy else None

    def truth(self, episode: int) -> np.ndarray:
        return self.truth_table[:, episode]

    def perceive(self, episode: int, step: int, truth: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Perceived attention of (episode, step) per lane (False where a lane is not active)."""
        if self.sensor is None:
            return truth & active
        return self.sensor.perceive(truth, self.uniforms.at(episode, step)[:, NOISE], active)

    def warm(self, episodes: np.ndarray, steps: np.ndarray, truth: np.ndarray) -> None:
        """Bring a sensor to its state after the recorded steps (episode, step, true attention), in
        step order: a resumed session perceives as the uninterrupted one would have."""
        if self.sensor is None:
            return
        one = np.ones(len(self.sensor.fn), dtype=bool)
        for e, t, x in zip(episodes, steps, truth):
            self.perceive(int(e), int(t), np.full(len(one), bool(x)), one)


class Oracle:
    """The simulated teacher of every lane: labels each push and, while truly attending, gives
    feedback with its lane's probability, flipped with its lane's error rate."""

    def __init__(self, seed: int, table: Table, lanes: Sequence[Lane]):
        self.table = table
        self.config = SimpleNamespace(  # per-lane parameters: a sweep of the teacher runs as one batch
            feedback_prob=np.array([ln.oracle.feedback_prob for ln in lanes]),
            accuracy=np.array([ln.oracle.accuracy for ln in lanes]))
        self.uniforms = LaneUniforms(seed, [ln.run for ln in lanes], "teacher", table.max_pushes)

    def feedback(self, u: np.ndarray, x, y, action, p: Push, attending: np.ndarray) -> np.ndarray:
        """Feedback (+1, -1, 0) given the teacher's uniforms `u` (lanes, purposes)."""
        label = true_label(self.table, x, y, action, p.x, p.y, p.fell)
        return feedback_for(self.config, label, attending, u[:, GIVE], u[:, FLIP])

    def answer(self, episode: int, step: int, x, y, action, p: Push, attending: np.ndarray) -> np.ndarray:
        """Feedback on the push (episode, step) of every lane."""
        return self.feedback(self.uniforms.at(episode, step), x, y, action, p, attending)


class Agent:
    """The learner of every lane (Q, feedback counts, A_seen, tau) and its random draws."""

    def __init__(self, seed: int, table: Table, config: LearnerConfig, lanes: Sequence[Lane]):
        self.table = table
        self.learner = Learner(np.array([algorithm_code(ln.algorithm) for ln in lanes]), table.n_states, config)
        self.uniforms = LaneUniforms(seed, [ln.run for ln in lanes], "learner", table.max_pushes)

    def decide(self, episode: int, step: int, states: np.ndarray, perceived: np.ndarray) -> Decision:
        """Candidates, probabilities and the chosen action per lane; A_seen gains the actions taken
        while the teacher is believed to attend."""
        u = self.uniforms.at(episode, step)
        return self.learner.decide(states, perceived, u[:, COIN], u[:, DRAW])

    def learn(self, states: np.ndarray, actions: np.ndarray, p: Push, feedback: np.ndarray, active: np.ndarray) -> None:
        """After the push and its feedback: the Q update, then the feedback counts (and A_seen)."""
        self.learner.learn(states, actions, p.reward, self.table.state(p.x, p.y), p.terminated, active)
        self.learner.hear(states, actions, feedback)

    def end_episode(self) -> None:
        self.learner.end_episode()
