"""`amps study run` (a participant at the web teacher's page), `amps study survey` (the survey
page alone) and `amps study simulate` (simulated participants over the same recording path)."""

from __future__ import annotations

import logging
import os
import secrets
import signal
import socket
import sys
import threading
from pathlib import Path

import msgspec

from amps.core.errors import ConfigError
from amps.engine.nodes import table_of
from amps.engine.storage import RecordingError, read
from amps.engine.topology import validate_config
from amps.replay.resume import proven_episodes
from amps.schemas.messages import SessionConfig
from amps.services.launcher import Part, restart_from, up
from amps.services.runtime import die_with_parent, log_for
from amps.services.web import NEXT_ENV, SURVEY_ENV, TOKEN_ENV
from amps.study import survey
from amps.study.protocol import (
    ALGORITHMS,
    EPISODES,
    PAGE,
    PRACTICE_SUFFIX,
    Participant,
    balanced_algorithm,
    hint,
    participant_id,
    scan,
    simulated_traits,
    study_config,
)
from amps.study.studyfile import StudyFile, write_schema


def _folder_state(folder: Path, pid: str | None = None) -> dict[str, Participant]:
    """The folder's participants, each recording it leaves out said as a warning; a problem with
    participant `pid`'s own recordings (recorded twice...) is an error."""
    participants, problems = scan(folder) if folder.is_dir() else ({}, [])
    for line in problems:
        if pid is not None and line.startswith(f"{pid} "):
            raise ConfigError(line)
        print(f"amps study: warning: {line}", file=sys.stderr)
    return participants


def session_of(folder: Path, pid: str, algorithm: str, seed: int, **settings) -> tuple[SessionConfig, Path, str]:
    """(config, recording, what is done) of participant `pid`'s session: a new one on the study
    protocol, or, if the folder holds an unfinished one, its continuation from the last checkpoint
    (after a crash of the whole study session: the participant's recording goes on)."""
    participants = _folder_state(folder, pid)
    if pid in participants:
        p = participants[pid]
        if p.complete:
            raise ConfigError(f"{pid} is already recorded in {folder} ({p.files()}): a participant teaches once")
        if algorithm not in ("auto", p.algorithm):
            raise ConfigError(f"{pid} began the study with {p.algorithm} ({p.files()}): --algorithm {algorithm} would change it")
        cfg = p.last.session().config
        part = restart_from(Part(cfg, Path(p.last.path)), len(p.parts), EPISODES, prove=proven_episodes)
        return part.cfg, part.record, f"continuing {pid}'s unfinished session ({p.episodes_done} of {EPISODES} episodes recorded)"
    own = folder / f"{pid}.mcap"
    if own.exists():  # not a participant's recording (scan said why): never overwrite it
        try:
            sessions = read(own).sessions
        except RecordingError:
            sessions = {}
        if sessions:
            raise ConfigError(f"{own} is not {pid}'s study session (see above): move it away first")
        aside = own.with_name(own.name + ".broken")
        own.rename(aside)
        print(f"amps study: {own} holds no session (the study session died before it was written): kept as {aside}; "
              f"{pid} starts again", file=sys.stderr)
    if algorithm == "auto":
        algorithm = balanced_algorithm(participants)
    elif algorithm not in ALGORITHMS:
        raise ConfigError(f"--algorithm {algorithm}: the study compares {' and '.join(ALGORITHMS)} (or auto)")
    cfg = validate_config(study_config(pid, algorithm, seed, **settings))
    counts = {a: sum(q.algorithm == a for q in participants.values()) for a in ALGORITHMS}
    return cfg, folder / f"{pid}.mcap", (f"{pid} teaches {algorithm} (the folder had "
                                         + ", ".join(f"{n} {a}" for a, n in counts.items()) + ")")


