"""The cup table as a Gymnasium environment: `gymnasium.make("amps/CupTable-v0")` after `import amps.core.tasks.gym`
(or `gymnasium.make("amps.core.tasks.gym:amps/CupTable-v0")`, which imports it)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from amps.core.tasks.cup import ACTIONS, Table, push

ENV_ID = "amps/CupTable-v0"


class CupTableEnv(gym.Env):
    """Observation: the cell index y * width + x; actions: north, south, east, west, end."""

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(self, table: Table | None = None, render_mode: str | None = None, **table_kwargs):
        self.table = table or Table(**table_kwargs)
        self.observation_space = spaces.Discrete(self.table.n_states)
        self.action_space = spaces.Discrete(len(ACTIONS))
        self.render_mode = render_mode
        self._x, self._y = self.table.start
        self._pushes = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._x, self._y = self.table.start
        self._pushes = 0
        return int(self.table.state(np.int64(self._x), np.int64(self._y))), {"x": self._x, "y": self._y}

    def step(self, action):
        p = push(self.table, np.array([self._x]), np.array([self._y]), np.array([int(action)]), self._pushes)
        x, y = int(p.x[0]), int(p.y[0])
        self._pushes += 1
        terminated, truncated = bool(p.terminated[0]), bool(p.truncated[0])
        info = {"x": x, "y": y, "fell": bool(p.fell[0])}
        if not p.fell[0]:
            self._x, self._y = x, y
        obs = int(self.table.state(np.int64(self._x), np.int64(self._y)))
        return obs, float(p.reward[0]), terminated, truncated, info

    def render(self):
        rows = []
        for y in reversed(range(self.table.depth)):
            row = "".join(
                "C" if (x, y) == (self._x, self._y) else "G" if (x, y) == self.table.goal else "."
                for x in range(self.table.width)
            )
            rows.append(row)
        return "\n".join(rows)


def register_envs() -> None:
    """Register amps/CupTable-v0 (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="amps.core.tasks.gym:CupTableEnv")


register_envs()
