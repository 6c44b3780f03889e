"""The learner core: tabular Q-learning with Boltzmann exploration, shaped by feedback.

One implementation for every algorithm and every caller: the in-process experiments run many
lanes at once, the learner service runs one lane, replay re-drives one lane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amps.core import ieeemath
from amps.core.errors import ConfigError
from amps.core.shaping import candidate_sets, log_confidence, row_max, shaped_probs
from amps.core.tasks.cup import N_ACTIONS


@dataclass(frozen=True)
class LearnerConfig:
    """Hyper-parameters (docs/design.md, "The learner")."""

    alpha: float = 0.1
    """Learning rate of the Q update."""
    gamma: float = 0.9
    """Discount factor."""
    tau: float = 0.5
    """Initial Boltzmann temperature."""
    tau_decay: float = 0.99
    """Factor applied to tau after every episode."""
    confidence: float = 0.9
    """C: assumed probability that a feedback label is right (0.5 < C < 1)."""
    unseen_prob: float = 0.5
    """AMPS, attended: probability of exploring unseen actions rather than approved ones."""

    def __post_init__(self) -> None:
        if not 0.0 < self.alpha <= 1.0:
            raise ConfigError(f"alpha must be in (0, 1], got {self.alpha}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(f"gamma must be in [0, 1], got {self.gamma}")
        if not self.tau > 0.0 or not 0.0 < self.tau_decay <= 1.0:
            raise ConfigError(f"tau must be > 0 and tau_decay in (0, 1], got {self.tau}, {self.tau_decay}")
        if not 0.5 < self.confidence < 1.0:
            raise ConfigError(f"confidence must be in (0.5, 1), got {self.confidence}")
        if not 0.0 <= self.unseen_prob <= 1.0:
            raise ConfigError(f"unseen_prob must be in [0, 1], got {self.unseen_prob}")


MAX_EPISODES = 1_000_000
"""The most episodes a run or a session may have (its arrays are episodes x pushes per lane)."""
TAU_FLOOR = 1e-250
"""The smallest temperature a session may decay to: Q / tau stays finite (far from overflow) for
any Q a table can hold; below it the Boltzmann weights become inf - inf = NaN."""


def check_tau_floor(tau: float, tau_decay: float, episodes: int) -> None:
    """Refuse (ConfigError) a tau that decays below TAU_FLOOR within `episodes` episodes, naming the
    episode (an 80,000-episode run's returns fell silently from 96 to -131 at episode 70,230)."""
    if not TAU_FLOOR <= tau < float("inf"):
        raise ConfigError(f"tau must be in [{TAU_FLOOR:g}, inf), got {tau}")
    if tau_decay >= 1.0 or episodes < 2:
        return
    per = float(ieeemath.log(tau_decay))
    room = float(ieeemath.log(TAU_FLOOR) - ieeemath.log(tau))
    if (episodes - 1) * per < room:
        first = int(room / per) + 1
        raise ConfigError(f"tau {tau:g} decayed by {tau_decay:g} per episode falls below {TAU_FLOOR:g} at episode {first} of "
                          f"{episodes}, where the action probabilities would become NaN: fewer episodes, or a larger "
                          "tau or tau decay")


@dataclass(frozen=True)
class Decision:
    """What the learner chose and what it decided from, per lane."""

    actions: np.ndarray
    """Chosen action index per lane."""
    candidates: np.ndarray
    """Candidate set per lane (bool, lanes x actions)."""
    probs: np.ndarray
    """Probability of each action per lane (zero outside the candidates)."""


class Learner:
    """Q-table, feedback counts, A_seen and tau for a batch of independent lanes.

    Every per-step method takes `lanes`, the indices of the lanes it acts on (None: all of them),
    with the other arguments aligned to it: the in-process runner passes only the lanes whose
    episode is still running.
    """

    def __init__(self, algorithms: np.ndarray, n_states: int, config: LearnerConfig = LearnerConfig()):
        self.config = config
        self.algorithms = np.asarray(algorithms, dtype=np.int64)
        lanes = len(self.algorithms)
        shape = (lanes, n_states, N_ACTIONS)
        # Tables are (lanes, states, actions) views of (lanes * states, actions) storage, so one
        # row index lane * n_states + state gathers a lane's state with a cheap `take`.
        self.q = np.zeros(shape)
        self.positive = np.zeros(shape, dtype=np.int64)
        self.negative = np.zeros(shape, dtype=np.int64)
        self.seen = np.zeros(shape, dtype=bool)
        self.tau = np.full(lanes, config.tau)
        self.episode = np.zeros(lanes, dtype=np.int64)
        self._offset = np.arange(lanes) * n_states
        self._log_confidence()

    def _log_confidence(self) -> None:
        """log Pr_c of every (lane, state, action), kept beside the counts (it changes only where
        feedback is heard), so that choosing an action does not recompute it."""
        self.logc = log_confidence(self.positive - self.negative, self.config.confidence)

    def _flat(self, name: str) -> np.ndarray:
        a = getattr(self, name)
        return a.reshape(-1, N_ACTIONS)

    def _rows(self, states: np.ndarray, lanes) -> np.ndarray:
        return (self._offset if lanes is None else self._offset[lanes]) + states

    def policy(self, states: np.ndarray, attended: np.ndarray, u_coin: np.ndarray, lanes=None) -> tuple[np.ndarray, np.ndarray]:
        """Candidate set and action probabilities per lane in `states`, given the perceived attention."""
        rows = self._rows(states, lanes)
        algorithms = self.algorithms if lanes is None else self.algorithms[lanes]
        tau = self.tau if lanes is None else self.tau[lanes]
        good = self._flat("positive").take(rows, axis=0) > self._flat("negative").take(rows, axis=0)
        seen = self._flat("seen").take(rows, axis=0)
        cand = candidate_sets(algorithms, attended, seen, good, u_coin, self.config.unseen_prob)
        probs = shaped_probs(algorithms, self._flat("q").take(rows, axis=0), self._flat("logc").take(rows, axis=0), tau, cand)
        return cand, probs

    def mark_seen(self, states: np.ndarray, actions: np.ndarray, attended: np.ndarray, lanes=None) -> None:
        """A_seen gains the actions taken while the teacher is believed to be attending."""
        watched = np.flatnonzero(attended)
        self._flat("seen")[self._rows(states, lanes)[watched], actions[watched]] = True

    def row_index(self, states: np.ndarray, lanes) -> np.ndarray:
        """The row of each (lane, state) in `tables()`."""
        return self._rows(states, lanes)

    def tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q, positive, negative, seen) as (lanes x states, actions) views, written in place by every
        update: what a decision reads, row by row (replay keeps the rows it read per recorded step)."""
        return tuple(self._flat(k) for k in ("q", "positive", "negative", "seen"))

    @classmethod
    def of_rows(cls, algorithms, q, positive, negative, seen, tau, config: "LearnerConfig") -> "Learner":
        """A learner whose lane k has one state holding the given rows: evaluates `policy` for many
        recorded (state, learner-state) snapshots at once (replay verification)."""
        lr = cls(algorithms, 1, config)
        lr.q[:, 0], lr.positive[:, 0], lr.negative[:, 0], lr.seen[:, 0] = q, positive, negative, seen
        lr.tau = np.asarray(tau, dtype=np.float64).copy()
        lr._log_confidence()
        return lr

    def learn(self, states, actions, rewards, next_states, terminated, lanes=None) -> None:
        """Q-learning update of the given lanes; a truncated step still bootstraps."""
        c = self.config
        q = self._flat("q")
        rows = self._rows(states, lanes)
        best_next = row_max(q.take(self._rows(next_states, lanes), axis=0))
        target = rewards + np.where(terminated, 0.0, c.gamma * best_next)
        old = q[rows, actions]
        q[rows, actions] = old + c.alpha * (target - old)

    def hear(self, states, actions, feedback, lanes=None) -> None:
        """Count feedback (+1, -1, 0 for none) on (state, action); feedback also marks it seen."""
        feedback = np.asarray(feedback)
        given = np.flatnonzero(feedback)
        if not len(given):
            return
        rows, a, f = self._rows(np.asarray(states), lanes)[given], np.asarray(actions)[given], feedback[given]
        pos, neg = self._flat("positive"), self._flat("negative")
        pos[rows, a] += f > 0
        neg[rows, a] += f < 0
        self._flat("seen")[rows, a] = True
        self._flat("logc")[rows, a] = log_confidence(pos[rows, a] - neg[rows, a], self.config.confidence)

    def end_episode(self) -> None:
        """Decay tau and advance the episode counter of every lane."""
        self.tau = self.tau * self.config.tau_decay
        self.episode += 1

    def state_dict(self) -> dict[str, np.ndarray]:
        """Everything needed to continue: copies of every array."""
        return {k: getattr(self, k).copy() for k in ("q", "positive", "negative", "seen", "tau", "episode")}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore what `state_dict` returned (shapes must match)."""
        for k, v in state.items():
            cur = getattr(self, k)
            v = np.asarray(v, dtype=cur.dtype)
            if v.shape != cur.shape:
                raise ValueError(f"checkpoint {k} has shape {v.shape}, learner expects {cur.shape}")
            cur[...] = v
        self._log_confidence()
