"""The project's own error types: what a user caused and can fix, shown as one line (exit 2).

Anything else that escapes a command is a bug and keeps its traceback (exit 1).
"""

from __future__ import annotations


class AmpsError(Exception):
    """An error a person caused and can fix (a bad flag value, a missing file); one line for people."""


class ConfigError(AmpsError, ValueError):
    """A setting outside what the task, learner, oracle, sensor or session allow."""
