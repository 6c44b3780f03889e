"""Only the session's own services speak on its bus (#12 item 1): Zenoh's user/password
authentication and access control on the router, per service (amps.services.access).

The attack is the one that rewrote learning on an open bus: feedback +1 for every step of every
episode, put again and again from before the session starts until it ends. Each test runs the
attack on a secured bus and checks that learning equals the clean run and nothing reached the
recording; the control runs the same attack on an open bus and sees it get in."""

from __future__ import annotations

import json
import os
import signal
import stat
from pathlib import Path

import pytest
import zenoh
from helpers import Lines, Listener, amps, amps_popen, children, free_port, stop_all, wait_exit

from amps.core.simulation import Condition, SimConfig, simulate
from amps.engine.bus import bus_config
from amps.engine.storage import read
from amps.schemas.messages import Header, LaneEpisodeEnd, LaneFeedback, encode
from amps.services.access import IDENTITIES, publishes, subscribes
from bench.attack import Intruder, another_login, forged_in

EPISODES, SEED = 40, 3


def clean_returns(episodes: int = EPISODES) -> list[float]:
    return simulate([Condition("amps", "two-sessions")], [0], SimConfig(seed=SEED, episodes=episodes)).returns[0].tolist()


def _finish(p, err: Lines, intruder: Intruder, ok: bool = True) -> None:
    p.wait(120)
    intruder.close()
    assert p.returncode == 0 or not ok, err.text()[-3000:]
    assert intruder.puts >= len(intruder.forged), "the attack did not run"


def test_an_outsider_without_credentials_gets_nothing_in_and_nothing_out(tmp_path):
    port, rec, sid = free_port(), tmp_path / "s.mcap", "secure"
    endpoint = f"tcp/127.0.0.1:{port}"
    p = amps_popen("up", "--session", sid, "--router", endpoint, "--episodes", EPISODES, "--seed", SEED,
                   "--record", rec, "--json", tmp_path / "s.json", "--timeout", 100)
    err = Lines(p.stderr)
    try:
        err.wait_for("amps up: session", "observe with")  # the router listens
        with pytest.raises(zenoh.ZError):  # a client without credentials is refused at once
            zenoh.open(bus_config([endpoint], [], "client"))
        # A peer opens on its own, but the router refuses its link: it hears only itself.
        intruder = Intruder(bus_config([endpoint], ["tcp/127.0.0.1:0"], "peer"), sid, EPISODES, (f"amps/{sid}/**",))
        _finish(p, err, intruder)
    finally:
        stop_all({"up": p})
    assert intruder.heard == {f"amps/{sid}/**": 0}
    recording = read(rec)
    assert recording.complete and recording.strays == 0 and forged_in(rec) == 0
    assert recording.returns(sid) == clean_returns()


def test_a_service_cannot_speak_for_another(tmp_path):
    """On a router of `amps keys`: an intruder holding the attention service's own credentials (a
    second login: the same user, another Zenoh id) hears nothing, and its feedback reaches nobody."""
    keys, sid, port = tmp_path / "keys", "shared", free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    made = amps("keys", keys, "--session", sid)
    assert made.returncode == 0, made.stderr
    assert stat.S_IMODE(os.stat(keys).st_mode) == 0o700
    assert all(stat.S_IMODE(os.stat(f).st_mode) == 0o600 for f in keys.rglob("*") if f.is_file())
    assert {f.stem for f in (keys / sid).iterdir()} == set(IDENTITIES)
    procs = {"router": amps_popen("router", "--config", keys / "router.json5", "--listen", endpoint)}
    try:
        assert "authentication and access control on" in procs["router"].stdout.readline()
        procs["up"] = p = amps_popen("up", "--connect", endpoint, "--credentials", keys / sid, "--session", sid,
                                     "--episodes", EPISODES, "--seed", SEED, "--record", tmp_path / "s.mcap", "--timeout", 100)
        err = Lines(p.stderr)
        consumed, action = f"amps/{sid}/environment/lane_observation", f"amps/{sid}/learner/lane_action"
        intruder = Intruder(another_login(endpoint, keys / sid / "attention.json5"), sid, EPISODES, (consumed, action))
        _finish(p, err, intruder)
    finally:
        stop_all(procs)
    assert intruder.heard == {consumed: 0, action: 0}, intruder.heard
    recording = read(tmp_path / "s.mcap")
    assert recording.complete and recording.strays == 0 and forged_in(tmp_path / "s.mcap") == 0
    assert recording.returns(sid) == clean_returns()


