"""Every reward rule (docs/design.md, "The task"), and the Gymnasium wrapper."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from amps.core.tasks.cup import ACTIONS, Table, push

T = Table()
A = {name: i for i, name in enumerate(ACTIONS)}


@pytest.mark.parametrize(
    "cell, action, reward, terminated, fell, after",
    [
        ((2, 1), "north", -1.0, False, False, (2, 2)),
        ((2, 1), "south", -1.0, False, False, (2, 0)),
        ((2, 1), "east", -1.0, False, False, (3, 1)),
        ((2, 1), "west", -1.0, False, False, (1, 1)),
        ((4, 3), "east", 100.0, False, False, (5, 3)),  # onto the goal
        ((5, 2), "north", 100.0, False, False, (5, 3)),
        ((5, 3), "west", -100.0, False, False, (4, 3)),  # leaving the goal takes the +100 back
        ((5, 3), "north", -100.0, False, False, (5, 4)),
        ((5, 3), "east", -125.0, True, True, (6, 3)),  # off the table from the goal
        ((0, 4), "west", -125.0, True, True, (-1, 4)),
        ((3, 0), "south", -125.0, True, True, (3, -1)),
        ((3, 7), "north", -125.0, True, True, (3, 8)),
        ((2, 1), "end", 0.0, True, False, (2, 1)),
        ((5, 3), "end", 0.0, True, False, (5, 3)),
    ],
)
def test_reward_rules(cell, action, reward, terminated, fell, after):
    p = push(T, np.array([cell[0]]), np.array([cell[1]]), np.array([A[action]]))
    assert p.reward[0] == reward
    assert bool(p.terminated[0]) is terminated
    assert bool(p.fell[0]) is fell
    assert (int(p.x[0]), int(p.y[0])) == after


def test_best_return_is_96():
    # shortest path: 3 east, 2 north (4 pushes at -1, then +100 onto the goal), then end
    x, y, total = np.array([2]), np.array([1]), 0.0
    for a in ["north", "north", "east", "east", "east", "end"]:
        p = push(T, x, y, np.array([A[a]]))
        total += p.reward[0]
        x, y = p.x, p.y
    assert total == 96.0


def test_configurable_table_and_bad_cells():
    t = Table(width=3, depth=3, start=(0, 0), goal=(2, 2), max_pushes=5)
    assert t.n_states == 9
    p = push(t, np.array([2]), np.array([1]), np.array([A["north"]]))
    assert p.reward[0] == 100.0
    with pytest.raises(ValueError, match="goal cell"):
        Table(goal=(6, 3))
    with pytest.raises(ValueError, match="action out of range"):
        push(T, np.array([0]), np.array([0]), np.array([5]))


def test_gymnasium_env_passes_check_env():
    env = gymnasium.make("amps.core.tasks.gym:amps/CupTable-v0")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs == T.state(np.int64(2), np.int64(1)) and info == {"x": 2, "y": 1}
    obs, r, term, trunc, info = env.step(A["east"])
    assert (r, term, trunc, info["x"]) == (-1.0, False, False, 3)


def test_gymnasium_env_truncates_after_the_push_cap():
    env = gymnasium.make("amps.core.tasks.gym:amps/CupTable-v0", max_pushes=4)
    env.reset(seed=0)
    outs = [env.step(A[a]) for a in ["north", "south", "north", "south"]]
    assert [o[3] for o in outs] == [False, False, False, True]
    assert not any(o[2] for o in outs)


def test_gymnasium_id_is_namespaced_after_import():
    import amps.core.tasks.gym  # noqa: F401 - registers amps/CupTable-v0

    assert "amps/CupTable-v0" in gymnasium.registry and "CupTable-v0" not in gymnasium.registry
    env = gymnasium.make("amps/CupTable-v0", max_pushes=3)
    assert env.unwrapped.table.max_pushes == 3


def test_push_truncates_at_the_cap_the_same_for_every_caller():
    """The truncation rule is written once (cup.push): the last allowed push of an episode is
    truncated unless it terminated."""
    t = Table(max_pushes=3)
    x, y = np.array([2, 2, 2]), np.array([1, 1, 1])
    p = push(t, x, y, np.array([A["north"], A["end"], A["north"]]), np.array([2, 2, 1]))
    assert p.truncated.tolist() == [True, False, False] and p.terminated.tolist() == [False, True, False]
