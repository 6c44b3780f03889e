"""The `amps` command line: the top floor. One dispatch table names each command, its help and the
module of amps.cli.commands that adds its flags and runs it; only the module of the command that runs is
imported (docs/design.md, "Floors"), so `amps experiment` loads neither Zenoh nor MCAP.

Every flag is checked where it is parsed, before any work; a flag that would be ignored in the
combination given is refused. A user's error (amps.core.errors.AmpsError) is one line and exit 2; any
other exception is a bug and keeps its traceback (exit 1).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from amps.cli.commands import common
from amps.core.errors import AmpsError
from amps.engine.flags import Parser

COMMANDS = {
    "experiment": ("experiment", "run conditions in-process over many runs and report AUC statistics"),
    "up": ("up", "run a whole session: embedded Zenoh router and every service as a process"),
    "router": ("router", "run a standalone Zenoh router for several sessions or hosts"),
    "keys": ("keys", "make the credentials and access control of a secured router and its sessions"),
    "watch": ("watch", "watch a live (or played) session in the browser: the teacher's page without the buttons"),
    "info": ("info", "what a recording holds"),
    "replay": ("replay", "verify a recording bit for bit, or play it onto the bus"),
    "resume": ("resume", "continue a recorded learner from an episode, in simulation or live"),
    "export": ("export", "a recording as Parquet (or CSV) tables (and, for one lane, a feedback heat map)"),
    "study": ("study", "the user study: participant sessions, the survey, simulated participants, the analysis"),
    "service": (None, "run one service: amps service environment|attention|teacher|learner|recorder ..."),
}
"""command: (its module of amps.cli.commands, its help). A module's `add(name, parser)` adds the flags of
command `name` and returns its parsers by name; `run(name, args, parsers)` checks and runs it."""


class Version(argparse.Action):
    """`amps --version`: what a bug report needs (read when asked: importlib.metadata costs start-up)."""

    def __call__(self, parser, namespace, values, option_string=None):
        from importlib.metadata import PackageNotFoundError, version  # lazy: only for --version (about 100 ms of start-up, -X importtime)

        from amps.core.ieeemath import MATH_VERSION  # lazy: numpy, only for --version

        def of(name: str) -> str:
            try:
                return version(name)
            except PackageNotFoundError:
                return "not installed"

        print(f"amps {of('amps')} (numpy {of('numpy')}, eclipse-zenoh {of('eclipse-zenoh')}, math {MATH_VERSION}, "
              f"Python {sys.version.split()[0]})")
        parser.exit()


def build_parser(command: str | None) -> tuple[Parser, dict[str, argparse.ArgumentParser]]:
    """The parser, with the flags of `command` only (the others are their names and help): its
    module is the only one imported. The parsers of that command by name (its subcommands too)."""
    parser = Parser(prog="amps", description="Attention-modified policy shaping: experiments and services.")
    parser.add_argument("--version", action=Version, nargs=0, help="the installed version, numpy's and Zenoh's, and the math")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    parsers: dict[str, argparse.ArgumentParser] = {}
    for name, (module, text) in COMMANDS.items():
        p = sub.add_parser(name, help=text)
        if name == command and module is not None:
            parsers.update(importlib.import_module(f"amps.cli.commands.{module}").add(name, p))
    return parser, parsers


def main(argv: list[str] | None = None) -> int:
    process = argv is None
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["service"]:
        from amps.services.cli import SERVICES, leave, run_service  # lazy: Zenoh, only for bus commands

        usage = f"usage: amps service {{{','.join(SERVICES)}}} [flags]; `amps service NAME --help` lists them"
        if len(argv) < 2:
            print(f"amps service: error: name a service\n{usage}", file=sys.stderr)
            return 2
        if argv[1] in ("-h", "--help"):
            print(usage)
            return 0
        code = run_service(argv[1], argv[2:])
        if process:  # this process is the service: it leaves at once (services.cli.leave)
            leave(code)
        return code
    command = argv[0] if argv and argv[0] in COMMANDS else None
    parser, parsers = build_parser(command)
    args, extra = parser.parse_known_args(argv)
    sub = {"replay": getattr(args, "replay_command", None), "study": getattr(args, "study_command", None)}.get(args.command)
    if extra:
        (parsers.get(sub or args.command) or parser).error(f"unrecognized arguments: {' '.join(extra)}")
    common.PROG = f"amps {args.command}" + (f" {sub}" if sub else "")
    try:
        code = importlib.import_module(f"amps.cli.commands.{COMMANDS[args.command][0]}").run(args.command, args, parsers)
    except KeyboardInterrupt:
        print(f"{common.PROG}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `amps ... | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except AmpsError as e:
        print(f"{common.PROG}: error: {e}", file=sys.stderr)
        return 2
    if process and args.command == "up":  # its services have exited, its Zenoh session is closed, its files are
        # written: it leaves without the interpreter's teardown (40 ms)
        from amps.services.cli import leave  # lazy: Zenoh, only for bus commands

        leave(code)
    return code

