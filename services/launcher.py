"""`amps up`: an embedded Zenoh router and every service as its own process, for one session."""

from __future__ import annotations

import ctypes
import enum
import gc
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
import zenoh

from amps.core.progress import progress_bar
from amps.engine.bus import (
    BusError,
    bus_config,
    clients_only,
    open_session,
    raise_open_files,
    refused,
    stop_on_signals,
    zenoh_started,
)
from amps.engine.cores import conditions_of
from amps.engine.flags import DEFAULT_ROUTER
from amps.engine.nodes import continuation, lane_count
from amps.engine.storage import RecordingError, read
from amps.engine.topology import SERVICES, TOPOLOGY
from amps.schemas.messages import (
    LaneEpisodeEnd,
    SessionConfig,
    SessionEnd,
    SessionStart,
    decode,
    key_expr,
)
from amps.services.access import MONITOR, Credentials, write_keys
from amps.services.cli import leave, run_service
from amps.services.runtime import (
    EXIT_CANNOT_WRITE,
    EXIT_INTERRUPTED,
    EXIT_PEER_LEFT,
    EXIT_STALLED,
    LAUNCHER_PID,
    die_with_parent,
    login_of,
)
from amps.services.session import session_argv

PEER_LISTEN = "tcp/127.0.0.1:0"
STOP_GRACE = 30.0
"""Seconds the children of `amps up` have, together, to stop after SIGTERM (services wait up to
RECORDER_WAIT_STOPPED for the recorder, which then finishes its file)."""


def service_command(name: str, cfg: SessionConfig, record: Path | None = None) -> list[str]:
    """The `amps service NAME ...` command line of a service (session flags only; no bus flags).
    Only the attention service gets the attention settings: swapping the sensor changes no other
    service's command line."""
    others = tuple(f for owner, s in TOPOLOGY.items() if owner != name for f in s.owns)
    cmd = ["amps", "service", name, *session_argv(cfg, exclude=others)]
    if name == "recorder":
        cmd += ["--record", str(record)]
    return cmd


def bus_flags(router: str, keys: Credentials | None, name: str) -> list[str]:
    """A service's bus flags: with `keys`, a client of the router with its own credentials (a
    config file only its user can read: the password is never on a command line); else a peer."""
    if keys is None:
        return ["--connect", router, "--listen", PEER_LISTEN]
    return ["--mode", "client", "--connect", router, "--config", str(keys.client(name))]


@dataclass
class Summary:
    """What the launcher heard on the bus."""

    steps: int = 0
    start_ns: int = 0
    end_ns: int = 0
    recorded: int = -1
    """How many messages the recording holds (its recorder says so in the file, read back at the end)."""
    besides: str = ""
    """What readers of the recording leave out of them (read_back), for people; "" if nothing."""
    episodes: range = range(0)
    """The episodes the session plays."""
    by_episode: dict[int, tuple[float, int]] = field(default_factory=dict)
    """(return, cups dropped) per episode: a repeated or forged episode end is not counted twice."""
    bar: object = None
    """A progress bar over episodes (tqdm; silent when stderr is not a terminal)."""
    lane_returns: dict[int, list[float]] = field(default_factory=dict)
    """A many-lane session: every lane's return per episode."""
    read_back: threading.Thread | None = None
    """Reading the part's recording back, begun when the recorder exited (its file finished) while
    the other services may still be leaving. Not at the recorder's report on the bus: on an open bus
    anyone can send one, and a read then could find the file of an earlier session at the same path."""
    found: list[tuple[str | None, int, str]] = field(default_factory=list)
    """What it found (read_back's answer), once done."""

    logins: dict[str, str] = field(default_factory=dict)
    """Each service's Zenoh session id, from the session start: what else comes on its key is not its own."""

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except (msgspec.DecodeError, msgspec.ValidationError):
            return
        login = login_of(sample.source_info.source_id) if sample.source_info is not None else ""
        want = self.logins.get(str(sample.key_expr).split("/")[2])
        if want is not None and login != want:  # another login's (an open bus lets anyone put): counts for nothing
            return
        match msg:
            case SessionStart() if not self.logins:
                self.start_ns, self.logins = msg.header.stamp_ns, dict(msg.logins)
            case LaneEpisodeEnd() if msg.header.episode in self.episodes and msg.header.episode not in self.by_episode:
                # the mean return over the lanes (one lane: its return), the cups dropped over them
                self.by_episode[msg.header.episode] = (float(np.mean(msg.ret)), int(sum(msg.dropped)))
                self.lane_returns[msg.header.episode] = msg.ret
                if self.bar is not None:
                    self.bar.update(1)
                    self.bar.set_postfix(ret=f"{self.by_episode[msg.header.episode][0]:.0f}", dropped=sum(d for _, d in self.by_episode.values()),
                                         refresh=False)
            case SessionEnd():
                self.steps, self.end_ns = msg.steps, msg.header.stamp_ns


