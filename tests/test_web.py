"""A person as the teacher (#13), in a real browser: Playwright driving Debian's headless Chromium
against `amps up --teacher web`, and what the page did checked in the MCAP recording."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
from helpers import Lines, amps, amps_popen, free_port, given_feedback, keep, read_messages, run_async, status, stop_all, teach

from amps.engine.nodes import lane_view
from amps.schemas.messages import Click, LaneTransition, PageEvent

ROOT = Path(__file__).resolve().parent.parent
WINDOW = 4.0  # seconds: long enough that a click the test makes at once is never late on a loaded machine


def test_a_person_teaches_through_the_page(tmp_path, browser):
    rec, js = tmp_path / "web.mcap", tmp_path / "web.json"
    p = amps_popen("up", "--teacher", "web", "--session", "person", "--router", f"tcp/127.0.0.1:{free_port()}",
                   "--episodes", 10, "--schedule", "0-8", "--seed", 1, "--feedback-window", WINDOW, "--step-delay", 0.1,
                   "--away-pace", "false",
                   "--record", rec, "--json", js, "--timeout", 170)
    err = Lines(p.stderr)
    drawn: dict[tuple[int, int], list[int]] = {}
    shown: dict[tuple[int, int], tuple[str, str, str]] = {}
    try:
        url = err.wait_for("amps teacher: teach at").split("teach at ")[1].strip()
        base = url.split("?")[0]
        assert status(base) == 403 and status(base + "?token=wrong") == 403 and status(base + "ws") == 403
        page = browser.new_page(viewport={"width": 1100, "height": 760})
        page.goto(url)
        def judge(s):
            key = tuple(s["window"])
            drawn[key] = [int(page.get_attribute("#cup", "data-x")), int(page.get_attribute("#cup", "data-y"))]
            shown[key] = (page.inner_text("#episode"), page.inner_text("#pushes"), page.inner_text("#ret"))
            if key == (0, 0):  # silence: the window closes with 0; a click for it after that is refused as late
                page.wait_for_function("() => state.phase !== 'open' || JSON.stringify(state.window) !== '[0,0]'")
                page.evaluate("ws.send(JSON.stringify({type: 'click', value: 1, episode: 0, step: 0}))")
                page.wait_for_function("() => state.last && state.last.reason === 'late'")
                # The page says so until another window opens after the click (on a loaded machine the
                # next may open first: then it opens with no word of the last one).
                phase, window, during, said = page.evaluate(
                    "[state.phase, JSON.stringify(state.window), JSON.stringify(state.last.during), "
                    "document.getElementById('status').textContent]")
                later = phase in ("showing", "open") and window != during
                assert said == ("" if later else "click refused (late)"), (phase, window, during, said)
                return None
            if len(drawn) == 3:  # the README's picture: a window open, the countdown running
                page.screenshot(path=str(tmp_path / "teacher.png"))
            return 1 if key[1] % 2 else -1

        clicked = teach(page, judge)
        seen = page.evaluate("seen")
        page_returns = page.evaluate("state.returns")
        page.close()
        p.wait(120)
    finally:
        stop_all({"up": p})
    assert p.returncode == 0, err.text()[-3000:]
    assert clicked, "no feedback window opened in the attended episode"
    msgs = [m for _, m, _ in read_messages(rec)]
    feedback = given_feedback(msgs)
    transitions = {(m.header.episode, m.header.step): lane_view(m) for m in msgs if isinstance(m, LaneTransition)}
    for key, value in clicked.items():  # Good is +1, Bad -1, for exactly the step clicked, with its reaction time
        assert (feedback[key].value, feedback[key].source) == (value, "web") and feedback[key].reaction_ms >= 0
    assert feedback[(0, 0)].value == 0 and feedback[(0, 0)].reaction_ms == -1  # silence
    assert all(fb.value == 0 for k, fb in feedback.items() if k[0] == 9)  # away: 0 at once
    assert len(feedback) == len(transitions)  # exactly one feedback per transition
    for key, cell in drawn.items():  # the cup is drawn in the cell the bus says
        assert cell == [transitions[key].next_x, transitions[key].next_y]
    # The page's counters at each window are the episode's, as recorded (#27 item 1): the episode,
    # the pushes so far of the 20, the return so far; and its curve is the recorded returns.
    for (e, t), (episode, pushes, ret) in shown.items():
        so_far = sum(transitions[(e, k)].reward for k in range(t + 1))
        assert (episode, pushes, ret) == (f"{e + 1} of 10", f"{t + 1} of 20", f"{so_far:.0f}"), ((e, t), episode, pushes, ret)
    from amps.schemas.messages import LaneEpisodeEnd

    assert page_returns == [m.ret[0] for m in msgs if isinstance(m, LaneEpisodeEnd)]
    clicks = [m for m in msgs if isinstance(m, Click)]
    assert sum(c.accepted for c in clicks) == len(clicked)
    assert [(c.header.episode, c.header.step, c.reason) for c in clicks if not c.accepted] == [(0, 0, "late")]
    events = [m.event for m in msgs if isinstance(m, PageEvent)]
    forbidden = [m for m in msgs if isinstance(m, PageEvent) and m.event == "forbidden"]
    assert sum(m.count for m in forbidden) == 3 and "connect" in events  # counted, summed: one event a second at most
    for key in clicked:  # the announcement of each push came before the push
        kinds = [(k, d) for k, e, s, d in seen if (e, s) == key]
        assert [k for k, _ in kinds][:2] == ["announce", "push"], (key, seen)
    verified = amps("replay", "verify", rec)
    assert verified.returncode == 0 and "the teacher is a person" in verified.stdout, verified.stdout + verified.stderr
    exported = amps("export", rec, "--out", tmp_path / "tables")
    assert exported.returncode == 0, exported.stderr
    import pandas as pd

    steps = pd.read_parquet(tmp_path / "tables" / "steps.parquet").set_index(["episode", "step"])
    for key, value in clicked.items():  # the tables carry who gave the feedback and how fast
        row = steps.loc[key]
        assert (row["feedback"], row["feedback_source"]) == (value, "web") and row["reaction_ms"] >= 0
    resumed = amps("resume", rec, "--from-episode", 5, "--episodes", 20, "--runs", 3)  # learning finished in simulation
    assert resumed.returncode == 0 and "continuation AUC" in resumed.stdout, resumed.stdout + resumed.stderr
    keep(tmp_path / "teacher.png")


def test_two_people_two_sessions_garbage_and_a_page_that_comes_back(tmp_path, browser):
    """Two web sessions on one machine: each page sees and teaches only its own session. One page
    sends garbage (dropped, counted, recorded; the session goes on); the other is closed after a
    click and opened again, and picks up the current step."""
    runs = {}
    # Ben's session is long: while no page is open it runs on (every step answered 0 at once), and
    # it must still be running when his page comes back.
    for sid, episodes in (("anna", 4), ("ben", 800)):
        runs[sid] = amps_popen("up", "--teacher", "web", "--session", sid, "--router", f"tcp/127.0.0.1:{free_port()}",
                               "--episodes", episodes, "--schedule", f"0-{episodes - 1}", "--seed", 2,
                               "--feedback-window", WINDOW, "--step-delay", 0.05, "--record", tmp_path / f"{sid}.mcap",
                               "--timeout", 170)
    errs = {sid: Lines(p.stderr) for sid, p in runs.items()}
    try:
        urls = {sid: e.wait_for("amps teacher: teach at").split("teach at ")[1].strip() for sid, e in errs.items()}
        pages = {sid: browser.new_page() for sid in runs}
        for sid, page in pages.items():
            page.goto(urls[sid])
        pages["anna"].wait_for_function("() => state !== null")
        pages["anna"].evaluate("ws.send('garbage'); ws.send(JSON.stringify({type: 'click', value: 7, episode: 0, step: 0}))")
        first = teach(pages["ben"], windows=1)
        pages["ben"].close()
        pages["ben"] = browser.new_page()
        pages["ben"].goto(urls["ben"])
        pages["ben"].wait_for_function("() => state !== null")
        assert pages["ben"].evaluate("state.session") == "ben"
        again = teach(pages["ben"], windows=1)  # the current step, taught from the new page
        assert min(again) > min(first)
        pages["ben"].close()  # and gone again: the rest is answered 0 at once
        taught = {"anna": teach(pages["anna"]), "ben": {**first, **again}}
        assert pages["anna"].evaluate("state.session") == "anna"
        for p in runs.values():
            p.wait(120)
    finally:
        stop_all(runs)
    for sid, p in runs.items():
        assert p.returncode == 0, errs[sid].text()[-3000:]
        msgs = [(t, m) for t, m, _ in read_messages(tmp_path / f"{sid}.mcap")]
        assert all(t.startswith(f"amps/{sid}/") for t, _ in msgs)  # no crossing
        fb = {k: f.value for k, f in given_feedback(m for _, m in msgs).items()}
        assert all(fb[k] == 1 for k in taught[sid]), (sid, taught[sid], fb)
        events = [m.event for _, m in msgs if isinstance(m, PageEvent)]
        assert sum(m.count for _, m in msgs if isinstance(m, PageEvent) and m.event == "malformed") == (2 if sid == "anna" else 0)
        assert events.count("connect") == (1 if sid == "anna" else 2), events
        assert amps("replay", "verify", tmp_path / f"{sid}.mcap").returncode == 0
    assert "malformed page message(s) since the last report" in errs["anna"].text()


def test_the_page_is_the_attention_sensor(tmp_path, browser):
    """`--attention page`: true attention is the person's toggle; perceived is what the page shows
    of them (visible, focused, input lately). Hiding the page makes the learner perceive no
    attention while the person still says they watch; "I'm away" makes the truth false and the
    teacher answers 0 at once. Both are in the recording, and it verifies."""
    from amps.schemas.messages import LaneAttention, LaneTrueAttention, PageSignal

    rec = tmp_path / "page.mcap"
    p = amps_popen("up", "--teacher", "web", "--attention", "page", "--session", "sensed", "--router",
                   f"tcp/127.0.0.1:{free_port()}", "--episodes", 12, "--schedule", "0-11", "--seed", 3,
                   "--feedback-window", WINDOW, "--step-delay", 0.05, "--away-pace", "false", "--record", rec, "--timeout", 170)
    err = Lines(p.stderr)
    try:
        url = err.wait_for("amps teacher: teach at").split("teach at ")[1].strip()
        page = browser.new_page()
        page.goto(url)
        teach(page, windows=2)
        page.evaluate("Object.defineProperty(document, 'visibilityState', {value: 'hidden', configurable: true});"
                      "document.dispatchEvent(new Event('visibilitychange'))")
        teach(page, windows=3)  # the person still clicks: the truth is they watch, the page says hidden
        page.evaluate("Object.defineProperty(document, 'visibilityState', {value: 'visible', configurable: true});"
                      "document.dispatchEvent(new Event('visibilitychange'))")
        page.click("#toggle")  # "I'm away"
        page.wait_for_function("() => state.phase === 'away'")
        page.click("#toggle")  # back
        teach(page)
        p.wait(120)
    finally:
        stop_all({"up": p})
    assert p.returncode == 0, err.text()[-3000:]
    msgs = [m for _, m, _ in read_messages(rec)]
    signals = [m for m in msgs if isinstance(m, PageSignal)]
    assert any(not s.visible for s in signals) and any(not s.watching for s in signals)
    truth = {(m.header.episode, m.header.step): m.attending[0] for m in msgs if isinstance(m, LaneTrueAttention)}
    perceived = {(m.header.episode, m.header.step): m.attending[0] for m in msgs if isinstance(m, LaneAttention)}
    assert any(truth[k] and not perceived[k] for k in truth), "hidden page: watched but not perceived"
    assert any(not v for v in truth.values()), "the toggle made the truth false"
    fb = given_feedback(msgs)
    assert all(fb[k].value == 0 and fb[k].reaction_ms == -1 for k, v in truth.items() if not v)  # away: 0 at once
    out = amps("replay", "verify", rec)
    assert out.returncode == 0 and "attention from the page" in out.stdout, out.stdout + out.stderr


def test_while_the_person_is_away_the_robot_keeps_a_watched_steps_pace(tmp_path, browser):
    """#27 item 2: with the person away (schedule never), each step still has the announcement,
    the push on screen and the window's length, as a pause without buttons: its feedback (0) is
    published no sooner than that after its push; a click during the pause is refused as "away";
    the recording verifies as any other (the pace is timing, not a value)."""
    from amps.engine.storage import read
    from amps.services.web import ANNOUNCE

    rec, window = tmp_path / "away.mcap", 3.0
    p = amps_popen("up", "--teacher", "web", "--session", "away", "--router", f"tcp/127.0.0.1:{free_port()}",
                   "--episodes", 1, "--max-pushes", 3, "--schedule", "never", "--seed", 4, "--feedback-window", window,
                   "--step-delay", 0, "--record", rec, "--timeout", 170)
    err = Lines(p.stderr)
    try:
        url = err.wait_for("amps teacher: teach at").split("teach at ")[1].strip()
        page = browser.new_page()
        page.goto(url)
        page.wait_for_function("() => state && state.phase === 'away' && state.push !== null && !state.done")
        assert page.is_disabled("#good") and page.is_disabled("#bad")
        episode, step = page.evaluate("[state.episode, state.step]")
        page.evaluate(f"ws.send(JSON.stringify({{type: 'click', value: 1, episode: {episode}, step: {step}}}))")
        page.wait_for_function("() => state.last !== null")
        assert page.evaluate("state.last.reason") == "away"
        page.wait_for_function("() => state.done", timeout=120_000)
        page.close()
        p.wait(120)
    finally:
        stop_all({"up": p})
    assert p.returncode == 0, err.text()[-3000:]
    msgs = [m for _, m, _ in read_messages(rec)]
    pushed = {(m.header.episode, m.header.step): m.header.stamp_ns for m in msgs if isinstance(m, LaneTransition)}
    feedback = given_feedback(msgs)
    assert set(feedback) == set(pushed) and all(f.value == 0 for f in feedback.values())
    for key, at in pushed.items():  # a pause of at least the announcement and the window, step by step
        assert feedback[key].header.stamp_ns - at >= (ANNOUNCE + window) * 1e9, key
    clicks = [m for m in msgs if isinstance(m, Click)]
    assert [(c.header.episode, c.header.step, c.accepted, c.reason) for c in clicks] == [(episode, step, False, "away")]
    assert read(rec).session("away").config.away_pace is True
    out = amps("replay", "verify", rec)
    assert out.returncode == 0 and out.stdout.startswith("identical:"), out.stdout


def test_watch_a_played_recording_in_the_browser(tmp_path, browser):
    """`amps watch` serves the page without the buttons; `amps replay play` puts a recording on the
    bus and the page shows it: every episode's return, the timeline of true vs perceived attention."""
    from helpers import standalone_router

    from amps.schemas.messages import LaneEpisodeEnd

    sample = ROOT / "tests" / "data" / "sample.mcap"
    returns = [m.ret[0] for _, m, _ in read_messages(sample) if isinstance(m, LaneEpisodeEnd)]
    with standalone_router() as (_, bus):
        w = amps_popen("watch", "--session", "shown", *bus)
        try:
            err = Lines(w.stderr)
            url = err.wait_for("amps watch: session shown at").split(" at ")[1].strip()
            page = browser.new_page()
            page.goto(url)
            page.wait_for_function("() => state !== null")
            assert not page.is_visible("#good") and not page.is_visible("#bad")  # it only watches
            out = amps("replay", "play", sample, "--as-fast-as-possible", "--session", "shown", *bus, "--wait-for", "watch")
            assert out.returncode == 0, out.stderr
            page.wait_for_function(f"() => state.returns.length === {len(returns)}")
            assert page.evaluate("state.returns") == returns
            assert len(page.evaluate("state.timeline")) > 0
            page.screenshot(path=str(tmp_path / "watch.png"))
            page.close()
        finally:
            w.terminate()
            w.wait(30)
    keep(tmp_path / "watch.png")