def test_on_an_open_bus_the_same_attack_gets_in(tmp_path):
    """The control: without authentication (`--open-bus`) the same intruder hears the session and its
    forged feedback reaches the session's subscribers; feedback forged for the step the learner waits
    on is taken for the teacher's (nothing on an open bus tells them apart), so the session goes wrong."""
    port, rec, sid = free_port(), tmp_path / "o.mcap", "open"
    endpoint = f"tcp/127.0.0.1:{port}"
    # A session that lasts until the forged feedback is on the bus (one of 40 episodes could end
    # before the intruder's round: nothing forged to find), and a few episodes more, then is stopped.
    p = amps_popen("up", "--session", sid, "--router", endpoint, "--open-bus", "--episodes", 50000, "--seed", SEED,
                   "--record", rec, "--timeout", 100)
    err = Lines(p.stderr)
    intruder = None
    try:
        err.wait_for("amps.recorder INFO recording session open")  # the router listens (services start after it)
        # The test listens as a client, as the services do: it hears what the router routes to them
        # (a peer would also be a direct route from the intruder, a peer too).
        with Listener(endpoint, [f"amps/{sid}/teacher/lane_feedback", f"amps/{sid}/environment/lane_episode_end"], client=True) as bus:
            intruder = Intruder(bus_config([endpoint], ["tcp/127.0.0.1:0"], "peer"), sid, EPISODES, (f"amps/{sid}/**",), once=True)
            at = bus.wait_index(lambda m: isinstance(m, LaneFeedback) and m.header.stamp_ns == 0)  # forged: no publisher stamped it
            later = max((m.header.episode for m in bus.heard[:at] if isinstance(m, LaneEpisodeEnd)), default=0) + 3
            # Two ways for it to go wrong, by timing: forged feedback that reaches the learner while
            # it waits on a step is taken, and the session learns from it and goes on (stopped here
            # a few episodes later); or the learner, answered by the intruder, moves on past the
            # teacher, whose next inputs are then beyond its window, and the session stalls.
            went_on = False
            for _ in range(600):  # 0.1 s waits on either event: 60 s
                if p.poll() is not None:
                    break
                try:
                    bus.wait_index(lambda m: isinstance(m, LaneEpisodeEnd) and m.header.episode >= later, 0.1, since=at)
                    went_on = True
                    break
                except AssertionError:
                    pass
            else:
                raise AssertionError(f"the session neither went on nor stalled within 60 s; the forged feedback came at "
                                     f"{at}, before episode {later - 3}:\n" + "".join(err.lines[-40:]))

            def forged_heard() -> int:
                return sum(1 for m in bus.heard if isinstance(m, LaneFeedback) and m.header.stamp_ns == 0)

            with bus.cond:  # the rest of the round (it may still be on its way)
                bus.cond.wait_for(lambda: forged_heard() >= len(intruder.forged), 60)
                forged = forged_heard()
        if went_on:
            p.send_signal(signal.SIGINT)
        _finish(p, err, intruder, ok=False)
        assert went_on or "(it stalled: --stall-timeout)" in err.text(), err.text()[-3000:]
    finally:
        stop_all({"up": p})
        if intruder is not None:  # (a test that failed must not leave a Zenoh session open: pytest would not exit)
            intruder.close()
    assert intruder.heard[f"amps/{sid}/**"] > 0
    # The whole round reached the session through its router, as it reaches the learner (this test
    # hears as a client of the router, as every service does); the secured tests above see none.
    assert forged == len(intruder.forged), (forged, len(intruder.forged))
    # The recorder, a client like the others, usually holds it too (then as strays); under load it
    # was seen to lack the whole round (3 runs in 20 beside two busy loops; not understood yet), so
    # the file is only read here.
    read(rec)


