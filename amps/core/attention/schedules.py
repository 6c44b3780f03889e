"""Attention schedules (docs/design.md, "Attention"): which episodes the teacher truly watches."""

from __future__ import annotations

import re

import numpy as np

from amps.core.errors import ConfigError

SCHEDULES = ("two-sessions", "half", "always", "never", "study")
_RANGES = re.compile(r"^\s*\d+\s*(-\s*\d+\s*)?(,\s*\d+\s*(-\s*\d+\s*)?)*$")


class ScheduleError(ConfigError):
    """A schedule name or range list that cannot be parsed."""


def _ranges(spec: str, episodes: int) -> np.ndarray:
    out = np.zeros(episodes, dtype=bool)
    for part in spec.split(","):
        lo, _, hi = part.strip().partition("-")
        a, b = int(lo), int(hi) if hi else int(lo)
        if b < a:
            raise ScheduleError(f"range {part.strip()!r} ends before it starts")
        out[a : b + 1] = True
    return out


def validate_schedule(schedule: str) -> str:
    """Return `schedule` if it is a known name or a custom range list like `0-9,30-39`."""
    if schedule in SCHEDULES or _RANGES.match(schedule):
        if schedule not in SCHEDULES:
            _ranges(schedule, 0)  # checks every range is ordered
        return schedule
    raise ScheduleError(
        f"unknown attention schedule {schedule!r}: use one of {', '.join(SCHEDULES)} "
        "or episode ranges such as 0-9,30-39"
    )


def check_schedule_fits(schedule: str, episodes: int) -> None:
    """A custom range list must lie within the episodes played (a range past them would be ignored)."""
    if schedule in SCHEDULES:
        return
    last = max(int(part.strip().partition("-")[2] or part.strip().partition("-")[0]) for part in schedule.split(","))
    if last >= episodes:
        raise ScheduleError(f"schedule {schedule!r} names episode {last}, past the {episodes} episodes played (0..{episodes - 1})")


def attended_episodes(schedule: str, episodes: int) -> np.ndarray:
    """Boolean array: True where the teacher truly attends episode e (0-based)."""
    validate_schedule(schedule)
    e = np.arange(episodes)
    match schedule:
        case "two-sessions":
            return (e < 10) | ((e >= 20) & (e < 30))
        case "half":
            return (e // 10) % 2 == 0
        case "always":
            return np.ones(episodes, dtype=bool)
        case "never":
            return np.zeros(episodes, dtype=bool)
        case "study":
            return (e < 10) | ((e >= 15) & (e < 19))
        case _:
            return _ranges(schedule, episodes)
