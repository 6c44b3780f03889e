"""Reading a recording (and a resumed session's parent) for a command, its warnings said."""

from __future__ import annotations

from pathlib import Path

from amps.cli.commands.common import warn
from amps.core.errors import ConfigError
from amps.engine.storage import read, read_parent


def read_recording(path: Path):
    rec = read(path)
    for w in rec.warnings:
        warn(w)
    return rec


def parent_of(rec, session: str | None, override: Path | None):
    """The parent recording of a resumed session (None for a session that starts at episode 0)."""
    start = rec.session(session)
    if start.config.first_episode == 0:
        if override is not None:
            raise ConfigError(f"--parent: session {start.config.session} is not a resumed session")
        return None
    parent = read_parent(rec, start, override)
    for w in parent.warnings:
        warn(w)
    return parent
