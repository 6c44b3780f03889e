"""The simulated teacher (oracle) (docs/design.md, "The teacher")."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amps.core import ieeemath
from amps.core.errors import ConfigError
from amps.core.tasks.cup import ACTIONS, END, Table

MIRROR = np.array([ACTIONS.index(m) for m in ("south", "north", "west", "east", "end")], dtype=np.int64)
"""The mirror image of each action (north <-> south, east <-> west; end is its own)."""


@dataclass(frozen=True)
class OracleConfig:
    """How the simulated teacher gives feedback."""

    feedback_prob: float = 0.9
    """Probability of giving feedback on a step while truly attending."""
    accuracy: float = 1.0
    """Probability that a given label is right; 1 - accuracy flips it."""
    confusion: float = 0.0
    """Probability of judging the mirror-image push (north for south, east for west), the error the
    study saw people make."""
    reaction_ms: float = 0.0
    """Median reaction time in ms a simulated participant's feedback is stamped with (log-normal
    around it, REACTION_SPREAD); 0: none (-1 on the message). It changes no feedback value."""
    silent_cell: int = -1
    """A cell (y * width + x) on which it never gives feedback, as two of the study's participants
    did for one cell each; -1: none."""

    def __post_init__(self) -> None:
        for name in ("feedback_prob", "accuracy", "confusion"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {v}")
        if self.silent_cell < -1:
            raise ConfigError(f"silent_cell must be a cell number, or -1 for none, got {self.silent_cell}")
        if not 0.0 <= self.reaction_ms <= MAX_REACTION_MS:
            raise ConfigError(f"reaction_ms must be in [0, {MAX_REACTION_MS:g}], got {self.reaction_ms}")


MAX_REACTION_MS = 60_000.0
REACTION_SPREAD = 0.4
"""Sigma of the log-normal reaction time (ln ms): half of a person's clicks within about 0.76-1.3x the median."""


def reaction_times(median_ms, u: np.ndarray) -> np.ndarray:
    """Reaction times in ms (int) from uniforms `u` in (0, 1): log-normal around `median_ms` (a
    number, or one per uniform)."""
    z = np.array([ieeemath.norm_ppf(min(max(float(v), 1e-12), 1 - 1e-12)) for v in np.ravel(u)]).reshape(np.shape(u))
    return np.minimum(np.rint(median_ms * ieeemath.exp(REACTION_SPREAD * z)), MAX_REACTION_MS).astype(np.int64)


def true_label(table: Table, x, y, action, nx, ny, fell) -> np.ndarray:
    """+1 if the step brought the cup closer to the goal (or ended on it), else -1."""
    x, y, nx, ny = (np.asarray(v, dtype=np.int64) for v in (x, y, nx, ny))
    action = np.asarray(action)
    at_goal = (x == table.goal[0]) & (y == table.goal[1])
    closer = table.distance(nx, ny) < table.distance(x, y)
    good = np.where(action == END, at_goal, closer & ~np.asarray(fell))
    return np.where(good, 1, -1).astype(np.int64)


def feedback_for(
    config: OracleConfig, label: np.ndarray, attending: np.ndarray, u_give: np.ndarray, u_flip: np.ndarray
) -> np.ndarray:
    """Feedback per lane: the (possibly flipped) label when attending and it chose to give one, else 0.

    `config.feedback_prob` and `config.accuracy` may be per-lane arrays (sweeps).
    """
    give = np.asarray(attending, dtype=bool) & (u_give < config.feedback_prob)
    flip = u_flip < 1.0 - config.accuracy
    return np.where(give, np.where(flip, -label, label), 0).astype(np.int64)
