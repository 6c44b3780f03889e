"""The cup-pushing table (docs/design.md, "The task"): a small pure grid, vectorised over lanes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amps.core.errors import ConfigError

ACTIONS = ("north", "south", "east", "west", "end")
N_ACTIONS = len(ACTIONS)
END = ACTIONS.index("end")
# Displacement (dx, dy) of each action; `end` does not move the cup.
MOVES = np.array([(0, 1), (0, -1), (1, 0), (-1, 0), (0, 0)], dtype=np.int64)

GOAL_REWARD = 100.0
LEAVE_GOAL_REWARD = -100.0
FALL_REWARD = -125.0
STEP_REWARD = -1.0
END_REWARD = 0.0


MAX_SIDE = 100
"""The longest side of a table (cells): the states' arrays are width x depth per lane."""
MAX_PUSHES = 10_000
"""The most pushes an episode may have before it is truncated."""


@dataclass(frozen=True)
class Table:
    """The table, its start and goal cells and the push cap of an episode."""

    width: int = 6
    """Cells along x (x = 0 .. width-1)."""
    depth: int = 8
    """Cells along y (y = 0 .. depth-1)."""
    start: tuple[int, int] = (2, 1)
    """Cell where every new cup appears."""
    goal: tuple[int, int] = (5, 3)
    """Goal cell; pushing the cup onto it pays +100."""
    max_pushes: int = 20
    """Steps after which an episode is truncated (not terminated)."""

    def __post_init__(self) -> None:
        if not (1 <= self.width <= MAX_SIDE and 1 <= self.depth <= MAX_SIDE):
            raise ConfigError(f"table must be 1x1 to {MAX_SIDE}x{MAX_SIDE}, got {self.width}x{self.depth}")
        for name, (x, y) in (("start", self.start), ("goal", self.goal)):
            if not (0 <= x < self.width and 0 <= y < self.depth):
                raise ConfigError(f"{name} cell {(x, y)} is off the {self.width}x{self.depth} table")
        if not 1 <= self.max_pushes <= MAX_PUSHES:
            raise ConfigError(f"max_pushes must be in 1..{MAX_PUSHES:,}, got {self.max_pushes}")

    @property
    def n_states(self) -> int:
        """Number of cells, i.e. tabular states."""
        return self.width * self.depth

    def state(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """State index y * width + x, clipped onto the table (a fallen cup keeps its last edge cell)."""
        x = np.minimum(np.maximum(x, 0), self.width - 1)
        y = np.minimum(np.maximum(y, 0), self.depth - 1)
        return y * self.width + x

    def distance(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Manhattan distance to the goal."""
        return np.abs(x - self.goal[0]) + np.abs(y - self.goal[1])


@dataclass(frozen=True)
class Push:
    """Outcome of one step for every lane."""

    x: np.ndarray
    """Cup x after the step (off the table if it fell)."""
    y: np.ndarray
    """Cup y after the step (off the table if it fell)."""
    reward: np.ndarray
    """Reward of the step (float64)."""
    terminated: np.ndarray
    """True if the episode ended by `end` or by a fall."""
    fell: np.ndarray
    """True if the cup was pushed off the table."""
    truncated: np.ndarray
    """True if the episode was cut off: not terminated, and this was its last allowed push."""
    state: np.ndarray
    """State index after the step (a fallen cup's is its last edge cell; the episode is over)."""


def push(table: Table, x: np.ndarray, y: np.ndarray, action: np.ndarray, step=0) -> Push:
    """Apply `action` to the cup at (x, y), the push number `step` (0-based) of its episode, with the
    reward rules of docs/design.md; the one place the truncation rule is written."""
    x = np.asarray(x, dtype=np.int64)
    y = np.asarray(y, dtype=np.int64)
    action = np.asarray(action, dtype=np.int64)
    if np.any((action < 0) | (action >= N_ACTIONS)):
        raise ValueError(f"action out of range 0..{N_ACTIONS - 1}: {action}")
    nx = x + MOVES[action, 0]
    ny = y + MOVES[action, 1]
    is_end = action == END
    fell = (nx < 0) | (nx >= table.width) | (ny < 0) | (ny >= table.depth)
    gx, gy = table.goal
    at_goal = (x == gx) & (y == gy)
    onto_goal = (nx == gx) & (ny == gy) & ~is_end
    reward = np.full(x.shape, STEP_REWARD)
    reward = np.where(onto_goal, GOAL_REWARD, reward)
    reward = np.where(at_goal & ~onto_goal & ~fell & ~is_end, LEAVE_GOAL_REWARD, reward)
    reward = np.where(fell, FALL_REWARD, reward)
    reward = np.where(is_end, END_REWARD, reward)
    terminated = is_end | fell
    return Push(x=nx, y=ny, reward=reward, terminated=terminated, fell=fell, truncated=truncated(table, terminated, step),
                state=table.state(nx, ny))


def truncated(table: Table, terminated: np.ndarray, step) -> np.ndarray:
    """The truncation rule: a push that did not end the episode and was its last allowed one."""
    return ~terminated & (np.asarray(step) + 1 >= table.max_pushes)


class Outcomes:
    """`push` evaluated once for every (state, action) of a table: the in-process runner's step is
    then a few lookups, with exactly the values push gives."""

    def __init__(self, table: Table):
        self.table = table
        states = np.arange(table.n_states)
        x, y = np.repeat(states % table.width, N_ACTIONS), np.repeat(states // table.width, N_ACTIONS)
        action = np.tile(np.arange(N_ACTIONS), table.n_states)
        self.x, self.y, self.action = x, y, action
        self.all = push(table, x, y, action)
        """Every (state, action) pair, index state * N_ACTIONS + action."""

    def at(self, states: np.ndarray, actions: np.ndarray, step) -> Push:
        """The Push of `actions` from `states`, the push number `step` of its episode."""
        i = states * N_ACTIONS + actions
        a = self.all
        terminated = a.terminated[i]
        return Push(x=a.x[i], y=a.y[i], reward=a.reward[i], terminated=terminated, fell=a.fell[i],
                    truncated=truncated(self.table, terminated, step), state=a.state[i])
