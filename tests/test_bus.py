"""Integration: real Zenoh sessions in separate processes on 127.0.0.1, real MCAP files read back."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections import Counter

import numpy as np
import pytest
from helpers import (
    Lines,
    Listener,
    amps,
    amps_popen,
    children,
    free_port,
    observer,
    read_messages,
    standalone_router,
    stop_all,
    up,
    wait_exit,
)
from mcap.reader import make_reader

from amps.core.simulation import Condition, SimConfig, simulate
from amps.schemas.messages import (
    LaneAction,
    LaneCheckpoint,
    LaneEpisodeEnd,
    LaneFeedback,
    ServiceReport,
    SessionEnd,
    SessionStart,
)
from amps.services.runtime import EXIT_PEER_LEFT

EPISODES = 30


@pytest.mark.parametrize("algorithm", ["q", "ps", "amps"])
def test_bus_session_is_run_0_of_the_experiment(tmp_path, algorithm):
    summary, rec, _ = up(tmp_path, "--algorithm", algorithm, "--episodes", EPISODES, "--seed", 7, session=f"eq{algorithm}")
    sim = simulate([Condition(algorithm, "two-sessions")], [0], SimConfig(seed=7, episodes=EPISODES))
    assert summary["returns"] == sim.returns[0].tolist()
    msgs = read_messages(rec)
    actions = sorted((m for _, m, _ in msgs if isinstance(m, LaneAction)), key=lambda m: (m.header.episode, m.header.step))
    feedback = {(m.header.episode, m.header.step): m.value[0] for _, m, _ in msgs if isinstance(m, LaneFeedback)}
    assert len(actions) == sim.steps
    for a in actions:
        e, t = a.header.episode, a.header.step
        assert a.action == [sim.actions[0, e, t]] and feedback[(e, t)] == sim.feedback[0, e, t]
    last = max((m for _, m, _ in msgs if isinstance(m, LaneCheckpoint)), key=lambda m: m.header.episode)
    assert last.header.episode == EPISODES - 1
    assert np.array_equal(np.array(last.q).reshape(sim.q[0].shape), sim.q[0])  # bit for bit


def _holds_exactly_what_was_sent(rec, summary: dict) -> list:
    """The recording's messages, checked against what every service reported sending."""
    msgs = read_messages(rec)
    per_key = Counter(topic for topic, m, _ in msgs if not isinstance(m, ServiceReport))
    reports = {m.service: m for _, m, _ in msgs if isinstance(m, ServiceReport)}
    assert set(reports) == {"environment", "attention", "teacher", "learner"}
    sent = Counter()
    for r in reports.values():
        sent.update(r.sent)
        assert r.dropped == 0
    assert per_key == sent
    assert summary["messages_recorded"] == len(msgs)
    return msgs


