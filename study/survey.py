"""The study's survey: for every cell of the table, in an order seeded by the participant id, each
of the five actions judged good, bad or neutral, with the cell before and after the action stated
(docs/design.md, "The study").

Answers go to `P.survey.json` beside the participant's recording, rewritten whole (atomically) on
every answer, so a page that is closed keeps what was answered; the file names its JSON Schema
(`survey.schema.json`, written beside it from the Struct below).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import threading
import time
from importlib import resources
from pathlib import Path
from typing import Literal

import msgspec
import numpy as np
from aiohttp import web

from amps.core.errors import ConfigError
from amps.core.tasks.cup import ACTIONS, Outcomes, Table
from amps.core.teacher import MIRROR, true_label
from amps.services.web import MAX_MESSAGE, AppThread
from amps.study.studyfile import StudyFile

ANSWERS = ("good", "bad", "neutral")
SAY = {"north": "push it north", "south": "push it south", "east": "push it east", "west": "push it west",
       "end": "stay (the episode ends)"}
"""How the page names each action (the learner's `end` is the survey's `stay`)."""
SCHEMA_FILE = "survey.schema.json"
FORMAT = "amps-survey"
VERSION = 2
"""2: the study file it was answered under, the consent, the questionnaire's ratings."""


class Answer(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One judgment: action `action` with the cup on cell (x, y)."""

    x: int
    y: int
    action: Literal["north", "south", "east", "west", "end"]
    answer: Literal["good", "bad", "neutral"]
    at_ms: int = 0
    """When it was given (ms since the epoch; 0 for a simulated participant)."""


class Rating(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One questionnaire item rated: `value` of its 1..points."""

    id: str
    value: int
    at_ms: int = 0


class Consent(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The participant's answer to the study file's consent text."""

    agreed: bool
    at_ms: int = 0


class Survey(msgspec.Struct, forbid_unknown_fields=True):
    """A participant's survey answers (the file P.survey.json)."""

    participant: str
    source: Literal["web", "simulated"]
    width: int
    depth: int
    goal: tuple[int, int]
    start: tuple[int, int]
    order: list[tuple[int, int]]
    """The cells in the order the page showed them."""
    answers: list[Answer] = []
    """The latest answer per (cell, action), in the order given."""
    study: StudyFile | None = None
    """The study file the participant took part under (`amps study run --study`), recorded whole."""
    consent: Consent | None = None
    ratings: list[Rating] = []
    """The latest rating per questionnaire item, in the order given."""
    schema: str = msgspec.field(name="$schema", default=SCHEMA_FILE)
    format: Literal["amps-survey"] = FORMAT
    version: int = VERSION

    @property
    def complete(self) -> bool:
        """Every cell and action judged, and every questionnaire item rated."""
        return len(self.answers) == total(self) and len(self.ratings) == len(self.items)

    @property
    def items(self) -> list:
        return list(self.study.questionnaire) if self.study is not None else []


def total(s: Survey) -> int:
    """Answers a whole survey has: every cell, every action."""
    return s.width * s.depth * len(ACTIONS)


def schema() -> dict:
    """The JSON Schema of a survey file."""
    return msgspec.json.schema(Survey)


def path_of(folder: Path, pid: str) -> Path:
    return folder / f"{pid}.survey.json"


def order(pid: str, table: Table) -> list[tuple[int, int]]:
    """Every cell once, in a random order seeded by the participant id."""
    cells = [(x, y) for y in range(table.depth) for x in range(table.width)]
    seed = int.from_bytes(hashlib.sha256(f"amps-survey/{pid}".encode()).digest()[:8], "little")
    perm = np.random.Generator(np.random.PCG64(seed)).permutation(len(cells))
    return [cells[i] for i in perm]


def new(pid: str, table: Table, source: str) -> Survey:
    return Survey(participant=pid, source=source, width=table.width, depth=table.depth, goal=table.goal, start=table.start,
                  order=order(pid, table))


def load(path: Path) -> Survey:
    """A survey file; ConfigError with one line if it is not one (or its answers are not of its table)."""
    try:
        s = msgspec.json.decode(path.read_bytes(), type=Survey)
    except (OSError, msgspec.ValidationError, msgspec.DecodeError) as e:
        raise ConfigError(f"{path}: not a survey file of this project ({e})") from None
    try:
        table = Table(width=s.width, depth=s.depth, start=s.start, goal=s.goal)
    except ConfigError as e:
        raise ConfigError(f"{path}: not a survey file of this project ({e})") from None
    cells = {(x, y) for y in range(table.depth) for x in range(table.width)}
    off = [a for a in s.answers if (a.x, a.y) not in cells]
    if off:
        raise ConfigError(f"{path}: an answer for cell ({off[0].x}, {off[0].y}), off its {s.width}x{s.depth} table")
    items = {q.id: q for q in s.items}
    bad = [r for r in s.ratings if r.id not in items or not 1 <= r.value <= items[r.id].points]
    if bad or len({r.id for r in s.ratings}) != len(s.ratings):
        raise ConfigError(f"{path}: a rating of item {(bad or s.ratings)[0].id!r} that its study file does not allow, or twice")
    keys = [(a.x, a.y, a.action) for a in s.answers]
    if len(set(keys)) != len(keys):
        twice = next(k for k in keys if keys.count(k) > 1)
        raise ConfigError(f"{path}: cell ({twice[0]}, {twice[1]}), {twice[2]} is answered twice (a survey holds one answer each)")
    return s


def save(survey: Survey, path: Path) -> None:
    """Write the survey whole, atomically (a reader never sees half a file), and its schema beside it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(msgspec.json.format(msgspec.json.encode(survey), indent=1))
    os.replace(tmp, path)
    schema_path = path.parent / SCHEMA_FILE
    text = json.dumps(schema(), indent=1)
    if not schema_path.is_file() or schema_path.read_text() != text:
        schema_path.write_text(text)


def with_answer(survey: Survey, a: Answer) -> Survey:
    """The survey with answer `a` in place of any earlier one for its cell and action."""
    kept = [b for b in survey.answers if (b.x, b.y, b.action) != (a.x, a.y, a.action)]
    return msgspec.structs.replace(survey, answers=[*kept, a])


def cells(table: Table) -> list[dict]:
    """What the page states for each cell: where each action takes the cup (from amps.core.tasks.cup: the
    environment's own rules)."""
    o = Outcomes(table)
    out = []
    for y in range(table.depth):
        for x in range(table.width):
            s = int(table.state(np.array([x]), np.array([y]))[0])
            acts = []
            for a, name in enumerate(ACTIONS):
                i = s * len(ACTIONS) + a
                to = [int(o.all.x[i]), int(o.all.y[i])]
                acts.append({"action": name, "say": SAY[name], "to": to, "fell": bool(o.all.fell[i]),
                             "goal": to == list(table.goal) and name != "end"})
            out.append({"x": x, "y": y, "actions": acts})
    return out


def simulated(pid: str, table: Table, accuracy: float, confusion: float, seed: int) -> Survey:
    """A simulated participant's answers: its own labels, the oracle's rule with its confusion (the
    mirror-image push judged) and its accuracy (a label flipped), every cell and action answered."""
    o = Outcomes(table)
    labels = true_label(table, o.x, o.y, o.action, o.all.x, o.all.y, o.all.fell)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 0x5E7, *pid.encode()])))
    survey = new(pid, table, "simulated")
    answers = []
    for x, y in survey.order:
        s = int(table.state(np.array([x]), np.array([y]))[0])
        for a, name in enumerate(ACTIONS):
            judged = int(MIRROR[a]) if rng.random() < confusion else a
            label = int(labels[s * len(ACTIONS) + judged])
            label = -label if rng.random() >= accuracy else label
            answers.append(Answer(x=x, y=y, action=name, answer="good" if label > 0 else "bad"))
    return msgspec.structs.replace(survey, answers=answers)


