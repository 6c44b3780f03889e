"""Running a pure node on the bus: decode, call the core, stamp, encode, publish; count and drop bad input."""

from __future__ import annotations

import ctypes
import itertools
import logging
import os
import resource
import signal
import sys
import threading
import time
from collections import Counter

import msgspec
import zenoh

from amps.core.errors import AmpsError, ConfigError
from amps.engine.bus import (
    LIVELINESS,
    READY,
    BusError,
    declare_ready,
    open_session,
    publisher,
    stop_on_signals,
    wait_for_services,
    warn_if_alone,
)
from amps.engine.nodes import Node, lane_count
from amps.engine.topology import OWNED, config_differences
from amps.schemas.messages import (
    Header,
    Message,
    Pause,
    ServiceReport,
    SessionConfig,
    SessionEnd,
    decode,
    encode,
    key_expr,
    type_for_key,
)

CONFIG = "amps/{session}/{service}/config"
"""Queryable: a service's own SessionConfig (the environment adopts what the attention service owns)."""
PACKAGES = ("amps", "eclipse-zenoh", "mcap", "msgspec", "numpy")
RECORDER_WAIT = 20.0
"""Seconds a finished service waits for the recorder to leave (it has 10 s for the last reports)."""
RECORDER_WAIT_STOPPED = 5.0
"""The same for a service stopped early (a signal, a peer gone)."""
EXIT_PEER_LEFT = 3
"""Exit code of a service that stopped because another left the session early: a consequence,
which `amps up` does not name as the cause."""
EXIT_STALLED = 4
"""Exit code of a service whose watchdog stopped the session (--stall-timeout): a verdict, which
`amps up --restart` does not overrule."""
EXIT_CANNOT_WRITE = 5
"""Exit code of a recorder that cannot write its file (disk full, file gone): restarting would not help."""
EXIT_INTERRUPTED = 6
"""Exit code of a recorder stopped by a signal before the session ended (its file is finished
cleanly and says it is incomplete): under docker-compose, the recorder's code is the session's."""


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


