"""The four parts of a step, each vectorised over lanes (docs/design.md, "One step loop").

A lane is one independent run of one condition. Each part holds the state and the random streams
of its lanes and does one phase of the step for the lanes it is given (an index array: the lanes
whose episode still runs), with its other arguments aligned to them:

    Tracker.perceive    attention: the truth of the schedule, through the sensor if there is one
    Agent.decide        learner: candidates, probabilities, the draw; marks what the teacher saw
    cup.push            environment: the push, its reward, termination and truncation
                        (cup.Outcomes: the same values, looked up, for many lanes)
    Oracle.answer       teacher: the label of the push and the feedback coin
    Agent.learn         learner: the Q update, then the feedback counts
    Agent.end_episode   learner: tau decays

The in-process runner (amps.core.simulation) calls them in that order for many lanes; each bus node
(amps.engine.nodes) calls its own part for the lanes it carries when the messages of a step have come;
replay verify and resume call the same parts on recorded inputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Sequence

import numpy as np

from amps.core.attention.schedules import attended_episodes
from amps.core.attention.sensor import NoisySensor, SensorConfig
from amps.core.learner import Decision, Learner, LearnerConfig
from amps.core.randomness import BLOCK_EPISODES, STREAMS, Uniforms, purpose
from amps.core.shaping import algorithm_code, sample
from amps.core.tasks.cup import N_ACTIONS, Outcomes, Push, Table
from amps.core.teacher import MIRROR, OracleConfig, feedback_for, reaction_times, true_label

COIN, DRAW = purpose("learner", "amps_coin"), purpose("learner", "action")
GIVE, FLIP = purpose("teacher", "give"), purpose("teacher", "flip")
NOISE = purpose("sensor", "noise")


def candidate_bits(candidates: np.ndarray) -> np.ndarray:
    """A candidate set per lane (bool, lanes x actions) as one integer per lane: bit a is action a."""
    return (np.asarray(candidates, dtype=np.int64) << np.arange(candidates.shape[1])).sum(axis=1)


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

    def at(self, episode: int, step: int, lanes: np.ndarray) -> np.ndarray:
        """Uniforms of (episode, step) for the given lanes, shape (len(lanes), purposes)."""
        if episode != self._episode:  # step-major, so a step's rows are one contiguous (lanes, purposes) block
            self._data = np.ascontiguousarray(self.uniforms.episode(episode)[self.row].transpose(1, 0, 2))
            self._episode = episode
        return self._data[step].take(lanes, axis=0)

    def gather(self, episodes: np.ndarray, steps: np.ndarray, lanes: np.ndarray) -> np.ndarray:
        """The uniforms of many (episode, step, lane) triples, shape (triples, purposes) (replay):
        one generator per block, whatever the order of the triples."""
        episodes, steps, rows = np.asarray(episodes), np.asarray(steps), self.row[np.asarray(lanes, dtype=np.int64)]
        blocks, within = np.divmod(episodes, BLOCK_EPISODES)
        out = np.empty((len(episodes), len(STREAMS[self.uniforms.stream][1])))
        for b in np.unique(blocks):
            sel = blocks == b
            out[sel] = self.uniforms.block(int(b))[rows[sel], within[sel], steps[sel]]
        return out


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

    def perceive(self, episode: int, step: int, truth: np.ndarray, lanes: np.ndarray) -> np.ndarray:
        """Perceived attention of (episode, step) for the given lanes (`truth` aligned with them)."""
        if self.sensor is None:
            return truth
        return self.sensor.perceive(truth, self.uniforms.at(episode, step, lanes)[:, NOISE], lanes)

    def peek(self, episode: int, step: int, truth: np.ndarray, lanes: np.ndarray):
        """(What `perceive` would give, the sensor's state after it, rows aligned with `lanes`, or
        None without a sensor), advancing nothing: `advance(lanes, state)` does, for the lanes that run."""
        if self.sensor is None:
            return truth, None
        return self.sensor.peek(truth, self.uniforms.at(episode, step, lanes)[:, NOISE], lanes)

    def advance(self, lanes: np.ndarray, state) -> None:
        if self.sensor is not None:
            self.sensor.advance(lanes, state)


class Oracle:
    """The simulated teacher of every lane: labels each push and, while truly attending, gives
    feedback with its lane's probability, flipped with its lane's error rate."""

    def __init__(self, seed: int, table: Table, lanes: Sequence[Lane]):
        self.config = SimpleNamespace(  # per-lane parameters: a sweep of the teacher runs as one batch
            feedback_prob=np.array([ln.oracle.feedback_prob for ln in lanes]),
            accuracy=np.array([ln.oracle.accuracy for ln in lanes]),
            confusion=np.array([ln.oracle.confusion for ln in lanes]),
            silent_cell=np.array([ln.oracle.silent_cell for ln in lanes]))
        self.uniforms = LaneUniforms(seed, [ln.run for ln in lanes], "teacher", table.max_pushes)
        confused = bool(self.config.confusion.any())
        self.mirror = LaneUniforms(seed, [ln.run for ln in lanes], "confusion", table.max_pushes) if confused else None
        """Its own stream: a teacher without confusion draws exactly what it drew before there was any."""
        self.reaction_ms = np.array([ln.oracle.reaction_ms for ln in lanes])
        self.delay = LaneUniforms(seed, [ln.run for ln in lanes], "reaction", table.max_pushes) if self.reaction_ms.any() else None
        """Reaction times, only stamped on the messages: a stream of their own, drawn only when asked for."""
        self.table = table
        o = Outcomes(table)
        self.labels = true_label(table, o.x, o.y, o.action, o.all.x, o.all.y, o.all.fell)
        """The true label of every (state, action), index state * N_ACTIONS + action."""

    def feedback(self, u: np.ndarray, states: np.ndarray, actions: np.ndarray, attending: np.ndarray,
                 lanes: np.ndarray, u_mirror: np.ndarray | None = None) -> np.ndarray:
        """Feedback (+1, -1, 0) on `actions` from `states` given the teacher's uniforms `u` (rows
        aligned); with confusion, the mirror image of an action is judged where `u_mirror` says so."""
        if u_mirror is not None:
            actions = np.where(u_mirror < self.config.confusion[lanes], MIRROR[actions], actions)
        label = self.labels[states * N_ACTIONS + actions]
        params = SimpleNamespace(feedback_prob=self.config.feedback_prob[lanes], accuracy=self.config.accuracy[lanes])
        attending = np.asarray(attending, dtype=bool) & (states != self.config.silent_cell[lanes])  # its silent cell: never
        return feedback_for(params, label, attending, u[:, GIVE], u[:, FLIP])

    def answer(self, episode: int, step: int, states: np.ndarray, actions: np.ndarray, attending: np.ndarray,
               lanes: np.ndarray) -> np.ndarray:
        """Feedback on the push (episode, step) of the given lanes."""
        mirror = self.mirror.at(episode, step, lanes)[:, 0] if self.mirror else None
        return self.feedback(self.uniforms.at(episode, step, lanes), states, actions, attending, lanes, mirror)

    def reaction(self, episode: int, step: int, lanes: np.ndarray) -> np.ndarray:
        """The simulated reaction time in ms of the push (episode, step) of the given lanes; -1 where
        the lane's teacher has none."""
        if self.delay is None:
            return np.full(len(lanes), -1, dtype=np.int64)
        median = self.reaction_ms[lanes]
        return np.where(median > 0, reaction_times(median, self.delay.at(episode, step, lanes)[:, 0]), -1)

    def replayed_reactions(self, s, feedback: np.ndarray) -> np.ndarray:
        """The reaction times at recorded lane-steps `s` given their feedback (-1 where none was
        given, or the lane's teacher has none), as the teacher stamped them: verify."""
        if self.delay is None:
            return np.full(len(s), -1, dtype=np.int64)
        median = self.reaction_ms[s.lane]
        rt = np.where(median > 0, reaction_times(median, self.delay.gather(s.episode, s.step, s.lane)[:, 0]), -1)
        return np.where(np.asarray(feedback) != 0, rt, -1)

    def replayed(self, s, states: np.ndarray) -> np.ndarray:
        """The feedback recomputed at recorded lane-steps `s` (amps.replay.steps.Steps) from `states`: verify."""
        mirror = self.mirror.gather(s.episode, s.step, s.lane)[:, 0] if self.mirror else None
        return self.feedback(self.uniforms.gather(s.episode, s.step, s.lane), states, s.action, s.truth, s.lane, mirror)