def run_participant(folder: Path, pid: str, algorithm: str, seed: int, router: str, web: list[str],
                    survey_host: str, survey_port: int, restarts: int, study: StudyFile | None = None,
                    connect: str | None = None, credentials: Path | None = None, **settings) -> int:
    """One participant's live session with the web teacher, the survey served beside it; with a
    study file, its protocol (recorded with the answers), and its consent asked first; with
    `connect`, on that router with the session's `credentials` (amps study serve's)."""
    pid = participant_id(pid)
    die_with_parent()  # started by `amps study serve`: stop (SIGTERM, a clean stop) if it dies
    cfg, record, what = session_of(folder, pid, algorithm, seed, teacher="web", **{**PAGE, **settings})
    folder.mkdir(parents=True, exist_ok=True)
    print(f"amps study: {what}; recording to {record}", file=sys.stderr, flush=True)
    if study is not None:
        write_schema(folder)
    server = survey.SurveyServer(survey.path_of(folder, pid), pid, table_of(cfg), survey_host, survey_port, None,
                                 log_for("survey"), study=study)
    server.serve_as("the survey")
    print(f"amps study: the survey of {pid} is at {server.url} (the teacher's page shows it while {pid} is away)",
          file=sys.stderr, flush=True)
    if not server.consented.is_set():
        print(f"amps study: {pid}'s consent is asked on that page; the session starts when they agree", file=sys.stderr,
              flush=True)
        try:
            while not server.consented.wait(0.2):
                pass
        except KeyboardInterrupt:
            server.stop()
            print(f"amps study: stopped before {pid} answered the consent: nothing recorded", file=sys.stderr)
            return 1
        if not server.survey.consent.agreed:
            server.stop()
            print(f"amps study: {pid} did not agree: no session (their answer is in {server.path})", file=sys.stderr)
            return 0
    os.environ[SURVEY_ENV] = server.url  # for the teacher service (not a flag: the URL holds the token)
    try:
        if study is not None and study.practice_episodes and cfg.first_episode == 0:
            web = practice(folder, pid, cfg, study.practice_episodes, connect or router, web, restarts, connect, credentials)
            if web is None:
                return 1
        code = up(cfg, connect or router, record, None, False, restarts=restarts, web=web, prove=proven_episodes,
                  external=connect is not None, credentials=credentials)
        if code == 0 and not server.survey.complete:
            finish_survey(server, pid)
    finally:
        server.stop()
        os.environ.pop(SURVEY_ENV, None)
    print(f"amps study: {pid}: session {'recorded' if code == 0 else 'stopped (exit %d)' % code} in {record}; "
          f"survey: {answered(server)}", file=sys.stderr)
    return code


def practice(folder: Path, pid: str, cfg: SessionConfig, episodes: int, router: str, web: list[str], restarts: int,
             connect: str | None, credentials: Path | None) -> list[str] | None:
    """The practice session before participant `pid`'s study session: `episodes` episodes, always
    watched, recorded to P.practice.mcap (never analysed), on a teacher page of a fixed port and
    token, which the study's session then serves again (the page reconnects to it). Returns the
    page flags for the study's session, or None if the practice failed."""

    host = web[web.index("--web-host") + 1] if "--web-host" in web else "127.0.0.1"
    if "--web-port" in web:
        port = int(web[web.index("--web-port") + 1])
    else:
        with socket.socket() as s:
            s.bind((host, 0))
            port = s.getsockname()[1]
    page = ["--web-host", host, "--web-port", str(port)]
    os.environ.setdefault(TOKEN_ENV, secrets.token_urlsafe(16))
    trial = validate_config(msgspec.structs.replace(cfg, session=f"{pid}-practice", episodes=episodes, schedule="always"))
    print(f"amps study: {pid} practises first: {episodes} episode(s), always watched, not analysed "
          f"(recorded to {folder / (pid + PRACTICE_SUFFIX)})", file=sys.stderr, flush=True)
    os.environ[NEXT_ENV] = "1"
    try:
        code = up(trial, router, folder / f"{pid}{PRACTICE_SUFFIX}", None, False, restarts=restarts, web=page,
                  prove=proven_episodes, external=connect is not None, credentials=credentials)
    finally:
        os.environ.pop(NEXT_ENV, None)
    if code != 0:
        print(f"amps study: {pid}'s practice stopped (exit {code}): no study session", file=sys.stderr)
        return None
    print(f"amps study: {pid}'s practice is over; the study's session starts on the same page", file=sys.stderr, flush=True)
    return page


