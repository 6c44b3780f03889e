"""Test helpers: free loopback ports, running `amps` as a subprocess, reading MCAP back."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
import types
import urllib.error
import urllib.request
from pathlib import Path

from mcap.reader import make_reader

from amps.engine.storage import decode_recorded
from amps.schemas.messages import SessionStart, decode
from amps.services.launcher import service_pids


def run_async(coro, timeout: float = 600):
    """asyncio.run(coro) on a thread of its own: the test's thread may hold Playwright's loop (the
    browser is one per run), and asyncio.run refuses a thread with a running loop."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, coro).result(timeout)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


OFFLINE = {("info",), ("export",), ("keys",), ("experiment",), ("resume",), ("replay", "verify"), ("study", "analyze"),
           ("study", "readings")}
"""Commands that read and write files and end (no bus, no server, no signal handler): `amps()` runs them
in this process (amps_here), which is what they are, without the half second of a fresh interpreter."""


def offline(args) -> bool:
    words = [str(a) for a in args]
    return (tuple(words[:1]) in OFFLINE or tuple(words[:2]) in OFFLINE) and "--live" not in words


def amps(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    """Run the `amps` command line: an offline command (OFFLINE) in this process, any other (or one
    given an environment or other arguments of its own) in a fresh interpreter."""
    if not kw and offline(args):
        return amps_here(*args)
    return subprocess.run([sys.executable, "-m", "amps.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL, **kw)


def amps_here(*args, cwd: Path | None = None) -> types.SimpleNamespace:
    """The `amps` command line run in this process (cli.main, as the interpreter's entry runs it):
    exit code, stdout and stderr, for a command that fails or finishes before any session starts."""
    import io

    from amps.cli import main

    out, err, here, environ = io.StringIO(), io.StringIO(), os.getcwd(), dict(os.environ)
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main([str(a) for a in args])
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
            except Exception:  # a bug: its traceback and exit 1, as the interpreter's
                traceback.print_exc()
                code = 1
    finally:
        os.chdir(here)
        os.environ.clear()
        os.environ.update(environ)  # (as a process's: a command's settings end with it)
    return types.SimpleNamespace(returncode=code, stdout=out.getvalue(), stderr=err.getvalue())


def amps_popen(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "amps.cli", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL, **kw)


def read_messages(path: Path) -> list[tuple[str, object, object]]:
    """(topic, decoded message, mcap Message) of every message, in file order."""
    with open(path, "rb") as f:
        return [(ch.topic, decode_recorded(ch.topic, m.data), m) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def given_feedback(msgs) -> dict[tuple[int, int], types.SimpleNamespace]:
    """(episode, step) -> the feedback of a one-lane session's step (value, source, reaction_ms), from
    its messages (one lane's LaneFeedback)."""
    from amps.schemas.messages import LaneFeedback

    return {(m.header.episode, m.header.step): types.SimpleNamespace(value=m.value[0], source=m.source,
                                                                     reaction_ms=(m.reaction_ms or [-1])[0], header=m.header)
            for m in msgs if isinstance(m, LaneFeedback)}


def up(tmp_path: Path, *args: str, session: str = "t", timeout: float = 120) -> tuple[dict, Path, subprocess.CompletedProcess]:
    """`amps up` on a free port; returns (summary JSON, recording path, process result)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    rec, js = tmp_path / f"{session}.mcap", tmp_path / f"{session}.json"
    out = amps("up", "--session", session, "--router", f"tcp/127.0.0.1:{free_port()}", "--record", rec,
               "--json", js, "--timeout", str(timeout - 10), *args, timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(js.read_text()), rec, out


def rewrite(src: Path, dst: Path, transform=lambda topic, m: m, metadata: dict[str, dict[str, str]] | None = None) -> None:
    """Copy an MCAP recording, passing each (topic, decoded message) through `transform`, which returns
    the message to write (possibly changed) or None to drop it; `metadata` records are written first,
    in place of the source's records of the same names."""
    from mcap.writer import Writer

    from amps.schemas.messages import encode

    metadata = metadata or {}
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        header = reader.get_header()
        w = Writer(g)
        w.start(profile=header.profile, library=header.library)
        for name, record in metadata.items():
            w.add_metadata(name, record)
        schemas, channels = {}, {}
        for schema, channel, m in reader.iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, schemas[schema.id])
            msg = transform(channel.topic, decode_recorded(channel.topic, m.data, today=False))  # as written: on its own channel
            if msg is not None:
                w.add_message(channels[channel.id], m.log_time, encode(msg), m.publish_time, m.sequence)
        for meta in reader.iter_metadata():
            if meta.name not in metadata:
                w.add_metadata(meta.name, meta.metadata)
        w.finish()


@contextlib.contextmanager
def standalone_router():
    """`amps router` on a free port for services started one by one: yields (port, their bus flags)."""
    port = free_port()
    router = amps_popen("router", "--listen", f"tcp/127.0.0.1:{port}")
    try:
        assert "listening" in router.stdout.readline()
        yield port, ["--connect", f"tcp/127.0.0.1:{port}", "--listen", "tcp/127.0.0.1:0"]
    finally:
        router.send_signal(signal.SIGINT)
        router.wait(10)


def stop_all(procs: dict) -> None:
    """Kill whatever of `procs` still runs (a test that failed half way)."""
    for p in procs.values():
        if p.poll() is None:
            p.kill()
            p.wait()


# --- Waiting for events, never for time ---------------------------------------------------------

def children(pid: int) -> dict[str, int]:
    """The services `amps up` (process `pid`) started, by name (services.launcher.service_pids)."""
    return service_pids(pid)


def wait_exit(pids, timeout: float = 30.0) -> list[int]:
    """Wait until every pid has exited (a pidfd becomes readable at exit); return those still alive."""
    import os
    import select

    fds = {}
    for p in pids:
        try:
            fds[os.pidfd_open(p)] = p
        except ProcessLookupError:
            pass
    poller = select.poll()
    for fd in fds:
        poller.register(fd, select.POLLIN)
    deadline, alive = time.monotonic() + timeout, dict(fds)
    try:
        while alive and time.monotonic() < deadline:
            for fd, _ in poller.poll(max(0.0, deadline - time.monotonic()) * 1000):
                poller.unregister(fd)
                alive.pop(fd, None)
    finally:
        for fd in fds:
            os.close(fd)
    return sorted(alive.values())


class Lines:
    """The lines of a child's stream, read by a thread: `wait_for(text)` blocks until one contains it."""

    def __init__(self, stream):
        self.lines: list[str] = []
        self.cond = threading.Condition()
        self.closed = False
        self.thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self.thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            with self.cond:
                self.lines.append(line)
                self.cond.notify_all()
        with self.cond:
            self.closed = True
            self.cond.notify_all()

    def wait_for(self, *texts: str, timeout: float = 60.0) -> str:
        """The first line containing every one of `texts`; AssertionError after `timeout` or at EOF."""
        def found():
            return next((ln for ln in self.lines if all(t in ln for t in texts)), None)

        with self.cond:
            ok = self.cond.wait_for(lambda: found() is not None or self.closed, timeout)
            line = found()
        assert ok and line is not None, f"no line with {texts} in:\n" + "".join(self.lines[-30:])
        return line

    def wait_count(self, text: str, n: int, timeout: float = 60.0) -> None:
        """Block until `n` lines contain `text`; AssertionError after `timeout` or at EOF."""
        def count() -> int:
            return sum(1 for ln in self.lines if text in ln)

        with self.cond:
            ok = self.cond.wait_for(lambda: count() >= n or self.closed, timeout) and count() >= n
            seen = count()
        assert ok, f"{seen} of {n} lines with {text!r} in:\n" + "".join(self.lines[-30:])

    def text(self) -> str:
        self.thread.join(30)
        return "".join(self.lines)


def observer(err: Lines, port: int, keys: str | list[str]) -> Listener:
    """A Listener with the observer credentials of the secured `amps up` whose stderr is `err`
    (it names its monitor config when it starts)."""
    line = err.wait_for("amps up: session", "observe with")
    return Listener(f"tcp/127.0.0.1:{port}", keys, Path(line.split("--config ")[1].split()[0]))


class Listener:
    """A Zenoh session of the test, connected to a session's router, collecting what it hears on
    `keys` (one key expression or several): a peer, or a client (`client`; with `config`, a client
    config of `amps keys`, with those credentials)."""

    def __init__(self, endpoint: str, keys: str | list[str], config: Path | None = None, client: bool = False):
        import zenoh

        from amps.engine.bus import bus_config

        if config or client:  # a client hears only through the router
            conf = bus_config([endpoint], [], "client", config)
        else:
            conf = bus_config([endpoint], ["tcp/127.0.0.1:0"], "peer")
        self.session = zenoh.open(conf)
        self.heard: list = []
        self.cond = threading.Condition()

        def on_sample(sample) -> None:
            try:
                msg = decode(sample.payload.to_bytes())
            except Exception:  # not ours to judge here
                return
            with self.cond:
                self.heard.append(msg)
                self.cond.notify_all()

        self.subs = [self.session.declare_subscriber(k, on_sample) for k in ([keys] if isinstance(keys, str) else keys)]

    def wait_for(self, predicate, timeout: float = 60.0):
        """The first message heard for which `predicate` holds; AssertionError after `timeout`."""
        return self.heard[self.wait_index(predicate, timeout)]

    def wait_index(self, predicate, timeout: float = 60.0, since: int = 0) -> int:
        """Where in `heard` the first message from `since` on for which `predicate` holds is."""
        def found() -> int | None:
            return next((i for i in range(since, len(self.heard)) if predicate(self.heard[i])), None)

        with self.cond:
            ok = self.cond.wait_for(lambda: found() is not None, timeout)
            assert ok, f"nothing matching heard within {timeout} s ({len(self.heard)} messages heard)"
            return found()

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def killed(tmp_path: Path, session: str, flags: list, victim: str, key: str, waits: list) -> tuple[int, str, Path, dict]:
    """`amps up` of `session` whose `victim` service is killed (kill -9) each time one of `waits`
    (predicates over the messages heard on `key`, in turn) is met; (exit code, stderr, recording,
    summary)."""
    port, rec, js = free_port(), tmp_path / f"{session}.mcap", tmp_path / f"{session}.json"
    p = amps_popen("up", "--session", session, "--router", f"tcp/127.0.0.1:{port}", *flags, "--record", rec, "--json", js,
                   "--timeout", 150)
    err = Lines(p.stderr)
    try:
        with observer(err, port, [key, f"amps/{session}/environment/session_start"]) as bus:
            since = 0
            for i, met in enumerate(waits):
                if i:  # after a kill: only what the restarted part says (not a message still on its way from the broken one)
                    since = bus.wait_index(lambda m: isinstance(m, SessionStart) and m.config.first_episode > 0, since=since)
                since = bus.wait_index(met, since=since)
                os.kill(children(p.pid)[victim], signal.SIGKILL)
                since += 1
        p.wait(150)
    finally:
        stop_all({"up": p})
    return p.returncode, err.text(), rec, json.loads(js.read_text()) if js.exists() else {}


def teach(page, judge=lambda state: 1, windows: int | None = None) -> dict[tuple[int, int], int]:
    """Be the person at a web teacher's page (Playwright): for every feedback window it opens,
    `judge(state)` says +1 (Good, clicked) or -1 (Bad, key B), or None (no click: the caller does
    what it wants with that window); until the session is done, or `windows` clicks are taken.
    Returns the clicks the page says were taken, by the (episode, step) the page says they went
    to: on a loaded machine a window can close between the look and the click, and then the click
    is refused (or, for a button that is gone, not made), as it would be for a person."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    clicked, last = {}, "null"
    while windows is None or len(clicked) < windows:
        page.wait_for_function("k => state && (state.done || (state.phase === 'open' && JSON.stringify(state.window) !== k))",
                               arg=last)
        s = page.evaluate("state")
        if s["done"]:
            break
        last = json.dumps(s["window"], separators=(",", ":"))  # as JSON.stringify writes it
        value = judge(s)
        if value is None:
            continue
        before = page.evaluate("JSON.stringify(state.last)")
        try:
            page.click("#good", timeout=5_000) if value == 1 else page.keyboard.press("b")
        except PlaywrightTimeout:  # the window closed first: its button is gone
            continue
        page.wait_for_function("b => state.done || JSON.stringify(state.last) !== b", arg=before)
        got = page.evaluate("state.last")
        if got is not None and got["accepted"]:
            clicked[(got["episode"], got["step"])] = got["value"]
    return clicked


CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
"""Debian's chromium (Playwright's own browser download is not used)."""
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
ROOT = Path(__file__).resolve().parent.parent


def keep(shot: Path) -> None:
    """`make screenshots` (AMPS_SCREENSHOTS=1) puts the tests' screenshots in docs/; `make test` leaves docs/ alone."""
    if os.environ.get("AMPS_SCREENSHOTS") and shot.exists():
        shutil.copy(shot, ROOT / "docs" / shot.name)


def status(url: str, data: bytes | None = None) -> int:
    """The HTTP status of a GET (or, with `data`, a POST) of `url`."""
    try:
        with urllib.request.urlopen(urllib.request.Request(url, data=data), timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


def until_page(page, expr: str, proc: subprocess.Popen, err: Lines, timeout_s: float = 600) -> None:
    """`page.wait_for_function(expr)` for a page served by `proc` (stderr `err`), failing as soon as
    `proc` exits first, and failing after `timeout_s` with what the process said and the page's state
    (a page cannot tell a session that is slow from one that stalled, or from a server that is gone)."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            page.wait_for_function(expr, timeout=2_000)
            return
        except PlaywrightTimeout:
            pass
        gone = proc.poll() is not None
        if gone or time.monotonic() > deadline:
            try:
                state = page.evaluate("JSON.stringify(state)")
            except Exception as e:  # noqa: BLE001 - a diagnostic only
                state = f"(unreadable: {e})"
            said = "".join(err.lines[-80:])
            why = f"exited {proc.returncode}" if gone else f"still running after {timeout_s:.0f} s"
            raise AssertionError(f"waiting for {expr}: the process {why}; the page's state: {state}\n{said}")
