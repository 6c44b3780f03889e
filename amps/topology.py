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

from amps.cores import (
    AttentionNode, EnvironmentNode, LearnerNode, PageAttentionNode, TeacherNode, WebTeacherNode, warm_lanes,
)
from amps.nodes import OWNED, SERVICES, Node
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

    @property
    def owns(self) -> tuple[str, ...]:
        """The settings whose truth is its own flags (only it gets them; the environment adopts them)."""
        return OWNED.get(self.name, ())

    def core(self, cfg: SessionConfig, **kw) -> Node:
        """The core this service runs for `cfg`."""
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
            kind="attention", restores="sensor"),
    Service("teacher", {"oracle": TeacherNode, "web": WebTeacherNode}, kind="teacher", critical=True),
    Service("learner", {"": LearnerNode}, critical=True, restores="checkpoint"),
    Service("recorder", {}),
)}
"""The services, in the order they are named everywhere (SERVICES)."""

assert tuple(TOPOLOGY) == SERVICES, "the topology names the services SERVICES names, in that order"
CRITICAL_PATH = tuple(n for n, s in TOPOLOGY.items() if s.critical)