def test_passwords_are_never_on_a_command_line_or_readable_by_others(tmp_path):
    port = free_port()
    p = amps_popen("up", "--session", "pw", "--router", f"tcp/127.0.0.1:{port}", "--episodes", 50000,
                   "--record", tmp_path / "pw.mcap", "--timeout", 100)
    err = Lines(p.stderr)
    try:
        line = err.wait_for("amps up: session", "observe with")
        folder = Path(line.split("--config ")[1].split()[0]).parent
        passwords = [ln.split(":", 1)[1].strip() for ln in (folder.parent / "users.txt").read_text().splitlines()]
        assert len(passwords) == len(IDENTITIES)
        assert stat.S_IMODE(os.stat(folder.parent).st_mode) == 0o700
        assert all(stat.S_IMODE(os.stat(f).st_mode) == 0o600 for f in folder.parent.rglob("*") if f.is_file())
        err.wait_for("amps.recorder INFO recording session pw")
        for name in ("environment", "attention", "teacher", "learner"):
            err.wait_for(f"amps.{name} INFO up in session pw")
        services = children(p.pid)
        assert len(services) == 5, services
        for pid in [p.pid, *services.values()]:
            argv = Path(f"/proc/{pid}/cmdline").read_text()
            assert not any(pw in argv for pw in passwords), argv
    finally:
        p.terminate()
        p.wait(60)
        stop_all({"up": p})
    assert not folder.parent.exists(), "amps up leaves no credentials behind"
    assert wait_exit(services.values()) == []


def test_the_rules_follow_the_nodes():
    """Each service may put on its own keys only, and subscribe to what its node consumes."""
    for name in ("environment", "attention", "teacher", "learner", "recorder"):
        assert all(k.startswith(f"amps/s/{name}/") for k in publishes("s", name))
    assert "amps/s/teacher/lane_feedback" in subscribes("s", "learner")
    assert "amps/s/teacher/lane_feedback" not in subscribes("s", "attention")
    assert publishes("s", "monitor") == []


def make_certificates(folder: Path, san: str = "DNS:localhost,IP:127.0.0.1") -> None:
    """The README's openssl commands ("Across hosts"): a CA, and a router certificate it signs."""
    import subprocess

    folder.mkdir()

    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=folder, check=True, capture_output=True)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "365",
        "-subj", "/CN=AMPS CA")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "router-key.pem", "-out", "router.csr", "-subj", "/CN=localhost")
    (folder / "san.cnf").write_text(f"subjectAltName={san}\n")
    run("x509", "-req", "-in", "router.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem", "-CAcreateserial", "-out", "router.pem",
        "-days", "365", "-extfile", "san.cnf")


def test_a_session_across_hosts_runs_over_tls(tmp_path):
    """`amps keys --tls`: the router serves TLS only; a client that does not trust its CA cannot
    connect; the session's own services can, authenticated, and it runs whole."""
    make_certificates(tmp_path / "certs")
    port = free_port()
    endpoint = f"tls/localhost:{port}"
    made = amps("keys", tmp_path / "keys", "--session", "far", "--tls", tmp_path / "certs", "--router-listen", endpoint)
    assert made.returncode == 0, made.stderr
    procs = {"router": amps_popen("router", "--config", tmp_path / "keys/router.json5")}
    try:
        assert f"listening on {endpoint}" in procs["router"].stdout.readline()
        with pytest.raises(zenoh.ZError):  # TLS, but without the CA: the router's certificate is not trusted
            zenoh.open(bus_config([endpoint], [], "client"))
        with pytest.raises(zenoh.ZError):  # plain TCP to a TLS endpoint
            zenoh.open(bus_config([f"tcp/127.0.0.1:{port}"], [], "client", tmp_path / "keys/far/monitor.json5"))
        out = amps("up", "--connect", endpoint, "--credentials", tmp_path / "keys/far", "--session", "far",
                   "--episodes", 20, "--record", tmp_path / "far.mcap", "--timeout", 90, timeout=120)
    finally:
        stop_all(procs)
    assert out.returncode == 0, out.stderr[-3000:]
    assert read(tmp_path / "far.mcap").complete


