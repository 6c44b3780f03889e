"""A crash is recovered (#12 item 6): kill -9 any service at a random episode; `amps up` continues
the session from the last checkpoint into a new recording whose parent is the broken one, and the
finished session equals the uninterrupted one bit for bit."""

from __future__ import annotations

import json
import os
import random
import signal

import pytest
from helpers import Lines, amps, amps_popen, children, free_port, killed, observer, stop_all

from amps.core.simulation import Condition, SimConfig, simulate
from amps.engine.cores import warm_lanes
from amps.engine.nodes import learner_state
from amps.engine.storage import read
from amps.schemas.messages import LaneCheckpoint, LaneEpisodeEnd, LaneTrueAttention, ServiceReport

EPISODES, SEED = 60, 4


@pytest.mark.parametrize("victim", ["environment", "attention", "teacher", "learner", "recorder"])
def test_a_killed_service_is_recovered_and_the_session_ends_as_if_it_had_not_died(tmp_path, victim):
    at = random.Random(victim).randrange(2, 40)  # the episode after whose end it dies
    code, text, rec, summary = killed(tmp_path, "kill", ["--episodes", EPISODES, "--seed", SEED], victim,
                                      "amps/kill/environment/lane_episode_end",
                                      [lambda m: isinstance(m, LaneEpisodeEnd) and m.header.episode >= at])
    assert code == 0, text[-3000:]
    assert f"service {victim} exited with code -9" in text and "amps up: restart 1: continuing the session" in text
    clean = simulate([Condition("amps", "two-sessions")], [0], SimConfig(seed=SEED, episodes=EPISODES))
    assert summary["returns"] == clean.returns[0].tolist()
    (restart,) = summary["restarts"]
    assert restart["service"] == victim and summary["recordings"] == [str(rec), restart["recording"]]
    broken, child = read(rec), read(restart["recording"])
    assert not broken.complete, "the broken part says it is incomplete"
    assert child.complete and child.session().config.parent_recording in ("", str(rec.resolve()))
    # Where the restart continued from is what the broken part's recording says (the episode after
    # its last checkpoint), not when the kill was sent: on a loaded machine it lands episodes later.
    # (The last episode's checkpoint would end the session: then it continues from the one before.)
    held = [m.header.episode for m in broken.of(LaneCheckpoint) if m.header.session == "kill"]
    assert child.session().config.first_episode == restart["continued_from_episode"] == max(
        (e for e in held if e < EPISODES - 1), default=-1) + 1
    verified = amps("replay", "verify", restart["recording"])
    assert verified.returncode == 0 and "identical" in verified.stdout, verified.stdout + verified.stderr


def test_without_restarts_a_death_stops_the_session(tmp_path):
    port = free_port()
    p = amps_popen("up", "--session", "once", "--router", f"tcp/127.0.0.1:{port}", "--episodes", 50000,
                   "--record", tmp_path / "o.mcap", "--timeout", 100, "--restart", 0)
    err = Lines(p.stderr)
    try:
        with observer(err, port, "amps/once/environment/lane_episode_end") as bus:
            bus.wait_for(lambda m: isinstance(m, LaneEpisodeEnd))
            os.kill(children(p.pid)["learner"], signal.SIGKILL)
        p.wait(120)
    finally:
        stop_all({"up": p})
    assert p.returncode == 1
    assert "service learner exited with code -9" in err.text() and "amps up: restart" not in err.text()



