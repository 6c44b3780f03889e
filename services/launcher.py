"""`amps up`: an embedded Zenoh router and every service as its own process, for one session."""

from __future__ import annotations

import ctypes
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import zenoh

from amps.nodes import OWNED
from amps.schemas.messages import EpisodeEnd, ServiceReport, SessionConfig, SessionEnd, SessionStart, decode, key_expr
from amps.bus import bus_config, open_session, stop_on_signals
from amps.progress import progress_bar
from amps.services.access import MONITOR, Credentials, write_keys
from amps.services.runtime import EXIT_PEER_LEFT
from amps.services.session import session_argv
from amps.storage import RecordingError, read

CRITICAL_PATH = ("environment", "teacher", "learner")
"""--pin puts these on one CPU: learner -> environment -> teacher -> learner is the step's critical
path. The attention tracker answers the same transition in parallel, so it goes with the recorder
and the router on the other CPU (measured: ~15% faster than pinning all four step-path services)."""
PEER_LISTEN = "tcp/127.0.0.1:0"
STOP_GRACE = 30.0
"""Seconds the children of `amps up` have, together, to stop after SIGTERM (services wait up to
RECORDER_WAIT_STOPPED for the recorder, which then finishes its file)."""


def service_command(name: str, cfg: SessionConfig, record: Path | None = None) -> list[str]:
    """The `amps service NAME ...` command line of a service (session flags only; no bus flags).
    Only the attention service gets the attention settings: swapping the sensor changes no other
    service's command line."""
    others = tuple(f for owner, fields in OWNED.items() if owner != name for f in fields)
    cmd = ["amps", "service", name, *session_argv(cfg, exclude=others)]
    if name == "recorder":
        cmd += ["--record", str(record)]
    return cmd


LAUNCHER_PID = "AMPS_LAUNCHER_PID"
"""Environment variable: the pid of the `amps up` that started this service."""


def die_with_parent() -> None:
    """In a service started by `amps up`: get SIGTERM when the launcher dies (Linux), so no service
    outlives it. Done by the child itself at start, not in a preexec_fn (which Python documents as
    unsafe in a process with threads, as the launcher's Zenoh session has); if the launcher died
    before this ran, the child's parent is no longer it, and the child stops at once."""
    launcher = os.environ.get(LAUNCHER_PID)
    if not launcher:
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the launcher stops its children itself
        return
    if os.getppid() != int(launcher):
        os.kill(os.getpid(), signal.SIGTERM)


def bus_flags(router: str, keys: Credentials | None, name: str) -> list[str]:
    """A service's bus flags: with `keys`, a client of the router with its own credentials (a
    config file only its user can read: the password is never on a command line); else a peer."""
    if keys is None:
        return ["--connect", router, "--listen", PEER_LISTEN]
    return ["--mode", "client", "--connect", router, "--config", str(keys.client(name))]


@dataclass
class Summary:
    """What the launcher heard on the bus."""

    returns: list[float] = field(default_factory=list)
    dropped: int = 0
    steps: int = 0
    start_ns: int = 0
    end_ns: int = 0
    recorded: int = -1
    episodes: range = range(0)
    """The episodes the session plays."""
    episodes_seen: set[int] = field(default_factory=set)
    """One return per episode: a repeated or forged episode end is not counted twice."""
    bar: object = None
    """A progress bar over episodes (tqdm; silent when stderr is not a terminal)."""

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except (msgspec.DecodeError, msgspec.ValidationError):
            return
        match msg:
            case SessionStart():
                self.start_ns = msg.header.stamp_ns
            case EpisodeEnd() if msg.header.episode in self.episodes and msg.header.episode not in self.episodes_seen:
                self.episodes_seen.add(msg.header.episode)
                self.returns.append(msg.ret)
                self.dropped += int(msg.dropped)
                if self.bar is not None:
                    self.bar.update(1)
                    self.bar.set_postfix(ret=f"{msg.ret:.0f}", dropped=self.dropped, refresh=False)
            case SessionEnd():
                self.steps, self.end_ns = msg.steps, msg.header.stamp_ns
            case ServiceReport(service="recorder"):
                self.recorded = msg.recorded


