"""The web teacher's page server: a person clicks Good or Bad on the robot's pushes.

aiohttp, in a thread of the teacher service, beside its Zenoh session (docs/design.md, "The web
teacher"). The page (amps/web/teacher.html, plain HTML/CSS/JS, no CDN) connects a WebSocket; the
server sends it the whole page state after every change and takes its clicks. The timing is the
server's: a push stays on screen `step_delay` seconds, then the feedback window is open for
`feedback_window` seconds, then it closes with 0 if nobody clicked. Every click, taken or refused,
and every connect, disconnect, refused request or malformed message is published (and so recorded).
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import secrets
import sys
import threading
import time
from collections import Counter
from enum import Enum
from importlib import resources
from urllib.parse import urlsplit

import zenoh
from aiohttp import WSMsgType, web

from amps.core.attention.schedules import attended_episodes
from amps.core.errors import ConfigError
from amps.core.tasks.cup import ACTIONS
from amps.engine.bus import LIVELINESS, open_session, stop_on_signals
from amps.engine.cores import WebTeacherNode
from amps.engine.nodes import lane_view
from amps.schemas.messages import (
    Click,
    Header,
    LaneAction,
    LaneAttention,
    LaneFeedback,
    LaneObservation,
    LaneTransition,
    LaneTrueAttention,
    Message,
    PageEvent,
    PageSignal,
    SessionConfig,
    SessionEnd,
    SessionStart,
)
from amps.services.runtime import Inbox, log_for

NEXT_ENV = "AMPS_WEB_NEXT"
"""Environment variable: another session follows on this page (a study's practice): the page reconnects after the end."""
TOKEN_ENV = "AMPS_WEB_TOKEN"
"""Environment variable: the page's token (else the service makes one). Never a command-line flag."""
DIRECTIONS = {"north": "north", "south": "south", "east": "east", "west": "west", "end": "end"}
"""The learner's action names as the page says them (end: the robot stays, and the episode ends)."""
SURVEY_ENV = "AMPS_SURVEY_URL"
"""Environment variable: the study's survey page (with its token), shown on the teacher's page while
the participant is away (`amps study run`)."""
ANNOUNCE = 0.4
"""Seconds the robot's announcement ("I will push the cup east") is on the page before its push,
on steps the person watches."""
TIMELINE = 200
"""Steps of true vs perceived attention the page shows."""
PACE = 0.05
"""Seconds between two states a page is sent when only the robot's progress changed (KEPT did not)."""
KEPT = ("phase", "window", "asked", "done", "stopped", "last", "page_attention", "watching", "attending", "session", "paused")
"""The page state's keys a person acts on: a change of any is sent at once, never merged with the next."""
class Phase(str, Enum):
    """Where the page is in a step, as the person sees it (the page's `phase`, its JSON a string)."""

    WAITING = "waiting"
    """No step on screen yet (the session has not started)."""
    SHOWING = "showing"
    """A window is coming: the announcement, then the push, then `step_delay`."""
    OPEN = "open"
    """The buttons take a click until `feedback_window` runs out."""
    CLOSING = "closing"
    """A click (or the silence) is on its way to the core: another click is late."""
    CLOSED = "closed"
    """The window was answered; the robot goes on."""
    AWAY = "away"
    """A push answered at once, without a window: the person is away, or no page was open."""
    PAUSED = "paused"
    """The experimenter paused the session: the next window waits (amps study serve's dashboard)."""


MOVES = {
    Phase.WAITING: {Phase.SHOWING, Phase.AWAY, Phase.CLOSED, Phase.PAUSED},
    Phase.SHOWING: {Phase.OPEN, Phase.CLOSED},
    Phase.OPEN: {Phase.CLOSING, Phase.CLOSED},
    Phase.CLOSING: {Phase.CLOSED},
    Phase.CLOSED: {Phase.SHOWING, Phase.AWAY, Phase.CLOSED, Phase.PAUSED},
    Phase.AWAY: {Phase.SHOWING, Phase.AWAY, Phase.CLOSED, Phase.PAUSED},
    Phase.PAUSED: {Phase.SHOWING, Phase.AWAY, Phase.CLOSED},
}
"""The moves a teacher's page makes; any other is a defect, logged (the session goes on). The core
(amps.engine.cores.WebTeacherNode) owns the open window: the page only shows it."""

MAX_MESSAGE = 4096
"""Bytes a page message may have; a longer one is malformed."""
LOCAL_NAMES = ("127.0.0.1", "localhost", "::1")
NAMES_ENV = "AMPS_WEB_NAMES"
"""More host names the pages answer to (comma-separated), besides LOCAL_NAMES and the address they
are bound to: a request whose Host or Origin names another is refused (DNS rebinding, another
site's page calling this one)."""
REPORT_EVERY = 1.0
"""Seconds between two reports of refused requests or dropped page messages: they are counted, and
logged and recorded as one summary a second at most, never one event per request."""
MAX_PAGES = {"teacher": 2, "watch": 8}
"""WebSockets a page server holds at once: the teacher's page (and the same page reconnecting
before the old socket is gone), a few watchers; more are refused and counted."""


def _named(value: str, names: set[str], origin: bool) -> bool:
    """Whether a Host header (`host[:port]`) or an Origin (`http[s]://host[:port]`) names one of `names`."""
    try:
        parts = urlsplit(value if origin else f"//{value}")
        parts.port  # noqa: B018 - raises ValueError for a port that is not one
    except ValueError:
        return False
    return (not origin or parts.scheme in ("http", "https")) and (parts.hostname or "") in names


DROPS = ("malformed", "binary")
"""Kinds of refusal that are a page message dropped (the others are requests refused)."""


def _counts(counts: dict[str, int]) -> str:
    return ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))