def test_a_forged_session_end_ends_nothing(tmp_path):
    """On an open bus (on a secured one no other login gets a message in: see below), a session end
    before the last episode is not this session's: every service drops it by the protocol's own
    check, the recorder records it as a stray (it came from no login of the environment), and
    all keep going: the file is complete."""
    from amps.schemas.messages import SessionEnd

    sid, port = "ends", free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    # Long enough that the forged end, put once the first checkpoint is heard, comes before the real
    # one however loaded the machine (40 episodes could all end before it), yet a session that ends.
    episodes = 400
    p = amps_popen("up", "--router", endpoint, "--open-bus", "--session", sid, "--episodes", episodes, "--seed", SEED,
                   "--record", tmp_path / "e.mcap", "--timeout", 300, "--restart", 0)
    err = Lines(p.stderr)
    try:
        err.wait_for("amps.recorder INFO recording session ends")  # the router listens (services start after it)
        with Listener(endpoint, f"amps/{sid}/learner/lane_checkpoint") as bus:
            bus.wait_for(lambda m: True)
            end = SessionEnd(header=Header(session=sid, run=0, episode=0, step=0), episodes=episodes, steps=1)
            bus.session.put(f"amps/{sid}/environment/session_end", encode(end))
            err.wait_for("a SessionEnd on environment's key from an unattributed sender", "recorded as a stray", timeout=120)
            p.wait(300)
    finally:
        stop_all({"up": p})
    assert p.returncode == 0, err.text()[-3000:]
    for name in ("attention", "teacher", "learner"):
        assert "dropped 1 inputs" in err.wait_for(f"amps.{name} INFO finished"), name
    recording = read(tmp_path / "e.mcap")
    assert recording.complete and recording.returns(sid) == clean_returns(episodes)


def _forgeries(sid: str, checkpoint, episodes: int) -> list[tuple[str, object]]:
    """What a second login of a service puts, key and message: a checkpoint of the learner for an
    episode before the last (from a real one: only its episode and Q differ), a report of the
    attention service that it sent nothing, and on the teacher's key a report that claims to be
    the learner's."""
    import msgspec

    from amps.schemas.messages import ServiceReport

    h = Header(session=sid, run=0, episode=-1, step=-1)
    forged = msgspec.structs.replace(checkpoint, q=[v + 1.0 for v in checkpoint.q], next_episode=episodes - 1,
                                     header=msgspec.structs.replace(checkpoint.header, episode=episodes - 2))
    return [(f"amps/{sid}/learner/lane_checkpoint", forged),
            (f"amps/{sid}/attention/report", ServiceReport(header=h, service="attention", sent={}, dropped=0)),
            (f"amps/{sid}/teacher/report", ServiceReport(header=h, service="learner", sent={}, dropped=0))]


def _logins(path: Path) -> dict[str, int]:
    """Messages of a recording per login its channels name (the raw file: what the recorder wrote)."""
    from collections import Counter

    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return dict(Counter(ch.metadata.get("login", "") for _, ch, _ in make_reader(f).iter_messages(log_time_order=False)))


