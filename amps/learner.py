"""The learner core: tabular Q-learning with Boltzmann exploration, shaped by feedback.

One implementation for every algorithm and every caller: the in-process experiments run many
lanes at once, the learner service runs one lane, replay re-drives one lane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amps.cup import N_ACTIONS
from amps.shaping import action_probs, candidate_sets, sample


@dataclass(frozen=True)
class LearnerConfig:
    """Hyper-parameters of SPEC section 3."""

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
            raise ValueError(f"alpha must be in (0, 1], got {self.alpha}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma}")
        if not self.tau > 0.0 or not 0.0 < self.tau_decay <= 1.0:
            raise ValueError(f"tau must be > 0 and tau_decay in (0, 1], got {self.tau}, {self.tau_decay}")
        if not 0.5 < self.confidence < 1.0:
            raise ValueError(f"confidence must be in (0.5, 1), got {self.confidence}")
        if not 0.0 <= self.unseen_prob <= 1.0:
            raise ValueError(f"unseen_prob must be in [0, 1], got {self.unseen_prob}")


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
    """Q-table, feedback counts, A_seen and tau for a batch of independent lanes."""

    def __init__(self, algorithms: np.ndarray, n_states: int, config: LearnerConfig = LearnerConfig()):
        self.config = config
        self.algorithms = np.asarray(algorithms, dtype=np.int64)
        lanes = len(self.algorithms)
        self.q = np.zeros((lanes, n_states, N_ACTIONS))
        self.positive = np.zeros((lanes, n_states, N_ACTIONS), dtype=np.int64)
        self.negative = np.zeros((lanes, n_states, N_ACTIONS), dtype=np.int64)
        self.seen = np.zeros((lanes, n_states, N_ACTIONS), dtype=bool)
        self.tau = np.full(lanes, config.tau)
        self.episode = np.zeros(lanes, dtype=np.int64)
        self._lanes = np.arange(lanes)

    def decide(self, states: np.ndarray, attended: np.ndarray, u_coin: np.ndarray, u_action: np.ndarray) -> Decision:
        """Choose an action per lane from the perceived attention and two uniforms.

        Marks the chosen action as seen where the teacher is believed to be attending.
        """
        i, s = self._lanes, np.asarray(states)
        delta = self.positive[i, s] - self.negative[i, s]
        cand = candidate_sets(self.algorithms, attended, self.seen[i, s], delta > 0, u_coin, self.config.unseen_prob)
        probs = action_probs(self.algorithms, self.q[i, s], delta, self.tau, cand, self.config.confidence)
        actions = sample(probs, u_action)
        self.seen[i, s, actions] |= np.asarray(attended, dtype=bool)
        return Decision(actions=actions, candidates=cand, probs=probs)

    def learn(self, states, actions, rewards, next_states, terminated, active) -> None:
        """Q-learning update on the lanes where `active`; a truncated step still bootstraps."""
        i = self._lanes
        c = self.config
        bootstrap = np.where(np.asarray(terminated), 0.0, c.gamma * self.q[i, next_states].max(axis=1))
        target = rewards + bootstrap
        old = self.q[i, states, actions]
        self.q[i, states, actions] = np.where(active, old + c.alpha * (target - old), old)

    def hear(self, states, actions, feedback) -> None:
        """Count feedback (+1, -1, 0 for none) on (state, action); feedback also marks it seen."""
        i = self._lanes
        feedback = np.asarray(feedback)
        self.positive[i, states, actions] += feedback > 0
        self.negative[i, states, actions] += feedback < 0
        self.seen[i, states, actions] |= feedback != 0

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
            setattr(self, k, v.copy())