def versions() -> dict[str, str]:
    """Installed versions of the packages a session depends on."""
    import importlib.metadata  # lazy: 20 ms at every service's start, for the environment's SessionStart only

    out = {}
    for p in PACKAGES:
        try:
            out[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            out[p] = "not installed"
    return out


def cpu_seconds() -> float:
    """CPU time (user + system) of this process so far: each service says it at its end."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def log_for(name: str) -> logging.Logger:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    return logging.getLogger(f"amps.{name}")


def stamped(msg: Message, seq: int) -> Message:
    """`msg` with its publisher's sequence number and the publish time in its header."""
    h = msg.header
    return msgspec.structs.replace(msg, header=Header(h.session, h.run, h.episode, h.step, seq, time.time_ns()))


class Outbox:
    """Stamps and publishes messages of one service, counting what it sent per topic."""

    def __init__(self, session: zenoh.Session, sid: str, service: str):
        self.session, self.sid, self.service = session, sid, service
        self.pubs: dict[type, tuple[zenoh.Publisher, str]] = {}
        self.seq = itertools.count()
        self.sent: Counter[str] = Counter()
        self.lock = threading.Lock()

    def publish(self, msg: Message) -> None:
        with self.lock:
            t = type(msg)
            if t not in self.pubs:
                key = key_expr(self.sid, t, self.service)
                self.pubs[t] = (publisher(self.session, key), key)
            pub, key = self.pubs[t]
            seq = next(self.seq)
            # Zenoh's source info: the publisher's id (this session's Zenoh id and the publisher's
            # number), by which the recorder attributes the message to this login (amps.engine.storage).
            pub.put(encode(stamped(msg, seq)), source_info=zenoh.SourceInfo(pub.id, seq))
            self.sent[key] += 1

    def report(self, dropped: int, recorded: int = -1) -> None:
        self.publish(ServiceReport(header=_header(self.sid), service=self.service, sent=dict(self.sent),
                                   dropped=dropped, recorded=recorded))


def _header(sid: str) -> Header:
    return Header(session=sid, run=0, episode=-1, step=-1)


class Inbox:
    """Decodes samples; malformed or misaddressed input is counted, logged and dropped."""

    def __init__(self, log: logging.Logger):
        self.log = log
        self.dropped = 0

    def _drop(self, what: str, key, detail: str = "") -> None:
        self.dropped += 1
        self.log.warning("dropped %s on %s (%d so far)%s", what, key, self.dropped, f": {detail}" if detail else "")

    def _parse(self, decode_bytes, sample: zenoh.Sample) -> Message | None:
        try:
            return decode_bytes(sample.payload.to_bytes())
        except (msgspec.DecodeError, msgspec.ValidationError) as e:
            self._drop("malformed message", sample.key_expr, str(e))
            return None

    def typed(self, t: type[Message]):
        """A decoder for samples on the key of type `t`: anything else on that key is dropped."""
        decoder = msgspec.json.Decoder(t)
        return lambda sample: self._parse(decoder.decode, sample)

    def decode(self, sample: zenoh.Sample) -> Message | None:
        """Any message type, checked against the type its key carries."""
        msg = self._parse(decode, sample)
        if msg is not None and type_for_key(str(sample.key_expr)) is not type(msg):
            self._drop(f"a {type(msg).__name__} published", sample.key_expr, "wrong key for that type")
            return None
        return msg


def name_hears_pause(node: Node) -> bool:
    """Whether a service hears the experimenter's pause (every one but its publisher, the teacher)."""
    return node.name != Pause.topic[0]


def service_config(session: zenoh.Session, sid: str, service: str, timeout: float = 5.0) -> tuple[SessionConfig, str]:
    """Ask a running service for its own SessionConfig: that, and the Zenoh session id it came from
    (the replier's, which Zenoh gives: the service's login, recorded in the session start). Two
    answers (two logins of one service) are refused: which one runs the session cannot be told."""
    answers = [(msgspec.json.decode(r.ok.payload.to_bytes(), type=SessionConfig), login_of(r.replier_id))
               for r in session.get(CONFIG.format(session=sid, service=service), timeout=timeout) if r.ok]
    logins = sorted({z for _, z in answers})
    if len(logins) > 1:
        raise BusError(f"service {service} answered from {len(logins)} Zenoh sessions ({', '.join(logins)}): "
                       "two logins of one service; stop the one that is not the session's")
    if not answers:
        raise BusError(f"service {service} did not answer for its config within {timeout:g} s")
    return answers[0]


def login_of(entity) -> str:
    """The Zenoh session id (hex) of an EntityGlobalId (a sample's source, a reply's replier), "" if none."""
    return str(entity.zid) if entity is not None else ""


class Watch:
    """Liveliness of a session's services: who is up, and whether one left before the end."""

    def __init__(self, session: zenoh.Session, sid: str, names: list[str], log: logging.Logger | None, done: threading.Event,
                 ended=lambda: False):
        """`ended()` says the session has ended, after which services leaving is normal; with `log`
        None, the owner says it (the recorder, which may hear of a leaving before its last messages)."""
        self.left: list[str] = []
        self.seen: set[str] = set()
        self.gone: set[str] = set()
        """Services seen and then gone, whenever they went."""
        self.changed = threading.Condition()
        self.ending = False
        names = set(names)

        def on_change(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr).split("/")[2]
            if name not in names:
                return
            with self.changed:
                if sample.kind == zenoh.SampleKind.PUT:
                    self.seen.add(name)
                    self.gone.discard(name)
                elif name in self.seen:
                    self.gone.add(name)
                self.changed.notify_all()
            if name in self.gone and not (self.ending or ended()):
                self.left.append(name)
                if log is not None:
                    log.error("service %s left the session before it ended; stopping", name)
                done.set()

        self.sub = session.liveliness().declare_subscriber(f"amps/{sid}/*/alive", on_change, history=True)

    def wait_gone(self, name: str, timeout: float) -> bool:
        """Block until service `name`, once seen, is gone (True), or `timeout` seconds pass."""
        with self.changed:
            return self.changed.wait_for(lambda: name not in self.seen or name in self.gone, timeout)


def serve(node: Node, conf: zenoh.Config, wait_for: list[str] | None = None, ready_timeout: float = 60.0,
          frontend=None) -> int:
    """Run `node` on the bus until it finishes or a signal arrives; return an exit code.

    A `frontend` (the web teacher's page server) sees every input the node handled, `saw(msg)`,
    and gives the node input from outside the bus through `start(submit)`: `submit(fn)` runs
    `fn()` under the node's lock and publishes what it returns."""
    log = log_for(node.name)
    sid = node.cfg.session
    done = threading.Event()
    stop_on_signals(done)
    with open_session(conf) as session:
        out, inbox = Outbox(session, sid, node.name), Inbox(log)
        lock = threading.Lock()
        failed = []
        progress = [None]
        """When the node last answered (None: the session has not begun for it): the watchdog's clock."""
        stopping = []
        """Set (under the lock) when the service stops stepping: later input is not handled."""

        def step(msg: Message | None, fn) -> list[Message]:
            """Under the lock: the node's answers to one input (`fn()`), published; the watchdog's
            clock and the frontend told. Nothing once the service is leaving (its session may be closing)."""
            if stopping:
                return []
            answers = fn()
            for m in answers:
                out.publish(m)
            if answers:
                progress[0] = time.monotonic()
            if frontend is not None:
                frontend.saw(msg, answers)
            return answers

        def on_sample_of(t: type[Message]):
            decode_one = inbox.typed(t)

            def on_sample(sample: zenoh.Sample) -> None:
                msg = decode_one(sample)
                if msg is None:
                    return
                try:
                    with lock:
                        step(msg, lambda: node.handle(msg))
                except zenoh.ZError:
                    if done.is_set():  # leaving: the session closed under a late input
                        return
                    log.exception("failed on %s", type(msg).__name__)
                    failed.append(msg)
                    done.set()
                except Exception:  # a bug must not hang the session silently
                    log.exception("failed on %s", type(msg).__name__)
                    failed.append(msg)
                    done.set()
                if node.finished:
                    done.set()

            return on_sample

        def submit(fn) -> list[Message]:
            """Input from outside the bus (a person's click): `fn()` under the lock, its answers published."""
            with lock:
                answers = step(None, fn)
            if node.finished:
                done.set()
            return answers

        paused = [False]
        """The experimenter paused the session (a Pause message): the watchdog waits."""
        decode_pause = inbox.typed(Pause)

        def on_pause(sample: zenoh.Sample) -> None:
            msg = decode_pause(sample)
            if msg is not None and msg.header.session == sid:
                with lock:
                    set_paused(msg.paused)

        def set_paused(value: bool) -> None:
            """Under the lock: pause the watchdog, or start its clock anew."""
            if value != paused[0]:
                paused[0] = value
                log.info("paused by the experimenter: the watchdog waits" if value else "going on after a pause")
                if progress[0] is not None:
                    progress[0] = time.monotonic()

        node.set_paused = set_paused  # (the web teacher pauses itself: it hears none of its own messages)
        subs = [session.declare_subscriber(key_expr(sid, t), on_sample_of(t)) for t in (*node.inputs, SessionEnd)]
        if name_hears_pause(node):
            subs.append(session.declare_subscriber(key_expr(sid, Pause), on_pause))
        own = msgspec.json.encode(node.cfg)
        queryable = session.declare_queryable(CONFIG.format(session=sid, service=node.name),
                                              lambda q: q.reply(q.key_expr, own))
        token = session.liveliness().declare_token(LIVELINESS.format(session=sid, service=node.name))
        others = [s for s in node.cfg.services if s != node.name]
        watch = Watch(session, sid, others, log, done, lambda: node.finished)
        c, lanes = node.cfg, lane_count(node.cfg)
        log.info("up in session %s (%s)", sid, f"run {c.run}" if lanes == 1 else
                 f"{lanes} lanes: {lanes // c.runs} condition(s) x runs {c.run}..{c.run + c.runs - 1}")
        warn_if_alone(session, log)
        def serve_page() -> None:
            """Once every other service is up (so what the page makes it publish is recorded), serve
            the page, and be ready only when a person has opened it: the session waits for them."""
            try:
                frontend.start(submit)
            except OSError as e:
                raise ConfigError(f"cannot serve the page on {frontend.host}:{frontend.port}: {e}") from None
            print(f"amps teacher: teach at {frontend.url}", file=sys.stderr, flush=True)
            if not frontend.wait_for_page(done):
                raise BusError("stopped while waiting for the teacher's page to be opened")

        try:
            ready = declare_ready(session, sid, node.name, others, log, done,
                                  ready_timeout if wait_for is not None else float("inf"),
                                  then=serve_page if frontend is not None else None)
        except ConfigError as e:
            log.error("%s", e)
            return 2
        except AmpsError as e:
            log.error("%s", e)
            return 1
        if wait_for is not None:
            # A person opens the teacher's page when they are ready: no time limit on a web teacher.
            person = node.cfg.teacher == "web"
            try:
                wait_for_services(session, sid, wait_for, float("inf") if person else ready_timeout, log, stop=done,
                                  token=READY)
                logins = {node.name: str(session.info.zid())}
                for name in (n for n in wait_for if n != "recorder"):
                    theirs, logins[name] = service_config(session, sid, name)
                    differ = config_differences(node.cfg, theirs)
                    if differ:
                        raise ConfigError(f"service {name} runs another session config ({'; '.join(differ)}); "
                                          "start every service with the same session flags")
                    if name in OWNED:
                        node.adopt(OWNED[name], theirs)
                node.logins = logins
            except ConfigError as e:
                log.error("%s", e)
                return 2
            except AmpsError as e:
                log.error("%s", e)
                return 1
            with lock:
                for m in node.start():
                    out.publish(m)
                progress[0] = time.monotonic()
        held = False  # the watchdog's deadline passed during this pause (said once a pause)
        while not done.wait(0.2):
            with lock:
                late = progress[0] is not None and time.monotonic() - progress[0] > node.cfg.stall_timeout
                if paused[0] and late and not held:
                    log.info("paused past --stall-timeout (%g s): the watchdog holds", node.cfg.stall_timeout)
                held = paused[0] and (held or late)
                stalled = not paused[0] and late
                if stalled and not node.finished:
                    log.error("stalled: no step for %g s (--stall-timeout); waiting for %s", node.cfg.stall_timeout,
                              node.waiting_for())
                    failed.append("stall")
                    break
        with lock:
            stopping.append(True)
        if frontend is not None:
            frontend.stop()
        watch.ending = True
        dropped = node.dropped + inbox.dropped
        out.report(dropped)
        log.info("finished: sent %d messages, dropped %d inputs, %.2f s of CPU", sum(out.sent.values()), dropped, cpu_seconds())
        if getattr(node, "mismatched", 0):  # a many-lane core: messages whose lanes disagreed with the step
            log.warning("dropped %d lane messages whose lanes or arrays disagreed with their step (none was used)",
                        node.mismatched)
        # Stay until the recorder has left: it lags at a lower priority, and what a closing session
        # still holds for it would be lost. It leaves once it has every report (or gives up).
        wait = RECORDER_WAIT if node.finished else RECORDER_WAIT_STOPPED
        recorded = "recorder" in watch.seen
        if not watch.wait_gone("recorder", wait):
            log.warning("the recorder did not finish within %.0f s; leaving anyway", wait)
            recorded = False
        if not recorded:  # no recorder left with the report (it leaves once it has every one): let it leave
            time.sleep(0.1)
        left = watch.left
        del subs, token, ready, queryable, watch
    if failed:
        return EXIT_STALLED if failed[-1:] == ["stall"] else 1
    return EXIT_PEER_LEFT if left and not node.finished else 0