def test_a_noisy_session_continued_twice_warms_its_sensor_over_the_whole_chain(tmp_path):
    """A noisy sensor has state that outlives an episode. A session continued from a continuation
    (A, then B from A's episode 10, then C from B's episode 12) warms its sensor with the true
    attention of the whole chain, B's and A's before B took over, so C plays as A would have on."""
    from helpers import up

    from amps.core.attention.sensor import SensorConfig

    seed, sensor = 5, SensorConfig(false_negative=0.45, false_positive=0.45, flicker=20.0, latency=1)
    flags = ["--attention", "noisy", "--false-negative", 0.45, "--false-positive", 0.45, "--flicker", 20.0, "--latency", 1]
    _, a, _ = up(tmp_path, "--episodes", 20, "--seed", seed, *map(str, flags), session="a")
    parts = {"a": a}
    for name, parent, k in (("b", "a", 10), ("c", "b", 12)):
        rec, js = tmp_path / f"{name}.mcap", tmp_path / f"{name}.json"
        r = amps("resume", parts[parent], "--live", "--from-episode", k, "--episodes", 20, "--new-session", name,
                 "--router", f"tcp/127.0.0.1:{free_port()}", "--record", rec, "--json", js, timeout=120)
        assert r.returncode == 0, r.stderr[-3000:]
        parts[name] = rec
    c = json.loads(js.read_text())
    cond, sim = [Condition("amps", "two-sessions", sensor)], SimConfig(seed=seed, episodes=20)
    clean = simulate(cond, [0], sim)
    assert c["returns"] == clean.returns[0, 12:].tolist()
    # What this is about: warmed with B's true attention alone, C's sensor (and so its returns) would differ.
    b = read(parts["b"])
    alone = [m for m in b.of(LaneTrueAttention) if m.header.episode < 12]
    state = learner_state(b.checkpoint_before(12))
    parent_only = simulate(cond, [0], sim, learner_state=state, first_episode=12, warm=lambda tracker: warm_lanes(tracker, alone))
    assert parent_only.returns[0].tolist() != c["returns"]
    v = amps("replay", "verify", parts["c"])
    assert v.returncode == 0 and "identical" in v.stdout, v.stdout + v.stderr

    # Before a part's first episode: its checkpoints, and where earlier ones are.
    r = amps("resume", parts["c"], "--from-episode", 12, "--episodes", 20, "--runs", 1)
    assert r.returncode == 2 and "no checkpoint at the end of episode 11 (checkpoints: episodes 12..19)" in r.stderr, r.stderr
    assert f"this part starts at episode 12: an earlier episode is continued from its parent, {parts['b'].resolve()}" in r.stderr

    # Bad chains are one line each, before any service starts.
    port = ["--router", f"tcp/127.0.0.1:{free_port()}"]
    again = ["--from-episode", 15, "--episodes", 20]
    (tmp_path / "hard.mcap").hardlink_to(parts["a"])  # another name of A is A
    for record in (parts["b"], tmp_path / "hard.mcap"):
        r = amps("resume", parts["c"], "--live", *again, *port, "--record", record)
        assert r.returncode == 2 and "is a recording of the chain it continues" in r.stderr, r.stderr
    r = amps("resume", parts["c"], "--live", *again, *port, "--parent", parts["b"])
    assert r.returncode == 2 and "--parent goes with a resume in simulation" in r.stderr, r.stderr
    whole = parts["a"].read_bytes()
    # Another session "a", recorded later to A's path, is not A: named, whichever way it is reached.
    _, u, _ = up(tmp_path / "u", "--episodes", 20, "--seed", seed + 1, *map(str, flags), session="a")
    parts["a"].write_bytes(u.read_bytes())
    r = amps("resume", parts["c"], *again, "--runs", 1)
    assert r.returncode == 2 and f"{parts['a']} is not its parent recording" in r.stderr, r.stderr
    r = amps("resume", parts["c"], *again, "--runs", 1, "--parent", u)
    assert r.returncode == 2 and f"--parent {u} is not the parent of {parts['c']}" in r.stderr, r.stderr
    parts["a"].write_bytes(whole[: len(whole) // 4])  # A cut short before episode 10, where B took over
    r = amps("resume", parts["c"], *again, "--runs", 1)
    assert r.returncode == 2 and f"{parts['a']}: holds no end of episode" in r.stderr and "Traceback" not in r.stderr, r.stderr
    parts["a"].unlink()
    for live in ([], ["--live", *port, "--record", tmp_path / "d.mcap"]):
        r = amps("resume", parts["c"], *again, *live)
        assert r.returncode == 2 and f"its parent recording {parts['a']} is missing" in r.stderr, r.stderr
        assert "every recording of the chain" in r.stderr and "amps.environment" not in r.stderr, r.stderr


def test_a_service_that_dies_after_the_last_checkpoint_leaves_nothing_to_restart(tmp_path):
    """A many-lane session checkpoints every few episodes: one whose attention service died after the
    last checkpoint was 'restarted' from the episode before the last, which has no checkpoint, and
    failed. Now a whole recording that holds the last checkpoint is the session's end (and a part
    cut after it continues from the checkpoint before: the next test)."""
    port, rec, js = free_port(), tmp_path / "end.mcap", tmp_path / "end.json"
    p = amps_popen("up", "--session", "end", "--router", f"tcp/127.0.0.1:{port}", "--runs", 4, "--episodes", 12,
                   "--checkpoint-every", 5, "--seed", 2, "--record", rec, "--json", js, "--timeout", 100, "--restart", 1)
    err = Lines(p.stderr)
    try:
        with observer(err, port, ["amps/end/learner/lane_checkpoint", "amps/end/attention/report"]) as bus:
            bus.wait_for(lambda m: m.header.episode == 11 and not isinstance(m, ServiceReport))  # the last checkpoint
            services = children(p.pid)
            os.kill(services["recorder"], signal.SIGSTOP)  # it cannot finish meanwhile: every service waits for it
            try:
                bus.wait_for(lambda m: isinstance(m, ServiceReport))  # the attention service has ended its session
                os.kill(services["attention"], signal.SIGKILL)
            finally:
                os.kill(services["recorder"], signal.SIGCONT)
        p.wait(120)
    finally:
        stop_all({"up": p})
    text = err.text()
    assert p.returncode == 0, text[-3000:]
    assert "service attention exited with code -9 after the session's last checkpoint was recorded: nothing to restart" in text
    assert "amps up: restart" not in text and read(rec).complete
    want = simulate([Condition("amps", "two-sessions")], range(4), SimConfig(seed=2, episodes=12)).returns.sum(axis=1)
    assert json.loads(js.read_text())["lane_auc"] == want.tolist()


def test_a_restart_after_the_last_checkpoint_continues_from_the_one_before(tmp_path):
    """restart_from: a part whose recording holds the session's last checkpoint but is not whole (its
    recorder died) continues from the checkpoint before it, not from the last episode (a many-lane
    session has no checkpoint of the episode before the last)."""
    from amps.services.launcher import Part, restart_from

    rec = tmp_path / "lanes.mcap"
    out = amps("up", "--session", "lanes", "--router", f"tcp/127.0.0.1:{free_port()}", "--runs", 3, "--episodes", 12,
               "--checkpoint-every", 5, "--record", rec)
    assert out.returncode == 0, out.stderr
    cfg = read(rec).session("lanes").config
    nxt = restart_from(Part(cfg, rec), 1, cfg.episodes)
    assert nxt.cfg.first_episode == 10 and nxt.cfg.parent_recording == str(rec.resolve())  # from checkpoint 9
    one = tmp_path / "one.mcap"
    out = amps("up", "--session", "one", "--router", f"tcp/127.0.0.1:{free_port()}", "--episodes", 6, "--record", one)
    assert out.returncode == 0, out.stderr
    cfg = read(one).session("one").config
    assert restart_from(Part(cfg, one), 1, cfg.episodes).cfg.first_episode == 5  # one lane: every episode, as before


# --- the restart policy: what a restart can fix (a signal), not what would repeat ---

FAULT = '''
import os
fault = os.environ.get("AMPS_FAULT")
if fault:  # this test's fault, in every process of the session (forked or started anew)
    from amps.engine import cores as nodes

    if fault == "start":
        def broken(self, *a, **kw):
            raise RuntimeError("a bug at start-up")
        nodes.LearnerNode.__init__ = broken
    else:
        episode, only_first = int(fault.split(":")[0]), fault.endswith(":first")
        checkpoint = nodes.LearnerNode.checkpoint
        def broken(self, e):
            if e == episode and (self.cfg.first_episode == 0 or not only_first):
                raise RuntimeError(f"a bug at the end of episode {e}")
            return checkpoint(self, e)
        nodes.LearnerNode.checkpoint = broken
'''


def _faulty_up(tmp_path, fault: str):
    """`amps up` whose learner has a bug (`fault`), put in by a sitecustomize of this test: a real
    exception in the real service, exit 1."""
    (tmp_path / "site").mkdir()
    (tmp_path / "site" / "sitecustomize.py").write_text(FAULT)
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site"), "AMPS_FAULT": fault}
    out = amps("up", "--session", "bug", "--router", f"tcp/127.0.0.1:{free_port()}", "--episodes", 12, "--seed", SEED,
               "--record", tmp_path / "b.mcap", "--json", tmp_path / "b.json", "--timeout", 200, env=env, timeout=300)
    return out, sorted(p.name for p in tmp_path.glob("*.mcap"))


def test_an_error_at_start_up_is_not_restarted(tmp_path):
    out, recordings = _faulty_up(tmp_path, "start")
    assert out.returncode == 1, out.stderr[-3000:]
    assert "RuntimeError: a bug at start-up" in out.stderr and "service learner exited with code 1" in out.stderr
    assert "not restarted: it failed before this part got past episode 0" in out.stderr, out.stderr[-3000:]
    # No part was restarted into a file of its own (the recorder, stopped at once, may not have made b.mcap yet).
    assert "amps up: restart" not in out.stderr and recordings in (["b.mcap"], [])


def test_an_error_once_is_restarted_and_the_session_ends_as_if_it_had_not_happened(tmp_path):
    out, recordings = _faulty_up(tmp_path, "5:first")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "a bug at the end of episode 5" in out.stderr and "amps up: restart 1: continuing the session from episode 5" in out.stderr
    clean = simulate([Condition("amps", "two-sessions")], [0], SimConfig(seed=SEED, episodes=12))
    assert json.loads((tmp_path / "b.json").read_text())["returns"] == clean.returns[0].tolist()
    assert recordings == ["b.mcap", "b.restart1.mcap"]


def test_an_error_that_repeats_where_the_restart_began_stops_the_session(tmp_path):
    out, recordings = _faulty_up(tmp_path, "5")
    assert out.returncode == 1, out.stderr[-3000:]
    assert out.stderr.count("a bug at the end of episode 5") >= 2 and "amps up: restart 1:" in out.stderr
    assert "not restarted: it failed before this part got past episode 5" in out.stderr and "restart 2" not in out.stderr
    assert recordings == ["b.mcap", "b.restart1.mcap"]


def test_a_launcher_that_inherits_sigchld_ignored_still_waits_for_its_children(tmp_path):
    """A shell or supervisor may start `amps up` with SIGCHLD ignored (kept across exec): the kernel
    would then reap the children itself and waiting on them fail. The supervisor resets it."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "amps.cli", "up", "--session", "chld", "--episodes", "3", "--router",
                          f"tcp/127.0.0.1:{free_port()}", "--record", str(tmp_path / "c.mcap")], capture_output=True, text=True,
                         timeout=120, preexec_fn=lambda: signal.signal(signal.SIGCHLD, signal.SIG_IGN))
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr[-2000:]
    assert read(tmp_path / "c.mcap").complete
