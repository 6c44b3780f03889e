"""Every attention schedule (docs/design.md, "Attention"), custom ranges and bad specs."""

import numpy as np
import pytest

from amps.core.attention.schedules import ScheduleError, attended_episodes


def eps(mask):
    return np.flatnonzero(mask).tolist()


@pytest.mark.parametrize(
    "schedule, expected",
    [
        ("two-sessions", list(range(0, 10)) + list(range(20, 30))),
        ("half", [e for b in (0, 20, 40, 60, 80) for e in range(b, b + 10)]),
        ("always", list(range(100))),
        ("never", []),
        ("study", list(range(0, 10)) + list(range(15, 19))),
        ("0-9,30-39", list(range(0, 10)) + list(range(30, 40))),
        ("5", [5]),
        (" 1-2 , 7 ", [1, 2, 7]),
    ],
)
def test_schedules(schedule, expected):
    assert eps(attended_episodes(schedule, 100)) == expected


@pytest.mark.parametrize("bad", ["bogus", "9-3", "1-", "-3", "", "0-9;20"])
def test_bad_schedules(bad):
    with pytest.raises(ScheduleError):
        attended_episodes(bad, 10)