async def _no_icon(request: web.Request) -> web.Response:
    return web.Response(status=204)


def page_html() -> str:
    return resources.files("amps").joinpath("web/teacher.html").read_text()


class AppThread:
    """An aiohttp application in a thread of its own, bound to `host`:`port` (0: any free port), that
    serves only requests carrying its token: the teacher's page, the watcher's, the study's survey."""

    def __init__(self, host: str, port: int, token: str | None, log: logging.Logger):
        self.host, self.port, self.log = host, port, log
        self.token = token or secrets.token_urlsafe(16)
        self.loop: asyncio.AbstractEventLoop | None = None
        self.forbidden = 0
        self.started = threading.Event()
        self.tasks: set[asyncio.Task] = set()
        self.error: OSError | None = None
        self.names = {*LOCAL_NAMES, *(n.strip().lower() for n in os.environ.get(NAMES_ENV, "").split(",") if n.strip())}
        if host not in ("0.0.0.0", "::", ""):  # bound to one address: the page is reached by it
            self.names.add(host.strip("[]").lower())
        self.refusals: Counter[str] = Counter()
        """Refused requests and dropped page messages since the last report, by kind (token, host,
        origin, sockets; malformed, binary: DROPS)."""
        self.first: dict[str, str] = {}
        """The first detail of each kind since the last report (a dropped message's why)."""
        self.reported_at = 0.0
        self.report_timer: asyncio.TimerHandle | None = None

    def routes(self, app: web.Application) -> None:
        """Add the application's routes."""
        raise NotImplementedError

    async def running(self) -> None:
        """Called in the server's thread once it listens."""

    async def closing(self) -> None:
        """Called in the server's thread before it closes."""

    def serve(self) -> None:
        """Serve the page (raises OSError if the address is taken)."""
        self.thread = threading.Thread(target=self._run, name="web", daemon=True)
        self.thread.start()
        self.started.wait(30)
        if self.error:
            raise self.error
        self.url = f"http://{self.host}:{self.port}/?token={self.token}"

    def serve_as(self, what: str) -> None:
        """serve(), an address that cannot be taken a ConfigError naming `what` (the survey, the dashboard)."""
        try:
            self.serve()
        except OSError as e:
            raise ConfigError(f"cannot serve {what} on {self.host}:{self.port}: {e}") from None

    def stop(self) -> None:
        if self.loop is not None:
            try:
                asyncio.run_coroutine_threadsafe(self._close(), self.loop).result(10)
            except TimeoutError:
                self.log.warning("the page server did not close within 10 s")
            self.loop.call_soon_threadsafe(self.loop.stop)
            self.thread.join(10)

    def _run(self) -> None:
        self.loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self.loop)
        app = web.Application(client_max_size=MAX_MESSAGE)
        self.routes(app)
        app.router.add_get("/favicon.ico", _no_icon)  # a browser asks; nothing to refuse
        self.runner = web.AppRunner(app, access_log=None)
        try:
            self.loop.run_until_complete(self.runner.setup())
            site = web.TCPSite(self.runner, self.host, self.port)
            self.loop.run_until_complete(site.start())
            self.port = site._server.sockets[0].getsockname()[1]
        except OSError as e:
            self.error = e
            self.started.set()
            return
        self.loop.run_until_complete(self.running())
        self.started.set()
        self.loop.run_forever()
        self.loop.close()

    async def _close(self) -> None:
        self._report()  # what was refused since the last report
        await self.closing()
        await self.runner.cleanup()
        others = [t for t in self.tasks if t is not asyncio.current_task()]
        for t in others:
            t.cancel()
        await asyncio.gather(*others, return_exceptions=True)

    def allowed(self, request: web.Request) -> bool:
        """Whether the request names a Host (and an Origin, if any) this server answers to and carries
        the token; a refusal is counted and reported (refuse)."""
        why = None if _named(request.headers.get("Host", ""), self.names, origin=False) else "host"
        origin = request.headers.get("Origin")
        if why is None and origin is not None and not _named(origin, self.names, origin=True):
            why = "origin"
        if why is None and not secrets.compare_digest(request.query.get("token", "").encode(), self.token.encode()):
            why = "token"  # (compared as bytes: any text)
        if why is None:
            return True
        self.forbidden += 1
        self.refuse(why, str(request.remote or ""))
        return False

    def refuse(self, why: str, detail: str = "") -> None:
        """Count a refused request or a dropped page message (`why` its kind); report the counts at
        most every REPORT_EVERY seconds."""
        self.refusals[why] += 1
        self.first.setdefault(why, detail)
        now = time.monotonic()
        if now >= self.reported_at + REPORT_EVERY:
            self._report()
        elif self.report_timer is None and self.loop is not None:
            self.report_timer = self.loop.call_later(self.reported_at + REPORT_EVERY - now, self._report)

    def _report(self) -> None:
        """The refusals since the last report, as one log line and one summary (refused)."""
        if self.report_timer is not None:
            self.report_timer.cancel()
            self.report_timer = None
        self.reported_at = time.monotonic()
        counts, first, self.refusals, self.first = self.refusals, self.first, Counter(), {}
        refused = {k: n for k, n in counts.items() if k not in DROPS}
        dropped = {k: n for k, n in counts.items() if k in DROPS}
        if refused:
            self.log.warning("refused %d request(s) since the last report (%s), the first from %s; %d so far",
                             sum(refused.values()), _counts(refused), first[next(iter(refused))] or "?", self.forbidden)
        if dropped:
            self.log.warning("dropped %d malformed page message(s) since the last report (%s), the first: %s",
                             sum(dropped.values()), _counts(dropped), first[next(iter(dropped))])
        if counts:
            self.refused(refused, dropped, first)

    def refused(self, refused: dict[str, int], dropped: dict[str, int], first: dict[str, str]) -> None:
        """What was refused and dropped since the last report, by kind: a subclass records it."""

    def _spawn(self, coro) -> None:
        """Run `coro` as a task the server holds on to: the event loop keeps only weak references to
        tasks, and a window's timer that was collected mid-sleep never closed its window (the
        session stalled)."""
        task = self.loop.create_task(coro)
        self.tasks.add(task)
        task.add_done_callback(self.tasks.discard)


