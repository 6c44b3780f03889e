"""`amps study serve`: a study for several participants at once. One router (authenticated, access
controlled: a session and credentials of its own per participant), one `amps study run` per
participant joining it (its own token, session and recording: the teacher's page URL is its
invitation), and the experimenter's dashboard: per participant the phase, the episode, clicks and
reaction times, feedback given, watching or away, the invitation and the survey, with abort.

The dashboard hears every session through the router's own Zenoh session (a local subscriber:
what the router routes, not what any client could ask for), each message taken from its own
service's login only (the session start names them), so its numbers are the recordings'.
An abort stops that participant's `study run` (SIGINT): its recording is finished and says it is
incomplete, the analysis leaves it out, and `amps study run --participant P` continues it later.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import aiohttp
from aiohttp import web

from amps.core.errors import ConfigError
from amps.engine.bus import bus_config, clients_only, open_session, raise_open_files, stop_on_signals
from amps.schemas.messages import (
    Click,
    LaneAction,
    LaneEpisodeEnd,
    LaneFeedback,
    LaneTrueAttention,
    Pause,
    SessionEnd,
    SessionStart,
    decode,
)
from amps.services.access import write_keys
from amps.services.runtime import LAUNCHER_PID, log_for, login_of
from amps.services.web import MAX_MESSAGE, AppThread
from amps.study.protocol import EPISODES, participant_id

PHASES = {"consent is asked": "consent", "teaches": "teaching", "continuing": "teaching", "teach at": "teaching",
          "the survey stays open": "survey", "did not agree": "declined", "session recorded": "recorded"}
"""What a participant's `study run` says, and the phase it means (the dashboard's)."""


class Board:
    """Every participant's state as the dashboard shows it: from its `study run`'s lines and its
    session's messages on the bus."""

    def __init__(self, pids: list[str]):
        self.lock = threading.Lock()
        self.rows = {p: {"participant": p, "phase": "starting", "invitation": "", "survey": "", "episode": None, "episodes": EPISODES,
                         "step": None, "episodes_done": 0, "clicks": 0, "taken": 0, "reaction_ms": [],
                         "median_reaction_ms": None, "feedback": 0, "watching": None, "exit": None, "aborted": False, "paused": False}
                     for p in pids}
        self.logins: dict[str, dict[str, str]] = {}

    def line(self, pid: str, text: str) -> None:
        """A line of participant `pid`'s `study run`."""
        with self.lock:
            row = self.rows[pid]
            if "amps teacher: teach at " in text:
                row["invitation"] = text.split("teach at ", 1)[1].strip()
            if f"the survey of {pid} is at " in text:
                row["survey"] = text.split(" is at ", 1)[1].split(" (")[0].strip()
            for said, phase in PHASES.items():
                if said in text and row["phase"] not in ("aborted",):
                    row["phase"] = phase

    def exited(self, pid: str, code: int) -> None:
        with self.lock:
            row = self.rows[pid]
            row["exit"] = code
            row["phase"] = "aborted" if row["aborted"] else "done" if code == 0 else f"stopped (exit {code})"

    def on_sample(self, sample) -> None:
        """A zenoh.Sample the router's own subscriber heard (Zenoh is the bus layer's: this only reads it)."""
        try:
            msg = decode(sample.payload.to_bytes())
        except Exception:  # noqa: BLE001 (not a message of ours: nothing to show)
            return
        parts = str(sample.key_expr).split("/")
        pid = msg.header.session
        if len(parts) < 3 or pid not in self.rows:
            return
        login = login_of(sample.source_info.source_id) if sample.source_info is not None else ""
        with self.lock:
            want = self.logins.get(pid, {}).get(parts[2])
            if want is not None and login != want:  # another login's: counts for nothing (amps.engine.storage.own_messages)
                return
            row, h = self.rows[pid], msg.header
            match msg:
                case SessionStart() if pid not in self.logins:
                    self.logins[pid] = dict(msg.logins)
                case LaneAction():
                    row["episode"], row["step"] = h.episode, h.step
                case LaneTrueAttention():
                    row["watching"] = bool(msg.attending[0])
                case LaneFeedback() if msg.value[0] != 0:
                    row["feedback"] += 1
                case Click():
                    row["clicks"] += 1
                    if msg.accepted:
                        row["taken"] += 1
                        row["reaction_ms"].append(msg.reaction_ms)
                        row["median_reaction_ms"] = statistics.median(row["reaction_ms"])
                case LaneEpisodeEnd():
                    row["episodes_done"] += 1
                case Pause():
                    row["paused"] = msg.paused
                case SessionEnd():
                    row["episode"], row["phase"] = EPISODES - 1, "survey" if row["phase"] == "teaching" else row["phase"]

    def state(self) -> dict:
        with self.lock:
            return {"participants": [dict(r, reaction_ms=list(r["reaction_ms"])) for r in self.rows.values()]}


