"""A study's protocol as a file (`amps study run --study FILE`): TOML, validated against the JSON
Schema of the Struct below (`study.schema.json`), recorded with each participant's answers.

It names what a lab sets for its study: the live episodes and their attention schedule (the
paper's, which the analysis compares), the feedback window, the step delay, the pace while the
person is away, what the participant's page shows, the consent and instruction texts, and the
questionnaire after the session (Likert items: a trust scale, NASA-TLX's six items...).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Annotated

import msgspec

from amps.core.errors import ConfigError
from amps.study.protocol import EPISODES, SCHEDULE

SCHEMA_FILE = "study.schema.json"
Name = Annotated[str, msgspec.Meta(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
Text = Annotated[str, msgspec.Meta(max_length=8192)]


class Likert(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One questionnaire item: a statement rated on `points` points from `low` to `high`."""

    id: Name
    text: Annotated[str, msgspec.Meta(min_length=1, max_length=1024)]
    points: Annotated[int, msgspec.Meta(ge=2, le=21)] = 7
    low: Annotated[str, msgspec.Meta(max_length=64)] = "strongly disagree"
    high: Annotated[str, msgspec.Meta(max_length=64)] = "strongly agree"


class StudyFile(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A study's protocol (every field has the paper's protocol as its default)."""

    name: Annotated[str, msgspec.Meta(max_length=200)] = "AMPS user study"
    episodes: Annotated[int, msgspec.Meta(ge=1, le=1000)] = EPISODES
    """Live episodes a participant teaches (the analysis compares the paper's 20)."""
    schedule: Annotated[str, msgspec.Meta(max_length=256)] = SCHEDULE
    """When the participant is asked to watch (the analysis compares the paper's `study`)."""
    feedback_window: Annotated[float, msgspec.Meta(gt=0.0, le=600.0)] = 3.0
    """Seconds the Good and Bad buttons are open after each push."""
    step_delay: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 0.5
    """Seconds a push stays on screen before the window opens."""
    away_pace: bool = True
    """While the participant is away, the robot keeps a watched step's pace (the survey is answered then)."""
    show_curve: bool = False
    """The participant's page shows the robot's return per episode."""
    show_perceived: bool = False
    """The participant's page shows the attention the robot perceives."""
    practice_episodes: Annotated[int, msgspec.Meta(ge=0, le=20)] = 0
    """Episodes of a practice session before the study's (always watched, on the same page), recorded
    as P.practice.mcap and never analysed."""
    consent: Text = ""
    """Shown before the session; the participant agrees (recorded) or the session does not start."""
    instructions: Text = ""
    """Shown with the consent and above the survey."""
    questionnaire: Annotated[list[Likert], msgspec.Meta(max_length=60)] = []
    """Rated after the session, on the survey's page, saved with the survey's answers."""

    def settings(self) -> dict:
        """The session settings the file sets (the web teacher's)."""
        return {k: getattr(self, k) for k in ("feedback_window", "step_delay", "away_pace", "show_curve", "show_perceived")}


def schema() -> dict:
    return msgspec.json.schema(StudyFile)


def load(path: Path) -> StudyFile:
    """A study file; ConfigError with one line (the field and what is wrong) otherwise."""
    try:
        raw = tomllib.loads(Path(path).read_text())
    except OSError as e:
        raise ConfigError(f"--study {path}: cannot be read ({e.strerror})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"--study {path}: not TOML ({e})") from None
    try:
        study = msgspec.convert(raw, StudyFile)
    except msgspec.ValidationError as e:
        raise ConfigError(f"--study {path}: {e} (its JSON Schema: {SCHEMA_FILE})") from None
    ids = [q.id for q in study.questionnaire]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"--study {path}: questionnaire item {next(i for i in ids if ids.count(i) > 1)!r} is named twice")
    if (study.episodes, study.schedule) != (EPISODES, SCHEDULE):
        raise ConfigError(f"--study {path}: episodes {study.episodes} on schedule {study.schedule!r}: the study's analysis "
                          f"compares the paper's protocol, {EPISODES} episodes on {SCHEDULE!r}")
    return study


def write_schema(folder: Path) -> Path:
    """The study file's JSON Schema beside the participants' files (rewritten only when it changed)."""
    path = folder / SCHEMA_FILE
    text = json.dumps(schema(), indent=1)
    if not path.is_file() or path.read_text() != text:
        path.write_text(text)
    return path