class PageServer(AppThread):
    """The page over aiohttp in a thread of its own, with the page's state built from the session's
    messages: the teacher's page (WebTeacher) and the watcher's (Watcher) are this with more."""

    def __init__(self, cfg: SessionConfig, host: str, port: int, token: str | None, log: logging.Logger, watch: bool = False):
        super().__init__(host, port, token, log)
        self.cfg = cfg
        self.pages: set[web.WebSocketResponse] = set()
        self.max_pages = MAX_PAGES["watch" if watch else "teacher"]
        self.malformed = 0
        # The page's state, changed only in the server's thread.
        t = cfg
        self.state = {
            "session": t.session, "algorithm": t.algorithm, "width": t.width, "depth": t.depth, "start": list(t.start),
            "goal": list(t.goal), "max_pushes": t.max_pushes, "episodes": t.episodes, "window_s": t.feedback_window,
            "episode": t.first_episode, "step": 0, "cup": list(t.start), "fallen": [], "returns": [], "ret": 0.0,
            "pushes": 0, "announce": None, "push": None, "phase": Phase.WAITING, "closes_in_ms": 0, "window": None,
            "attending": True, "done": False, "last": None, "watching": True, "asked": True,
            "page_attention": False, "watch": watch, "timeline": [], "stopped": False,
            "survey": "" if watch else os.environ.get(SURVEY_ENV, ""),
            "show_curve": watch or t.show_curve, "show_perceived": watch or t.show_perceived, "paused": False,
            "next": not watch and bool(os.environ.get(NEXT_ENV)),
        }
        self.asked = attended_episodes(t.schedule, t.episodes)
        """The schedule: in which episodes the person is asked to watch (the page says when to look away)."""
        self.perceived: dict[tuple[int, int], bool] = {}
        self.shown_at = 0.0
        self.closes_at = 0.0
        self.opened = threading.Event()
        """A page has connected (the session starts then)."""

    def _publish(self, msg: Message) -> None:
        """A page message (a connect, a refused request...): the watcher's page has nobody to tell."""

    def _present(self, event: PageEvent) -> None:
        self._publish(event)

    def _on_page(self, data: str) -> None:
        self._malformed("a watching page sends nothing")

    def apply(self, msg: Message) -> None:
        """Change the page's state by one message of the session (in the server's thread)."""
        s = self.state
        match msg:
            case SessionStart():
                c = msg.config  # the session's own settings (a watcher may have started with none)
                s["page_attention"] = c.attention == "page"  # the attention service's own setting
                s.update(session=c.session, algorithm=c.algorithm, width=c.width, depth=c.depth, start=list(c.start),
                         goal=list(c.goal), max_pushes=c.max_pushes, episodes=c.episodes, window_s=c.feedback_window)
                self.asked = attended_episodes(c.schedule, c.episodes)
            # Lane 0: a one-run session's (the page shows one lane). The watcher's page follows the
            # observations; the teacher's follows the pushes it shows, which an observation of the
            # next step comes ahead of: its step starts with the robot's action.
            case LaneObservation(header=h) if 0 in msg.lanes and s["watch"]:
                v = lane_view(msg)
                s["episode"], s["step"], s["cup"] = h.episode, h.step, [v.x, v.y]
                s["asked"] = self._asked(h.episode)
                if h.step == 0:
                    s["pushes"], s["ret"], s["push"] = 0, 0.0, None
            case LaneAction(header=h) if 0 in msg.lanes:
                s["episode"], s["step"] = h.episode, h.step
                s["asked"] = self._asked(h.episode)
                s["announce"] = DIRECTIONS[ACTIONS[lane_view(msg).action]]
                s["push"] = None
                if h.step == 0 and not s["watch"]:  # an episode's first push: the cup back at the start, the counts anew
                    s["pushes"], s["ret"], s["cup"] = 0, 0.0, list(s["start"])
            case LaneTransition() if 0 in msg.lanes:
                msg = lane_view(msg)
                s["push"] = {"from": [msg.x, msg.y], "to": [msg.next_x, msg.next_y], "fell": msg.fell,
                             "direction": ACTIONS[msg.action], "reward": msg.reward}
                s["cup"] = [msg.next_x, msg.next_y]
                s["pushes"] += 1
                s["ret"] += msg.reward
                if msg.fell:
                    s["fallen"].append([msg.next_x, msg.next_y])
                if msg.terminated or msg.truncated:
                    s["returns"].append(s["ret"])
                self.shown_at = time.monotonic()
            case LaneAttention(header=h) if 0 in msg.lanes:
                self.perceived[(h.episode, h.step)] = lane_view(msg).attending
            case LaneTrueAttention(header=h) if 0 in msg.lanes:
                truth = lane_view(msg).attending
                s["attending"] = truth
                seen = self.perceived.pop((h.episode, h.step), truth)
                self.perceived = {k: v for k, v in self.perceived.items() if k > (h.episode, h.step)}  # perceived ahead, never played
                s["timeline"] = [*s["timeline"][-(TIMELINE - 1):], [h.episode, h.step, truth, seen]]
            case SessionEnd():
                s["done"] = True

    def _asked(self, episode: int) -> bool:
        """Whether the protocol asks the person to watch episode `episode`."""
        return bool(self.asked[episode]) if episode < len(self.asked) else True

    # --- the server's thread ---------------------------------------------------------------------

    def routes(self, app: web.Application) -> None:
        app.router.add_get("/", self._page)
        app.router.add_get("/ws", self._ws)

    async def running(self) -> None:
        self.outbox: asyncio.Queue[str] = asyncio.Queue()
        self.kept, self.progress, self.progress_at, self.progress_timer = "", None, 0.0, None
        self._spawn(self._sender())

    async def closing(self) -> None:
        s = self.state
        s["stopped"] = not s["done"]  # stopped before its end (interrupted, a service gone)
        s["done"], s["phase"], s["window"] = True, Phase.CLOSED, None
        self._changed()
        await self.outbox.join()
        for ws in list(self.pages):
            await ws.close()

    def refused(self, refused: dict[str, int], dropped: dict[str, int], first: dict[str, str]) -> None:
        """Recorded as one PageEvent of each kind, with its count (a summary a second at most)."""
        for event, counts in (("forbidden", refused), ("malformed", dropped)):
            if counts:
                self._publish(PageEvent(header=self._header(), event=event, pages=len(self.pages), count=sum(counts.values()),
                                        detail=_counts(counts)[:64]))

    async def _page(self, request: web.Request) -> web.Response:
        if not self.allowed(request):
            return web.Response(status=403, text="403: this page needs the token amps printed\n")
        return web.Response(text=page_html(), content_type="text/html")

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if not self.allowed(request):
            return web.Response(status=403, text="403\n")
        if len(self.pages) >= self.max_pages:
            self.forbidden += 1
            self.refuse("sockets", str(request.remote or ""))
            return web.Response(status=429, text=f"429: this page takes {self.max_pages} connections at once\n")
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE, heartbeat=10)
        await ws.prepare(request)
        self.pages.add(ws)
        self._present(PageEvent(header=self._header(), event="connect", pages=len(self.pages)))
        self.opened.set()
        await ws.send_str(json.dumps(self._snapshot()))
        try:
            async for m in ws:
                if m.type == WSMsgType.TEXT:
                    self._on_page(m.data)
                elif m.type == WSMsgType.BINARY:
                    self.malformed += 1
                    self.refuse("binary", f"a binary frame of {len(m.data)} bytes")
                elif m.type == WSMsgType.ERROR:
                    break
        finally:
            self.pages.discard(ws)
            self._present(PageEvent(header=self._header(), event="disconnect", pages=len(self.pages)))
        return ws

    def _header(self, episode: int | None = None, step: int | None = None) -> Header:
        """A header at the step on screen (or the one given)."""
        s, c = self.state, self.cfg
        return Header(session=c.session, run=c.run, episode=s["episode"] if episode is None else episode,
                      step=s["step"] if step is None else step)

    def _malformed(self, why: str) -> None:
        self.malformed += 1
        self.refuse("malformed", why[:200])

    def _snapshot(self) -> dict:
        s = dict(self.state)
        s["closes_in_ms"] = max(0, int((self.closes_at - time.monotonic()) * 1000)) if s["phase"] is Phase.OPEN else 0
        return s

    def _changed(self) -> None:
        """Queue the state as it is now for every page. A change of what a person acts on (KEPT: the
        window and its phase, the protocol's ask, a click's result, the end) is sent at once and in
        order; a change of progress only (the next step, the cup, the timeline) at most every PACE
        seconds, the latest one: an unwatched robot runs hundreds of steps a second, and a page sent
        each of them fell seconds behind (its last states, the session's end among them, were lost
        when the service left)."""
        if not self.pages:
            return
        snap = self._snapshot()
        kept = json.dumps([snap[k] for k in KEPT])
        self.progress = json.dumps(snap)
        if kept != self.kept:
            self.kept = kept
            self._send_progress()
        elif self.progress_timer is None:
            wait = self.progress_at + PACE - time.monotonic()
            if wait <= 0:
                self._send_progress()
            else:
                self.progress_timer = self.loop.call_later(wait, self._send_progress)

    def _send_progress(self) -> None:
        """Queue the latest state (once)."""
        if self.progress_timer is not None:
            self.progress_timer.cancel()
            self.progress_timer = None
        if self.progress is not None:
            self.outbox.put_nowait(self.progress)
            self.progress, self.progress_at = None, time.monotonic()

    async def _sender(self) -> None:
        while True:
            text = await self.outbox.get()
            for ws in list(self.pages):
                try:
                    await ws.send_str(text)
                except (ConnectionError, RuntimeError):
                    self.pages.discard(ws)
            self.outbox.task_done()