def page_html() -> str:
    return resources.files("amps").joinpath("web/survey.html").read_text()


def hold(path: Path):
    """Hold the lock of a survey file for as long as the returned file is open: one server per
    participant's survey (a second would overwrite the first's answers), ConfigError if another holds it."""
    lock = path.with_name(f".{path.name}.lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    f = open(lock, "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise ConfigError(f"the survey {path} is open in another process (`amps study run` or `amps study survey`): "
                          "one page per participant's survey") from None
    return f


class SurveyServer(AppThread):
    """The survey page of one participant; every answer is saved as it is given."""

    def __init__(self, path: Path, pid: str, table: Table, host: str, port: int, token: str | None, log: logging.Logger,
                 study: StudyFile | None = None):
        super().__init__(host, port, token, log)
        self.path, self.table = path, table
        self.survey = load(path) if path.is_file() else new(pid, table, "web")
        if self.survey.participant != pid:
            raise ConfigError(f"{path}: the survey of {self.survey.participant}, not of {pid}")
        if study is not None:
            if self.survey.study is not None and self.survey.study != study:
                raise ConfigError(f"{path}: {pid} began under another study file ({self.survey.study.name!r}): "
                                  "continue with the same --study")
            self.survey = msgspec.structs.replace(self.survey, study=study)
        self.consented = threading.Event()
        """Set when the participant answered the consent (agreed or not), or there is none to answer."""
        if self.survey.study is None or not self.survey.study.consent or self.survey.consent is not None:
            self.consented.set()
        self.cells = {(c["x"], c["y"]): c for c in cells(table)}
        self.lock = threading.Lock()
        self._hold = hold(path)
        if study is not None:  # the study file is recorded with the answers from the start
            save(self.survey, self.path)
        self.malformed = 0
        self.saved = threading.Event()
        """Set after each answer saved (tests and the command wait on it)."""

    def stop(self) -> None:
        super().stop()
        self._hold.close()

    def routes(self, app: web.Application) -> None:
        app.router.add_get("/", self._page)
        app.router.add_get("/state", self._state)
        app.router.add_post("/answer", self._answer)
        app.router.add_post("/rate", self._rate)
        app.router.add_post("/consent", self._consent)

    async def _page(self, request: web.Request) -> web.Response:
        if not self.allowed(request):
            return web.Response(status=403, text="403: this page needs the token amps printed\n")
        return web.Response(text=page_html(), content_type="text/html")

    def _doc(self) -> dict:
        s = self.survey
        return {"participant": s.participant, "width": s.width, "depth": s.depth, "goal": list(s.goal),
                "start": list(s.start), "cells": [self.cells[c] for c in s.order],
                "answers": [msgspec.to_builtins(a) for a in s.answers], "total": total(s),
                "name": s.study.name if s.study else "", "instructions": s.study.instructions if s.study else "",
                "consent_text": s.study.consent if s.study else "",
                "consent": msgspec.to_builtins(s.consent) if s.consent else None,
                "items": [msgspec.to_builtins(q) for q in s.items], "ratings": [msgspec.to_builtins(r) for r in s.ratings]}

    async def _state(self, request: web.Request) -> web.Response:
        if not self.allowed(request):
            return web.Response(status=403, text="403\n")
        with self.lock:
            return web.json_response(self._doc())

    async def _body(self, request: web.Request, keys: set[str]) -> dict:
        """A page's POST body: a JSON object of exactly `keys` (ValueError otherwise)."""
        try:
            body = await request.text()
        except web.HTTPRequestEntityTooLarge:
            raise ValueError(f"more than {MAX_MESSAGE} bytes") from None
        m = json.loads(body)
        if not isinstance(m, dict) or set(m) != keys:
            raise ValueError(f"expected {{{', '.join(sorted(keys))}}}")
        return m

    def _refused(self, e: Exception) -> web.Response:
        self.malformed += 1
        self.log.warning("dropped a malformed survey answer (%d so far): %s", self.malformed, str(e)[:120])
        return web.Response(status=400, text=f"400: {str(e)[:120]}\n")

    async def _rate(self, request: web.Request) -> web.Response:
        if not self.allowed(request):
            return web.Response(status=403, text="403\n")
        try:
            m = await self._body(request, {"id", "value"})
            items = {q.id: q for q in self.survey.items}
            if m["id"] not in items or type(m["value"]) is not int or not 1 <= m["value"] <= items[m["id"]].points:
                raise ValueError(f"no item {str(m['id'])[:40]!r} with that value in this study's questionnaire")
        except (ValueError, UnicodeDecodeError, RecursionError) as e:
            return self._refused(e)
        with self.lock:
            kept = [r for r in self.survey.ratings if r.id != m["id"]]
            self.survey = msgspec.structs.replace(self.survey, ratings=[*kept, Rating(at_ms=int(time.time() * 1000), **m)])
            save(self.survey, self.path)
            n = len(self.survey.ratings)
        self.saved.set()
        return web.json_response({"rated": n})

    async def _consent(self, request: web.Request) -> web.Response:
        if not self.allowed(request):
            return web.Response(status=403, text="403\n")
        try:
            m = await self._body(request, {"agreed"})
            if type(m["agreed"]) is not bool:
                raise ValueError("agreed is true or false")
            if self.survey.study is None or not self.survey.study.consent:
                raise ValueError("this study asks for no consent")
            if self.survey.consent is not None:
                raise ValueError("the consent is answered already")
        except (ValueError, UnicodeDecodeError, RecursionError) as e:
            return self._refused(e)
        with self.lock:
            self.survey = msgspec.structs.replace(self.survey, consent=Consent(agreed=m["agreed"], at_ms=int(time.time() * 1000)))
            save(self.survey, self.path)
        self.consented.set()
        self.saved.set()
        return web.json_response({"agreed": m["agreed"]})

    async def _answer(self, request: web.Request) -> web.Response:
        if not self.allowed(request):
            return web.Response(status=403, text="403\n")
        try:
            try:
                body = await request.text()
            except web.HTTPRequestEntityTooLarge:
                raise ValueError(f"more than {MAX_MESSAGE} bytes") from None
            m = json.loads(body)
            if not isinstance(m, dict) or set(m) != {"x", "y", "action", "answer"}:
                raise ValueError("an answer is {x, y, action, answer}")
            if m["action"] == "stay":  # the survey's name for the learner's `end`
                m["action"] = "end"
            if not all(type(m[k]) is int for k in ("x", "y")) or (m["x"], m["y"]) not in self.cells:
                raise ValueError(f"no cell {m.get('x')!r}, {m.get('y')!r} on the table")
            if m["action"] not in ACTIONS or m["answer"] not in ANSWERS:
                raise ValueError(f"action one of {', '.join(ACTIONS)}, answer one of {', '.join(ANSWERS)}")
        except (ValueError, UnicodeDecodeError, RecursionError) as e:
            self.malformed += 1
            self.log.warning("dropped a malformed survey answer (%d so far): %s", self.malformed, str(e)[:120])
            return web.Response(status=400, text=f"400: {str(e)[:120]}\n")
        with self.lock:
            self.survey = with_answer(self.survey, Answer(at_ms=int(time.time() * 1000), **m))
            save(self.survey, self.path)
            n = len(self.survey.answers)
        self.saved.set()
        return web.json_response({"answered": n})