class Dashboard(AppThread):
    """The experimenter's page (token, 127.0.0.1 by default): the board, refreshed every second, and abort."""

    def __init__(self, board: Board, abort, host: str, port: int, log):
        super().__init__(host, port, None, log)
        self.board, self.abort = board, abort

    def routes(self, app: web.Application) -> None:
        app.router.add_get("/", self._page)
        app.router.add_get("/state", self._state)
        app.router.add_post("/abort", self._abort)
        app.router.add_post("/pause", self._pause)

    async def _pause(self, request: web.Request) -> web.Response:
        """POST {participant, paused}: asks the participant's teacher page to pause or go on (with
        its token, from the invitation); the board shows it when the session's Pause is heard."""
        if not self.allowed(request):
            return web.Response(status=403, text="403\n")

        try:
            body = await request.text()
            m = json.loads(body) if len(body) <= MAX_MESSAGE else None
            if (not isinstance(m, dict) or set(m) != {"participant", "paused"} or m["participant"] not in self.board.rows
                    or type(m["paused"]) is not bool):
                raise ValueError("expected {participant of this study, paused: true|false}")
            invitation = self.board.rows[m["participant"]]["invitation"]
            if not invitation:
                raise ValueError(f"{m['participant']} has no teacher's page yet")
        except (ValueError, UnicodeDecodeError) as e:
            return web.Response(status=400, text=f"400: {str(e)[:120]}\n")
        base, token = invitation.split("?", 1)[0], invitation.split("token=", 1)[1]
        async with aiohttp.ClientSession() as http, http.post(f"{base}pause?token={token}", json={"paused": m["paused"]}) as r:
            return web.json_response({"participant": m["participant"], "paused": (await r.json())["paused"]}, status=r.status)

    async def _page(self, request: web.Request) -> web.Response:
        if not self.allowed(request):
            return web.Response(status=403, text="403: this page needs the token amps printed\n")
        return web.Response(text=PAGE, content_type="text/html")

    async def _state(self, request: web.Request) -> web.Response:
        if not self.allowed(request):
            return web.Response(status=403, text="403\n")
        return web.json_response(self.board.state())

    async def _abort(self, request: web.Request) -> web.Response:
        if not self.allowed(request):
            return web.Response(status=403, text="403\n")
        try:
            body = await request.text()
            m = json.loads(body) if len(body) <= MAX_MESSAGE else None
            if not isinstance(m, dict) or set(m) != {"participant"} or m["participant"] not in self.board.rows:
                raise ValueError("expected {participant} of this study")
        except (ValueError, UnicodeDecodeError) as e:
            self.malformed = getattr(self, "malformed", 0) + 1
            return web.Response(status=400, text=f"400: {str(e)[:120]}\n")
        done = self.abort(m["participant"])
        return web.json_response({"participant": m["participant"], "aborted": done})


def serve_study(folder: Path, pids: list[str], seed: int, router: str, run_flags: list[str], host: str = "127.0.0.1",
                port: int = 0) -> int:
    """Run the study's participants at once on one router, with the dashboard; return 0 if every
    participant's `study run` ended 0 (an aborted one counts as asked for)."""
    pids = [participant_id(p) for p in pids]
    if len(set(pids)) != len(pids):
        raise ConfigError(f"--participants names a participant twice: {','.join(pids)}")
    log = log_for("study")
    done = threading.Event()
    stop_on_signals(done)
    raise_open_files()
    with tempfile.TemporaryDirectory(prefix="amps-study-keys-") as private:
        keys = write_keys(Path(private), pids)
        session = open_session(clients_only(bus_config([], [router], "router", keys.router)))
        board = Board(pids)
        sub = session.declare_subscriber("amps/**", board.on_sample)
        children: dict[str, subprocess.Popen] = {}
        for pid in pids:
            children[pid] = subprocess.Popen(
                [sys.executable, "-m", "amps.cli", "study", "run", "--participant", pid, "--folder", str(folder), "--seed",
                 str(seed), "--connect", router, "--credentials", str(keys.session(pid).folder), *run_flags],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
                env={**os.environ, LAUNCHER_PID: str(os.getpid())})  # (each stops if this process dies: die_with_parent)

        def read_lines(pid: str, p: subprocess.Popen) -> None:
            for text in p.stderr:
                board.line(pid, text)
                sys.stderr.write(f"[{pid}] {text}")
            board.exited(pid, p.wait())

        readers = [threading.Thread(target=read_lines, args=(pid, p), daemon=True) for pid, p in children.items()]
        for t in readers:
            t.start()

        def abort(pid: str) -> bool:
            p = children[pid]
            if p.poll() is not None:
                return False
            with board.lock:
                board.rows[pid]["aborted"] = True
                board.rows[pid]["phase"] = "aborting"
            os.killpg(p.pid, signal.SIGINT)
            log.info("aborted %s at the experimenter's request", pid)
            return True

        dash = Dashboard(board, abort, host, port, log)
        dash.serve_as("the dashboard")
        print(f"amps study: {len(pids)} participants on {router}; the experimenter's dashboard is at {dash.url}",
              file=sys.stderr, flush=True)
        while not done.wait(0.2) and any(p.poll() is None for p in children.values()):
            pass
        for p in children.values():  # stopped (Ctrl-C): every participant's session is stopped and finished
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for t in readers:
            t.join(120)
        codes = {pid: p.wait(60) for pid, p in children.items()}
        dash.stop()
        sub.undeclare()
        session.close()
    failed = {pid: c for pid, c in codes.items() if c != 0 and not board.rows[pid]["aborted"]}
    print("amps study: " + ", ".join(f"{pid} {board.rows[pid]['phase']}" for pid in pids), file=sys.stderr)
    return 1 if failed else 0


PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>AMPS study: the experimenter's view</title>
<style>
 body { font: 14px system-ui, sans-serif; margin: 20px; background: #f6f5f1; color: #222; }
 table { border-collapse: collapse; background: #fff; } th, td { padding: 6px 10px; border-bottom: 1px solid #ddd; text-align: left; }
 th { background: #eee; } td.num { text-align: right; } .away { color: #b06a00; } .watch { color: #1b8a3a; }
 button { padding: 4px 10px; } #error { color: #c0392b; }
</style></head><body>
<h1>The study, live</h1>
<p id="error"></p>
<table><thead><tr><th>participant</th><th>phase</th><th>episode</th><th>episodes done</th><th>watching</th><th>clicks</th>
<th>taken</th><th>median reaction (ms)</th><th>feedback given</th><th>invitation</th><th>survey</th><th></th><th></th></tr></thead>
<tbody id="rows"></tbody></table>
<script>
"use strict";
const token = new URLSearchParams(location.search).get("token") || "";
async function refresh() {
  try {
    const r = await fetch(`/state?token=${encodeURIComponent(token)}`);
    if (!r.ok) { document.getElementById("error").textContent = "this page needs the token amps printed"; return; }
    const doc = await r.json(), body = document.getElementById("rows");
    body.innerHTML = "";
    for (const p of doc.participants) {
      const tr = document.createElement("tr");
      tr.dataset.participant = p.participant;
      const cells = [p.participant, p.paused ? `${p.phase} (paused)` : p.phase, p.episode === null ? "-" : `${p.episode + 1} of ${p.episodes}`, p.episodes_done,
                     p.watching === null ? "-" : p.watching ? "watching" : "away", p.clicks, p.taken,
                     p.median_reaction_ms === null ? "-" : Math.round(p.median_reaction_ms), p.feedback];
      for (const [i, c] of cells.entries()) {
        const td = document.createElement("td");
        td.textContent = c;
        if (i >= 2 && i !== 4) td.className = "num";
        if (i === 4) td.className = p.watching ? "watch" : "away";
        tr.appendChild(td);
      }
      for (const link of [p.invitation, p.survey]) {
        const td = document.createElement("td");
        if (link) { const a = document.createElement("a"); a.href = link; a.textContent = "open"; a.target = "_blank"; td.appendChild(a); }
        tr.appendChild(td);
      }
      const tp = document.createElement("td"), pb = document.createElement("button");
      pb.textContent = p.paused ? "go on" : "pause"; pb.disabled = p.exit !== null || p.aborted || !p.invitation;
      pb.onclick = async () => {
        await fetch(`/pause?token=${encodeURIComponent(token)}`, {method: "POST",
                    body: JSON.stringify({participant: p.participant, paused: !p.paused})});
        refresh();
      };
      tp.appendChild(pb); tr.appendChild(tp);
      const td = document.createElement("td"), b = document.createElement("button");
      b.textContent = "abort"; b.disabled = p.exit !== null || p.aborted;
      b.onclick = async () => {
        if (!confirm(`Abort ${p.participant}'s session? Its recording will say it is incomplete.`)) return;
        await fetch(`/abort?token=${encodeURIComponent(token)}`, {method: "POST", body: JSON.stringify({participant: p.participant})});
        refresh();
      };
      td.appendChild(b); tr.appendChild(td); body.appendChild(tr);
    }
  } catch (e) { document.getElementById("error").textContent = `the study is over or unreachable (${e})`; }
}
refresh(); setInterval(refresh, 1000);
</script></body></html>
"""
