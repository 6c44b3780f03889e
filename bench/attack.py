"""Attack a session as #12 did, and count what got in.

    .venv/bin/python bench/attack.py [--episodes 300]

Three rounds against `amps up --episodes N` (seed 0), each flooding feedback +1 for every step of
every episode from before the session starts to its end (the attack that rewrote learning on the
open bus): an outsider without credentials (a peer: a client is refused at once); an insider with
the attention service's own credentials, a second login of it (a router of `amps keys`); and the same outsider on
`--open-bus`, the control. Prints, per round: feedback forged, what the intruder heard, strays in
the recording, and whether learning equals the clean run. Then kills each service with SIGKILL at
a random episode and says whether the recovered session equals the clean run.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import zenoh  # noqa: E402

from amps.core.simulation import Condition, SimConfig, simulate  # noqa: E402
from amps.engine.bus import bus_config  # noqa: E402
from amps.engine.storage import decode_recorded, read  # noqa: E402
from amps.schemas.messages import Header, LaneEpisodeEnd, LaneFeedback, ServiceReport, decode, encode  # noqa: E402
from amps.services.launcher import service_pids  # noqa: E402

AMPS = [sys.executable, "-m", "amps.cli"]


class Intruder:
    """A Zenoh session that counts what it hears on `listen` keys and floods forged feedback (+1 for
    each of `episodes` x 20 steps) on session `sid` until stopped; with `once`, one round of it, after
    it first hears something."""

    def __init__(self, conf: zenoh.Config, sid: str, episodes: int, listen: tuple[str, ...] = (), once: bool = False):
        self.session = zenoh.open(conf)
        self.heard: dict[str, int] = {k: 0 for k in listen}
        self.first = threading.Event()
        self.subs = [self.session.declare_subscriber(k, lambda s, k=k: self._count(k)) for k in listen]
        self.forged = [encode(LaneFeedback(header=Header(session=sid, run=0, episode=e, step=s), lanes=[0], value=[1]))
                       for e in range(episodes) for s in range(20)]
        self.puts = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._flood, args=(f"amps/{sid}/teacher/lane_feedback", once), daemon=True)
        self.thread.start()

    def _count(self, key: str) -> None:
        self.heard[key] += 1
        self.first.set()

    def _flood(self, key: str, once: bool) -> None:
        # It hears others only; and it blocks, as the services' publishers do, rather than being
        # dropped where a link is congested (a lagging recorder's: a burst put with the default,
        # droppable, could reach the teacher's subscribers and not the recording).
        pub = self.session.declare_publisher(key, allowed_destination=zenoh.Locality.REMOTE,
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        if once:  # one round, once it hears the session and a subscriber of its key is known (else the puts go nowhere)
            matched = threading.Event()
            listener = pub.declare_matching_listener(lambda status: matched.set() if status.matching else None)
            if pub.matching_status.matching:
                matched.set()
            while not ((self.first.is_set() and matched.wait(0.1)) or self.stop.is_set()):
                self.first.wait(0.1)
            listener.undeclare()
        while not self.stop.is_set():
            for data in self.forged:
                pub.put(data)
                self.puts += 1
            if once:
                return

    def close(self) -> None:
        """Stop and close (again: nothing)."""
        if self.stop.is_set():
            return
        self.stop.set()
        self.thread.join(30)
        self.session.close()


def another_login(endpoint: str, path: Path) -> zenoh.Config:
    """A client config of `path` (one service's file of `amps keys`) as a second login would use it:
    the same user and password, another Zenoh session id (with the file's own id, Zenoh refuses
    the open while the service is connected)."""
    from amps.services.access import zenoh_id

    conf = bus_config([endpoint], [], None, path)
    conf.insert_json5("id", json.dumps(zenoh_id()))
    return conf


def forged_in(rec: Path) -> int:
    """Feedback messages in a recording beyond what the teacher reported sending."""
    from mcap.reader import make_reader

    with open(rec, "rb") as f:
        msgs = [(ch.topic, decode_recorded(ch.topic, m.data)) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    sent = next(m for _, m in msgs if isinstance(m, ServiceReport) and m.service == "teacher").sent
    keys = {t for t, _ in msgs if t.endswith("/teacher/lane_feedback")}  # the teacher may have sent none (stopped early)
    return sum(1 for t, _ in msgs if t in keys) - sum(sent.get(k, 0) for k in keys)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_line(stream, text: str) -> str:
    for line in stream:
        if text in line:
            return line
    raise RuntimeError(f"no line with {text!r}")


def attack(kind: str, episodes: int, folder: Path) -> dict:
    port, sid = free_port(), kind
    endpoint = f"tcp/127.0.0.1:{port}"
    rec, js = folder / f"{kind}.mcap", folder / f"{kind}.json"
    common = ["--session", sid, "--episodes", str(episodes), "--seed", "0", "--record", str(rec), "--json", str(js),
              "--timeout", "300"]
    router = None
    if kind == "insider":
        keys = folder / "keys"
        subprocess.run([*AMPS, "keys", str(keys), "--session", sid], check=True, stdout=subprocess.DEVNULL)
        router = subprocess.Popen([*AMPS, "router", "--config", str(keys / "router.json5"), "--listen", endpoint],
                                  stdout=subprocess.PIPE, text=True)
        router.stdout.readline()
        p = subprocess.Popen([*AMPS, "up", "--connect", endpoint, "--credentials", str(keys / sid), *common],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True)
        conf = another_login(endpoint, keys / sid / "attention.json5")
        listen = (f"amps/{sid}/environment/lane_observation", f"amps/{sid}/learner/lane_action")
    else:
        extra = ["--open-bus"] if kind == "open-bus" else []
        p = subprocess.Popen([*AMPS, "up", "--router", endpoint, *extra, *common], stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
        if kind == "outsider":
            wait_line(p.stderr, "observe with")
        threading.Thread(target=lambda: [None for _ in p.stderr], daemon=True).start()
        conf = bus_config([endpoint], ["tcp/127.0.0.1:0"], "peer")
        listen = (f"amps/{sid}/**",)
    intruder = Intruder(conf, sid, episodes, listen, once=kind == "open-bus")
    code = p.wait(600)
    intruder.close()
    if router:
        router.send_signal(signal.SIGINT)
        router.wait(30)
    out = {"kind": kind, "exit": code, "forged": intruder.puts, "heard": intruder.heard}
    try:
        recording = read(rec)
        clean = simulate([Condition("amps", "two-sessions")], [0], SimConfig(seed=0, episodes=episodes)).returns[0].tolist()
        out.update(strays=recording.strays, forged_recorded=forged_in(rec),
                   identical=recording.returns(sid) == clean)
    except Exception as e:  # the control may end badly: say how
        out.update(error=str(e).splitlines()[0])
    return out


def kill(victim: str, episodes: int, folder: Path) -> dict:
    at = random.Random(victim).randrange(2, max(3, episodes // 2))
    port, sid = free_port(), f"kill-{victim}"
    endpoint = f"tcp/127.0.0.1:{port}"
    js = folder / f"{sid}.json"
    p = subprocess.Popen([*AMPS, "up", "--session", sid, "--router", endpoint, "--episodes", str(episodes), "--seed", "0",
                          "--record", str(folder / f"{sid}.mcap"), "--json", str(js), "--timeout", "300"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    line = wait_line(p.stderr, "observe with")
    threading.Thread(target=lambda: [None for _ in p.stderr], daemon=True).start()
    seen = threading.Event()

    def on_end(sample) -> None:
        m = decode(sample.payload.to_bytes())
        if isinstance(m, LaneEpisodeEnd) and m.header.episode >= at:
            seen.set()

    with zenoh.open(bus_config([endpoint], [], "client", Path(line.split("--config ")[1].split()[0]))) as z:
        sub = z.declare_subscriber(f"amps/{sid}/environment/lane_episode_end", on_end)
        seen.wait(300)
        os.kill(service_pids(p.pid)[victim], signal.SIGKILL)  # forked services are named amps-NAME, not `service NAME`
        code = p.wait(600)
        sub.undeclare()
    doc = json.loads(js.read_text()) if js.exists() else {}
    clean = simulate([Condition("amps", "two-sessions")], [0], SimConfig(seed=0, episodes=episodes)).returns[0].tolist()
    return {"victim": victim, "after_episode": at, "exit": code, "restarts": len(doc.get("restarts", [])),
            "identical": doc.get("returns") == clean}


def main() -> None:
    ap = argparse.ArgumentParser(description="Attack a session and kill its services; count what got in.")
    ap.add_argument("--episodes", type=int, default=300)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        for kind in ("outsider", "insider", "open-bus"):
            r = attack(kind, args.episodes, Path(d))
            print(json.dumps(r), flush=True)
        for victim in ("environment", "attention", "teacher", "learner", "recorder"):
            print(json.dumps(kill(victim, args.episodes, Path(d))), flush=True)


if __name__ == "__main__":
    main()
