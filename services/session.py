"""Session flags shared by every service and `amps up`: one SessionConfig, one set of flags."""

from __future__ import annotations

import argparse
import ast
import functools
import inspect
import textwrap

import msgspec

from amps.core.attention.sensor import SensorConfig
from amps.core.learner import LearnerConfig
from amps.core.tasks.cup import Table
from amps.core.teacher import OracleConfig
from amps.engine.flags import boolean
from amps.engine.topology import validate_config
from amps.schemas.messages import SessionConfig


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def field_docs(*classes: type) -> dict[str, str]:
    """Attribute docstrings (the string literal under a field) of classes, read from their source:
    the flag help is the field's documentation, written once."""
    out: dict[str, str] = {}
    for cls in classes:
        body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
        for a, b in zip(body, body[1:]):
            if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant):
                out.setdefault(a.target.id, " ".join(str(b.value.value).split()))
    return out


@functools.cache
def _docs() -> dict[str, str]:
    """The settings' docstrings, read once a process (reading the source costs 60 ms a time)."""
    return field_docs(SessionConfig, Table, LearnerConfig, OracleConfig, SensorConfig)


def conditions_arg(text: str) -> tuple[str, ...]:
    """A comma list of algorithm/schedule conditions (no empty entry)."""
    items = tuple(x.strip() for x in text.split(","))
    if not all(items) or not all("/" in x for x in items):
        raise argparse.ArgumentTypeError(f"expected a comma list of algorithm/schedule, e.g. amps/half,ps/half, got {text!r}")
    return items


def add_session_flags(parser: argparse.ArgumentParser, defaults: SessionConfig = SessionConfig()) -> None:
    """One flag per SessionConfig field, defaults from `defaults`, help from the field docs."""
    g = parser.add_argument_group("session")
    docs = _docs()
    for f in msgspec.structs.fields(SessionConfig):
        default = getattr(defaults, f.name)
        if f.name == "services":
            g.add_argument("--services", type=lambda t: tuple(x for x in t.split(",") if x), default=default,
                           help="comma list of the services in the session (the environment waits for them)")
        elif f.name == "conditions":
            g.add_argument("--conditions", type=conditions_arg, default=default,
                           help="a many-lane session: comma list of algorithm/schedule, e.g. amps/half,ps/half "
                                "(default: --algorithm on --schedule)")
        elif isinstance(default, tuple):
            g.add_argument(_flag(f.name), dest=f.name, type=int, nargs=2, default=list(default), metavar=("X", "Y"),
                           help=docs.get(f.name))
        else:
            kind = boolean if isinstance(default, bool) else type(default)
            g.add_argument(_flag(f.name), dest=f.name, type=kind, default=default, metavar="true|false" if kind is boolean else None,
                           help=f"{docs.get(f.name, '')} (default {str(default).lower() if kind is boolean else default})".strip())


def add_config_flags(parser: argparse.ArgumentParser, names: tuple[str, ...], defaults: SessionConfig = SessionConfig(),
                     default_is: str | None = None) -> None:
    """Flags for some SessionConfig fields (a command that runs no session, `amps experiment`):
    type and help from the field, its default said in the help (or `default_is`, e.g. "the
    recorded one"); the parsed default is None, so the command knows which were given. Their limits
    apply where the command builds its config (validate_config)."""
    docs = _docs()
    for name in names:
        default = getattr(defaults, name)
        kind = boolean if isinstance(default, bool) else type(default)
        said = default_is or (str(default).lower() if kind is boolean else str(default))
        parser.add_argument(_flag(name), dest=name, type=kind, default=None, metavar="true|false" if kind is boolean else None,
                            help=f"{docs.get(name, '')} (default {said})".strip())


def session_config(args: argparse.Namespace, **overrides) -> SessionConfig:
    """The validated SessionConfig of parsed flags (ValueError with a clear sentence otherwise)."""
    values = {f.name: getattr(args, f.name) for f in msgspec.structs.fields(SessionConfig)}
    values.update(overrides)
    values["services"] = tuple(values["services"])
    values["conditions"] = tuple(values["conditions"])
    if len(values["conditions"]) == 1:  # one condition is the session's algorithm on its schedule
        values["algorithm"], values["schedule"] = values["conditions"][0].split("/", 1)
        values["conditions"] = ()
    for k in ("start", "goal"):
        values[k] = tuple(values[k])
    return validate_config(SessionConfig(**values))


def session_argv(cfg: SessionConfig, exclude: tuple[str, ...] = ()) -> list[str]:
    """The canonical command-line flags of a config (what `amps up` and docker-compose pass),
    leaving out the fields in `exclude` (settings another service owns)."""
    out: list[str] = []
    default = SessionConfig()
    for f in msgspec.structs.fields(SessionConfig):
        if f.name in exclude:
            continue
        v = getattr(cfg, f.name)
        if f.name != "session" and v == getattr(default, f.name):
            continue
        if f.name in ("services", "conditions"):
            out += [_flag(f.name), ",".join(v)]
        elif isinstance(v, tuple):
            out += [_flag(f.name), *map(str, v)]
        elif isinstance(v, bool):
            out += [_flag(f.name), str(v).lower()]
        else:
            out += [_flag(f.name), str(v)]
    return out
