"""The study's protocol, its folder of recordings, and its simulated participants.

A study folder holds, per participant P, the recording of P's session (`P.mcap`, and
`P.restartK.mcap` for the parts after a crash, each naming the one before as its parent) and P's
survey answers (`P.survey.json`). The session id is the participant id.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from amps.core.errors import ConfigError
from amps.core.tasks.cup import Table
from amps.engine.storage import Recording, RecordingError, parent_of, read
from amps.schemas.messages import SESSION_ID, LaneCheckpoint, LaneEpisodeEnd, SessionConfig

SCHEDULE = "study"
"""Feedback in episodes 0-9, away for 10-14, feedback again in 15-18, the robot alone in 19."""
EPISODES = 20
"""Live episodes a participant teaches."""
CONTINUE_TO = 150
"""The study finished learning in simulation to this episode."""
RUNS = 100
"""Simulated continuations per participant."""
ALGORITHMS = ("amps", "ps")
"""Between subjects: each participant teaches one."""
DEFAULT_FOLDER = Path("recordings/study")
SIMULATED_FOLDER = Path("recordings/study-simulated")

TEACHERS = ("none", "oracle", "self")
"""The continuation's teacher: none (the robot alone: the study's own protocol for episode 19 and
on), the simulation experiment's oracle (section IV's: feedback with probability 0.9 while it
watches, always right), or the participant's own simulated self (a simulated participant's
traits; a person's estimated from the live session: self_traits)."""
ATTENTIONS = ("never", "always", "two-sessions", "half", "study")
"""When the continuation's teacher watches, from episode 20 on: never, always, the simulation
experiment's schedules (two-sessions: episodes 20-29; half: alternate blocks of ten), or the
study's own alternation repeated every 20 episodes (watched 0-9 and 15-18 of each block)."""
READINGS = (("none", "never"), *((t, a) for t in TEACHERS[1:] for a in ATTENTIONS[1:]))
"""Every reading of "finished in simulation": no teacher (nobody watches), or a teacher with an attention."""
DEFAULT_READING = ("oracle", "two-sessions")
"""The reading the analysis takes unless told otherwise (docs/design.md, "The study": why)."""


PAPER = {
    "participants": 10, "df": 8,
    "live": {"amps": (-127.4, 348.566), "ps": (-180.9, 141.216), "t": 0.285, "p": 0.787},
    "continuation": {"amps": (11491.252, 818.651), "ps": (10103.123, 1130.163), "t": 1.989, "p": 0.085},
}
"""The study's published results (10 participants analysed, Student's t with 8 df): mean (SD) of
the AUC of the first 20 live episodes, and of episodes 20-149 finished in simulation."""

PRACTICE_SUFFIX = ".practice.mcap"
"""A participant's practice session's recording (`P.practice.mcap`, session `P-practice`): the
study file's practice episodes, never analysed."""
PAGE = {"show_curve": False, "show_perceived": False}
"""What the participant's page hides by the study's protocol: the robot's learning curve and the
attention it perceives (either could change how a person teaches: a confound)."""
FEEDBACK_COUNT = (47, 88)
"""The feedback one participant gave over the 14 watched episodes, as the paper reports its range."""
WATCHED_PUSHES = 72
"""Pushes in the 14 watched episodes of the study protocol, measured: the mean over AMPS and PS
learners taught by the oracle at feedback probability 0.6 and 0.9 (71-78 and 66-74), 500 runs each
(tests/test_study.py recomputes it). A participant's feedback probability is its count over this."""
ACCURACY = (0.9, 1.0)
"""A participant's label accuracy: its feedback "closely matched the feedback of the oracle"."""
CONFUSED_SHARE = 0.2
"""The share of participants with directional confusion: the paper saw it in its first four, two
of whom are among the ten analysed."""
CONFUSION = (0.1, 0.3)
"""How often a confused participant judges the mirror-image push (the paper gives no rate: an assumption)."""
SILENT_SHARE = 0.2
"""The share of participants with one cell they never give feedback on: two of the paper's ten."""
REACTION_MS = (500.0, 1500.0)
"""A participant's median reaction time (the paper reports none: an assumption; it changes no value)."""
TRAITS = ("feedback_prob", "accuracy", "confusion", "reaction_ms", "silent_cell")
"""A simulated participant's traits, the oracle settings of its session (docs/design.md, "The study")."""


