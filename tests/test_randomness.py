"""Counter-based uniforms: a pure function of (seed, run, stream, episode, step)."""

import numpy as np
import pytest

from amps.core.randomness import BLOCK_EPISODES, Uniforms, block_uniforms


def test_same_numbers_every_call_and_independent_of_batch():
    a = Uniforms(7, [0, 1, 2, 3], "learner", 20)
    b = Uniforms(7, [2], "learner", 20)
    assert np.array_equal(a.at(5, 3)[2], b.at(5, 3)[0])
    assert np.array_equal(a.at(70, 0), Uniforms(7, [0, 1, 2, 3], "learner", 20).at(70, 0))  # second block


def test_streams_runs_seeds_and_blocks_differ():
    base = block_uniforms(0, 0, "learner", 0, 20)
    for other in (block_uniforms(1, 0, "learner", 0, 20), block_uniforms(0, 1, "learner", 0, 20),
                  block_uniforms(0, 0, "teacher", 0, 20)[..., :2], block_uniforms(0, 0, "learner", 1, 20)):
        assert not np.array_equal(base, other)
    assert base.shape == (BLOCK_EPISODES, 20, 2)


def test_bad_seed_and_stream():
    with pytest.raises(ValueError, match="seed"):
        Uniforms(-1, [0], "learner", 20)
    with pytest.raises(ValueError, match="stream"):
        Uniforms(0, [0], "nope", 20)


def test_gather_equals_step_by_step_lookup():
    u = Uniforms(3, [0, 2], "teacher", 20)
    episodes = np.array([70, 0, 63, 64, 5])
    steps = np.array([3, 0, 19, 1, 7])
    got = u.gather(episodes, steps)
    fresh = Uniforms(3, [0, 2], "teacher", 20)
    for k, (e, t) in enumerate(zip(episodes, steps)):
        assert np.array_equal(got[:, k], fresh.at(int(e), int(t)))