class WebTeacher(PageServer):
    """The page server of one web-teacher service: the page's clicks are the core's answers."""

    def __init__(self, node: WebTeacherNode, host: str, port: int, token: str | None, log: logging.Logger):
        super().__init__(node.cfg, host, port, token, log)
        self.node = node
        self.submit = None
        self.closed: set[tuple[int, int]] = set()
        """Windows that have closed (a click for one is late)."""
        self.shown: tuple[int, int] | None = None
        """(episode, step) of the last push shown on the page."""
        self.pausing: tuple[int, int] | None = None
        """(episode, step) of the step paused for last (away_pace)."""
        self.unshown: dict[tuple[int, int], LaneTransition] = {}
        """Pushes come before they are shown (the core judges a step once its action, observation and
        true attention have come too, in any order): kept until their window opens or they are answered."""

    # --- the service side (Zenoh threads, under the node's lock) ---------------------------------

    def routes(self, app: web.Application) -> None:
        super().routes(app)
        app.router.add_post("/pause", self._pause_request)

    async def _pause_request(self, request: web.Request) -> web.Response:
        """POST {"paused": true|false} with the page's token (the experimenter's dashboard): the
        session pauses before its next window, or goes on."""
        if not self.allowed(request):
            return web.Response(status=403, text="403\n")
        try:
            body = await request.text()
            m = json.loads(body) if len(body) <= MAX_MESSAGE else None
            if not isinstance(m, dict) or set(m) != {"paused"} or type(m["paused"]) is not bool:
                raise ValueError("expected {paused: true|false}")
        except (ValueError, UnicodeDecodeError) as e:
            self._malformed(str(e))
            return web.Response(status=400, text=f"400: {str(e)[:120]}\n")
        self.submit(lambda: self.node.pause(m["paused"]))
        self._update(None, [], self.node.open_key, self.node.pending)  # a held window opens now, on going on
        return web.json_response({"paused": self.node.held})

    def start(self, submit) -> None:
        """Serve the page (raises OSError if the address is taken); `submit` gives the node input."""
        self.submit = submit
        self.serve()

    def wait_for_page(self, stop: threading.Event) -> bool:
        """Block until a page connects (True) or `stop` is set (False), saying every 30 s where to go."""
        while not self.opened.wait(0.1):
            if stop.is_set():
                return False
            if int(time.monotonic() * 10) % 300 == 0:
                self.log.info("waiting for the teacher's page: open %s", self.url)
        return True

    def saw(self, msg: Message | None, answers: list[Message]) -> None:
        """An input the node handled (None: a submitted one), and what it answered."""
        opened, pending = self.node.open_key, self.node.pending
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self._update, msg, answers, opened, pending)

    def _publish(self, msg: Message) -> None:
        """Publish a page message from the server's thread (through the node's lock)."""
        self.submit(lambda: [msg])

    def _present(self, event: PageEvent) -> None:
        """Tell the core whether a page is open (none: it answers 0 at once), with the page event."""
        def change():
            self.node.present = event.pages > 0
            return [event]
        self.submit(change)

    def _on_signal(self, m: dict) -> None:
        """What the page shows of the person: published for the `page` attention tracker (and recorded)."""
        fields = {k: m[k] for k in ("visible", "focused", "watching")}
        if not all(type(v) is bool for v in fields.values()) or type(m["idle_ms"]) is not int or not 0 <= m["idle_ms"] <= 86_400_000:
            raise ValueError("a signal needs visible, focused, watching (true/false) and idle_ms (0 to a day)")
        self.state["watching"] = fields["watching"]
        self._publish(PageSignal(header=self._header(), idle_ms=m["idle_ms"], **fields))
        self._changed()

    def _on_page(self, data: str) -> None:
        try:
            m = json.loads(data)
            if isinstance(m, dict) and m.get("type") == "signal":
                return self._on_signal(m)
            kind, value, episode, step = m["type"], m["value"], m["episode"], m["step"]
            if kind != "click" or value not in (-1, 1) or not all(type(v) is int for v in (episode, step)):
                raise ValueError("not a click of +1 or -1 for an (episode, step)")
            if not self.node.possible(self._header(episode, step)):
                raise ValueError(f"no step ({episode}, {step}) in this session")
        except (ValueError, KeyError, TypeError, RecursionError) as e:
            self._malformed(str(e))
            return
        key = (episode, step)
        reaction = int((time.monotonic() - self.shown_at) * 1000)
        if key == self.node.open_key and self.state["phase"] is Phase.OPEN:
            def take():
                if self.node.open_key != key:
                    return [Click(header=self.node.header(*key), value=value, accepted=False, reason="late",
                                  reaction_ms=min(reaction, 3_600_000))]
                return [Click(header=self.node.header(*key), value=value, accepted=True, reaction_ms=reaction),
                        *self.node.answer(value, reaction)]
            self._taking(take)
            return
        showing = self.state["window"] == list(key)
        reason = ("away" if key == self.node.open_key and self.node.paused else
                  "late" if key in self.closed or (showing and self.state["phase"] is Phase.CLOSING) else
                  "early" if showing and self.state["phase"] is Phase.SHOWING else "stale")
        self.log.info("refused a click for episode %d, step %d (%s)", *key, reason)
        self.state["last"] = {"episode": episode, "step": step, "value": value, "accepted": False, "reason": reason,
                              "during": self.state["window"]}
        self._publish(Click(header=self._header(*key), value=value, accepted=False, reason=reason,
                            reaction_ms=max(-1, min(reaction, 3_600_000))))
        self._changed()

    def _taking(self, take) -> None:
        self._move(Phase.CLOSING)  # one click per window: the next is refused as late

        for c in (a for a in self.submit(take) if isinstance(a, Click)):
            h = c.header
            self.state["last"] = {"episode": h.episode, "step": h.step, "value": c.value, "accepted": c.accepted,
                                  "reason": c.reason, "during": self.state["window"]}
        self._changed()

    def _move(self, phase: Phase, window: tuple[int, int] | None = None) -> None:
        """The page's next phase, with the window it shows (None: none); a move MOVES does not
        allow is logged, a defect of this server, not of the person's input."""
        s = self.state
        if phase not in MOVES[s["phase"]]:
            self.log.error("the teacher's page moved from %s to %s (window %s): not a move it makes", s["phase"].value,
                           phase.value, s["window"])
        keep = phase in (Phase.OPEN, Phase.CLOSING)  # the window on screen stays
        s["phase"], s["window"] = phase, (list(window) if window is not None else s["window"] if keep else None)

    def _show(self, t: LaneTransition) -> None:
        """The push on the page, once (a window may open after the push was shown)."""
        key = (t.header.episode, t.header.step)
        self.unshown.pop(key, None)
        if self.shown != key:
            self.shown = key
            self.apply(t)

    def _update(self, msg: Message | None, answers: list[Message], opened: tuple[int, int] | None,
                pending) -> None:
        s = self.state
        if isinstance(msg, LaneTransition):  # shown when its window opens, or when it is answered at once
            self.unshown[(msg.header.episode, msg.header.step)] = msg
        elif msg is not None:
            self.apply(msg)
        # A window opens when the core has both the push and the true attention of its step, in
        # whichever order they came: the person watches the announcement, the push, the window.
        s["paused"] = self.node.held
        if opened is not None and pending is not None and self.node.held and list(opened) != s["window"] and opened not in self.closed:
            if s["phase"] is not Phase.PAUSED:  # the experimenter paused: the window waits
                self._move(Phase.PAUSED)
        elif opened is not None and pending is not None and list(opened) != s["window"] and opened not in self.closed:
            if self.node.paused:  # the person is away: the step's pace, no window on screen
                if opened != self.pausing:
                    self.pausing = opened
                    self._move(Phase.AWAY)
                    self._spawn(self._pause(opened, lambda t=pending.msg: self._show(t)))
            else:
                self._move(Phase.SHOWING, opened)
                self._spawn(self._open(opened, lambda t=pending.msg: self._show(t)))
        for a in answers:
            if isinstance(a, LaneFeedback):
                key = (a.header.episode, a.header.step)
                if key in self.unshown and s["window"] != list(key):  # answered at once (away, no page): the push now
                    self._show(self.unshown[key])
                    self._move(Phase.AWAY)
                self.closed.add(key)
                if s["window"] == list(key):
                    self._move(Phase.CLOSED)
        self._changed()

    async def _open(self, key: tuple[int, int], show) -> None:
        await asyncio.sleep(ANNOUNCE)
        show()
        self._changed()
        await asyncio.sleep(self.cfg.step_delay)
        if self.node.open_key != key:  # answered already (the page closed: silence)
            return
        self._move(Phase.OPEN, key)
        self.closes_at = time.monotonic() + self.cfg.feedback_window
        self._changed()
        await asyncio.sleep(self.cfg.feedback_window)
        if self.node.open_key != key or self.state["phase"] is not Phase.OPEN:
            return

        self._taking(lambda: self._silence(key))

    async def _pause(self, key: tuple[int, int], show) -> None:
        """A step while the person is away (away_pace): the pace of a watched one, announcement,
        push, delay and the window's length, then 0; the page shows no buttons meanwhile."""
        await asyncio.sleep(ANNOUNCE)
        show()
        self._changed()
        await asyncio.sleep(self.cfg.step_delay + self.cfg.feedback_window)
        if self.node.open_key == key:
            self.submit(lambda: self._silence(key))
        self.closed.add(key)
        self._changed()

    def _silence(self, key: tuple[int, int]) -> list[Message]:
        """Close window `key` with 0 (nobody clicked in time, or no page is open); under the node's lock."""
        if self.node.open_key != key:
            return []
        return self.node.answer(0, -1)