def answered(server: survey.SurveyServer) -> str:
    n = len(server.survey.answers)
    return f"{n} of {survey.total(server.survey)} answered" + (f" in {server.path}" if server.path.is_file() else "")


def finish_survey(server: survey.SurveyServer, pid: str) -> None:
    """After the session: the survey stays open (the teacher's page shows it) until it is answered
    whole, or Ctrl-C (what is answered is saved; `amps study survey` reopens it)."""
    try:  # from before it says so: a Ctrl-C that comes as soon as it is said is this one's
        print(f"amps study: {pid}'s session is recorded; the survey stays open at {server.url} "
              f"({len(server.survey.answers)} of {survey.total(server.survey)} answered) until it is finished or Ctrl-C",
              file=sys.stderr, flush=True)
        while not server.survey.complete:  # every cell judged, every questionnaire item rated
            server.saved.wait(0.5)
            server.saved.clear()
    except KeyboardInterrupt:
        print(f"amps study: stopped with the survey at {len(server.survey.answers)} of {survey.total(server.survey)}; "
              f"{hint('survey', pid, server.path.parent)} reopens it", file=sys.stderr)


def serve_survey(folder: Path, pid: str, host: str, port: int) -> int:
    """`amps study survey`: the survey page alone, until Ctrl-C (answers are saved as they come)."""
    pid = participant_id(pid)
    participants = _folder_state(folder)
    if pid not in participants and not survey.path_of(folder, pid).is_file():
        raise ConfigError(f"{pid} has neither a recording nor a survey in {folder}: the survey is of a participant who "
                          f"taught ({hint('run', pid, folder)} records one, and serves the survey beside the session)")
    table = table_of(participants[pid].config) if pid in participants else table_of(study_config(pid, "amps", 0))
    server = survey.SurveyServer(survey.path_of(folder, pid), pid, table, host, port, None, log_for("survey"))
    server.serve_as("the survey")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"amps study: the survey of {pid} is at {server.url}; answers go to {server.path} (Ctrl-C to stop)",
          file=sys.stderr, flush=True)
    told = False
    while not stop.wait(0.2):
        if server.survey.complete and not told:
            print(f"amps study: {pid} answered all {survey.total(server.survey)}", file=sys.stderr, flush=True)
            told = True
    server.stop()
    print(f"amps study: {pid}: survey {answered(server)}; refused {server.forbidden} requests without the token and "
          f"{server.malformed} malformed answers", file=sys.stderr)
    return 0


def simulate(folder: Path, participants: int, seed: int, router: str, restarts: int) -> int:
    """`amps study simulate`: participants S01.. as oracles with traits of their own (protocol.TRAITS),
    each a whole session over the bus into the study folder, and survey answers from their labels."""
    pids = [f"S{k + 1:02d}" for k in range(participants)]
    have = _folder_state(folder)
    clash = [p for p in pids if p in have or survey.path_of(folder, p).exists()]
    if clash:
        raise ConfigError(f"{folder} already holds {', '.join(clash)}: simulate into an empty folder (--folder)")
    folder.mkdir(parents=True, exist_ok=True)
    log = logging.getLogger("amps.study")
    done: dict[str, Participant] = {}
    for k, pid in enumerate(pids):
        traits = simulated_traits(seed, k)
        algorithm = ALGORITHMS[k % len(ALGORITHMS)]  # balanced as `--algorithm auto` would be
        cfg = validate_config(study_config(pid, algorithm, seed, **traits))
        print(f"amps study: simulated participant {k + 1} of {participants}: {pid} teaches {algorithm} ("
              + ", ".join(f"{n} {v:g}" for n, v in traits.items()) + ")", file=sys.stderr, flush=True)
        code = up(cfg, router, folder / f"{pid}.mcap", None, False, restarts=restarts, prove=proven_episodes)
        if code != 0:
            log.error("%s: the session failed (exit %d): stopped the simulation", pid, code)
            return code
        survey.save(survey.simulated(pid, table_of(cfg), traits["accuracy"], traits["confusion"], cfg.seed),
                    survey.path_of(folder, pid))
        done[pid] = cfg
    print(f"amps study: {len(done)} simulated participants in {folder}; analyse with `amps study analyze {folder}`",
          file=sys.stderr)
    return 0

