"""Recordings as Minari datasets (#28 item 4): `amps export REC --minari ID`, read back with
Minari's own `load_dataset`, every episode equal to the recording; the env spec gives the cup
table back (`recover_environment`), on which the recorded actions replay to the recorded cells and
rewards; an offline learner (tabular Q from the dataset) runs on it."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from helpers import amps, free_port

from amps.engine.storage import read
from amps.replay.steps import steps_of

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def load(dataset_id: str):
    import minari

    return minari.load_dataset(dataset_id)


def test_a_recording_is_a_minari_dataset_equal_to_it(minari_root):
    rec = DATA / "sample.mcap"  # a schema-1 file, converted on read: the oldest form a dataset comes from
    out = amps("export", rec, "--minari", "amps/sample-v0", "--minari-root", minari_root)
    assert out.returncode == 0, out.stderr
    assert "wrote Minari dataset amps/sample-v0: 12 episodes" in out.stdout, out.stdout
    s = steps_of(read(rec))
    ds = load("amps/sample-v0")
    cfg = s.config
    assert ds.total_episodes == len(s.episode_ends) and ds.total_steps == len(s.episode)
    md = ds.storage.metadata
    assert md["algorithm_name"] == cfg.algorithm and "session sample" in md["description"] and str(rec) in md["description"]
    for ep in ds.iterate_episodes():
        e = int(ep.infos["episode"][0])
        i = np.flatnonzero(s.episode == e)
        cells = s.y[i] * cfg.width + s.x[i]
        assert np.array_equal(ep.observations[:-1], cells)  # the cell before each push, and one more
        assert np.array_equal(ep.actions, s.action[i]) and np.array_equal(ep.rewards, s.reward[i])
        assert np.array_equal(ep.terminations, s.terminated[i]) and np.array_equal(ep.truncations, s.truncated[i])
        assert np.array_equal(ep.infos["feedback"][1:], s.feedback[i])
        assert np.array_equal(ep.infos["true_attention"][1:], s.truth[i])
        assert np.array_equal(ep.infos["perceived_attention"][1:], s.perceived[i])
        assert set(ep.infos) == {"feedback", "feedback_source", "reaction_ms", "true_attention", "perceived_attention", "fell",
                                 "lane", "episode", "participant"}
        assert all(len(v) == len(ep.actions) + 1 for v in ep.infos.values())  # the same keys every step, the reset's first
    # The env spec is the recording's table: the recorded actions replay to the recorded cells and rewards.
    env = ds.recover_environment()
    for ep in ds.iterate_episodes():
        obs, _ = env.reset()
        assert obs == ep.observations[0]
        for k, a in enumerate(ep.actions):
            obs, r, term, trunc, _ = env.step(int(a))
            assert (obs, r, term, trunc) == (ep.observations[k + 1], ep.rewards[k], ep.terminations[k], ep.truncations[k])


def test_an_offline_learner_runs_on_the_dataset(minari_root, tmp_path):
    """Tabular Q-learning from the dataset's transitions alone (no environment), then its greedy
    policy played on the recovered environment: a session that learned to reach the goal leaves a
    dataset from which the greedy policy reaches it too."""
    rec = tmp_path / "learned.mcap"
    up = amps("up", "--session", "learned", "--episodes", 60, "--schedule", "always", "--seed", 1, "--record", rec,
              "--router", f"tcp/127.0.0.1:{free_port()}", timeout=300)
    assert up.returncode == 0, up.stderr[-2000:]
    assert amps("export", rec, "--minari", "amps/learned-v0", "--minari-root", minari_root).returncode == 0
    ds = load("amps/learned-v0")
    q = np.zeros((48, 5))
    for _ in range(50):  # sweeps over the data
        for ep in ds.iterate_episodes():
            for k, a in enumerate(ep.actions):
                s, s2, r = ep.observations[k], ep.observations[k + 1], ep.rewards[k]
                target = r if ep.terminations[k] else r + 0.9 * q[s2].max()
                q[s, a] += 0.5 * (target - q[s, a])
    env = ds.recover_environment()
    obs, _ = env.reset()
    total, done = 0.0, False
    while not done:
        obs, r, term, trunc, _ = env.step(int(q[obs].argmax()))
        total, done = total + r, term or trunc
    assert total == 96.0, total  # the best return: four pushes, the goal, end


def test_a_lanes_recording_gives_every_lane_or_one(minari_root, tmp_path):
    rec = tmp_path / "lanes.mcap"
    up = amps("up", "--session", "many", "--runs", 3, "--episodes", 4, "--record", rec, "--router",
              f"tcp/127.0.0.1:{free_port()}", timeout=300)
    assert up.returncode == 0, up.stderr[-2000:]
    assert amps("export", rec, "--minari", "amps/lanes-v0", "--minari-root", minari_root).returncode == 0
    assert amps("export", rec, "--minari", "amps/lane1-v0", "--lane", 1, "--minari-root", minari_root).returncode == 0
    every, one = load("amps/lanes-v0"), load("amps/lane1-v0")
    lanes = [int(ep.infos["lane"][0]) for ep in every.iterate_episodes()]
    assert lanes == [0] * 4 + [1] * 4 + [2] * 4
    mine = [ep for ep in every.iterate_episodes() if ep.infos["lane"][0] == 1]
    for a, b in zip(mine, one.iterate_episodes(), strict=True):
        assert np.array_equal(a.observations, b.observations) and np.array_equal(a.actions, b.actions)
    returns = read(rec).of(__import__("amps.schemas.messages", fromlist=["LaneEpisodeEnd"]).LaneEpisodeEnd)
    recorded = sorted((m.header.episode, m.ret[1]) for m in returns)
    assert [float(ep.rewards.sum()) for ep in one.iterate_episodes()] == [r for _, r in recorded]


def test_bad_dataset_requests_are_one_line(minari_root, tmp_path):
    rec = DATA / "sample.mcap"
    assert amps("export", rec, "--minari", "amps/x-v0", "--minari-root", minari_root).returncode == 0
    for args, why in ((["--minari", "amps/x-v0"], "a dataset of that id exists"), (["--minari", "badid"], "name-vN"),
                      (["--minari", "amps/y-v0", "--lane", 2], "holds one lane"),
                      (["--minari", "amps/y-v0", "--out", tmp_path / "o"], "--minari writes a dataset, not tables"),
                      (["--lane", 1, "--out", tmp_path / "o"], "these go with --minari")):
        out = amps("export", rec, *args, "--minari-root", minari_root) if "--minari" in args else amps("export", rec, *args)
        assert out.returncode == 2 and why in out.stderr and len(out.stderr.strip().splitlines()) <= 2, (args, out.stderr)
    assert not os.path.exists(minari_root / "amps" / "y-v0")