class Agent:
    """The learner of every lane (Q, feedback counts, A_seen, tau) and its random draws."""

    def __init__(self, seed: int, table: Table, config: LearnerConfig, lanes: Sequence[Lane]):
        self.table = table
        self.learner = Learner(np.array([algorithm_code(ln.algorithm) for ln in lanes]), table.n_states, config)
        self.uniforms = LaneUniforms(seed, [ln.run for ln in lanes], "learner", table.max_pushes)

    def decide(self, episode: int, step: int, states: np.ndarray, perceived: np.ndarray, lanes: np.ndarray) -> Decision:
        """Candidates, probabilities and the chosen action of the given lanes, then `commit`."""
        u = self.uniforms.at(episode, step, lanes)
        cand, probs = self.learner.policy(states, perceived, u[:, COIN], lanes)
        actions = sample(probs, u[:, DRAW])
        self.commit(states, actions, perceived, lanes)
        return Decision(actions=actions, candidates=cand, probs=probs)

    def commit(self, states: np.ndarray, actions: np.ndarray, perceived: np.ndarray, lanes: np.ndarray) -> None:
        """What choosing does to the learner: A_seen gains the actions taken while the teacher is
        believed to attend (replay commits the recorded actions)."""
        self.learner.mark_seen(states, actions, perceived, lanes)

    def learn(self, states: np.ndarray, actions: np.ndarray, p: Push, feedback: np.ndarray, lanes: np.ndarray) -> None:
        """After the push and its feedback: the Q update, then the feedback counts (and A_seen)."""
        self.learner.learn(states, actions, p.reward, p.state, p.terminated, lanes)
        self.learner.hear(states, actions, feedback, lanes)

    def end_episode(self) -> None:
        self.learner.end_episode()
