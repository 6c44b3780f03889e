"""Session flags shared by every service and `amps up`: one SessionConfig, one set of flags."""

from __future__ import annotations

import argparse
import ast
import inspect
import textwrap

import msgspec

from amps.cup import N_ACTIONS
from amps.lockstep import validate_config
from schemas.messages import Checkpoint, Header, SessionConfig, encode
from services.bus import MAX_PAYLOAD

_SKIP: set[str] = set()
# Flags named as in the issue text; the rest follow the field names.
_FLAG = {"algorithm": "--algorithm", "schedule": "--schedule", "episodes": "--episodes", "seed": "--seed"}


def _flag(name: str) -> str:
    return _FLAG.get(name, "--" + name.replace("_", "-"))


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


def _docs() -> dict[str, str]:
    from amps.cup import Table
    from amps.learner import LearnerConfig
    from amps.sensor import SensorConfig
    from amps.teacher import OracleConfig

    return field_docs(SessionConfig, Table, LearnerConfig, OracleConfig, SensorConfig)


def add_session_flags(parser: argparse.ArgumentParser, defaults: SessionConfig = SessionConfig()) -> None:
    """One flag per SessionConfig field, defaults from `defaults`, help from the field docs."""
    g = parser.add_argument_group("session")
    docs = _docs()
    for f in msgspec.structs.fields(SessionConfig):
        if f.name in _SKIP:
            continue
        default = getattr(defaults, f.name)
        if f.name == "services":
            g.add_argument("--services", type=lambda t: tuple(x for x in t.split(",") if x), default=default,
                           help="comma list of the services in the session (the environment waits for them)")
        elif isinstance(default, tuple):
            g.add_argument(_flag(f.name), dest=f.name, type=int, nargs=2, default=list(default), metavar=("X", "Y"),
                           help=docs.get(f.name))
        else:
            g.add_argument(_flag(f.name), dest=f.name, type=type(default), default=default,
                           help=f"{docs.get(f.name, '')} (default {default})".strip())


def session_config(args: argparse.Namespace, **overrides) -> SessionConfig:
    """The validated SessionConfig of parsed flags (ValueError with a clear sentence otherwise)."""
    values = {f.name: getattr(args, f.name) for f in msgspec.structs.fields(SessionConfig) if f.name not in _SKIP}
    values.update(overrides)
    values["services"] = tuple(values["services"])
    for k in ("start", "goal"):
        values[k] = tuple(values[k])
    return fits_the_bus(validate_config(SessionConfig(**values)))


def largest_message(cfg: SessionConfig) -> int:
    """Bytes of the largest message a session of `cfg` can publish: its checkpoint at the end, with
    every number at its longest (17-digit floats with exponents, counts of every step)."""
    cells = cfg.width * cfg.depth * N_ACTIONS
    most = cfg.episodes * cfg.max_pushes
    worst = Checkpoint(header=Header(cfg.session, cfg.run, cfg.episodes, 0, 2**63 - 1, 2**63 - 1),
                       algorithm=cfg.algorithm, n_states=cfg.width * cfg.depth, q=[-1.2345678901234567e-100] * cells,
                       positive=[most] * cells, negative=[most] * cells, seen=[False] * cells, tau=1.2345678901234567e-100,
                       next_episode=cfg.episodes, seed=cfg.seed)
    return len(encode(worst))


def fits_the_bus(cfg: SessionConfig) -> SessionConfig:
    """`cfg`, or ValueError if its checkpoint could be over the bus's message limit."""
    size = largest_message(cfg)
    if size > MAX_PAYLOAD:
        raise ValueError(f"a {cfg.width}x{cfg.depth} table's checkpoint can reach {size:,} bytes, over the bus's "
                         f"{MAX_PAYLOAD:,}-byte message limit; use a smaller table")
    return cfg


def session_argv(cfg: SessionConfig, exclude: tuple[str, ...] = ()) -> list[str]:
    """The canonical command-line flags of a config (what `amps up` and docker-compose pass),
    leaving out the fields in `exclude` (settings another service owns)."""
    out: list[str] = []
    default = SessionConfig()
    for f in msgspec.structs.fields(SessionConfig):
        if f.name in _SKIP or f.name in exclude:
            continue
        v = getattr(cfg, f.name)
        if f.name != "session" and v == getattr(default, f.name):
            continue
        if f.name == "services":
            out += ["--services", ",".join(v)]
        elif isinstance(v, tuple):
            out += [_flag(f.name), *map(str, v)]
        else:
            out += [_flag(f.name), str(v)]
    return out