def test_a_second_login_with_a_services_own_credentials_gets_nothing_in(tmp_path):
    """#25 item 2, on a router of `amps keys`: each service's identity is one user *and* one Zenoh
    session id. The learner's own file opened again while the learner runs is refused by Zenoh (one
    session per id); the same credentials under another id are denied everything: a forged
    checkpoint and reports reach no one, the recording holds only the session's own logins and
    equals the clean run."""
    from amps.services.runtime import Outbox

    keys, sid, port = tmp_path / "keys", "twice", free_port()
    endpoint, episodes = f"tcp/127.0.0.1:{port}", 200
    assert amps("keys", keys, "--session", sid).returncode == 0
    procs = {"router": amps_popen("router", "--config", keys / "router.json5", "--listen", endpoint)}
    try:
        assert "listening" in procs["router"].stdout.readline()
        procs["up"] = p = amps_popen("up", "--connect", endpoint, "--credentials", keys / sid, "--session", sid,
                                     "--episodes", episodes, "--seed", SEED, "--record", tmp_path / "t.mcap", "--timeout", 300)
        err = Lines(p.stderr)
        with Listener(endpoint, f"amps/{sid}/learner/lane_checkpoint", config=keys / sid / "monitor.json5") as bus:
            first = bus.wait_for(lambda m: True)  # the learner is connected
            with pytest.raises(zenoh.ZError):  # the learner's own file, its id included: one session per id
                zenoh.open(bus_config([endpoint], [], None, keys / sid / "learner.json5"))
            for name, z in (("learner", another_login(endpoint, keys / sid / "learner.json5")),
                            ("attention", another_login(endpoint, keys / sid / "attention.json5")),
                            ("teacher", another_login(endpoint, keys / sid / "teacher.json5"))):
                with zenoh.open(z) as s:
                    out = Outbox(s, sid, name)
                    for key, msg in _forgeries(sid, first, episodes):
                        if key.split("/")[2] == name:
                            out.publish(msg)
            p.wait(300)
    finally:
        stop_all(procs)
    assert p.returncode == 0, err.text()[-3000:]
    rec = read(tmp_path / "t.mcap")
    logins = rec.session(sid).logins
    assert set(logins) == {"environment", "attention", "teacher", "learner"}
    assert set(_logins(tmp_path / "t.mcap")) == set(logins.values()), "only the session's own logins were recorded"
    assert rec.complete and rec.strays == 0 and not rec.contested
    assert rec.returns(sid) == clean_returns(episodes)
    for name in logins:  # each bound to the id of its file: the router's rules are that id's alone
        assert json.loads((keys / sid / f"{name}.json5").read_text())["id"] == logins[name]


def test_on_an_open_bus_another_logins_messages_are_recorded_strays(tmp_path):
    """#25 item 2, the control: on an open bus anyone may put on a service's key, and the forgeries
    of the test above get to the recorder. Each is recorded on a channel of the login it came from,
    counted as a stray and used by nothing: the report claiming the attention service sent nothing
    does not make the recording incomplete (it was: 0 steps, "identical"), the report on the
    teacher's key that names the learner files nothing under the learner, the forged checkpoint is
    not the learner's (no reader or restart sees it), and verify checks the whole session."""
    from amps.services.runtime import Outbox

    sid, port, episodes = "strays", free_port(), 600
    endpoint = f"tcp/127.0.0.1:{port}"
    p = amps_popen("up", "--router", endpoint, "--open-bus", "--session", sid, "--episodes", episodes, "--seed", SEED,
                   "--record", tmp_path / "s.mcap", "--timeout", 300, "--restart", 0)
    err = Lines(p.stderr)
    try:
        err.wait_for("amps.recorder INFO recording session strays")
        with Listener(endpoint, f"amps/{sid}/learner/lane_checkpoint") as bus:
            first = bus.wait_for(lambda m: True)
            forged = _forgeries(sid, first, episodes)
            for key, msg in forged:  # one session of the intruder's, speaking for all three
                Outbox(bus.session, sid, key.split("/")[2]).publish(msg)
            err.wait_count("recorded as a stray", len(forged), timeout=120)
            p.wait(300)
    finally:
        stop_all({"up": p})
    assert p.returncode == 0, err.text()[-3000:]
    rec = read(tmp_path / "s.mcap")
    logins = rec.session(sid).logins
    raw = _logins(tmp_path / "s.mcap")
    intruder = set(raw) - set(logins.values())
    assert len(intruder) == 1 and raw[intruder.pop()] == 3, raw
    assert rec.complete and rec.strays == 3 and not rec.contested
    assert sorted(rec.checkpoints(sid)) == list(range(episodes))
    assert rec.checkpoints(sid)[episodes - 2].q != forged[0][1].q  # the learner's own, not the forgery
    assert rec.returns(sid) == clean_returns(episodes)
    out = amps("replay", "verify", tmp_path / "s.mcap")
    assert out.returncode == 0 and out.stdout.startswith("identical:"), out.stdout + out.stderr