def router(listen: list[str], config_file: Path | None = None) -> int:
    """A standalone Zenoh router (a Python session in router mode) until SIGINT/SIGTERM; with
    `config_file` (`amps keys`), it authenticates and enforces access control."""
    done = threading.Event()
    stop_on_signals(done)
    raise_open_files()
    conf = bus_config([], listen, "router", config_file)
    endpoints = listen or json.loads(conf.get_json("listen/endpoints"))
    if isinstance(endpoints, dict):  # the file names none: ours, not Zenoh's all-interfaces default
        endpoints = [DEFAULT_ROUTER]
        conf = bus_config([], endpoints, "router", config_file)
    with open_session(conf):
        secured = " (authentication and access control on)" if config_file else ""
        print(f"amps router: listening on {', '.join(endpoints)}{secured}", flush=True)
        while not done.wait(0.2):
            pass
    return 0


class Child:
    """A service's process, forked by the launcher (Prefork) or spawned (a restart's parts): its pid
    and a pidfd, readable once it has exited. The one kind of child, waited on one way (poll over
    the pidfds: no thread per child)."""

    def __init__(self, pid: int):
        self.pid, self.returncode = pid, None
        self.exited = os.pidfd_open(pid)
        """Readable once the child has exited; open as long as this object (never reused under a waiter)."""
        self._lock = threading.Lock()

    @classmethod
    def spawn(cls, argv: list[str], env: dict[str, str]) -> Child:
        """`python argv...` as a new process, stdin from /dev/null, stdout and stderr the launcher's."""
        pid = os.posix_spawn(sys.executable, [sys.executable, *argv], env,
                             file_actions=[(os.POSIX_SPAWN_OPEN, 0, os.devnull, os.O_RDONLY, 0)])
        return cls(pid)

    def poll(self) -> int | None:
        with self._lock:
            if self.returncode is None:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
                if pid:
                    self.returncode = os.waitstatus_to_exitcode(status)
            return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        end = None if timeout is None else time.monotonic() + timeout
        exited = select.poll()
        exited.register(self.exited, select.POLLIN)
        while self.poll() is None:
            left = None if end is None else end - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(f"service pid {self.pid}", timeout)
            exited.poll(None if left is None else max(1, int(left * 1000)))
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def __del__(self):
        if getattr(self, "exited", None) is not None:  # (pidfd_open may have failed)
            os.close(self.exited)


STOPS = {signal.SIGINT, signal.SIGTERM}
"""Blocked around each fork: a child must not run the launcher's handlers (they raise into its stack)."""