def test_recording_holds_exactly_what_every_service_sent(tmp_path):
    summary, rec, out = up(tmp_path, "--episodes", 20, "--seed", 3, session="count")
    msgs = _holds_exactly_what_was_sent(rec, summary)
    with open(rec, "rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        assert s.statistics.message_count == len(msgs)
        assert all(c.message_encoding == "json" for c in s.channels.values())
        assert all(sc.encoding == "jsonschema" and json.loads(sc.data) for sc in s.schemas.values())
        assert len({c.topic for c in s.channels.values()}) == len(s.channels)  # one channel per key
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["recorder"]["complete"] == "true"
    assert json.loads(meta["session_start"]["config"])["seed"] == 3
    start = next(m for _, m, _ in msgs if isinstance(m, SessionStart))
    assert start.config.session == "count" and start.versions["eclipse-zenoh"]
    for _, m, raw in msgs:
        assert raw.publish_time == m.header.stamp_ns and raw.log_time >= raw.publish_time - 1_000_000_000
    assert f"{len(msgs)} messages recorded" in out.stdout and "steps/s" in out.stdout


def test_a_recorder_that_falls_behind_loses_nothing(tmp_path):
    """The recorder runs at a lower priority and may lag: frozen (SIGSTOP) while the session runs
    on and ends, then thawed, it still records every message and finishes the file complete."""
    rec, js, port = tmp_path / "lag.mcap", tmp_path / "lag.json", free_port()
    p = amps_popen("up", "--session", "lag", "--router", f"tcp/127.0.0.1:{port}", "--episodes", 150,
                   "--record", rec, "--json", js, "--timeout", 100)
    err = Lines(p.stderr)
    with observer(err, port, ["amps/lag/environment/lane_episode_end", "amps/lag/environment/session_end"]) as bus:
        # Frozen near the end: the session then ends within Zenoh's lease (10 s) on any machine, so the
        # frozen recorder is not taken for a dead one (a lease out is another test's: "left the session").
        bus.wait_for(lambda m: isinstance(m, LaneEpisodeEnd) and m.header.episode >= 120)
        recorder = children(p.pid)["recorder"]
        os.kill(recorder, signal.SIGSTOP)
        try:  # the session ends meanwhile; the services then wait for the recorder to leave
            bus.wait_for(lambda m: isinstance(m, SessionEnd))
        finally:
            os.kill(recorder, signal.SIGCONT)
    p.wait(90)
    err = err.text()
    assert p.returncode == 0, err[-3000:]
    summary = json.loads(js.read_text())
    _holds_exactly_what_was_sent(rec, summary)
    with open(rec, "rb") as f:
        assert {m.name: m.metadata for m in make_reader(f).iter_metadata()}["recorder"]["complete"] == "true"
    assert "left the session before it ended" not in err


def test_same_seed_same_recording_content(tmp_path):
    a = up(tmp_path / "a", "--episodes", 10, "--seed", 5, session="det")[1]
    b = up(tmp_path / "b", "--episodes", 10, "--seed", 5, session="det")[1]

    def content(path):
        rows = []
        for topic, m, _ in read_messages(path):
            if isinstance(m, (ServiceReport, SessionStart)):
                continue  # reports count per key; SessionStart carries versions only
            rows.append((topic, m.header.episode, m.header.step, type(m).__name__,
                         {k: v for k, v in __import__("msgspec").structs.asdict(m).items() if k != "header"}))
        return sorted(rows, key=repr)

    assert content(a) == content(b)


def test_two_sessions_at_once_on_one_router(tmp_path):
    runs = {}
    with standalone_router() as (port, _):
        try:
            for sid, alg in (("left", "amps"), ("right", "ps")):
                runs[sid] = amps_popen("up", "--connect", f"tcp/127.0.0.1:{port}", "--session", sid, "--algorithm", alg,
                                       "--episodes", 25, "--seed", 1, "--record", tmp_path / f"{sid}.mcap",
                                       "--json", tmp_path / f"{sid}.json", "--timeout", 90)
            for p in runs.values():
                _, err = p.communicate(timeout=120)
                assert p.returncode == 0, err[-2000:]
        finally:
            stop_all(runs)
    for sid, alg in (("left", "amps"), ("right", "ps")):
        topics = {t for t, _, _ in read_messages(tmp_path / f"{sid}.mcap")}
        assert all(t.startswith(f"amps/{sid}/") for t in topics), topics
        sim = simulate([Condition(alg, "two-sessions")], [0], SimConfig(seed=1, episodes=25))
        assert json.loads((tmp_path / f"{sid}.json").read_text())["returns"] == sim.returns[0].tolist()


def test_malformed_and_stray_input_is_counted_and_dropped(tmp_path):
    """Strays put while the session runs are dropped, counted and logged by the services they reach;
    the session's learning is untouched (its returns are those of the clean run)."""
    port = free_port()
    rec = tmp_path / "bad.mcap"
    p = amps_popen("up", "--session", "bad", "--router", f"tcp/127.0.0.1:{port}", "--episodes", 50000, "--seed", 2,
                   "--record", rec, "--timeout", 100, "--open-bus")  # so that strays can reach the services at all
    err = Lines(p.stderr)
    stray = (b'{"type":"LaneAction","header":{"session":"bad","run":0,"episode":100000,"step":0},'
             b'"lanes":[0],"action":[0],"candidates":[1],"probs":[[1,0,0,0,0]],"tau":[0.5]}')
    out_of_range = stray.replace(b'"episode":100000', b'"episode":0').replace(b'"action":[0]', b'"action":[9]')
    with Listener(f"tcp/127.0.0.1:{port}", "amps/bad/environment/lane_episode_end") as bus:
        bus.wait_for(lambda m: isinstance(m, LaneEpisodeEnd))
        z = bus.session
        for key, data in (("amps/bad/learner/lane_action", b"\xff not json"),  # to the environment
                          ("amps/bad/teacher/lane_feedback", b'{"type":"LaneFeedback","header":{}}'),  # to the learner
                          ("amps/bad/learner/lane_action", stray),  # well-formed, for a step that does not exist
                          ("amps/bad/learner/lane_action", out_of_range)):  # a real step, an action that does not exist
            z.put(key, data)
        err.wait_for("amps.environment WARNING dropped malformed message on amps/bad/learner/lane_action")
        err.wait_for("amps.learner WARNING dropped malformed message on amps/bad/teacher/lane_feedback")
    p.send_signal(signal.SIGINT)
    p.wait(120)
    reports = {m.service: m for _, m, _ in read_messages(rec) if isinstance(m, ServiceReport)}
    assert reports["environment"].dropped >= 2 and reports["learner"].dropped >= 1, reports
    returns = [m.ret[0] for _, m, _ in read_messages(rec) if isinstance(m, LaneEpisodeEnd)]
    sim = simulate([Condition("amps", "two-sessions")], [0], SimConfig(seed=2, episodes=len(returns)))
    assert len(returns) > 0 and returns == sim.returns[0].tolist()


def _session_started(port: int, session: str, err: Lines | None = None) -> None:
    """Return once the session's first episode has ended (every service is up and stepping); `err`:
    the stderr of a secured `amps up`, whose observer credentials are used."""
    key = f"amps/{session}/environment/lane_episode_end"
    with (observer(err, port, key) if err else Listener(f"tcp/127.0.0.1:{port}", key)) as bus:
        bus.wait_for(lambda m: isinstance(m, LaneEpisodeEnd))


def test_a_dead_service_stops_the_session_and_is_named(tmp_path):
    port = free_port()
    p = amps_popen("up", "--session", "dies", "--router", f"tcp/127.0.0.1:{port}", "--episodes", 50000,
                   "--record", tmp_path / "dies.mcap", "--timeout", 100, "--restart", 0)
    lines = Lines(p.stderr)
    _session_started(port, "dies", lines)
    services = children(p.pid)
    os.kill(services["teacher"], signal.SIGKILL)
    p.wait(120)
    err = lines.text()
    assert p.returncode != 0
    assert "service teacher exited with code -9" in err and "stopped the other services" in err, err[-2000:]
    assert wait_exit(services.values()) == []
    with open(tmp_path / "dies.mcap", "rb") as f:  # the recorder was stopped cleanly: a finished file
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["recorder"]["session_ended"] == "false"


def test_ctrl_c_while_the_services_start_stops_them_all_and_runs_no_launcher_code_in_them(tmp_path):
    """Ctrl-C in a terminal reaches the whole process group: the launcher and the services it forked
    while they start. Each child stops as a new process would; none runs the launcher's handlers or
    clean-ups (a child that did once raised into the launcher's stack: tracebacks, and the session's
    credentials removed under the launcher)."""
    port = free_port()
    p = amps_popen("up", "--session", "cc", "--router", f"tcp/127.0.0.1:{port}", "--runs", 5, "--episodes", 50000,
                   "--record", tmp_path / "cc.mcap", "--timeout", 100, start_new_session=True)
    lines = Lines(p.stderr)
    lines.wait_for("amps up: session cc")  # the router listens: the forked services are starting now
    services = children(p.pid)
    os.killpg(p.pid, signal.SIGINT)
    p.wait(120)
    err = lines.text()
    assert p.returncode != 0 and "interrupted" in err, err[-2000:]
    assert "Traceback" not in err, err[-3000:]
    assert len(services) == 5 and wait_exit(services.values()) == []


def test_a_forked_service_does_not_inherit_the_launchers_signal_handlers():
    """The launcher's SIGTERM handler raises KeyboardInterrupt into its own stack; a child forked
    with it would run the launcher's clean-ups. A child stops on SIGTERM as a new process would,
    however early it comes (the signals are blocked from the fork until the child resets them)."""
    script = (
        "import signal, sys\n"
        "from amps.services.launcher import Prefork, _interrupt\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "signal.signal(signal.SIGTERM, _interrupt)\n"  # as amps up has them when it forks
        "pre = Prefork({'learner': ['amps', 'service', 'learner']})\n"
        "child = pre.procs['learner']\n"
        "child.send_signal(signal.SIGTERM)\n"  # while it waits for the router
        "print(child.wait(60), flush=True)\n"
        "pre.close()\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.split() == [str(-signal.SIGTERM)], out.stdout + out.stderr
    assert "Traceback" not in out.stderr, out.stderr


def test_interrupting_amps_up_finishes_the_recording(tmp_path):
    rec, port = tmp_path / "int.mcap", free_port()
    p = amps_popen("up", "--session", "int", "--router", f"tcp/127.0.0.1:{port}", "--episodes", 50000,
                   "--record", rec, "--timeout", 100)
    lines = Lines(p.stderr)
    _session_started(port, "int", lines)
    p.send_signal(signal.SIGINT)
    p.wait(120)
    err = lines.text()
    assert p.returncode != 0 and "amps up: error: interrupted" in err, err[-2000:]
    with open(rec, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count > 5
        ends = sum(1 for _ in reader.iter_messages(topics=["amps/int/environment/lane_episode_end"]))
    assert ends >= 1
    # a session stopped mid-step is identical for what it recorded, and says where it stops
    v = amps("replay", "verify", rec)
    assert v.returncode == 3, v.stdout + v.stderr  # identical for what it holds, not the whole session
    assert v.stdout.startswith("identical for what is recorded:") and "no session end recorded" in v.stdout, v.stdout


@pytest.mark.parametrize(
    "args, needle",
    [
        (["up", "--algorithm", "dqn"], "unknown algorithm"),
        (["up", "--schedule", "sometimes"], "unknown attention schedule"),
        (["up", "--session", "bad id!"], "session id"),
        (["service", "nobody"], "unknown service"),
        (["service", "learner", "--episodes", "many"], "invalid int value"),
        (["service", "learner", "--goal", "9", "9"], "goal cell"),
    ],
)
def test_bad_flags_one_line_exit_2(args, needle):
    out = amps(*args, timeout=60)
    assert out.returncode == 2, out.stderr
    assert needle in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_noisy_sensor_swaps_in_by_configuration(tmp_path):
    """Scheduled and noisy sessions: rates from the recording, feedback only when truly attended,
    and the other services ran with the same command lines."""
    from test_sensor import markov_sd

    from amps.core.attention.sensor import SensorConfig
    from amps.schemas.messages import LaneAttention, LaneTrueAttention

    fn, fp, latency, flicker = 0.2, 0.05, 2, 5.0
    base = ("--schedule", "half", "--episodes", 300, "--seed", 9)
    plain, _, _ = up(tmp_path / "a", *base, session="sched")
    noisy, rec, _ = up(tmp_path / "b", *base, "--attention", "noisy", "--false-negative", fn, "--false-positive", fp,
                       "--latency", latency, "--flicker", flicker, session="sched")
    for name in ("environment", "teacher", "learner"):
        assert plain["commands"][name] == noisy["commands"][name]
    assert plain["commands"]["attention"] != noisy["commands"]["attention"]
    msgs = [m for _, m, _ in read_messages(rec)]
    start = next(m for m in msgs if isinstance(m, SessionStart))
    assert (start.config.attention, start.config.false_negative, start.config.latency) == ("noisy", fn, latency)
    key = lambda m: (m.header.episode, m.header.step)  # noqa: E731
    truth = {key(m): m.attending[0] for m in msgs if isinstance(m, LaneTrueAttention)}
    seen = {key(m): m.attending[0] for m in msgs if isinstance(m, LaneAttention)}
    order = sorted(truth)
    t = np.array([truth[k] for k in order])
    p = np.array([seen[k] for k in order])
    delayed = np.r_[np.zeros(latency, bool), t[:-latency]]  # the sensor lags the truth by `latency` steps
    err = p != delayed
    for rate, sel in ((fn, delayed), (fp, ~delayed)):
        n = int(sel.sum())
        assert n > 500
        assert abs(err[sel].mean() - rate) < 4 * markov_sd(rate, flicker, n), (rate, err[sel].mean(), n)
    for m in msgs:
        if isinstance(m, LaneFeedback) and m.value[0] != 0:
            assert truth[key(m)], "feedback while the teacher was not truly attending"
    sim = simulate([Condition("amps", "half", SensorConfig(fn, fp, latency, flicker))], [0], SimConfig(seed=9, episodes=300))
    assert noisy["returns"] == sim.returns[0].tolist()
    assert amps("replay", "verify", rec).returncode == 0


def test_services_stop_when_a_peer_vanishes(tmp_path):
    """Without a launcher: kill -9 the learner; the others notice its liveliness token go, stop,
    and the recorder still finishes its file (marked incomplete)."""
    rec, procs = tmp_path / "gone.mcap", {}
    with standalone_router() as (port, bus):
        try:
            procs["recorder"] = amps_popen("service", "recorder", "--session", "gone", "--episodes", 50000, "--record", rec, *bus)
            for name in ("environment", "attention", "teacher", "learner"):
                procs[name] = amps_popen("service", name, "--session", "gone", "--episodes", 50000, *bus)
            err = Lines(procs["environment"].stderr)
            _session_started(port, "gone")
            procs["learner"].kill()
            codes = {n: p.wait(30) for n, p in procs.items() if n != "learner"}
        finally:
            stop_all(procs)
    assert codes["environment"] == codes["teacher"] == codes["attention"] == EXIT_PEER_LEFT, codes
    assert "service learner left the session" in err.text()
    with open(rec, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["recorder"]["complete"] == "false"
    reported = {m.service for _, m, _ in read_messages(rec) if isinstance(m, ServiceReport)}
    assert reported == {"environment", "attention", "teacher"}  # the ones still up, whose accounts it waited for


def test_no_service_outlives_a_killed_launcher(tmp_path):
    port = free_port()
    p = amps_popen("up", "--session", "orphan", "--router", f"tcp/127.0.0.1:{port}", "--episodes", 50000,
                   "--record", tmp_path / "o.mcap", "--timeout", 100)
    _session_started(port, "orphan", Lines(p.stderr))
    services = children(p.pid)
    assert set(services) == {"environment", "attention", "teacher", "learner", "recorder"}
    p.kill()
    p.wait(10)
    assert wait_exit(services.values()) == []


def test_router_port_in_use_is_one_line(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        out = amps("up", "--router", f"tcp/127.0.0.1:{port}", "--episodes", 2, "--record", tmp_path / "x.mcap", timeout=60)
    assert out.returncode == 2
    assert "Address already in use" in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_a_confused_oracle_over_the_bus_is_the_in_process_one(tmp_path):
    """--confusion in amps up: the session equals amps experiment's run with the same confusion,
    and verify re-derives the confused teacher."""
    from amps.core.teacher import OracleConfig

    summary, rec, _ = up(tmp_path, "--confusion", 0.4, "--episodes", 30, "--seed", 6, session="confused")
    sim = simulate([Condition("amps", "two-sessions")], [0], SimConfig(seed=6, episodes=30, oracle=OracleConfig(confusion=0.4)))
    clean = simulate([Condition("amps", "two-sessions")], [0], SimConfig(seed=6, episodes=30))
    assert summary["returns"] == sim.returns[0].tolist() != clean.returns[0].tolist()
    out = amps("replay", "verify", rec)
    assert out.returncode == 0 and "teacher (oracle)" in out.stdout, out.stdout + out.stderr


def test_pinned_session_is_the_same_session(tmp_path):
    summary, _, out = up(tmp_path, "--pin", "--episodes", 20, "--seed", 8, session="pinned")
    sim = simulate([Condition("amps", "two-sessions")], [0], SimConfig(seed=8, episodes=20))
    assert summary["returns"] == sim.returns[0].tolist()


def test_a_recorder_that_cannot_write_stops_the_session_loudly(tmp_path):
    full = tmp_path / "full.mcap"
    full.symlink_to("/dev/full")  # a recording whose every write fails: No space left on device
    out = amps("up", "--record", full, "--overwrite", "--episodes", 50, "--session", "full", "--router",
               f"tcp/127.0.0.1:{free_port()}", timeout=90)
    assert out.returncode == 1
    assert "No space left on device" in out.stderr and "service recorder exited with code 5" in out.stderr
    assert "amps up: restart" not in out.stderr  # a disk that is full stays full: not worth a restart
    bad = amps("up", "--record", tmp_path, "--episodes", 2)
    assert bad.returncode == 2 and "is a directory" in bad.stderr


def test_a_burst_of_signals_stops_a_service():
    """SIGTERM after SIGTERM (a launcher and an operator both stopping it) must not hang a service."""
    port = free_port()
    for _ in range(3):
        p = amps_popen("service", "learner", "--session", "sig", "--listen", f"tcp/127.0.0.1:{port}")
        Lines(p.stderr).wait_for("amps.learner INFO up in session sig")  # up, waiting for its peers
        for _ in range(300):
            p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            raise AssertionError("the service hung after a burst of SIGTERMs") from None

def test_a_service_with_another_config_is_refused_by_name(tmp_path):
    """A learner started with --algorithm ps --episodes 40 beside services of the defaults: the
    environment names the settings that differ and the session does not start."""
    procs = {}
    with standalone_router() as (_, bus):
        try:
            procs["recorder"] = amps_popen("service", "recorder", "--session", "mixed", "--record", tmp_path / "m.mcap", *bus)
            for name in ("environment", "attention", "teacher"):
                procs[name] = amps_popen("service", name, "--session", "mixed", *bus)
            procs["learner"] = amps_popen("service", "learner", "--session", "mixed", "--algorithm", "ps", "--episodes", "40",
                                          *bus)
            err = Lines(procs["environment"].stderr)
            codes = {n: p.wait(60) for n, p in procs.items()}
        finally:
            stop_all(procs)
    assert codes["environment"] == 2, codes
    line = err.wait_for("service learner runs another session config")
    assert "algorithm: 'amps' here, 'ps' there" in line and "episodes: 100 here, 40 there" in line, line
    assert all(codes[n] == EXIT_PEER_LEFT for n in ("attention", "teacher", "learner")), codes


def test_a_stalled_session_stops_and_says_what_it_waits_for(tmp_path):
    """The teacher freezes (SIGSTOP) mid-session: within --stall-timeout the services stop, the
    learner naming the feedback it waits for; never a silent hang."""
    port = free_port()
    p = amps_popen("up", "--session", "stall", "--router", f"tcp/127.0.0.1:{port}", "--episodes", 50000,
                   "--stall-timeout", 2, "--record", tmp_path / "s.mcap", "--timeout", 100)
    err = Lines(p.stderr)
    _session_started(port, "stall", err)
    teacher = children(p.pid)["teacher"]
    os.kill(teacher, signal.SIGSTOP)
    try:
        line = err.wait_for("amps.learner ERROR stalled: no step for 2 s")
    finally:
        os.kill(teacher, signal.SIGCONT)
    assert "waiting for the teacher's feedback of episode" in line, line
    p.wait(120)
    assert p.returncode == 1
    assert "stalled" in err.text() and "amps up: error: service" in err.text()


def test_eight_sessions_at_once_lose_nothing(tmp_path):
    """Eight sessions started together on one router: every one exits 0 and its recording is
    complete and verifies (bench/soak.py runs this round after round)."""
    from bench.soak import one_round

    assert one_round(8, 20, tmp_path, 0) == (8, 8, 8)