@pytest.mark.unit
@pytest.mark.parametrize("order", ["push first", "true attention first"])
def test_a_window_opens_whichever_of_the_push_and_its_true_attention_comes_last(order):
    """The core opens a window once it has the push and the true attention of its step (and its
    action and observation), which come from several services in any order; the page must show that window either way (it showed it
    only when the push came last, and a session taught in containers stalled at episode 20)."""
    import asyncio
    import logging

    from amps.engine.cores import WebTeacherNode
    from amps.engine.topology import validate_config
    from amps.schemas.messages import LaneAction, LaneObservation, LaneTrueAttention, SessionConfig
    from amps.services.web import WebTeacher

    cfg = validate_config(SessionConfig(session="w", teacher="web", feedback_window=0.2, step_delay=0.0))
    node = WebTeacherNode(cfg)
    node.present = True
    h = node.header(0, 0)
    push = LaneTransition(header=h, lanes=[0], x=[2], y=[1], action=[0], reward=[-1.0], next_x=[2], next_y=[2], terminated=[False],
                          truncated=[False], fell=[False])
    msgs = [push, LaneTrueAttention(header=h, lanes=[0], attending=[True])]
    if order == "true attention first":
        msgs.reverse()
    msgs = [LaneAction(header=h, lanes=[0], action=[0], candidates=[31]), LaneObservation(header=h, lanes=[0], x=[2], y=[1]), *msgs]

    async def run() -> dict:
        page = WebTeacher(node, "127.0.0.1", 0, None, logging.getLogger("test"))
        page.loop = asyncio.get_running_loop()
        answered = []
        page.submit = lambda fn: answered.extend(fn()) or answered[-1:]  # as the service does, under the node's lock
        for m in msgs:
            answers = node.on(m)
            assert answers == []  # the person's window: no answer yet
            page._update(m, answers, node.open_key, node.pending)
        assert page.state["window"] == [0, 0] and page.state["phase"] == "showing"
        await asyncio.gather(*page.tasks)  # the announcement, the push shown, the window open, then it runs out
        assert [(type(a).__name__, a.value) for a in answered] == [("LaneFeedback", [0])]  # the window ran out: silence
        return page.state

    state = run_async(run(), 60)
    assert state["pushes"] == 1 and state["cup"] == [2, 2]  # the push shown once