class Prefork:
    """The services of a session's first part, forked before the launcher opens its Zenoh session
    (docs/design.md, "Start-up"): each child has the launcher's imports (numpy, Zenoh, the package)
    instead of starting an interpreter and importing them itself (0.2 s of CPU each, five at once on
    two cores), and waits until `go()` (the router listens) to run `amps service NAME ...`.

    Forking is safe only before this process starts Zenoh's runtime threads; a restart (when the
    router runs) starts its services as new processes. A child's name (/proc/PID/comm, `ps -e`) is
    `process_name(NAME)`; its command line stays the launcher's."""

    def __init__(self, commands: dict[str, list[str]]):
        for stream in (sys.stdout, sys.stderr):
            stream.flush()  # else a child would write the launcher's buffered output again
        go, self._go = os.pipe()
        self.procs: dict[str, Child] = {}
        gc.freeze()  # the imports' objects stay put: a child's collections do not copy the pages they are on
        signal.pthread_sigmask(signal.SIG_BLOCK, STOPS)
        launcher = os.getpid()
        try:
            for name, cmd in commands.items():
                pid = os.fork()
                if pid == 0:
                    _service_child(name, cmd, launcher, go, [self._go, *(p.exited for p in self.procs.values())])
                self.procs[name] = Child(pid)
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, STOPS)  # a signal that came meanwhile is the launcher's now
            gc.unfreeze()
            os.close(go)

    @classmethod
    def before_zenoh(cls, commands: dict[str, list[str]]) -> Prefork | None:
        """The services forked, if this process may still fork them: it has not opened a Zenoh
        session (`amps study simulate` runs one session after another in one process) and runs no
        other thread; else None (each will start as a new process)."""
        if zenoh_started() or threading.active_count() > 1 or not hasattr(os, "pidfd_open"):
            return None
        return cls(commands)

    def go(self) -> dict[str, Child]:
        """Let every child start its service; the children, by name."""
        os.write(self._go, b"g" * len(self.procs))
        os.close(self._go)
        self._go = None
        return self.procs

    def close(self) -> None:
        """Children never let go (the router could not open): they exit quietly, and are reaped."""
        if self._go is not None:
            os.close(self._go)
            self._go = None
            for p in self.procs.values():
                p.wait()


def _service_child(name: str, cmd: list[str], launcher: int, go: int, launchers: list[int]) -> None:
    """In a forked child (SIGINT and SIGTERM blocked) of process `launcher`: wait for the go, run the
    service, and exit with its code, never returning into the launcher's stack (nor running its
    clean-ups: os._exit). `launchers`: the launcher's descriptors the child must not hold (the go
    pipe's end, the other children's pidfds)."""
    code = 1
    try:
        for sig in STOPS:  # until the service sets its own: a signal stops the child, as it would a new process
            signal.signal(sig, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOPS)
        for fd in launchers:
            os.close(fd)
        os.environ[LAUNCHER_PID] = str(launcher)
        die_with_parent()  # a launcher gone already is no longer the parent: the child stops
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        _name_process(process_name(name))
        if os.read(go, 1) != b"g":  # the launcher let go of its children: nothing to run
            code = 0
            return
        os.close(go)
        code = run_service(name, cmd[3:])
    except SystemExit as e:  # argparse
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    except BaseException:
        traceback.print_exc()
    finally:
        leave(code)


def process_name(service: str) -> str:
    """A forked service's process name (/proc/PID/comm: at most 15 bytes): amps-learner, amps-environmen."""
    return f"amps-{service}"[:15]


def service_pids(pid: int) -> dict[str, int]:
    """The services that launcher `pid` started, by name, from /proc: the PIDs it started, not a
    pattern over every process on the machine (forked ones by their process name, restarted ones
    by their command line). For tests and benchmarks that kill one."""
    out = {}
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids = (task / "children").read_text().split()
        except OSError:
            continue
        for k in kids:
            try:
                argv = Path(f"/proc/{k}/cmdline").read_bytes().split(b"\0")
                comm = Path(f"/proc/{k}/comm").read_text().strip()
            except OSError:
                continue
            if b"service" in argv:  # started as a new process (a restart)
                out[argv[argv.index(b"service") + 1].decode()] = int(k)
            else:  # forked by the launcher (Prefork)
                out.update({n: int(k) for n in SERVICES if process_name(n) == comm})
    return out


def _name_process(name: str) -> None:
    try:
        ctypes.CDLL(None).prctl(15, name.encode(), 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):  # not Linux
        pass


class Ending(enum.Enum):
    """How a part of a session ended."""

    DONE = "done"
    """Every service exited 0."""
    DIED = "died"
    """A service was killed by a signal (SIGKILL, the OOM killer, a segfault): a restart may well not die."""
    ERROR = "error"
    """A service exited 1 (an error, a bug): deterministic where the part began, so restarted only
    if the part got further than that."""
    VERDICT = "verdict"
    """A service stopped on a verdict a restart would repeat: a stall (--stall-timeout), a file it
    cannot write, a signal before the end (the recorder's 6), a bad setting (2)."""
    PEER_LEFT = "peer left"
    """Services stopped because another left, none of them the cause."""
    TIMEOUT = "timeout"
    """--timeout passed."""
    INTERRUPTED = "interrupted"
    """Ctrl-C, SIGINT or SIGTERM to amps up."""


