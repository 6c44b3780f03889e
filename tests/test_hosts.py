"""One session over several hosts (#23): network namespaces made by the test (tests/hosts.py), the
router with TLS in one, the environment and the recorder in a second, the learner, the teacher and
the attention tracker in a third, each started by the project's own commands with `amps keys`
credentials; the result is the one-host session's, bit for bit. Then the faults a network brings:
packet loss on every link, a link down for 5 s, delay through a relay. Each session either
finishes identical or stops with one clear line and a recording that says where it ends, and a
resume from it is identical; never a hang past the watchdog."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import Lines, amps
from hosts import PLACES, hosts, why_not
from test_ieeemath import _content
from test_security import make_certificates

from amps.engine.storage import read
from amps.schemas.messages import LaneCheckpoint

ROOT = Path(__file__).resolve().parent.parent
SESSIONS = [f"h{i}" for i in range(8)]
RELAY_PORT = 7448

pytestmark = pytest.mark.skipif(bool(why_not()), reason=why_not() or "")


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """(hosts, folder with certs and keys): a TLS router running in the router host."""
    tmp = tmp_path_factory.mktemp("hosts")
    net = 100 + os.getpid() % 100
    with hosts(f"{os.getpid()}x{os.urandom(2).hex()}", net) as h:
        make_certificates(tmp / "certs", san=f"IP:10.{net}.1.1,IP:10.{net}.2.1,IP:127.0.0.1")
        made = amps("keys", tmp / "keys", *[a for s in SESSIONS for a in ("--session", s)], "--tls", tmp / "certs",
                    "--router-listen", "tls/0.0.0.0:7447")
        assert made.returncode == 0, made.stderr
        router = subprocess.Popen(h.amps("router", "router", "--config", tmp / "keys/router.json5"), stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True, cwd=ROOT)
        try:
            Lines(router.stdout).wait_for("listening on tls/0.0.0.0:7447", timeout=60)  # (and read on: its pipe never fills)
            yield h, tmp
        finally:
            router.terminate()
            router.wait(30)


def endpoint(h, host: str, relayed: bool = False) -> str:
    return f"tls/{h.router_ip(host)}:{RELAY_PORT if relayed else 7447}"


def start(h, tmp: Path, sid: str, flags: list[str], relayed: bool = False) -> dict[str, subprocess.Popen]:
    """The five services of session `sid`, each on its host, each with its own credentials."""
    procs = {}
    for name, host in PLACES.items():
        extra = ["--record", tmp / f"{sid}.mcap"] if name == "recorder" else []
        with open(tmp / f"{sid}-{name}.log", "w") as log:  # a file: a service never blocks on a pipe nobody reads
            procs[name] = subprocess.Popen(
                h.amps(host, "service", name, "--session", sid, "--connect", endpoint(h, host, relayed),
                       "--config", tmp / "keys" / sid / f"{name}.json5", *flags, *extra),
                stdout=subprocess.DEVNULL, stderr=log, text=True, cwd=ROOT)
        procs[name].log = tmp / f"{sid}-{name}.log"
    return procs


def finish(procs: dict[str, subprocess.Popen], timeout: float = 300) -> dict[str, tuple[int, str]]:
    """Each service's (exit code, stderr), every one waited for; past `timeout` (a hang) all are
    killed and the test fails naming the ones that hung."""
    hung = []
    for name, p in procs.items():
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            hung.append(name)
            timeout = 1  # the others have had their time too
    for p in procs.values():
        if p.poll() is None:
            p.kill()
            p.wait()
    out = {name: (p.returncode, p.log.read_text()) for name, p in procs.items()}
    assert not hung, {n: out[n][1][-1500:] for n in hung}
    return out


def one_host(tmp: Path, sid: str, flags: list[str]) -> Path:
    rec = tmp / f"{sid}-one-host.mcap"
    out = amps("up", "--session", sid, "--record", rec, *flags, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return rec


def test_a_session_over_three_hosts_is_the_one_host_session(lab):
    h, tmp = lab
    flags = ["--episodes", "40", "--seed", "3"]
    codes = finish(start(h, tmp, "h0", flags))
    assert {n: c for n, (c, _) in codes.items()} == dict.fromkeys(PLACES, 0), codes
    rec = tmp / "h0.mcap"
    assert read(rec).complete
    assert _content(rec) == _content(one_host(tmp, "h0", flags))


class _Relays:
    """A delaying relay on each of the router's links (in the router host), to its TLS port."""

    def __init__(self, h, delay: float):
        self.procs = [subprocess.Popen(h.cmd("router", sys.executable, str(ROOT / "tests/hosts.py"), "relay", h.router_ip(host),
                                             str(RELAY_PORT), "127.0.0.1", "7447", str(delay)),
                                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                      for host in ("robot", "learner")]
        for p in self.procs:
            Lines(p.stdout).wait_for("relay on", timeout=60)

    def close(self) -> None:
        for p in self.procs:
            p.terminate()
            p.wait(30)


@pytest.mark.parametrize("delay_ms", [10, 50])
def test_delay_on_every_link_changes_nothing_but_the_time(lab, delay_ms):
    h, tmp = lab
    sid = {10: "h1", 50: "h2"}[delay_ms]
    flags = ["--episodes", "6", "--seed", "5"]
    relays = _Relays(h, delay_ms / 1000)
    try:
        codes = finish(start(h, tmp, sid, flags, relayed=True))
    finally:
        relays.close()
    assert {n: c for n, (c, _) in codes.items()} == dict.fromkeys(PLACES, 0), codes
    assert _content(tmp / f"{sid}.mcap") == _content(one_host(tmp, sid, flags))


def _identical_or_resumed(h, tmp: Path, sid: str, flags: list[str], codes: dict) -> str:
    """A session under a fault: finished identical, or stopped with a clear line and a recording
    that says where it ends, and a resume from that is identical. Returns which."""
    rec = tmp / f"{sid}.mcap"
    clean = one_host(tmp, sid, flags)
    if all(c == 0 for c, _ in codes.values()):
        assert read(rec).complete and _content(rec) == _content(clean)
        return "finished identical"
    for name, (c, err) in codes.items():  # every service that stopped says why in one line
        assert c in (0, 3, 4), (name, c, err[-2000:])
        if c:
            assert "left the session" in err or "stalled" in err or "lost" in err, (name, err[-2000:])
    held = read(rec)
    assert not held.complete
    v = amps("replay", "verify", rec)
    assert v.returncode == 3 and "identical for what is recorded" in v.stdout, v.stdout + v.stderr
    # It resumes identical: from the episode after its last checkpoint, the rest of the session.
    episodes = int(flags[flags.index("--episodes") + 1])
    k = max(m.header.episode for m in held.of(LaneCheckpoint)) + 1
    cont = tmp / f"{sid}-cont.mcap"
    out = amps("resume", rec, "--from-episode", k, "--episodes", episodes, "--live", "--record", cont, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    got = {m.header.episode: m.ret[0] for r in (held, read(cont)) for m in r.episode_ends(r.session().config.session)}
    want = {m.header.episode: m.ret[0] for m in read(clean).episode_ends(sid)}
    assert got == want
    return f"stopped at episode {k}; resumed identical"


@pytest.mark.parametrize("loss", [0.01, 0.05])
def test_packet_loss_on_every_link(lab, loss):
    h, tmp = lab
    sid = {0.01: "h3", 0.05: "h4"}[loss]
    flags = ["--episodes", "30", "--seed", "7"]
    for host in ("robot", "learner"):
        h.loss(host, loss)
    try:
        codes = finish(start(h, tmp, sid, flags))
    finally:
        for host in ("robot", "learner"):
            subprocess.run(h.cmd(host, "iptables", "-F"), check=True)
    assert _identical_or_resumed(h, tmp, sid, flags, codes) == "finished identical"


@pytest.mark.parametrize("seconds, expected", [(5, "finished identical"), (None, "resumed identical")], ids=["5 s", "until stopped"])
def test_a_link_down_mid_session(lab, seconds, expected):
    """5 s: TCP and Zenoh's lease (10 s) ride it out. Down until the services stop: past the lease,
    each side sees the other leave; every service stops naming who left, the recording says where
    it ends, and a resume from it gives the session's every return."""
    h, tmp = lab
    sid = {5: "h5", None: "h6"}[seconds]
    flags = ["--episodes", "400", "--seed", "9"]  # seconds of steps after episode 20: the link goes down mid-session
    watch = subprocess.Popen(h.cmd("robot", sys.executable, str(ROOT / "tests/hosts.py"), "watch", endpoint(h, "robot"),
                                   str(tmp / "keys" / sid / "monitor.json5"), f"amps/{sid}/environment/lane_episode_end"),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    seen = Lines(watch.stdout)
    procs = {}
    try:
        seen.wait_for("watching", timeout=60)
        procs = start(h, tmp, sid, flags)
        seen.wait_for("episode 20", timeout=120)
        h.link("learner", up=False)
        try:
            if seconds is None:  # down until every service has stopped (each sees the other side leave)
                codes = finish(procs)
            else:  # the fault itself, shorter than the lease: no event ends it, its length is the test
                time.sleep(seconds)
        finally:
            h.link("learner", up=True)
        if seconds is not None:
            codes = finish(procs)
    finally:
        watch.terminate()
        watch.wait(30)
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    what = _identical_or_resumed(h, tmp, sid, flags, codes)
    assert what.endswith(expected), what