def router(listen: list[str], config_file: Path | None = None) -> int:
    """A standalone Zenoh router (a Python session in router mode) until SIGINT/SIGTERM; with
    `config_file` (`amps keys`), it authenticates and enforces access control."""
    done = threading.Event()
    stop_on_signals(done)
    conf = bus_config([], listen, "router", config_file)
    with open_session(conf):
        secured = " (authentication and access control on)" if config_file else ""
        endpoints = listen or json.loads(conf.get_json("listen/endpoints"))
        if isinstance(endpoints, dict):  # Zenoh's defaults, per mode
            endpoints = endpoints.get("router", [])
        print(f"amps router: listening on {', '.join(endpoints)}{secured}", flush=True)
        while not done.wait(0.2):
            pass
    return 0


def watch_children(procs: dict[str, subprocess.Popen], timeout: float | None) -> str | None:
    """Wait for every child; return None if all ended well, else what went wrong first.

    The first failure is named by when each child exited (a thread waits on each), not by polling
    order; a child that stopped because a peer left (EXIT_PEER_LEFT) is a consequence, not a cause.
    Every child still running afterwards gets SIGTERM, and SIGKILL if it has not stopped STOP_GRACE
    seconds later (one deadline for all: the recorder may need most of it to finish its file)."""
    exits: queue.Queue[tuple[str, int]] = queue.Queue()
    for name, p in procs.items():
        threading.Thread(target=lambda n=name, p=p: exits.put((n, p.wait())), name=f"wait-{name}", daemon=True).start()
    deadline = time.monotonic() + timeout if timeout else None
    running, stopped, failed = set(procs), [], None
    try:
        while running and failed is None:
            try:
                name, code = exits.get(timeout=max(0.0, deadline - time.monotonic()) if deadline else None)
            except queue.Empty:
                failed = f"session did not finish within {timeout:g} s (still running: {', '.join(sorted(running))})"
                break
            running.discard(name)
            if code == EXIT_PEER_LEFT:
                stopped.append(name)
            elif code != 0:
                failed = f"service {name} exited with code {code}"
    except KeyboardInterrupt:
        failed = "interrupted"
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        stop_by = time.monotonic() + STOP_GRACE
        for name, p in procs.items():
            try:
                p.wait(max(0.1, stop_by - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                failed = failed or f"service {name} did not stop within {STOP_GRACE:g} s of SIGTERM and was killed"
    if failed is None and stopped:
        failed = f"service {', '.join(stopped)} stopped because a peer left the session"
    return failed


def read_back(record: Path) -> str | None:
    """What is wrong with a finished session's recording, read back as `amps info` would; None if
    it is whole (finished, and the recorder saw every message each service reported sending)."""
    try:
        rec = read(record)
    except RecordingError as e:
        return f"the recording cannot be read back: {e}"
    if not rec.complete:
        return f"the recording {record} is incomplete ({'; '.join(rec.warnings) or 'the recorder says so'})"
    return None


def up(cfg: SessionConfig, router: str, record: Path | None, json_path: Path | None, pin: bool,
       timeout: float | None = None, external: bool = False, credentials: Path | None = None,
       secure: bool = True) -> int:
    """Run one whole session; return an exit code (non-zero naming a service that died).

    The embedded router authenticates every service and enforces access control with credentials
    made for this session (amps.services.access), in a private folder removed at the end; without
    `secure`, the services are unauthenticated peers. With `external`, `router` names an existing
    router to join instead, with the credentials in folder `credentials` (`amps keys`) if it needs them.
    """
    with tempfile.TemporaryDirectory(prefix="amps-keys-") as private:
        if external:
            keys = Credentials(credentials) if credentials else None
            conf = bus_config([router], [], "client", keys.client(MONITOR)) if keys else bus_config([router], [], "peer")
        else:
            made = write_keys(Path(private), [cfg.session]) if secure else None
            keys = made.session(cfg.session) if made else None
            conf = bus_config([], [router], "router", made.router if made else None)
        return _up(cfg, conf, router, record, json_path, pin, timeout, keys, secured=not external and secure)


def _interrupt(*_) -> None:
    raise KeyboardInterrupt


def _up(cfg: SessionConfig, conf: zenoh.Config, router: str, record: Path | None, json_path: Path | None, pin: bool,
        timeout: float | None, keys: Credentials | None, secured: bool) -> int:
    names = list(cfg.services)
    # Ctrl-C and SIGINT stop the session even where the launcher inherited SIGINT ignored (a shell
    # starts background jobs so): it is the supervisor of its children, and they stop with it.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _interrupt)  # as from a supervisor (docker, systemd): the same clean stop
    summary = Summary(bar=progress_bar(cfg.episodes - cfg.first_episode, f"session {cfg.session}", "episode"),
                      episodes=range(cfg.first_episode, cfg.episodes))
    procs: dict[str, subprocess.Popen] = {}
    cpus = sorted(os.sched_getaffinity(0))
    with open_session(conf) as session:
        if secured:  # the router listens now
            print(f"amps up: session {cfg.session} on {router}, each service authenticated, access controlled; "
                  f"observe with --mode client --connect {router} --config {keys.client(MONITOR)}", file=sys.stderr, flush=True)
        subs = [session.declare_subscriber(key_expr(cfg.session, t), summary.on_sample)
                for t in (SessionStart, EpisodeEnd, SessionEnd)]
        subs.append(session.declare_subscriber(key_expr(cfg.session, ServiceReport, "recorder"), summary.on_sample))
        order = (["recorder"] if "recorder" in names else []) + [n for n in names if n != "recorder"]
        for name in order:
            cmd = service_command(name, cfg, record) + bus_flags(router, keys, name)
            procs[name] = subprocess.Popen([sys.executable, "-m", "amps.cli", *cmd[1:]], stdin=subprocess.DEVNULL,
                                           env={**os.environ, LAUNCHER_PID: str(os.getpid())})
            if pin and len(cpus) >= 2:
                os.sched_setaffinity(procs[name].pid, {cpus[0]} if name in CRITICAL_PATH else set(cpus[1:]))
        if pin and len(cpus) >= 2:
            os.sched_setaffinity(0, set(cpus[1:]))
        failed = watch_children(procs, timeout)
        time.sleep(0.05)
        del subs
    summary.bar.close()
    if failed:
        print(f"amps up: error: {failed}; stopped the other services", file=sys.stderr)
        return 1
    if record is not None:  # exit 0 only for a recording that reads back whole
        problem = read_back(record)
        if problem:
            print(f"amps up: error: {problem}", file=sys.stderr)
            return 1
    elapsed = (summary.end_ns - summary.start_ns) / 1e9 if summary.end_ns > summary.start_ns else float("nan")
    sps = summary.steps / elapsed if elapsed == elapsed and elapsed > 0 else 0.0
    auc = float(sum(summary.returns))
    doc = {
        "session": cfg.session, "algorithm": cfg.algorithm, "schedule": cfg.schedule, "seed": cfg.seed,
        "episodes": len(summary.returns), "returns": summary.returns, "auc": auc, "dropped": summary.dropped,
        "steps": summary.steps, "seconds": elapsed, "steps_per_second": sps,
        "messages_recorded": summary.recorded, "recording": str(record) if record else "",
        "commands": {n: service_command(n, cfg, record) for n in names},
    }
    print(f"session {cfg.session}: {cfg.algorithm} on {cfg.schedule}, seed {cfg.seed}")
    print(f"  episodes {len(summary.returns)}, AUC {auc:.1f}, cups dropped {summary.dropped}")
    print(f"  {summary.steps} steps in {elapsed:.2f} s: {sps:,.0f} steps/s")
    if record:
        print(f"  {summary.recorded} messages recorded to {record} (read back: complete)")
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(doc))
    return 0