@dataclass(frozen=True)
class Outcome:
    """How a part ended: the kind, what went wrong first in words (None when DONE), and the service
    and exit code it was, if one."""

    ending: Ending
    text: str | None = None
    service: str | None = None
    code: int | None = None

    @property
    def failed(self) -> bool:
        return self.ending is not Ending.DONE


def ending_of(code: int) -> Ending:
    """The kind of end a service's exit code is (docs/design.md, "Crash recovery")."""
    if code == 0:
        return Ending.DONE
    if code < 0:
        return Ending.DIED
    if code == 1:
        return Ending.ERROR
    if code == EXIT_PEER_LEFT:
        return Ending.PEER_LEFT
    return Ending.VERDICT


def worth_a_restart(outcome: Outcome, progressed: bool) -> bool:
    """The restart policy: a death by a signal, or an error once the part got past where it began
    (`progressed`: its recording holds a checkpoint of an episode it played); never a verdict, an
    error at start-up or at the same place again (deterministic: it would repeat), a timeout or an
    interruption."""
    return outcome.ending is Ending.DIED or (outcome.ending is Ending.ERROR and progressed)


def watch_children(procs: dict[str, Child], timeout: float | None, on_exit=lambda name, code: None) -> Outcome:
    """Wait for every child (one poll over their pidfds) and say how the part ended: the first
    failure by when each child exited; a child that stopped because a peer left (EXIT_PEER_LEFT) is
    a consequence, not a cause. `on_exit(name, code)` hears of each exit as it comes, while the
    others may still run. Every child still running afterwards gets SIGTERM, and SIGKILL if it has
    not stopped STOP_GRACE seconds later (one deadline for all: the recorder may need most of it to
    finish its file)."""
    poller = select.poll()
    by_fd = {}
    for name, child in procs.items():
        poller.register(child.exited, select.POLLIN)
        by_fd[child.exited] = name
    deadline = time.monotonic() + timeout if timeout is not None else None
    running, stopped, outcome = set(procs), [], None
    try:
        while running and outcome is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                outcome = Outcome(Ending.TIMEOUT, f"session did not finish within {timeout:g} s "
                                                  f"(still running: {', '.join(sorted(running))})")
                break
            for fd, _ in poller.poll(None if left is None else max(1, int(left * 1000))):
                name = by_fd[fd]
                code = procs[name].poll()
                if code is None or name not in running:
                    continue
                poller.unregister(fd)
                running.discard(name)
                on_exit(name, code)
                ending = ending_of(code)
                if ending is Ending.PEER_LEFT:
                    stopped.append(name)
                elif ending is not Ending.DONE and outcome is None:
                    why = {EXIT_STALLED: " (it stalled: --stall-timeout)", EXIT_CANNOT_WRITE: " (it cannot write its recording)",
                           EXIT_INTERRUPTED: " (it was stopped by a signal before the session ended)"}
                    outcome = Outcome(ending, f"service {name} exited with code {code}{why.get(code, '')}", name, code)
    except KeyboardInterrupt:
        outcome = Outcome(Ending.INTERRUPTED, "interrupted")
    finally:
        for child in procs.values():
            if child.poll() is None:
                child.send_signal(signal.SIGTERM)
        stop_by = time.monotonic() + STOP_GRACE
        for name, child in procs.items():
            try:
                child.wait(max(0.1, stop_by - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
                outcome = outcome or Outcome(Ending.VERDICT, f"service {name} did not stop within {STOP_GRACE:g} s of "
                                                             "SIGTERM and was killed", name)
    if outcome is None and stopped:
        outcome = Outcome(Ending.PEER_LEFT, f"service {', '.join(stopped)} stopped because a peer left the session")
    return outcome or Outcome(Ending.DONE)


def read_back(record: Path) -> tuple[str | None, int, str]:
    """(What is wrong with a finished session's recording, read back as `amps info` would, or None
    if it is whole: finished, and the recorder saw every message each service reported sending;
    how many messages its recorder wrote, as the file says; what readers leave out of them, for
    people: strays and contested sequence numbers, "" if nothing)."""
    try:
        rec = read(record)
    except RecordingError as e:
        return f"the recording cannot be read back: {e}", -1, ""
    if not rec.complete:
        return f"the recording {record} is incomplete ({'; '.join(rec.warnings) or 'the recorder says so'})", -1, ""
    besides = ", ".join(x for x in (f"{rec.strays:,} strays left out" if rec.strays else "",
                                    f"CONTESTED: {len(rec.contested)} sequence numbers recorded twice with other content"
                                    if rec.contested else "") if x)
    return None, int(rec.metadata["recorder"]["messages"]), besides


def up(cfg: SessionConfig, router: str, record: Path | None, json_path: Path | None, pin: bool,
       timeout: float | None = None, external: bool = False, credentials: Path | None = None,
       secure: bool = True, restarts: int = 0, web: list[str] = (), prove=None) -> int:
    """Run one whole session; return an exit code (non-zero naming a service that died).

    The embedded router authenticates every service and enforces access control with credentials
    made for this session (amps.services.access), in a private folder removed at the end; without
    `secure`, the services are unauthenticated peers. With `external`, `router` names an existing
    router to join instead, with the credentials in folder `credentials` (`amps keys`) if it needs them.
    `web`: the web teacher's page flags (--web-host, --web-port), for the teacher service.
    `prove(recording, session)`: the episodes whose checkpoint a broken part's recording proves
    (amps.replay.resume.proven_episodes, given by the command: replay is not this layer's to
    import); a restart continues from one of them only (without it, from any checkpoint of an
    episode the recording saw end).

    A service that dies is recovered up to `restarts` times (worth_a_restart: a signal, or an error
    once the part got past where it began): the session is
    continued from its recording's last checkpoint into a new recording whose parent is the one
    that broke off (the episode that was interrupted is played again from its start), so the chain
    ends as the uninterrupted session would have (docs/design.md, "Crash recovery").
    """
    # Ctrl-C and SIGINT stop the session even where the launcher inherited SIGINT ignored (a shell
    # starts background jobs so): it is the supervisor of its children, and they stop with it.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _interrupt)  # as from a supervisor (docker, systemd): the same clean stop
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)  # inherited as ignored, the kernel would reap the children itself
    deadline = time.monotonic() + timeout if timeout is not None else None
    remove_stale_keys()
    with tempfile.TemporaryDirectory(prefix=f"{KEYS_PREFIX}{os.getpid()}-") as private:
        made = None
        if external:
            keys = Credentials(credentials) if credentials else None
            # A client, with credentials or without: a router that refuses this login (or none
            # there) fails the open at once, where a peer would have waited for the services.
            conf = bus_config([router], [], "client", keys.client(MONITOR) if keys else None)
        else:
            made = write_keys(Path(private), [cfg.session]) if secure else None
            keys = made.session(cfg.session) if made else None
            raise_open_files()
            conf = bus_config([], [router], "router", made.router if made else None)
            if made:  # every service is an authenticated client
                clients_only(conf)
        parts: list[Part] = []
        first = Prefork.before_zenoh(commands(cfg, record, router, keys, web))
        try:
            session = open_session(conf)
        except BusError as e:
            if first is not None:
                first.close()
            raise BusError(refused(e, router, keys is not None) if external else str(e)) from None
        except BaseException:
            if first is not None:
                first.close()
            raise
        with session:
            if made:  # the embedded router authenticates, and it listens now
                print(f"amps up: session {cfg.session} on {router}, each service authenticated, access controlled; "
                      f"observe with --mode client --connect {router} --config {keys.client(MONITOR)}", file=sys.stderr, flush=True)
            part = Part(cfg, record)
            while True:
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                part.outcome = run_part(session, part.cfg, part.record, router, keys, pin, left, part.summary, web,
                                        forked=None if parts else first)
                parts.append(part)
                o = part.outcome
                if not o.failed:
                    break
                candidate = o.ending in (Ending.DIED, Ending.ERROR)  # (worth_a_restart says which of these)
                held = checkpointed(part, prove) if candidate and len(parts) <= restarts else None  # (reads the file: only if used)
                if held is not None and ended(part, held):
                    print(f"amps up: {o.text} after the session's last checkpoint was recorded: nothing to restart",
                          file=sys.stderr, flush=True)
                    break
                print(f"amps up: error: {o.text}; stopped the other services", file=sys.stderr, flush=True)
                if held is None:
                    if candidate and restarts:
                        print(f"amps up: error: gave up after {restarts} restarts (--restart)", file=sys.stderr)
                    return 1
                if deadline is not None and time.monotonic() >= deadline:
                    print(f"amps up: error: --timeout {timeout:g} s has passed: not restarted", file=sys.stderr)
                    return 1
                if not worth_a_restart(o, progressed(part, held)):
                    print(f"amps up: error: not restarted: it failed before this part got past episode {part.cfg.first_episode} "
                          "(an error where a part begins is deterministic: a restart would repeat it; see the log above)",
                          file=sys.stderr)
                    return 1
                part = restart_from(part, len(parts), cfg.episodes, held)
                if part is None:
                    print("amps up: error: no recording to restart from (--no-record)", file=sys.stderr)
                    return 1
    return finish(parts, json_path)


@dataclass
class Part:
    """One stretch of a session: to its end, or to a service's death."""

    cfg: SessionConfig
    record: Path | None
    summary: Summary = None
    outcome: Outcome | None = None
    """How it ended (None: not run yet)."""

    def __post_init__(self):
        if self.summary is None:
            self.summary = Summary(bar=progress_bar(self.cfg.episodes - self.cfg.first_episode,
                                                    f"session {self.cfg.session}", "episode"),
                                   episodes=range(self.cfg.first_episode, self.cfg.episodes))


def checkpointed(part: Part, prove=None) -> tuple[object, list[int]]:
    """(The part's recording, read up to its last good chunk, or None; the episodes it holds a
    checkpoint of that it proves: `prove`, see up; at least, of an episode whose end the
    environment recorded: a checkpoint forged for an episode never played is none)."""
    if part.record is None:
        return None, []
    try:
        rec = read(part.record)
        sid = rec.session(part.cfg.session).config.session
        ends = {m.header.episode for m in rec.episode_ends(sid)}
        done = [e for e in sorted(rec.checkpoints(sid)) if e in ends]
        if prove is not None:
            try:
                proven = set(prove(rec, sid))  # (a whole verify: once, not per checkpoint)
                done = [e for e in done if e in proven]
            except RecordingError as e:  # (a parent it cannot find: nothing proven)
                print(f"amps up: the broken part's checkpoints are not proven ({e}): continuing from where it began",
                      file=sys.stderr, flush=True)
                done = []
        return rec, done
    except RecordingError:
        return None, []  # nothing readable: start again from the beginning


def ended(part: Part, held: tuple[object, list[int]]) -> bool:
    """Whether the part's recording (`held`: checkpointed(part)) is whole and holds the session's
    last checkpoint: a service that died after that leaves nothing to continue."""
    rec, done = held
    return rec is not None and rec.complete and part.cfg.episodes - 1 in done



def progressed(part: Part, held: tuple[object, list[int]]) -> bool:
    """Whether the part got further than where it began: its recording (`held`: checkpointed(part))
    holds a checkpoint of an episode it played."""
    return any(e >= part.cfg.first_episode for e in held[1])


def restart_from(part: Part, attempt: int, episodes: int, held: tuple[object, list[int]] | None = None,
                 prove=None) -> Part | None:
    """The part that continues `part` after a crash: from the last checkpoint its recording holds
    (a killed recorder's file is read up to its last good chunk), into a new recording. `held`:
    checkpointed(part, prove), if read already."""
    if part.record is None:
        return None
    rec, done = held or checkpointed(part, prove)
    start = part.cfg.first_episode
    # The last episode's checkpoint ends the session: continue from the one before it (a many-lane
    # session checkpoints every few episodes: there may be none of the episode just before).
    later = [e for e in done if start <= e < episodes - 1]
    from_episode = max(later) + 1 if later else start
    if from_episode == start:  # nothing new in the broken part: continue from where it did
        parent, started = part.cfg.parent_recording, part.cfg.parent_started
    else:
        parent, started = str(part.record.resolve()), rec.session(part.cfg.session).header.stamp_ns
    cfg = continuation(part.cfg, parent, from_episode, started)
    record = part.record.with_name(f"{_root(part.record.stem)}.restart{attempt}.mcap")
    while record.exists():  # a session continued before (amps study run after a crash): never overwrite a part
        attempt += 1
        record = part.record.with_name(f"{_root(part.record.stem)}.restart{attempt}.mcap")
    print(f"amps up: restart {attempt}: continuing the session from episode {from_episode} "
          f"({'its last checkpoint in ' + str(part.record) if from_episode > start else 'its start'}) into {record}",
          file=sys.stderr, flush=True)
    return Part(cfg, record)


def _root(stem: str) -> str:
    return stem.split(".restart")[0]


KEYS_PREFIX = "amps-keys-"
"""The private folder of an `amps up`'s credentials: amps-keys-<its pid>-<random>, in the temp folder."""


def remove_stale_keys() -> None:
    """Remove the credentials folders left by an `amps up` that was killed (SIGKILL: no clean-up),
    those of this user whose pid no longer runs."""
    for folder in Path(tempfile.gettempdir()).glob(f"{KEYS_PREFIX}*"):
        try:
            pid = int(folder.name[len(KEYS_PREFIX):].split("-")[0])
            if folder.stat().st_uid != os.getuid():
                continue
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(folder, ignore_errors=True)
        except (ValueError, OSError):
            continue


def _interrupt(*_) -> None:
    raise KeyboardInterrupt


def commands(cfg: SessionConfig, record: Path | None, router: str, keys: Credentials | None,
             web: list[str] = ()) -> dict[str, list[str]]:
    """Every service's whole command line (`amps service NAME ...`), the recorder's first."""
    names = list(cfg.services)
    order = (["recorder"] if "recorder" in names else []) + [n for n in names if n != "recorder"]
    return {name: service_command(name, cfg, record) + bus_flags(router, keys, name) + (list(web) if name == "teacher" else [])
            for name in order}


def run_part(session: zenoh.Session, cfg: SessionConfig, record: Path | None, router: str, keys: Credentials | None,
             pin: bool, timeout: float | None, summary: Summary, web: list[str] = (),
             forked: Prefork | None = None) -> Outcome:
    """Start every service of `cfg` (let the `forked` ones go, else spawn each as a new process) and
    watch them to the end: how the part ended."""
    cpus = sorted(os.sched_getaffinity(0))
    subs = [session.declare_subscriber(key_expr(cfg.session, t), summary.on_sample)
            for t in (SessionStart, LaneEpisodeEnd, SessionEnd)]
    if forked is not None:
        procs = dict(forked.go())
    else:
        env = {**os.environ, LAUNCHER_PID: str(os.getpid())}
        procs = {}
        try:
            for name, cmd in commands(cfg, record, router, keys, web).items():
                procs[name] = Child.spawn(["-m", "amps.cli", *cmd[1:]], env)
        except OSError:  # the ones started are stopped and reaped before the error goes up
            for child in procs.values():
                child.kill()
                child.wait()
            raise
    if pin and len(cpus) >= 2:
        for name, proc in procs.items():
            os.sched_setaffinity(proc.pid, {cpus[0]} if TOPOLOGY[name].critical else set(cpus[1:]))
        os.sched_setaffinity(0, set(cpus[1:]))
    def on_exit(name: str, code: int) -> None:
        if name == "recorder" and code == 0 and record is not None:  # its file is finished: read it back meanwhile
            summary.read_back = threading.Thread(target=lambda: summary.found.append(read_back(record)), name="read-back",
                                                 daemon=True)
            summary.read_back.start()

    outcome = watch_children(procs, timeout, on_exit)
    for sub in subs:
        sub.undeclare()
    summary.bar.close()
    if pin and len(cpus) >= 2:
        os.sched_setaffinity(0, set(cpus))
    return outcome


def finish(parts: list[Part], json_path: Path | None) -> int:
    """Check the last recording reads back whole, print and write the session's summary (over all
    its parts: each part's episodes up to where the next one took over)."""
    last = parts[-1]
    if last.record is not None:  # exit 0 only for a recording that reads back whole
        early = last.summary.read_back  # begun when the recorder exited
        if early is not None:
            early.join()
        problem, last.summary.recorded, last.summary.besides = last.summary.found[0] if last.summary.found else read_back(last.record)
        if problem:
            print(f"amps up: error: {problem}", file=sys.stderr)
            return 1
    cfg, summary = last.cfg, last.summary
    returns, dropped, lane_returns = [], 0, {}
    for part, nxt in zip(parts, [*parts[1:], None]):
        upto = nxt.cfg.first_episode if nxt else cfg.episodes
        for e in sorted(part.summary.by_episode):
            if e < upto:
                returns.append(part.summary.by_episode[e][0])
                dropped += part.summary.by_episode[e][1]
        lane_returns.update({e: r for e, r in part.summary.lane_returns.items() if e < upto})
    elapsed = (summary.end_ns - summary.start_ns) / 1e9 if summary.end_ns > summary.start_ns else float("nan")
    sps = summary.steps / elapsed if elapsed == elapsed and elapsed > 0 else 0.0
    auc = float(sum(returns))
    names = list(cfg.services)
    doc = {
        "session": cfg.session, "algorithm": cfg.algorithm, "schedule": cfg.schedule, "seed": cfg.seed,
        "episodes": len(returns), "returns": returns, "auc": auc, "dropped": dropped,
        "steps": summary.steps, "seconds": elapsed, "steps_per_second": sps,
        "messages_recorded": summary.recorded, "recording": str(last.record) if last.record else "",
        "recordings": [str(p.record) for p in parts if p.record],
        "restarts": [{"service": p.outcome.service, "failure": p.outcome.text, "continued_from_episode": n.cfg.first_episode,
                      "recording": str(n.record)} for p, n in zip(parts, parts[1:])],
        "commands": {n: service_command(n, cfg, last.record) for n in names},
    }
    # Per lane its AUC, per condition the mean over its runs; `returns` and `auc` are the mean over
    # the lanes (of one lane, its own).
    lanes = lane_count(cfg)
    per = np.array([lane_returns[e] for e in sorted(lane_returns)]).reshape(-1, lanes).T.sum(axis=1)
    doc["lanes"] = lanes
    doc["conditions"] = {c.name: float(per[i * cfg.runs:(i + 1) * cfg.runs].mean()) for i, c in enumerate(conditions_of(cfg))}
    doc["lane_auc"] = per.tolist()
    if len(doc["conditions"]) > 1:  # one condition of many runs keeps its algorithm and schedule
        doc.update(algorithm=None, schedule=None)
    if lanes > 1:
        k = len(doc["conditions"])
        print(f"session {cfg.session}: {lanes} lanes ({k} condition{'s' * (k != 1)} x {cfg.runs} runs), seed {cfg.seed}")
        print(f"  episodes {len(returns)}, cups dropped {dropped} over the lanes; mean AUC per condition: "
              + ", ".join(f"{k} {v:.1f}" for k, v in doc["conditions"].items()))
    else:
        print(f"session {cfg.session}: {cfg.algorithm} on {cfg.schedule}, seed {cfg.seed}")
        print(f"  episodes {len(returns)}, AUC {auc:.1f}, cups dropped {dropped}")
    print(f"  {summary.steps} steps in {elapsed:.2f} s: {sps:,.0f} steps/s"
          + (f" (the last part, from episode {cfg.first_episode})" if len(parts) > 1 else ""))
    for r in doc["restarts"]:
        print(f"  restarted after {r['failure']}: continued from episode {r['continued_from_episode']} into {r['recording']}")
    if last.record:
        print(f"  {summary.recorded} messages recorded to {last.record} (read back: complete"
              + (f"; {summary.besides}" if summary.besides else "") + ")")
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(doc))
    return 0
