"""The user study end to end (#14): simulated participants over the bus into a study folder, the
analysis (recomputed here from the recordings), bad study folders, and the survey and a
participant's session in a real browser."""

from __future__ import annotations

import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
from helpers import Lines, amps, amps_popen, free_port, given_feedback, keep, read_messages, status, teach, until_page
from scipy import stats

from amps.core.tasks.cup import ACTIONS
from amps.schemas.messages import LaneEpisodeEnd, LaneTransition
from amps.study import survey
from amps.study.analyze import continuation_schedule
from amps.study.protocol import READINGS, participant_seed, simulated_traits

RUNS, TO = 4, 40  # small: the pipeline, not the study's numbers (bench/study.py runs those)


@pytest.fixture(scope="module")
def simulated(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("study") / "sim"
    out = amps("study", "simulate", "--participants", 4, "--seed", 3, "--folder", folder,
               "--router", f"tcp/127.0.0.1:{free_port()}", timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return folder


def analyze(folder: Path, out: Path, *extra) -> dict:
    r = amps("study", "analyze", folder, "--runs", RUNS, "--to-episode", TO, "--out", out, *extra, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads((out / "results.json").read_text()) | {"_stderr": r.stderr, "_stdout": r.stdout}


def test_simulated_participants_are_recorded_through_the_bus(simulated):
    files = sorted(p.name for p in simulated.iterdir())
    assert files == ["S01.mcap", "S01.survey.json", "S02.mcap", "S02.survey.json", "S03.mcap", "S03.survey.json",
                     "S04.mcap", "S04.survey.json", "survey.schema.json"]
    algorithms = []
    for k in range(1, 5):
        msgs = read_messages(simulated / f"S0{k}.mcap")
        start = next(m for _, m, _ in msgs if type(m).__name__ == "SessionStart")
        cfg = start.config
        assert (cfg.session, cfg.schedule, cfg.episodes, cfg.teacher) == (f"S0{k}", "study", 20, "oracle")
        assert cfg.seed == participant_seed(3, f"S0{k}")
        assert 47 / 72 <= cfg.feedback_prob <= 1 and 0.9 <= cfg.accuracy <= 1
        assert cfg.confusion == 0 or 0.1 <= cfg.confusion <= 0.3
        traits = simulated_traits(3, k - 1)
        assert {f: getattr(cfg, f) for f in traits} == traits  # the session runs the drawn traits
        algorithms.append(cfg.algorithm)
        fb = given_feedback(m for _, m, _ in msgs).values()
        given = [f for f in fb if f.value != 0]
        assert given and all(500 * 0.1 < f.reaction_ms < 1500 * 10 for f in given)  # the trait is stamped
        assert all(f.reaction_ms == -1 for f in fb if f.value == 0)
        s = survey.load(simulated / f"S0{k}.survey.json")
        assert s.complete and s.source == "simulated" and s.order == survey.order(f"S0{k}", _table())
    assert algorithms == ["amps", "ps", "amps", "ps"]  # balanced


def _table():
    from amps.core.tasks.cup import Table

    return Table()


def test_the_analysis_is_a_function_of_the_recordings_and_recomputes(simulated, tmp_path):
    a = analyze(simulated, tmp_path / "a")
    b = analyze(simulated, tmp_path / "b")
    strip = lambda d: {k: v for k, v in d.items() if not k.startswith("_")}  # noqa: E731
    assert json.dumps(strip(a), sort_keys=True) == json.dumps(strip(b), sort_keys=True)
    assert {p.name for p in (tmp_path / "a").iterdir()} == {"results.json", "figures.json", "summary.md", "rewards.png",
                                                           "first20.png", "feedback_auc.png", "heatmaps.png"}
    rows = {r["participant"]: r for r in a["participants"]}
    assert sorted(rows) == ["S01", "S02", "S03", "S04"] and not a["problems"]

    # One participant recomputed directly from its recording: the live AUC from its episode ends...
    msgs = read_messages(simulated / "S02.mcap")
    returns = sorted((m.header.episode, m.ret[0]) for _, m, _ in msgs if isinstance(m, LaneEpisodeEnd))
    assert [e for e, _ in returns] == list(range(20))
    assert rows["S02"]["live_auc"] == sum(r for _, r in returns)
    # The figures draw the folder's data (figures.json is what they plot): 6(b) S02's recorded
    # returns, 7 its feedback given as the recording holds it, 6(a) the mean over the participants.
    fig = json.loads((tmp_path / "a" / "figures.json").read_text())
    assert fig["6b"]["S02"]["returns"] == [r for _, r in returns]
    assert fig["7"]["S02"]["feedback"] == sum(1 for f in given_feedback(m for _, m, _ in msgs).values() if f.value != 0)
    assert fig["7"]["S02"]["continuation_auc"] == rows["S02"]["continuation_auc_mean"]
    ps = [rows[p]["live_returns"] for p in rows if rows[p]["algorithm"] == "ps"]
    assert fig["6a"]["ps"]["live_mean"] == pytest.approx(np.mean(ps, axis=0).tolist(), rel=1e-12)
    # ...and the continuation run r is `amps resume` of the recording with run r, on the default
    # reading: the simulation experiment's oracle on its two-sessions schedule.
    assert (a["teacher"], a["attention"]) == ("oracle", "two-sessions")
    resumed = resumed_as(simulated / "S02.mcap", tmp_path / "resume.json", "oracle", "two-sessions")
    assert rows["S02"]["continuation_auc"] == [sum(x) for x in resumed["returns"]]
    assert rows["S02"]["continuation_auc_mean"] == pytest.approx(resumed["auc_continuation_mean"], rel=1e-12)

    # Between the algorithms: Student's t with pooled variance and Welch's, as scipy computes them.
    for key in ("live_auc", "continuation_auc_mean"):
        x, y = ([rows[p][key] for p in rows if rows[p]["algorithm"] == alg] for alg in ("amps", "ps"))
        c = a["comparisons"][key]
        assert c["amps"]["mean"] == pytest.approx(np.mean(x)) and c["ps"]["sd"] == pytest.approx(np.std(y, ddof=1))
        for name, equal in (("student", True), ("welch", False)):
            ref = stats.ttest_ind(x, y, equal_var=equal)
            if np.isnan(ref.statistic):
                assert np.isnan(c[name]["t"])
                continue
            assert c[name]["t"] == pytest.approx(ref.statistic, rel=1e-9)
            assert c[name]["p"] == pytest.approx(ref.pvalue, rel=1e-6)
        assert c["student"]["df"] == 2

    # The heat maps' counts: the feedback given, from the recordings' transitions and feedback...
    given = np.zeros((2, 6, 8, 5), dtype=int)
    for k in range(1, 5):
        msgs = read_messages(simulated / f"S0{k}.mcap")
        where = {(m.header.episode, m.header.step): (m.x[0], m.y[0], m.action[0]) for _, m, _ in msgs if isinstance(m, LaneTransition)}
        for key, f in given_feedback(m for _, m, _ in msgs).items():
            if f.value:
                given[(0 if f.value > 0 else 1, *where[key])] += 1
    assert np.array_equal(np.array(a["feedback_counts"]), given)
    # ...and the survey's from the answer files.
    answered = np.zeros((3, 6, 8, 5), dtype=int)
    for k in range(1, 5):
        for ans in survey.load(simulated / f"S0{k}.survey.json").answers:
            answered[survey.ANSWERS.index(ans.answer), ans.x, ans.y, ACTIONS.index(ans.action)] += 1
    assert np.array_equal(np.array(a["survey_counts"]), answered) and answered.sum() == 4 * 240
    summary = (tmp_path / "a" / "summary.md").read_text()
    assert "11,491.252 (818.651)" in summary and "| S03 | amps | oracle |" in summary


def resumed_as(recording: Path, js: Path, teacher: str, attention: str) -> dict:
    """`amps resume` of a participant's recording as reading (teacher, attention) continues it:
    the reading's schedule, and its oracle (the simulation experiment's, or the participant's own)."""
    oracle = {"none": [], "self": [],
              "oracle": ["--feedback-prob", 0.9, "--accuracy", 1, "--confusion", 0, "--silent-cell", -1]}[teacher]
    r = amps("resume", recording, "--from-episode", 20, "--episodes", TO, "--runs", RUNS, "--json", js, "--no-progress",
             "--schedule", continuation_schedule(attention, TO), *oracle)
    assert r.returncode == 0, r.stderr
    return json.loads(js.read_text())


def test_every_reading_is_amps_resume_run_for_run_and_readings_prints_them_beside_the_paper(simulated, tmp_path):
    """#26 item 1: `amps study readings` computes every reading of the continuation; each equals
    `amps resume` of the recordings with that reading's schedule and teacher, run for run (the
    participant's own self: a simulated participant's recorded traits, which resume keeps), and
    the analysis under one reading equals its row."""
    out = amps("study", "readings", simulated, "--runs", RUNS, "--to-episode", TO, "--out", tmp_path / "r", timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    doc = json.loads((tmp_path / "r" / "readings.json").read_text())
    assert [(r["teacher"], r["attention"]) for r in doc["readings"]] == list(READINGS)
    assert [r["default"] for r in doc["readings"]].count(True) == 1
    table = (tmp_path / "r" / "readings.md").read_text()
    assert table.count("\n| ") == len(READINGS) + 2 and "| the paper | | 11,491.252 (818.651) | 10,103.123 (1,130.163)" in table
    for (teacher, attention), row in zip(READINGS, doc["readings"]):
        if (teacher, attention) not in (("none", "never"), ("self", "always")):
            continue  # (the default is checked above; the rest: the same function with other arguments)
        a = analyze(simulated, tmp_path / f"a-{teacher}-{attention}", "--teacher", teacher, "--attention", attention)
        assert a["comparisons"]["continuation_auc_mean"] == row["comparison"]
        resumed = resumed_as(simulated / "S03.mcap", tmp_path / f"{teacher}-{attention}.json", teacher, attention)
        mine = next(r for r in a["participants"] if r["participant"] == "S03")
        assert mine["continuation_auc"] == [sum(x) for x in resumed["returns"]], (teacher, attention)
        assert row["direction_holds"] == (row["comparison"]["amps"]["mean"] > row["comparison"]["ps"]["mean"])


def test_a_continuation_with_a_teacher_differs_only_after_the_live_part(simulated, tmp_path):
    none = analyze(simulated, tmp_path / "none", "--teacher", "none")
    oracle = analyze(simulated, tmp_path / "oracle", "--teacher", "oracle", "--attention", "always")
    for r0, r1 in zip(none["participants"], oracle["participants"]):
        assert r0["live_auc"] == r1["live_auc"]
    assert none["schedule"] == "study" and oracle["schedule"] == f"0-9,15-18,20-{TO - 1}"
    assert [r["continuation_auc"] for r in none["participants"]] != [r["continuation_auc"] for r in oracle["participants"]]
    assert continuation_schedule("study", 60) == "0-9,15-18,20-29,35-38,40-49,55-58"
    assert continuation_schedule("two-sessions", 150) == "0-9,15-18,20-29"


def test_bad_study_folders_get_one_line_each_and_the_rest_is_analysed(simulated, tmp_path):
    folder = tmp_path / "bad"
    folder.mkdir()
    (folder / "junk.mcap").write_bytes(b"not an mcap file at all" * 40)
    data = (simulated / "S01.mcap").read_bytes()
    (folder / "S01.mcap").write_bytes(data[: len(data) // 3])  # a participant's recording cut short
    shutil.copy(simulated / "S02.mcap", folder / "S02.mcap")
    shutil.copy(simulated / "S02.mcap", folder / "S02-copy.mcap")  # a participant recorded twice
    shutil.copy(simulated / "S03.mcap", folder / "S03.mcap")  # the only whole one: amps
    shutil.copy(simulated / "S03.survey.json", folder / "S03.survey.json")
    (folder / "S04.survey.json").write_text("{\"participant\": 4}")
    doc = analyze(folder, tmp_path / "out")
    lines = doc["_stderr"].splitlines()
    assert [r["participant"] for r in doc["participants"]] == ["S03"]

    def one(*words):
        hits = [ln for ln in lines if all(w in ln for w in words)]
        assert len(hits) == 1, (words, lines)

    one("junk.mcap", "not a participant's recording", "left out")
    one("S01", "recorded to episode", "of 20", "left out", "amps study run --participant S01")
    one("S02 is recorded twice", "S02-copy.mcap", "S02.mcap")
    one("ps: no participants", "no t tests")
    one("S04.survey.json", "not a survey file")
    assert (tmp_path / "out" / "rewards.png").is_file() and (tmp_path / "out" / "heatmaps.png").is_file()


def test_study_flags_are_checked(tmp_path):
    r = amps("study", "analyze", tmp_path, "--to-episode", 20)
    assert r.returncode == 2 and "must be past the 20 live episodes" in r.stderr
    r = amps("study", "run", "--participant", "P 7")
    assert r.returncode == 2 and "participant id" in r.stderr
    r = amps("study", "analyze", tmp_path / "nope")
    assert r.returncode == 2 and "nope" in r.stderr
    r = amps("study", "survey", "--participant", "P99", "--folder", tmp_path)
    assert r.returncode == 2 and "P99 has neither a recording nor a survey" in r.stderr, r.stderr
    r = amps("study", "analyze", tmp_path, "--teacher", "none", "--attention", "always")
    assert r.returncode == 2 and "--teacher none has nobody to watch" in r.stderr
    shutil.copy(Path(__file__).parent / "data" / "sample.mcap", tmp_path / "demo.mcap")  # a recording, not a participant's
    r = amps("study", "analyze", tmp_path, "--out", tmp_path / "out")
    assert r.returncode == 2 and "no participant's recording here" in r.stderr and not (tmp_path / "out").exists(), r.stderr
    r = amps("up", "--teacher", "web", "--confusion", "0.2", "--no-record")
    assert r.returncode == 2 and "--confusion 0.2: settings of the simulated teacher" in r.stderr


# --- in a real browser -------------------------------------------------------------------------


def test_the_survey_in_a_browser(tmp_path, browser, simulated):
    folder = tmp_path / "study"
    folder.mkdir()
    shutil.copy(simulated / "S01.mcap", folder)  # a participant who taught: its survey is served
    p = amps_popen("study", "survey", "--participant", "S01", "--folder", folder)
    err = Lines(p.stderr)
    try:
        url = err.wait_for("the survey of S01 is at").split(" is at ")[1].split(";")[0].strip()
        base = url.split("?")[0]
        assert status(base) == 403 and status(base + "state?token=wrong") == 403
        page = browser.new_page(viewport={"width": 1000, "height": 900})
        page.goto(url)
        page.wait_for_selector(".card")
        order = page.eval_on_selector_all(".card", "cs => cs.map(c => c.dataset.cell)")
        assert order == [f"{x},{y}" for x, y in survey.order("S01", _table())]
        assert page.inner_text(".card h2") == f"1 of 48: the cup is on ({order[0].replace(',', ', ')})"
        text = page.inner_text(".card")
        x, y = map(int, order[0].split(","))
        assert f"Push it north: the cup goes from ({x}, {y})" in text and "Stay: the cup stays on" in text
        # The first three cells: every action answered, cycling good, bad, neutral.
        given = {}
        for cell in order[:3]:
            for action in ACTIONS:
                answer = survey.ANSWERS[len(given) % 3]
                page.click(f'.card[data-cell="{cell}"] button[data-action="{action}"][data-answer="{answer}"]')
                given[(cell, action)] = answer
                page.wait_for_function("n => document.getElementById('progress').textContent === `answered ${n} of 240`",
                                       arg=len(given))
        # A changed mind replaces the answer; a closed and reopened page keeps what was answered.
        cell0 = order[0]
        page.click(f'.card[data-cell="{cell0}"] button[data-action="north"][data-answer="neutral"]')
        given[(cell0, "north")] = "neutral"
        page.wait_for_function("() => document.getElementById('saved').textContent === 'saved (15)'")
        page.screenshot(path=str(tmp_path / "survey.png"))
        keep(tmp_path / "survey.png")
        page.close()
        page = browser.new_page()
        page.goto(url)
        page.wait_for_function("() => document.getElementById('progress').textContent === 'answered 15 of 240'")
        shown = page.eval_on_selector_all("button.on", "bs => bs.map(b => [b.dataset.x + ',' + b.dataset.y, b.dataset.action, b.dataset.answer])")
        assert sorted(map(tuple, shown)) == sorted((c, a, v) for (c, a), v in given.items())
        page.close()
        # Garbage from a page is refused, counted and logged; the survey goes on.
        token = url.split("token=")[1]
        assert status(f"{base}answer?token={token}", b"{not json") == 400
        assert status(f"{base}answer?token={token}", json.dumps({"x": 9, "y": 0, "action": "north", "answer": "good"}).encode()) == 400
        assert status(f"{base}answer?token=wrong", b"{}") == 403
        err.wait_for("dropped a malformed survey answer (2 so far)")
    finally:
        p.send_signal(signal.SIGINT)
        assert p.wait(30) == 0
    s = survey.load(folder / "S01.survey.json")
    assert {(f"{a.x},{a.y}", a.action): a.answer for a in s.answers} == given and s.source == "web"
    import jsonschema

    jsonschema.validate(json.loads((folder / "S01.survey.json").read_text()), json.loads((folder / "survey.schema.json").read_text()))
    # The analysis counts them in its survey heat map (there is no recording: it says so).
    doc = analyze(folder, tmp_path / "out")
    counts = np.array(doc["survey_counts"])
    for (cell, action), v in given.items():
        x, y = map(int, cell.split(","))
        assert counts[survey.ANSWERS.index(v), x, y, ACTIONS.index(action)] == 1
    assert counts.sum() == 15
    assert [r["participant"] for r in doc["participants"]] == ["S01"]  # its recording and its survey


def checkpoints(path: Path) -> int:
    from amps.engine.storage import RecordingError, read
    from amps.schemas.messages import LaneCheckpoint

    try:
        return len(read(path).of(LaneCheckpoint))
    except (RecordingError, FileNotFoundError):
        return 0


def test_the_survey_server_refuses_garbage_and_a_second_server(tmp_path, simulated):
    folder = tmp_path / "study"
    folder.mkdir()
    shutil.copy(simulated / "S03.mcap", folder)
    p = amps_popen("study", "survey", "--participant", "S03", "--folder", folder)
    err = Lines(p.stderr)
    try:
        url = err.wait_for("the survey of S03 is at").split(" is at ")[1].split(";")[0].strip()
        base, token = url.split("?")[0], url.split("token=")[1]
        assert status(base + "?token=%C3%A9") == 403  # any text as a token is compared, never a 500
        answer = f"{base}answer?token={token}"
        bad = [b"[" * 1500 + b"]" * 1500, b"x" * 10_000, json.dumps({"x": "1", "y": 0, "action": "north", "answer": "good"}),
               json.dumps({"x": True, "y": 0, "action": "north", "answer": "good"}),
               json.dumps({"x": 0, "y": 0, "action": "up", "answer": "good"}),
               json.dumps({"x": 0, "y": 0, "action": "north", "answer": "good", "extra": 1})]
        for body in bad:
            assert status(answer, body if isinstance(body, bytes) else body.encode()) in (400, 413)
        assert status(answer, json.dumps({"x": 0, "y": 0, "action": "stay", "answer": "bad"}).encode()) == 200
        err.wait_for(f"dropped a malformed survey answer ({len(bad)} so far)")
        second = amps("study", "survey", "--participant", "S03", "--folder", folder)
        assert second.returncode == 2 and "is open in another process" in second.stderr
    finally:
        p.send_signal(signal.SIGINT)
        assert p.wait(30) == 0
    assert "refused 1 requests without the token and 6 malformed answers" in err.text()
    s = survey.load(folder / "S03.survey.json")
    assert [(a.x, a.y, a.action, a.answer) for a in s.answers] == [(0, 0, "end", "bad")]
    # A survey file edited by hand: an answer off the table, or one answered twice, is one line.
    doc = json.loads((folder / "S03.survey.json").read_text())
    for answers, why in (([{"x": 100, "y": 0, "action": "north", "answer": "good"}], "off its 6x8 table"),
                         ([{"x": 1, "y": 1, "action": "north", "answer": "good"}] * 2, "answered twice")):
        (folder / "S03.survey.json").write_text(json.dumps(doc | {"answers": answers}))
        out = analyze(folder, tmp_path / "out")
        assert why in out["_stderr"] and np.array(out["survey_counts"]).sum() == 0


def test_a_participant_teaches_is_away_for_the_survey_and_a_crash_is_continued(tmp_path, browser):
    folder = tmp_path / "study"
    flags = ("--folder", folder, "--attention", "page", "--feedback-window", 4, "--step-delay", 0, "--away-pace", "false")

    def start(pid):
        p = amps_popen("study", "run", "--participant", pid, "--router", f"tcp/127.0.0.1:{free_port()}", *flags,
                       start_new_session=True)
        err = Lines(p.stderr)
        url = err.wait_for("amps teacher: teach at", timeout=90).split("teach at ")[1].strip()
        page = browser.new_page(viewport={"width": 1100, "height": 800})
        page.goto(url)
        page.wait_for_function("() => state !== null")
        return p, err, page

    # P01 (auto: amps in an empty folder) answers two windows, then says it is away: the rest runs at once.
    p, err, page = start("P01")
    try:
        assert "P01 teaches amps" in err.wait_for("amps study: P01 teaches")
        teach(page, windows=2)
        page.click("#toggle")
        until_page(page, "() => state.done", p, err)
        # The protocol asked the person to look away first in episode 10: the survey covered the robot
        # then, and again after the session, until it is answered or the experimenter stops it.
        shown = [e for kind, e, *_ in page.evaluate("seen") if kind == "survey"]
        assert shown[0] == 10, shown
        assert not page.locator("#survey").is_hidden() and "finish the survey" in page.inner_text("#survey .head")
        err.wait_for("the survey stays open")
        frame = page.frame_locator("#survey-frame")
        frame.locator(".card").first.wait_for()
        frame.locator('.card >> nth=0 >> button[data-action="east"][data-answer="good"]').click()
        frame.locator("#progress").filter(has_text="answered 1 of 240").wait_for()
        page.screenshot(path=str(tmp_path / "study.png"))
        keep(tmp_path / "study.png")
        p.send_signal(signal.SIGINT)
        assert p.wait(60) == 0, err.text()[-3000:]
        assert "stopped with the survey at 1 of 240" in err.text()
    finally:
        page.close()
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    s = survey.load(folder / "P01.survey.json")
    assert [(a.action, a.answer) for a in s.answers] == [("east", "good")]

    # P02 (auto: ps now) is killed mid-session with everything it started; run again, it continues.
    p, err, page = start("P02")
    try:
        assert "P02 teaches ps" in err.wait_for("amps study: P02 teaches")
        while not checkpoints(folder / "P02.mcap"):  # teach until the recording holds the end of episode 0
            teach(page, windows=1)
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(30)
        page.close()
    p, err, page = start("P02")
    try:
        line = err.wait_for("amps study: continuing P02's unfinished session")
        assert int(line.split("(")[1].split(" of 20 episodes recorded")[0]) >= 1, line
        page.click("#toggle")
        until_page(page, "() => state.done", p, err)
        err.wait_for("the survey stays open")
        p.send_signal(signal.SIGINT)
        assert p.wait(60) == 0, err.text()[-3000:]
    finally:
        page.close()
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    doc = analyze(folder, tmp_path / "out")
    rows = {r["participant"]: r for r in doc["participants"]}
    assert sorted(rows) == ["P01", "P02"] and rows["P01"]["algorithm"] == "amps" and rows["P02"]["algorithm"] == "ps"
    assert len(rows["P02"]["live_returns"]) == 20 and rows["P02"]["teacher"] == "web"
    # Nothing lost: the part that was killed is the parent of the part that went on from its last checkpoint.
    assert rows["P02"]["recordings"] == ["P02.mcap", "P02.restart1.mcap"]
    again = amps("study", "run", "--participant", "P01", *flags)
    assert again.returncode == 2 and "P01 is already recorded" in again.stderr


def test_simulated_traits_reproduce_from_the_seed_and_follow_what_the_paper_reports():
    """#26 item 2: the draws are a function of (study seed, index); over many participants the
    feedback probabilities span the paper's 47-88 feedback per 14 watched episodes, a minority is
    confused, a minority has a silent cell on the path; and WATCHED_PUSHES, the divisor, is what
    the study protocol measures."""
    from amps.core.simulation import Condition, SimConfig, simulate
    from amps.core.tasks.cup import Table
    from amps.core.teacher import OracleConfig
    from amps.study.protocol import CONFUSED_SHARE, SILENT_SHARE, WATCHED_PUSHES, path_cells

    assert simulated_traits(7, 3) == simulated_traits(7, 3) and simulated_traits(7, 3) != simulated_traits(8, 3)
    many = [simulated_traits(1, k) for k in range(400)]
    fb = np.array([t["feedback_prob"] for t in many])
    assert fb.min() >= 47 / WATCHED_PUSHES - 1e-12 and fb.max() == 1.0
    confused = np.mean([t["confusion"] > 0 for t in many])
    silent = [t["silent_cell"] for t in many if t["silent_cell"] >= 0]
    assert abs(confused - CONFUSED_SHARE) < 0.07 and abs(len(silent) / 400 - SILENT_SHARE) < 0.07
    assert set(silent) <= set(path_cells(Table())) and len(path_cells(Table())) == 12
    pushes = []
    for p in (0.6, 0.9):
        r = simulate([Condition("amps", "study"), Condition("ps", "study")], range(500), SimConfig(seed=0, episodes=20,
                     oracle=OracleConfig(feedback_prob=p)))
        watched = (r.actions >= 0) & r.attended[:, :, None]
        pushes += [watched[:500].sum() / 500, watched[500:].sum() / 500]
    assert round(float(np.mean(pushes))) == WATCHED_PUSHES, pushes


@pytest.mark.unit
def test_a_silent_cell_gets_no_feedback_and_nothing_else_changes():
    """The oracle's silent cell: never feedback on a push from that cell; elsewhere the same draws."""
    from amps.core.lanes import Lane, Oracle
    from amps.core.tasks.cup import Table
    from amps.core.teacher import OracleConfig

    table = Table()
    states = np.arange(table.n_states).repeat(5)
    actions = np.tile(np.arange(5), table.n_states)
    lanes = np.zeros(len(states), dtype=np.int64)
    from amps.core.lanes import FLIP, GIVE

    u = np.random.default_rng(0).random((len(states), max(GIVE, FLIP) + 1))
    plain = Oracle(0, table, [Lane("amps", "always", 0, oracle=OracleConfig(feedback_prob=1.0))])
    silent = Oracle(0, table, [Lane("amps", "always", 0, oracle=OracleConfig(feedback_prob=1.0, silent_cell=9))])
    a = plain.feedback(u, states, actions, np.ones(len(states), bool), lanes)
    b = silent.feedback(u, states, actions, np.ones(len(states), bool), lanes)
    assert (b[states == 9] == 0).all() and (a[states == 9] != 0).all()
    assert np.array_equal(a[states != 9], b[states != 9])


STUDY_FILE = """
name = "a test study"
practice_episodes = 1
feedback_window = 4.0
step_delay = 0.0
away_pace = false
consent = "Do you agree to take part?"
instructions = "Watch the robot when asked."

[[questionnaire]]
id = "trust"
text = "The robot was dependable."

[[questionnaire]]
id = "tlx-mental"
text = "How mentally demanding was the task?"
points = 21
low = "very low"
high = "very high"
"""


def test_the_study_file_is_validated_and_its_schema_is_the_committed_one(tmp_path):
    """#27 item 3: docs/study.toml is a valid study file, docs/study.schema.json its schema as the
    code makes it (and it validates the file); a bad file or a flag the file sets is one line."""
    import tomllib

    import jsonschema

    from amps.study.studyfile import load, schema

    root = Path(__file__).resolve().parent.parent
    assert json.loads((root / "docs/study.schema.json").read_text()) == schema()
    jsonschema.validate(tomllib.loads((root / "docs/study.toml").read_text()), schema())
    assert len(load(root / "docs/study.toml").questionnaire) == 9
    for text, why in (("colour = 1", "unknown field `colour`"), ("[[questionnaire]]\nid = 'a'\ntext = 'x'\npoints = 30", "<= 21"),
                      ("[[questionnaire]]\nid = 'a'\ntext = 'x'\n[[questionnaire]]\nid = 'a'\ntext = 'y'", "named twice"),
                      ("episodes = 25", "compares the paper's protocol"), ("feedback_window = ", "not TOML")):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        r = amps("study", "run", "--participant", "P1", "--folder", tmp_path / "f", "--study", bad)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and why in r.stderr, (text, r.stderr)
    good = tmp_path / "good.toml"
    good.write_text(STUDY_FILE)
    r = amps("study", "run", "--participant", "P1", "--folder", tmp_path / "f", "--study", good, "--feedback-window", 2)
    assert r.returncode == 2 and "--feedback-window: --study" in r.stderr, r.stderr


def test_a_study_file_asks_consent_first_and_its_questionnaire_after(tmp_path, browser):
    """#27 item 3, in a browser: `study run --study FILE` serves the consent before any session (a
    participant who declines: no session, the answer recorded); one who agrees teaches on the
    file's protocol (its window, the page without the learning curve and the perceived attention),
    then rates the questionnaire on the survey's page; the survey file records the study file, the
    consent and the ratings, and validates against its schema."""
    import jsonschema

    from amps.engine.storage import read
    from amps.study.studyfile import load as load_study

    folder, study = tmp_path / "study", tmp_path / "s.toml"
    study.write_text(STUDY_FILE)

    def start(pid, *extra):
        p = amps_popen("study", "run", "--participant", pid, "--folder", folder, "--study", study, "--router",
                       f"tcp/127.0.0.1:{free_port()}", *extra, start_new_session=True)
        try:
            err = Lines(p.stderr)
            url = err.wait_for(f"the survey of {pid} is at").split(" is at ")[1].split(" (")[0].strip()
            err.wait_for(f"{pid}'s consent is asked")
            page = browser.new_page(viewport={"width": 1000, "height": 900})
            page.goto(url)
            page.wait_for_selector("#consent:not([hidden])")
            assert page.is_hidden("#cards") and "Do you agree" in page.inner_text("#consent")
        except BaseException:  # the caller never gets `p`: stop it here
            os.killpg(p.pid, signal.SIGKILL)
            raise
        return p, err, page

    p, err, page = start("P09")
    try:
        page.click("#decline")
        assert p.wait(60) == 0, err.text()[-3000:]
    finally:
        page.close()
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert "P09 did not agree: no session" in err.text() and not (folder / "P09.mcap").exists()
    assert survey.load(folder / "P09.survey.json").consent.agreed is False

    p, err, page = start("P01", "--attention", "page")
    teacher = None
    try:
        page.click("#agree")
        url = err.wait_for("amps teacher: teach at", timeout=90).split("teach at ")[1].strip()
        teacher = browser.new_page(viewport={"width": 1100, "height": 800})
        teacher.goto(url)
        teacher.wait_for_function("() => state !== null && state.session === 'P01-practice'")
        teach(teacher)  # the practice, to its end; then the same page goes on with the study's session
        err.wait_for("P01's practice is over")
        teacher.wait_for_function("() => state.session === 'P01' && !state.done", timeout=60_000)
        teach(teacher, windows=1)
        strip = teacher.evaluate("document.getElementById('timeline').textContent")
        assert teacher.is_hidden("#curve") and "your attention" in strip and "robot" not in strip, strip
        teacher.click("#toggle")  # away: the rest at once
        until_page(teacher, "() => state.done", p, err)
        err.wait_for("the survey stays open")
        page.reload()
        page.wait_for_selector("#questionnaire:not([hidden])")
        page.click('button[data-item="trust"][data-value="6"]')
        page.click('button[data-item="tlx-mental"][data-value="15"]')
        page.locator("#progress").filter(has_text="rated 2 of 2").wait_for()
        p.send_signal(signal.SIGINT)
        assert p.wait(60) == 0, err.text()[-3000:]
    finally:
        page.close()
        if teacher is not None:
            teacher.close()
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    s = survey.load(folder / "P01.survey.json")
    assert s.study == load_study(study) and s.consent.agreed is True
    assert [(r.id, r.value) for r in s.ratings] == [("trust", 6), ("tlx-mental", 15)]
    jsonschema.validate(json.loads((folder / "P01.survey.json").read_text()),
                        json.loads((folder / "survey.schema.json").read_text()))
    assert (folder / "study.schema.json").is_file()
    cfg = read(folder / "P01.mcap").session("P01").config
    assert (cfg.feedback_window, cfg.step_delay, cfg.away_pace, cfg.show_curve, cfg.show_perceived) == (4.0, 0.0, False, False, False)
    trial = read(folder / "P01.practice.mcap")  # the practice: its own session, recorded, verified, never analysed
    assert trial.complete and set(trial.sessions) == {"P01-practice"} and len(trial.episode_ends("P01-practice")) == 1
    assert amps("replay", "verify", folder / "P01.practice.mcap").returncode == 0
    from amps.study.protocol import scan

    found, problems = scan(folder)
    assert "P01" in found and not any("practice" in line for line in problems), problems


def test_a_study_folder_is_one_minari_dataset_of_its_participants(simulated, tmp_path, monkeypatch):
    """#28 item 4: `amps export FOLDER --minari ID`: every participant's live episodes, in one
    dataset, each episode naming its participant (in the order the description lists)."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    out = amps("export", simulated, "--minari", "amps/study-v0")
    assert out.returncode == 0, out.stderr
    import minari

    ds = minari.load_dataset("amps/study-v0")
    assert ds.total_episodes == 4 * 20 and "S01, S02, S03, S04" in ds.storage.metadata["description"]
    per = {}
    for ep in ds.iterate_episodes():
        per.setdefault(int(ep.infos["participant"][0]), []).append(float(ep.rewards.sum()))
    for k in range(4):
        msgs = read_messages(simulated / f"S0{k + 1}.mcap")
        returns = [m.ret[0] for _, m in sorted(((m.header.episode, m) for _, m, _ in msgs if isinstance(m, LaneEpisodeEnd)),
                                               key=lambda em: em[0])]
        assert per[k] == returns


def test_four_participants_at_once_with_the_experimenters_dashboard(tmp_path, browser):
    """#27 item 4: `amps study serve` runs four participants on one router, each with its own
    invitation (token, session, recording); four headless pages teach at once. Nothing crosses
    between them (each recording holds its own session and exactly its page's clicks); every
    finished recording verifies; the dashboard's numbers equal the recordings'; an aborted
    participant's recording says it is incomplete, and the analysis leaves it out."""
    import urllib.request

    from amps.engine.storage import read
    from amps.schemas.messages import Click, LaneFeedback

    folder, study = tmp_path / "study", tmp_path / "s.toml"
    study.write_text('feedback_window = 4.0\nstep_delay = 0.0\naway_pace = false\n')
    pids = ["P01", "P02", "P03", "P04"]
    p = amps_popen("study", "serve", "--participants", ",".join(pids), "--folder", folder, "--study", study,
                   "--attention", "page", "--router", f"tcp/127.0.0.1:{free_port()}", start_new_session=True)
    err = Lines(p.stderr)
    pages = {}
    try:
        dash = err.wait_for("the experimenter's dashboard is at", timeout=120).split(" is at ")[1].strip()
        base, token = dash.split("?")[0], dash.split("token=")[1]

        def board() -> dict:
            with urllib.request.urlopen(f"{base}state?token={token}", timeout=30) as r:
                return {row["participant"]: row for row in json.loads(r.read())["participants"]}

        for pid in pids:  # each invitation, as the dashboard lists it
            line = err.wait_for(f"[{pid}] amps teacher: teach at", timeout=120)
            url = line.split("teach at ")[1].strip()
            assert board()[pid]["invitation"] == url
            pages[pid] = browser.new_page(viewport={"width": 1000, "height": 700})
            pages[pid].goto(url)
        for pid, page in pages.items():
            page.wait_for_function("() => state !== null")
            assert page.evaluate("state.session") == pid  # its own session
        clicked = {pid: teach(page, windows=1) for pid, page in pages.items()}

        def post(path: str, body: dict) -> dict:
            req = urllib.request.Request(f"{base}{path}?token={token}", data=json.dumps(body).encode(), method="POST")
            with urllib.request.urlopen(req, timeout=30) as r:
                return json.loads(r.read())

        assert post("abort", {"participant": "P04"}) == {"participant": "P04", "aborted": True}
        # P02 is paused: its next window waits, its page says so, and no watchdog stops the session
        # while the pause lasts longer than the watchdogs' --stall-timeout (10 s): the scenario's
        # input, as a link-down's length is. (The teacher's own clock is kept by the page's signals,
        # which go on in a pause: the three services a step waits on are the ones whose deadline passes.)
        assert post("pause", {"participant": "P02", "paused": True}) == {"participant": "P02", "paused": True}
        pages["P02"].wait_for_function("() => state.paused && state.phase === 'paused'", timeout=60_000)
        assert "paused the session" in pages["P02"].inner_text("#attention")
        for service in ("environment", "learner", "attention"):  # each watchdog's deadline passes, held
            err.wait_for("[P02] ", f"amps.{service} ", "paused past --stall-timeout", timeout=120)
        assert board()["P02"]["paused"] and p.poll() is None and board()["P02"]["exit"] is None
        assert post("pause", {"participant": "P02", "paused": False}) == {"participant": "P02", "paused": False}
        pages["P02"].wait_for_function("() => !state.paused && state.phase !== 'paused'", timeout=60_000)
        for pid in pids[:3]:
            pages[pid].click("#toggle")  # away: the rest at once
            until_page(pages[pid], "() => state.done", p, err)
        for pid in pids[:3]:
            err.wait_for(f"[{pid}] amps study: {pid}'s session is recorded; the survey stays open", timeout=120)
        err.wait_for("[P04] ", "stopped", timeout=120)
        final = board()
        view = browser.new_page(viewport={"width": 1200, "height": 360})
        view.goto(dash)
        view.wait_for_selector('tr[data-participant="P04"]')
        view.screenshot(path=str(tmp_path / "dashboard.png"))
        view.close()
        keep(tmp_path / "dashboard.png")
        p.send_signal(signal.SIGINT)
        assert p.wait(120) == 0, err.text()[-4000:]
    finally:
        for page in pages.values():
            page.close()
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert final["P04"]["phase"] in ("aborting", "aborted") and final["P04"]["aborted"]
    for pid in pids:
        rec = read(folder / f"{pid}.mcap")
        assert set(rec.sessions) == {pid}  # nothing crossed
        clicks = [m for m in rec.of(Click) if m.accepted]
        assert {(c.header.episode, c.header.step): c.value for c in clicks} == clicked[pid]
        row = final[pid]
        assert row["taken"] == len(clicks) and row["clicks"] == len(rec.of(Click))
        assert row["feedback"] == sum(1 for m in rec.of(LaneFeedback) if m.value[0] != 0)
        assert row["episodes_done"] == len(rec.episode_ends(pid))
        assert sorted(row["reaction_ms"]) == sorted(c.reaction_ms for c in clicks)
        if pid != "P04":
            v = amps("replay", "verify", folder / f"{pid}.mcap")
            assert v.returncode == 0 and v.stdout.startswith("identical:"), (pid, v.stdout)
    assert not read(folder / "P04.mcap").complete
    from amps.schemas.messages import Pause

    assert [m.paused for m in read(folder / "P02.mcap").of(Pause)] == [True, False]
    doc = analyze(folder, tmp_path / "out")
    assert sorted(r["participant"] for r in doc["participants"]) == ["P01", "P02", "P03"]
    assert any("P04" in line and "left out" in line for line in doc["problems"])
