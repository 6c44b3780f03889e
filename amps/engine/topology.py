"""The session's topology, in one table: per service, the cores it may run, what they consume and
publish, the settings it owns and where it sits (docs/design.md, "The topology").

Everything that wires services follows from it: `amps service` builds a service's core from it
(services.cli), the router's access control gives each service the right to put on its outputs
and subscribe to its inputs and nothing else (services.access), `amps up` passes each its own
settings and pins the step's critical path (services.launcher), and a test checks the compose
files against it. Adding a service is a row here (and its core).
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec

from amps.core.errors import ConfigError
from amps.engine.cores import (
    AttentionNode,
    EnvironmentNode,
    LearnerNode,
    PageAttentionNode,
    TeacherNode,
    WebTeacherNode,
    warm_lanes,
)
from amps.engine.nodes import SENSOR_FIELDS, WEB_FIELDS, Node, check_config
from amps.schemas.messages import MESSAGE_TYPES, Message, Pause, ServiceReport, SessionConfig, SessionEnd


@dataclass(frozen=True)
class Service:
    """One service of a session."""

    name: str
    cores: dict[str, type[Node]]
    """Its core by the kind the config names (`kind` of the config): one engine, for one lane and
    many (a person teaches one lane: the web teacher and the page's tracker are modes); {} for the
    recorder, which runs no core."""
    kind: str = ""
    """The config field that picks among `cores` (attention: scheduled, noisy or page; teacher:
    oracle or web); "" when there is one core."""
    critical: bool = False
    """On the step's critical path (learner -> environment and teacher, in parallel -> learner): `amps
    up --pin` puts these on one CPU, the others (attention, recorder, router) on the other. The
    tracker perceives a step ahead, so it is not."""
    restores: str = ""
    """What it takes from the parent recording when a session is continued (resumed, restarted):
    "checkpoint" (the learner's state), "sensor" (the attention history that warms the sensor)."""
    owns: tuple[str, ...] = ()
    """The settings whose truth is its own flags (only it gets them; the environment adopts them)."""
    optional: bool = False
    """A session may run without it (the recorder: `--no-record`); every step needs the others."""

    @property
    def inputs(self) -> tuple[type[Message], ...]:
        """What it consumes (any of its cores), the session's end and a pause (its runtime's: the
        watchdog waits while paused); the recorder: everything."""
        if not self.cores:
            return MESSAGE_TYPES
        pause = () if self.name == Pause.topic[0] else (Pause,)  # (the teacher pauses itself: it hears no own message)
        return tuple(dict.fromkeys(t for core in self.cores.values() for t in (*core.inputs, SessionEnd, *pause)))

    @property
    def outputs(self) -> tuple[type[Message], ...]:
        """What it publishes: the messages whose topic it owns, and its report."""
        return (*(t for t in MESSAGE_TYPES if t is not ServiceReport and t.topic[0] == self.name), ServiceReport)

    def core(self, cfg: SessionConfig, **kw) -> Node:
        """The core this service runs for `cfg` (checked against this table first)."""
        validate_config(cfg)
        cls = self.cores[getattr(cfg, self.kind)] if self.kind else next(iter(self.cores.values()))
        return cls(cfg, **kw)

    def restore(self, node: Node, parent, first_episode: int) -> None:
        """Continue `node` from `parent` (a Recording) at `first_episode`: what `restores` says."""
        if self.restores == "checkpoint":
            node.restore(parent.checkpoint_before(first_episode))
        elif self.restores == "sensor":
            warm_lanes(node.tracker, parent.sensor_history(first_episode))


TOPOLOGY: dict[str, Service] = {s.name: s for s in (
    Service("environment", {"": EnvironmentNode}, critical=True),
    Service("attention", {"scheduled": AttentionNode, "noisy": AttentionNode, "page": PageAttentionNode},
            kind="attention", restores="sensor", owns=(*SENSOR_FIELDS, "idle_after")),
    Service("teacher", {"oracle": TeacherNode, "web": WebTeacherNode}, kind="teacher", critical=True, owns=WEB_FIELDS),
    Service("learner", {"": LearnerNode}, critical=True, restores="checkpoint"),
    Service("recorder", {}, optional=True),
)}
"""The services, in the order they are named everywhere. Every list of services, kinds and owned
settings below is this table's: there is no other to keep in step."""

SERVICES = tuple(TOPOLOGY)
STEP_SERVICES = tuple(n for n, s in TOPOLOGY.items() if not s.optional)
"""The services every step needs; the recorder is optional."""
CRITICAL_PATH = tuple(n for n, s in TOPOLOGY.items() if s.critical)
ATTENTION_KINDS = tuple(TOPOLOGY["attention"].cores)
TEACHER_KINDS = tuple(TOPOLOGY["teacher"].cores)
"""The simulated teacher, or a person at a web page (amps.services.web)."""
OWNED = {n: s.owns for n, s in TOPOLOGY.items() if s.owns}
"""Services whose own flags are the truth for some settings; the environment adopts them at start."""


def validate_config(cfg: SessionConfig) -> SessionConfig:
    """Check every field (ConfigError with one clear sentence) and return the config: the rules of
    the settings (amps.engine.nodes.check_config) and the names this table holds."""
    for field, kinds in (("teacher", TEACHER_KINDS), ("attention", ATTENTION_KINDS)):
        if getattr(cfg, field) not in kinds:
            what = "teacher" if field == "teacher" else "attention service"
            raise ConfigError(f"unknown {what} {getattr(cfg, field)!r}; choose from {', '.join(kinds)}")
    if len(set(cfg.services)) != len(cfg.services):
        raise ConfigError(f"--services names a service twice: {','.join(cfg.services)}")
    unknown = [s for s in cfg.services if s not in SERVICES]
    if unknown:
        raise ConfigError(f"unknown service(s) {', '.join(unknown)} in --services; choose from {', '.join(SERVICES)}")
    lacking = [s for s in STEP_SERVICES if s not in cfg.services]
    if lacking:
        raise ConfigError(f"--services lacks {', '.join(lacking)}: every step needs "
                          f"{', '.join(STEP_SERVICES)} (the recorder is optional)")
    return check_config(cfg)


def config_differences(mine: SessionConfig, theirs: SessionConfig) -> list[str]:
    """The settings two services of one session disagree on, as `field: mine vs theirs` (the
    settings a service owns, see OWNED, are its own and are left out)."""
    owned = {f for fields in OWNED.values() for f in fields}
    return [f"{f.name}: {getattr(mine, f.name)!r} here, {getattr(theirs, f.name)!r} there"
            for f in msgspec.structs.fields(SessionConfig)
            if f.name not in owned and getattr(mine, f.name) != getattr(theirs, f.name)]
