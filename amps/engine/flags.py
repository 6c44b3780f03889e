"""Command-line value types and the shared bus flags: argparse only, so any command can build its
parser without importing Zenoh, MCAP or the cores' heavier dependencies."""

from __future__ import annotations

import argparse
import re
import socket
import sys
import tempfile
from pathlib import Path

from amps.core.attention.schedules import ScheduleError, validate_schedule
from amps.core.errors import ConfigError
from amps.core.shaping import ALGORITHMS

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
"""Where a standalone router listens unless told (`amps router`): a port other hosts can be told."""
EMBEDDED_ROUTER = "a free port on 127.0.0.1, shown when the session starts"


def free_router() -> str:
    """An embedded router's endpoint when none is asked for: a free port on 127.0.0.1, so a second
    session on the machine needs no thought (7447 taken by the first one failed it)."""

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"
ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|unixsock-stream|ws)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):\d{1,5}$")
_UNIX = re.compile(r"^unixsock-stream/\S+$")


def session_id(text: str) -> str:
    """An argparse type for a session id."""
    try:
        from amps.schemas.messages import validate_session_id  # lazy: the wire's messages, 26 ms that `amps --help` need not pay

        return validate_session_id(text)
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: `PROG: error: ...` and exit code 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")

    def parse_known_args(self, args=None, namespace=None):
        # argparse takes `--flag=--` as no value at all (a list where a number was due: a traceback later)
        for a in [] if self._subparsers is not None else sys.argv[1:] if args is None else args:  # (said by the command's own)
            if isinstance(a, str) and a.startswith("--") and a.endswith("=--"):
                self.error(f"argument {a[:-3]}: expected a value, got --")
        return super().parse_known_args(args, namespace)


def _number(text: str, kind: type, ok, what: str):
    """Parse a flag value of type `kind` satisfying `ok`, or an argparse error saying `what` it must be."""
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if v != v or not ok(v):  # v != v: NaN
        raise argparse.ArgumentTypeError(f"expected {what}, got {v}")
    return v


def boolean(text: str) -> bool:
    """true/false (also yes/no, on/off, 1/0; any case): `bool("false")` is True, so never type=bool."""
    v = text.strip().lower()
    if v in ("true", "yes", "on", "1"):
        return True
    if v in ("false", "no", "off", "0"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


MAX_RUNS = 100_000
"""The most runs an in-process experiment or continuation runs at once (each a lane of arrays)."""


def runs_arg(text: str) -> int:
    return _number(text, int, lambda v: 1 <= v <= MAX_RUNS, f"a whole number of runs in 1..{MAX_RUNS:,}")


def positive_int(text: str) -> int:
    return _number(text, int, lambda v: v >= 1, "a positive integer")


def non_negative_int(text: str) -> int:
    return _number(text, int, lambda v: v >= 0, "a non-negative integer")


def seed_arg(text: str) -> int:
    return _number(text, int, lambda v: v >= 0, "a non-negative integer seed")


def probability(text: str) -> float:
    return _number(text, float, lambda v: 0.0 <= v <= 1.0, "a probability in [0, 1]")


def positive_float(text: str) -> float:
    return _number(text, float, lambda v: 0.0 < v < float("inf"), "a positive number")


def seconds(text: str) -> float:
    return _number(text, float, lambda v: 0.0 < v < float("inf"), "a positive number of seconds")


def delay(text: str) -> float:
    return _number(text, float, lambda v: 0.0 <= v < float("inf"), "a number of seconds, 0 or more")


def schedule_arg(text: str) -> str:
    try:
        return validate_schedule(text)
    except ScheduleError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def algorithms_arg(text: str) -> list[str]:
    names = [a.strip() for a in text.split(",") if a.strip()]
    bad = [a for a in names if a not in ALGORITHMS]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"unknown algorithm(s) {', '.join(bad) or text!r}; choose from {', '.join(ALGORITHMS)}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"an algorithm is named twice in {text!r}")
    return names


def endpoint(text: str) -> str:
    """A Zenoh locator such as tcp/127.0.0.1:7447, checked before Zenoh sees it."""
    if ENDPOINT.match(text) or _UNIX.match(text):
        port = text.rsplit(":", 1)[-1]
        if _UNIX.match(text) or 0 <= int(port) <= 65535:
            return text
    raise argparse.ArgumentTypeError(f"expected a Zenoh endpoint such as {DEFAULT_ROUTER}, got {text!r}")


def output_file(*suffixes: str):
    """A type for an output path: checked before any work (its ending, that it is not a folder, and
    that its folder exists or can be made under the working directory)."""

    def parse(text: str) -> Path:
        if not text.strip():
            raise argparse.ArgumentTypeError("expected a file name, got an empty one")
        p = Path(text)
        if p.is_dir():
            raise argparse.ArgumentTypeError(f"{text} is a directory; give a file name")
        if suffixes and p.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(f"{text}: expected a file name ending in {' or '.join(suffixes)}")
        check_parent(p)
        return p

    return parse


def output_dir(text: str) -> Path:
    """A type for an output folder: an existing folder, or one that can be made under the working directory."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder, got an empty name")
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is not a folder")
    if not p.exists():
        check_parent(p)
    return p


def _writable(p: Path) -> None:
    """That `p` can be written, found now and not after the work: opened for appending if it is
    there (its content untouched), else a file made and removed beside it."""

    try:
        if p.exists():
            with open(p, "ab"):
                pass
        else:
            with tempfile.NamedTemporaryFile(dir=p.parent, prefix=".amps-write-check-"):
                pass
    except OSError as e:
        raise argparse.ArgumentTypeError(f"{p}: cannot be written ({e.strerror or e})") from None


def check_parent(p: Path) -> None:
    """The folder of `p` must exist, or lie under the working directory (where it is made when written)."""
    parent = p.parent
    if parent.exists():
        if not parent.is_dir():
            raise argparse.ArgumentTypeError(f"{p}: {parent} is not a folder")
        _writable(p)
        return
    try:
        parent.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{p}: folder {parent} does not exist (only folders under the working "
                                         "directory are created)") from None


def add_bus_flags(parser: argparse.ArgumentParser) -> None:
    """--connect/--listen/--mode/--config, as in zenoh-python's examples."""
    g = parser.add_argument_group("bus")
    g.add_argument("--connect", "-e", action="append", default=[], type=endpoint, metavar="ENDPOINT",
                   help=f"Zenoh endpoint to connect to, e.g. {DEFAULT_ROUTER} (repeatable)")
    g.add_argument("--listen", "-l", action="append", default=[], type=endpoint, metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:0 (repeatable)")
    g.add_argument("--mode", "-m", choices=("peer", "client", "router"), default=None,
                   help="Zenoh mode (default: the --config file's, else peer)")
    g.add_argument("--config", dest="zenoh_config", type=existing_file, metavar="FILE", help="a Zenoh JSON5 config file")


def port_number(text: str) -> int:
    """A type for a TCP port, 0 for any free one."""
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port 0-65535, got {text!r}")
    return v


def existing_dir(text: str) -> Path:
    p = Path(text)
    if not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: {'not a folder' if p.exists() else 'no such folder'}")
    return p


def existing_file(text: str) -> Path:
    p = Path(text)
    if not p.is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    return p