def test_credentials_left_by_a_killed_amps_up_are_removed(tmp_path):
    import subprocess
    import tempfile

    gone = subprocess.Popen(["true"])
    gone.wait()
    stale = Path(tempfile.gettempdir()) / f"amps-keys-{gone.pid}-test"
    (stale / "s").mkdir(parents=True)
    (stale / "users.txt").write_text("teacher@s:secret\n")
    out = amps("up", "--session", "tidy", "--router", f"tcp/127.0.0.1:{free_port()}", "--episodes", 3,
               "--record", tmp_path / "t.mcap")
    assert out.returncode == 0, out.stderr[-2000:]
    assert not stale.exists()


# --- #25 item 3: a router that idle sockets cannot block ---

IDLE = 500
"""Idle TCP connections an attacker holds open on the router (no credentials needed to make them)."""


def _idle(port: int) -> list:
    import socket

    return [socket.create_connection(("127.0.0.1", port)) for _ in range(IDLE)]


def test_a_secured_router_held_by_idle_sockets_still_takes_a_session(tmp_path):
    """500 idle connections held on a shared secured router (`amps keys`, `amps router`): a session
    still joins it and runs whole (Zenoh's limits for links that never finish their handshake:
    amps.engine.bus.ROUTER_LIMITS; with Zenoh's defaults, 100 pending links, it failed at once)."""
    keys, sid, port = tmp_path / "keys", "flood", free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    assert amps("keys", keys, "--session", sid).returncode == 0
    procs = {"router": amps_popen("router", "--config", keys / "router.json5", "--listen", endpoint)}
    held = []
    try:
        assert "authentication and access control on" in procs["router"].stdout.readline()
        held = _idle(port)
        out = amps("up", "--connect", endpoint, "--credentials", keys / sid, "--session", sid, "--episodes", 20, "--seed", SEED,
                   "--record", tmp_path / "s.mcap", "--timeout", 100, timeout=150)
        assert out.returncode == 0, out.stderr[-2000:]
    finally:
        for s in held:
            s.close()
        stop_all(procs)
    rec = read(tmp_path / "s.mcap")
    assert rec.complete and rec.returns(sid) == simulate([Condition("amps", "two-sessions")], [0],
                                                         SimConfig(seed=SEED, episodes=20)).returns[0].tolist()


def test_a_crashed_service_reconnects_to_the_embedded_router_through_idle_sockets(tmp_path):
    """500 idle connections held on `amps up`'s embedded router, then the learner killed: its restart
    reconnects, and the session ends as if nothing had happened (150 episodes: the kill comes at
    episode 2 or soon after, well before the end)."""
    import json

    from helpers import observer

    port, rec, js = free_port(), tmp_path / "rc.mcap", tmp_path / "rc.json"
    p = amps_popen("up", "--session", "rc", "--router", f"tcp/127.0.0.1:{port}", "--episodes", 150, "--seed", SEED,
                   "--record", rec, "--json", js, "--timeout", 150)
    err = Lines(p.stderr)
    held = []
    try:
        with observer(err, port, ["amps/rc/environment/lane_episode_end"]) as bus:
            bus.wait_index(lambda m: isinstance(m, LaneEpisodeEnd) and m.header.episode >= 2)
            held = _idle(port)
            os.kill(children(p.pid)["learner"], signal.SIGKILL)
        p.wait(150)
    finally:
        for s in held:
            s.close()
        stop_all({"up": p})
    assert p.returncode == 0, err.text()[-3000:]
    assert "restart 1: continuing the session from episode" in err.text()
    clean = simulate([Condition("amps", "two-sessions")], [0], SimConfig(seed=SEED, episodes=150)).returns[0].tolist()
    assert json.loads(js.read_text())["returns"] == clean