class Watcher(PageServer):
    """`amps watch`: the same page without the buttons, for a live session of any teacher (or one
    that `amps replay play` puts on the bus). It only subscribes: nothing it does reaches the session."""

    def __init__(self, cfg: SessionConfig, host: str, port: int, token: str | None, log: logging.Logger):
        super().__init__(cfg, host, port, token, log, watch=True)
        self.heard = 0

    def hear(self, msg: Message) -> None:
        """A message of the session (from a Zenoh thread)."""
        self.heard += 1
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self._hear, msg)

    def _hear(self, msg: Message) -> None:
        self.apply(msg)
        self._changed()


def watch(sid: str, conf, host: str, port: int) -> int:
    """Serve the watching page of session `sid` until SIGINT/SIGTERM; return an exit code."""
    log = log_for("watch")
    done = threading.Event()
    stop_on_signals(done)
    page = Watcher(SessionConfig(session=sid), host, port, os.environ.get(TOKEN_ENV), log)
    with open_session(conf) as session:
        inbox = Inbox(log)

        def on_sample(sample: zenoh.Sample) -> None:
            msg = inbox.decode(sample)
            if msg is not None and msg.header.session == sid:
                page.hear(msg)

        sub = session.declare_subscriber(f"amps/{sid}/**", on_sample)
        # After the subscriber: `amps replay play --wait-for watch` then knows it before its first message.
        token = session.liveliness().declare_token(LIVELINESS.format(session=sid, service="watch"))
        try:
            page.serve()
        except OSError as e:
            log.error("cannot serve the page on %s:%s: %s", host, port, e)
            return 2
        print(f"amps watch: session {sid} at {page.url}", file=sys.stderr, flush=True)
        while not done.wait(0.2):
            pass
        sub.undeclare()
        token.undeclare()
        page.stop()
    log.info("heard %d messages of session %s, dropped %d", page.heard, sid, inbox.dropped)
    return 0
