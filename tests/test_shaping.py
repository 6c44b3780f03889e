"""Pr_c, the renormalised candidate distribution, sampling and every AMPS branch (docs/design.md, "PS and AMPS")."""

import numpy as np
import pytest

from amps.core.shaping import AMPS, PS, Q, action_probs, candidate_sets, feedback_confidence, sample

C = 0.9


@pytest.mark.parametrize(
    "delta, expected",
    [
        (0, 0.5),
        (1, 0.9),  # 0.9 / (0.9 + 0.1)
        (2, 0.81 / 0.82),  # 0.98780...
        (-3, 0.001 / (0.729 + 0.001)),  # 0.00137...
    ],
)
def test_feedback_confidence(delta, expected):
    assert feedback_confidence(np.array([delta]), C)[0] == pytest.approx(expected, rel=1e-12)


def test_feedback_confidence_is_finite_for_huge_delta():
    v = feedback_confidence(np.array([-5000, 5000]), C)
    assert np.all(np.isfinite(v)) and v[0] == 0.0 and v[1] == 1.0


def test_renormalised_over_candidates():
    # Q = [1, 0, 0, 0, 0], tau = 1, delta = [0, 2, 0, 0, 0], candidates {0, 1}
    q = np.array([[1.0, 0, 0, 0, 0]])
    delta = np.array([[0, 2, 0, 0, 0]])
    cand = np.array([[True, True, False, False, False]])
    p = action_probs(np.array([PS]), q, delta, np.array([1.0]), cand, C)[0]
    w0 = np.e * 0.5
    w1 = 1.0 * (0.81 / 0.82)
    assert p == pytest.approx([w0 / (w0 + w1), w1 / (w0 + w1), 0, 0, 0], rel=1e-12)


def test_plain_q_ignores_feedback_and_ps_uses_all_actions():
    q = np.array([[0.0, 0, 0, 0, 0]])
    delta = np.array([[3, 0, 0, 0, -3]])
    everything = candidate_sets(np.array([PS]), np.array([True]), np.zeros((1, 5), bool), delta > 0, np.array([0.1]))
    assert everything.all()
    p_q = action_probs(np.array([Q]), q, delta, np.array([0.5]), everything, C)[0]
    assert p_q == pytest.approx([0.2] * 5)
    p_ps = action_probs(np.array([PS]), q, delta, np.array([0.5]), everything, C)[0]
    pc = np.array([0.729 / 0.730, 0.5, 0.5, 0.5, 0.001 / 0.730])
    assert p_ps == pytest.approx(pc / pc.sum(), rel=1e-12)


def test_boltzmann_is_stable_for_large_q_over_tau():
    q = np.array([[1000.0, 999.0, 0, 0, 0]])
    p = action_probs(np.array([Q]), q, np.zeros((1, 5)), np.array([0.01]), np.ones((1, 5), bool), C)[0]
    assert np.isfinite(p).all() and p[0] == pytest.approx(1.0) and p.sum() == pytest.approx(1.0)


SEEN = np.array([[True, True, False, False, True]])
GOOD = np.array([[False, True, False, False, False]])
NONE = np.zeros((1, 5), bool)
ALL = np.ones((1, 5), bool)


@pytest.mark.parametrize(
    "attended, u, seen, good, expected",
    [
        (True, 0.2, SEEN, GOOD, ~SEEN),  # attended, coin < 0.5: unseen actions
        (True, 0.7, SEEN, GOOD, GOOD),  # attended, coin >= 0.5: approved actions
        (True, 0.2, ALL, GOOD, ALL),  # unseen set empty: all actions
        (True, 0.7, SEEN, NONE, ALL),  # approved set empty: all actions
        (False, 0.2, SEEN, GOOD, GOOD),  # unattended: approved actions, whatever the coin
        (False, 0.7, NONE, NONE, ALL),  # unattended, nothing approved: all actions
    ],
)
def test_amps_branches(attended, u, seen, good, expected):
    got = candidate_sets(np.array([AMPS]), np.array([attended]), seen, good, np.array([u]))
    assert (got == expected).all()


def test_sample_first_index_whose_cumulative_exceeds_u():
    probs = np.array([[0.1, 0.0, 0.4, 0.5, 0.0]] * 5)
    u = np.array([0.0, 0.0999, 0.1, 0.5, 0.99999999])
    assert sample(probs, u).tolist() == [0, 0, 2, 3, 3]


def test_sample_never_picks_a_zero_probability_action_at_rounding_edge():
    probs = np.array([[0.3, 0.3, 0.3, 0.0, 0.0]])  # sums to 0.8999999999999999
    assert sample(probs, np.array([0.95]))[0] == 2