@pytest.mark.unit
def test_the_page_answers_only_its_own_host_and_origin_and_counts_what_it_refuses():
    """The teacher's page server (real aiohttp, real HTTP and WebSocket clients on 127.0.0.1): a
    request naming another Host or Origin is refused even with the token (DNS rebinding, another
    site's page); token-less requests, sockets past the cap and binary frames are counted and
    recorded as a summary (one event of each kind a second at most), never one event each."""
    import logging
    import time as clock

    import aiohttp

    from amps.engine.cores import WebTeacherNode
    from amps.engine.topology import validate_config
    from amps.schemas.messages import PageEvent, SessionConfig
    from amps.services.web import MAX_PAGES, WebTeacher

    node = WebTeacherNode(validate_config(SessionConfig(session="h", teacher="web")))
    page = WebTeacher(node, "127.0.0.1", 0, None, logging.getLogger("test"))
    published = []
    changed = threading.Condition()

    def submit(fn):
        with changed:
            published.extend(fn())
            changed.notify_all()
        return []

    page.submit = submit
    page.serve()
    base, token = f"http://127.0.0.1:{page.port}/", page.token

    async def attack() -> dict:
        out = {}
        async with aiohttp.ClientSession() as http:
            async def get(headers=None, t=token):
                async with http.get(base, params={"token": t} if t else None, headers=headers or {}) as r:
                    return r.status
            out["ok"] = [await get(), await get({"Host": f"localhost:{page.port}"}),
                         await get({"Origin": f"http://127.0.0.1:{page.port}"})]
            out["host"] = await get({"Host": "evil.example"})
            out["origin"] = await get({"Origin": "http://evil.example"})
            out["bad port"] = await get({"Host": "127.0.0.1:notaport"})
            t0 = clock.monotonic()
            out["tokenless"] = [await get(t=None) for _ in range(200)]
            out["seconds"] = clock.monotonic() - t0
            url = f"ws://127.0.0.1:{page.port}/ws?token={token}"
            sockets = [await http.ws_connect(url) for _ in range(MAX_PAGES["teacher"])]
            try:
                await http.ws_connect(url)
                out["extra socket"] = 101
            except aiohttp.WSServerHandshakeError as e:
                out["extra socket"] = e.status
            try:
                await http.ws_connect(url, headers={"Origin": "http://evil.example"})
                out["evil socket"] = 101
            except aiohttp.WSServerHandshakeError as e:
                out["evil socket"] = e.status
            for _ in range(20):
                await sockets[0].send_bytes(b"\x00" * 10)
            await sockets[0].send_str("{}")  # a text frame after them: read once the binary ones were
            for ws in sockets:
                await ws.close()
        return out

    try:
        out = run_async(attack(), 120)
        # Every socket is closed: the server has read the frames of each before its close, and says
        # so with the disconnect of the last one (pages=0).
        with changed:
            assert changed.wait_for(lambda: any(m.event == "disconnect" and m.pages == 0 for m in published), 60), published
    finally:
        page.stop()
    assert out["ok"] == [200, 200, 200]
    assert (out["host"], out["origin"], out["bad port"]) == (403, 403, 403)
    assert set(out["tokenless"]) == {403}
    assert (out["extra socket"], out["evil socket"]) == (429, 403)
    events = [m for m in published if isinstance(m, PageEvent)]
    forbidden = [m for m in events if m.event == "forbidden"]
    malformed = [m for m in events if m.event == "malformed"]
    assert sum(m.count for m in forbidden) == 3 + 200 + 2 == page.forbidden
    assert len(forbidden) <= out["seconds"] + 3, [m.count for m in forbidden]  # a summary a second, not 205 events
    assert sum(m.count for m in malformed) == 21 and len(malformed) <= 2
    assert "binary" in " ".join(m.detail for m in malformed)
