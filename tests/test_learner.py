"""The Q-learning update, tau decay, feedback counts and A_seen (docs/design.md, "The learner")."""

import numpy as np
import pytest

from amps.core.learner import Learner, LearnerConfig
from amps.core.shaping import AMPS, PS, Q, sample


def test_q_update_terminal_and_bootstrapped():
    lr = Learner(np.array([Q, Q]), n_states=4)
    lr.q[:, 2] = [[1.0, 5.0, 2.0, 0.0, 0.0]] * 2
    lr.learn(np.array([0, 0]), np.array([1, 1]), np.array([-1.0, -1.0]), np.array([2, 2]), np.array([False, True]))
    # bootstrapped: 0 + 0.1 * (-1 + 0.9 * 5 - 0) = 0.35; terminal: 0.1 * (-1) = -0.1
    assert lr.q[0, 0, 1] == pytest.approx(0.35)
    assert lr.q[1, 0, 1] == pytest.approx(-0.1)


def test_only_the_given_lanes_learn():
    lr = Learner(np.array([PS, PS, PS]), n_states=2)
    lr.learn(np.array([0]), np.array([0]), np.array([100.0]), np.array([1]), np.array([True]), lanes=np.array([2]))
    assert lr.q[:2].sum() == 0.0 and lr.q[2, 0, 0] == pytest.approx(10.0)


def test_tau_decays_after_every_episode():
    lr = Learner(np.array([AMPS]), n_states=1)
    for _ in range(3):
        lr.end_episode()
    assert lr.tau[0] == pytest.approx(0.5 * 0.99**3) and lr.episode[0] == 3


def test_feedback_counts_and_seen():
    lr = Learner(np.array([AMPS, AMPS, AMPS]), n_states=3)
    lr.hear(np.array([1, 1, 1]), np.array([2, 2, 2]), np.array([1, -1, 0]))
    assert lr.positive[:, 1, 2].tolist() == [1, 0, 0]
    assert lr.negative[:, 1, 2].tolist() == [0, 1, 0]
    assert lr.seen[:, 1, 2].tolist() == [True, True, False]


def decide(lr, states, attended, u_coin, u_action):
    """What amps.core.lanes.Agent.decide does, with the uniforms given."""
    cand, probs = lr.policy(states, attended, u_coin)
    actions = sample(probs, u_action)
    lr.mark_seen(states, actions, attended)
    return actions, cand, probs


def test_choosing_marks_seen_only_while_believed_attended():
    lr = Learner(np.array([AMPS, AMPS]), n_states=2)
    actions, _, probs = decide(lr, np.array([0, 0]), np.array([True, False]), np.array([0.9, 0.9]), np.array([0.1, 0.1]))
    assert lr.seen[0, 0, actions[0]] and not lr.seen[1].any()
    assert probs.sum(axis=1) == pytest.approx([1.0, 1.0])


def test_amps_unattended_keeps_to_approved_actions():
    lr = Learner(np.array([AMPS]), n_states=1)
    lr.hear(np.array([0]), np.array([3]), np.array([1]))
    for u in np.linspace(0, 0.999, 7):
        actions, cand, _ = decide(lr, np.array([0]), np.array([False]), np.array([0.1]), np.array([u]))
        assert actions[0] == 3 and cand[0].tolist() == [False, False, False, True, False]


def test_hearing_keeps_the_log_confidence_of_its_counts():
    from amps.core.shaping import log_confidence

    lr = Learner(np.array([PS, PS]), n_states=2)
    lr.hear(np.array([1, 0]), np.array([4, 2]), np.array([1, -1]), lanes=np.array([1, 0]))
    lr.hear(np.array([1]), np.array([4]), np.array([1]), lanes=np.array([1]))
    assert lr.positive[1, 1, 4] == 2 and lr.negative[0, 0, 2] == 1
    assert np.array_equal(lr.logc, log_confidence(lr.positive - lr.negative, lr.config.confidence))


def test_state_dict_round_trip():
    lr = Learner(np.array([PS]), n_states=2)
    lr.q[0, 1, 4] = 3.5
    lr.hear(np.array([1]), np.array([4]), np.array([-1]))
    lr.end_episode()
    other = Learner(np.array([PS]), n_states=2)
    other.load_state_dict(lr.state_dict())
    for k, v in lr.state_dict().items():
        assert np.array_equal(getattr(other, k), v)
    with pytest.raises(ValueError, match="shape"):
        Learner(np.array([PS]), n_states=3).load_state_dict(lr.state_dict())


@pytest.mark.parametrize("field, value", [("alpha", 0.0), ("confidence", 0.5), ("tau", -1.0), ("gamma", 1.5)])
def test_bad_config_is_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        LearnerConfig(**{field: value})
