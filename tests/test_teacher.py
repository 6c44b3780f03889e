"""Every oracle label and the feedback coin and label flip (docs/design.md, "The teacher")."""

import numpy as np
import pytest

from amps.core.tasks.cup import ACTIONS, Table, push
from amps.core.teacher import OracleConfig, feedback_for, true_label

T = Table()
A = {name: i for i, name in enumerate(ACTIONS)}


@pytest.mark.parametrize(
    "cell, action, label",
    [
        ((2, 1), "east", 1),  # closer
        ((2, 1), "north", 1),  # closer
        ((2, 1), "west", -1),  # away
        ((2, 1), "south", -1),  # away
        ((4, 3), "east", 1),  # onto the goal
        ((5, 3), "west", -1),  # off the goal
        ((5, 3), "east", -1),  # off the table
        ((5, 2), "east", -1),  # off the table (distance would have grown anyway)
        ((5, 3), "end", 1),  # end at the goal
        ((2, 1), "end", -1),  # end elsewhere
    ],
)
def test_oracle_labels(cell, action, label):
    x, y, a = np.array([cell[0]]), np.array([cell[1]]), np.array([A[action]])
    p = push(T, x, y, a)
    assert true_label(T, x, y, a, p.x, p.y, p.fell)[0] == label


def test_feedback_only_when_attending_and_coin_says_so():
    cfg = OracleConfig(feedback_prob=0.9, accuracy=1.0)
    label = np.array([1, 1, -1, 1])
    attending = np.array([True, True, True, False])
    u_give = np.array([0.5, 0.95, 0.1, 0.0])
    assert feedback_for(cfg, label, attending, u_give, np.zeros(4)).tolist() == [1, 0, -1, 0]


def test_label_flip_with_accuracy():
    cfg = OracleConfig(feedback_prob=1.0, accuracy=0.8)
    label = np.array([1, 1, -1])
    u_flip = np.array([0.1, 0.3, 0.19])  # flip where u < 0.2
    assert feedback_for(cfg, label, np.ones(3, bool), np.zeros(3), u_flip).tolist() == [-1, 1, 1]


def test_flip_rate_matches_accuracy():
    cfg = OracleConfig(feedback_prob=1.0, accuracy=0.7)
    u = np.random.default_rng(0).random(20000)
    fb = feedback_for(cfg, np.ones(20000, np.int64), np.ones(20000, bool), np.zeros(20000), u)
    assert abs((fb == -1).mean() - 0.3) < 0.015  # 4.6 SD of a binomial(20000, 0.3) proportion


@pytest.mark.parametrize("field", ["feedback_prob", "accuracy"])
def test_bad_probabilities_rejected(field):
    with pytest.raises(ValueError, match=field):
        OracleConfig(**{field: 1.5})


def test_the_web_teacher_core_orders_a_persons_answers():
    """WebTeacherNode: a watched step opens a window once its push has come (no answer until
    `answer()`), an away step is answered 0 at once (or keeps its window with away_wait), no page
    open answers 0; one answer per step, in order."""
    from amps.engine.cores import WebTeacherNode
    from amps.schemas.messages import Header, LaneAction, LaneObservation, LaneTransition, LaneTrueAttention, SessionConfig

    def step(node, e, s, truth):
        h = Header(session="w", run=0, episode=e, step=s)
        t = LaneTransition(header=h, lanes=[0], x=[2 + s], y=[1], action=[2], reward=[-1.0], next_x=[3 + s], next_y=[1],
                           terminated=[False], truncated=[False], fell=[False])
        return [a for m in (LaneAction(header=h, lanes=[0], action=[2], candidates=[31]),
                            LaneObservation(header=h, lanes=[0], x=[2 + s], y=[1]),
                            LaneTrueAttention(header=h, lanes=[0], attending=[truth]), t) for a in node.handle(m)]

    cfg = SessionConfig(session="w", teacher="web", episodes=3, away_pace=False)
    node = WebTeacherNode(cfg)
    node.present = True
    assert step(node, 0, 0, True) == [] and node.open_key == (0, 0)  # a window, for the person
    assert node.answer(0) and node.answer(1) == []  # one answer per step
    [away] = step(node, 0, 1, False)
    assert (away.value, away.source, away.reaction_ms) == ([0], "web", [-1])
    [fb] = (step(node, 0, 2, True), node.answer(-1, 640))[1]
    assert (fb.header.step, fb.value, fb.reaction_ms) == (2, [-1], [640])
    node.present = False  # the page closed: nobody to answer
    assert [f.value for f in step(node, 0, 3, True)] == [[0]]
    waiting = WebTeacherNode(SessionConfig(session="w", teacher="web", episodes=3, away_wait=True))
    waiting.present = True
    assert step(waiting, 0, 0, False) == [] and waiting.pending is not None  # away, but the window is kept
    paced = WebTeacherNode(SessionConfig(session="w", teacher="web", episodes=3))  # away_pace, the default
    paced.present = True
    assert step(paced, 0, 0, False) == [] and paced.paused  # away: a pause of a watched step's length
    assert paced.answer(1) == [] and paced.open_key == (0, 0)  # nobody is there to click
    [fb] = paced.answer(0)
    assert fb.value == [0] and not paced.paused and paced.open_key is None


def test_a_confused_oracle_judges_the_mirror_image_push():
    """--confusion p: with probability p the oracle labels the mirror-image push (north for south,
    east for west), from its own random stream: p = 0 draws exactly what it drew before."""
    import numpy as np

    from amps.core.lanes import Lane, Oracle
    from amps.core.tasks.cup import ACTIONS, Table
    from amps.core.teacher import MIRROR

    table = Table()
    states = np.arange(table.n_states).repeat(5)
    actions = np.tile(np.arange(5), table.n_states)
    every, lanes = np.ones(len(states), dtype=bool), np.zeros(len(states), dtype=np.int64)
    sure = OracleConfig(feedback_prob=1.0)
    plain = Oracle(0, table, [Lane("amps", "two-sessions", 0, oracle=sure)])
    mirrored = Oracle(0, table, [Lane("amps", "two-sessions", 0, oracle=OracleConfig(feedback_prob=1.0, confusion=1.0))])
    assert plain.mirror is None  # no confusion, no extra stream
    u = np.zeros((len(states), 2))
    judged = mirrored.feedback(u, states, actions, every, lanes, np.zeros(len(states)))
    assert np.array_equal(judged, plain.labels[states * 5 + MIRROR[actions]])
    assert [ACTIONS[m] for m in MIRROR] == ["south", "north", "west", "east", "end"]
    some = Oracle(0, table, [Lane("amps", "two-sessions", 0, oracle=OracleConfig(feedback_prob=1.0, confusion=0.3))])
    u_mirror = np.linspace(0, 1, len(states), endpoint=False)
    mixed = some.feedback(u, states, actions, every, lanes, u_mirror)
    flipped = u_mirror < 0.3
    assert np.array_equal(mixed[flipped], judged[flipped]) and np.array_equal(mixed[~flipped], plain.labels[states * 5 + actions][~flipped])