def path_cells(table: Table) -> list[int]:
    """The cells of the rectangle between the start and the goal (where every short path runs), as
    cell numbers y * width + x: where a participant's silent cell is drawn."""
    (x0, y0), (x1, y1) = table.start, table.goal
    return [y * table.width + x for y in range(min(y0, y1), max(y0, y1) + 1) for x in range(min(x0, x1), max(x0, x1) + 1)]


def participant_id(text: str) -> str:
    """A participant id: also the session id and the file names (letters, digits, _ and -)."""
    if not SESSION_ID.fullmatch(text):
        raise ConfigError(f"participant id {text!r} must be 1-64 characters of letters, digits, '_' or '-'")
    return text


def participant_seed(seed: int, pid: str) -> int:
    """The session seed of participant `pid` in a study of seed `seed`: every participant draws
    numbers of its own (their continuations do not share random streams)."""
    digest = hashlib.sha256(f"amps-study/{seed}/{pid}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def study_config(pid: str, algorithm: str, seed: int, **settings) -> SessionConfig:
    """The session config of one participant on the study protocol."""
    return SessionConfig(session=pid, seed=participant_seed(seed, pid), algorithm=algorithm, schedule=SCHEDULE,
                         episodes=EPISODES, **settings)


def simulated_traits(seed: int, index: int, table: Table = Table()) -> dict[str, float]:
    """The traits of simulated participant `index` (0-based) of a study of seed `seed`, drawn from
    what the paper reports (each derivation beside its constant above): a feedback count in
    FEEDBACK_COUNT, so a feedback probability of count / WATCHED_PUSHES (at most 1); an accuracy in
    ACCURACY; directional confusion for CONFUSED_SHARE of them; one silent cell on the path for
    SILENT_SHARE; a median reaction time. One generator per participant, the draws in this order."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 0x57D7, index])))
    count, accuracy = rng.uniform(*FEEDBACK_COUNT), rng.uniform(*ACCURACY)
    confused, confusion = rng.random() < CONFUSED_SHARE, rng.uniform(*CONFUSION)
    silent, cells = rng.random() < SILENT_SHARE, path_cells(table)
    cell = cells[int(rng.integers(len(cells)))]
    return {"feedback_prob": float(min(1.0, count / WATCHED_PUSHES)), "accuracy": float(accuracy),
            "confusion": float(confusion) if confused else 0.0, "reaction_ms": float(round(rng.uniform(*REACTION_MS))),
            "silent_cell": cell if silent else -1}


@dataclass
class Participant:
    """One participant's recorded session: its parts in order (one, or more after crashes)."""

    pid: str
    parts: list[Recording] = field(default_factory=list)

    @property
    def config(self) -> SessionConfig:
        return self.parts[0].session().config

    @property
    def algorithm(self) -> str:
        return self.config.algorithm

    @property
    def last(self) -> Recording:
        return self.parts[-1]

    def ranges(self) -> list[tuple[Recording, int, int]]:
        """(part, first episode, end) of each part: its episodes up to where the next took over."""
        firsts = [p.session().config.first_episode for p in self.parts]
        return [(p, a, b) for p, a, b in zip(self.parts, firsts, [*firsts[1:], EPISODES])]

    def returns(self) -> dict[int, float]:
        """The recorded return of each live episode, over the parts."""
        out = {}
        for part, a, b in self.ranges():
            out.update({m.header.episode: m.ret[0] for m in part.of(LaneEpisodeEnd)
                        if m.header.session == self.pid and a <= m.header.episode < b})
        return out

    @property
    def episodes_done(self) -> int:
        """Live episodes recorded, counted from the first (a gap stops the count)."""
        got, n = self.returns(), 0
        while n in got:
            n += 1
        return n

    @property
    def complete(self) -> bool:
        """Every live episode recorded, and the learner's checkpoint after the last (its continuation starts there)."""
        return self.episodes_done >= EPISODES and any(
            m.header.episode == EPISODES - 1 and m.header.session == self.pid for m in self.last.of(LaneCheckpoint))

    def unfinished(self) -> str:
        """Why the session is not complete, in a few words."""
        if self.episodes_done < EPISODES:
            return f"recorded to episode {self.episodes_done} of {EPISODES}"
        return f"all {EPISODES} episodes recorded but not the learner's checkpoint after the last (the file is cut)"

    def files(self) -> str:
        return ", ".join(p.path.name for p in self.parts)


def scan(folder: Path) -> tuple[dict[str, Participant], list[str]]:
    """The participants of a study folder, and one line for each recording left out and why."""
    problems: list[str] = []
    roots: dict[str, list[Recording]] = {}
    children: dict[Path, list[Recording]] = {}
    for path in sorted(folder.glob("*.mcap")):
        if path.name.endswith(PRACTICE_SUFFIX):  # a participant's practice: never analysed
            continue
        try:
            rec = read(path)
            sessions = rec.sessions
            if len(sessions) != 1:
                raise RecordingError(f"holds {len(sessions)} sessions, a participant's holds one")
            cfg = rec.session().config
        except RecordingError as e:
            problems.append(f"{path.name}: not a participant's recording ({str(e).removeprefix(str(path) + ': ')}): left out")
            continue
        if cfg.schedule != SCHEDULE or cfg.episodes != EPISODES:
            problems.append(f"{path.name}: not on the study protocol (schedule {cfg.schedule}, {cfg.episodes} episodes; "
                            f"the study's is {SCHEDULE}, {EPISODES}): left out")
            continue
        if cfg.first_episode == 0:
            roots.setdefault(cfg.session, []).append(rec)
            continue
        try:
            parent = parent_of(rec, rec.session()).resolve()
        except RecordingError as e:
            problems.append(f"{path.name}: {str(e).removeprefix(str(path) + ': ')}: left out")
            continue
        children.setdefault(parent, []).append(rec)
    out: dict[str, Participant] = {}
    for pid, recs in sorted(roots.items()):
        first = attempts(recs)
        if first is None:
            problems.append(f"{pid} is recorded twice ({', '.join(r.path.name for r in recs)}): left out; "
                            "keep one of the files (a participant teaches once)")
            continue
        p = Participant(pid, [first])
        while True:
            nxt = [c for c in children.pop(p.last.path.resolve(), []) if c.session().config.session == pid]
            if not nxt:
                break
            chosen = attempts(nxt)
            if chosen is None:
                problems.append(f"{pid} continues twice after {p.last.path.name} ({', '.join(r.path.name for r in nxt)}): "
                                "left out")
                p = None
                break
            p.parts.append(chosen)
        if p is not None:
            out[pid] = p
    for recs in children.values():
        problems += [f"{r.path.name}: continues a recording that is not in the folder as a participant's: left out" for r in recs]
    return out, problems


def attempts(recs: list[Recording]) -> Recording | None:
    """Of recordings that start a participant's session at the same point, the one that counts:
    the only one, or the latest restart of one session (`P.restartK.mcap` after a crash before its
    first checkpoint, named by `amps up`); None if they are different sessions."""
    if len(recs) == 1:
        return recs[0]
    names = [(_restart_index(r.path), r) for r in recs]
    if len({r.path.name.split(".restart")[0] for _, r in names}) > 1 or len({k for k, _ in names}) < len(names):
        return None
    return max(names, key=lambda kr: kr[0])[1]


def _restart_index(path: Path) -> int:
    stem = path.stem
    if ".restart" not in stem:
        return 0
    tail = stem.rsplit(".restart", 1)[1]
    return int(tail) if tail.isdigit() else -1


def hint(command: str, pid: str, folder: Path) -> str:
    """The command line that acts on participant `pid` of `folder` (naming the folder unless it is the default)."""
    where = "" if Path(folder) == DEFAULT_FOLDER else f" --folder {folder}"
    return f"`amps study {command} --participant {pid}{where}`"


def balanced_algorithm(participants: dict[str, Participant]) -> str:
    """`--algorithm auto`: the algorithm fewer participants of the folder taught (AMPS on a tie)."""
    counts = {a: sum(p.algorithm == a for p in participants.values()) for a in ALGORITHMS}
    return min(ALGORITHMS, key=lambda a: counts[a])
