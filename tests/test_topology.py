"""One table says per service its cores, inputs, outputs and bus rights (amps.engine.topology): the wiring,
the access control and the command lines follow from it, and it is consistent."""

from __future__ import annotations

import collections

import pytest

from amps.engine.nodes import routes
from amps.engine.topology import CRITICAL_PATH, SERVICES, STEP_SERVICES, TOPOLOGY
from amps.schemas.messages import MESSAGE_TYPES, ServiceReport, SessionConfig, SessionEnd, decode, encode, key_expr
from amps.services.access import ingress_rules, publishes, subscribes
from amps.services.launcher import service_command

pytestmark = pytest.mark.unit


def test_every_message_has_one_publisher_and_every_input_one_source():
    publishers = {t: [n for n, s in TOPOLOGY.items() if t in s.outputs] for t in MESSAGE_TYPES if t is not ServiceReport}
    assert all(len(p) == 1 for p in publishers.values()), {t.__name__: p for t, p in publishers.items() if len(p) != 1}
    for name, s in TOPOLOGY.items():
        for t in s.inputs:
            assert t is ServiceReport or publishers[t], (name, t.__name__)
            assert name not in publishers.get(t, []) or t is SessionEnd, f"{name} consumes its own {t.__name__}"


@pytest.mark.parametrize("cfg", [SessionConfig(session="t", episodes=4, seed=2),
                                 SessionConfig(session="t", episodes=4, seed=2, attention="noisy", false_negative=0.3, runs=3)],
                         ids=["one lane", "noisy, three lanes"])
def test_the_router_lets_each_core_send_what_it_sends_and_hear_what_it_handles(cfg):
    """The access control (services.access) against the cores themselves, wired in one process
    through the codec: every message a service's core sends is on a key its rights let it put on,
    and every message it is given is on a key it may subscribe to. A core that sent on a key the
    table does not give it would be denied by the router, and its session would stall."""
    sid = cfg.session
    nodes = {name: TOPOLOGY[name].core(cfg) for name in STEP_SERVICES}
    to = routes(nodes.values())
    sent = {name: set() for name in nodes}
    heard = {name: set() for name in nodes}
    queue = collections.deque((name, m) for name, node in nodes.items() for m in node.start())
    while queue:
        name, m = queue.popleft()
        m = decode(encode(m))
        sent[name].add(type(m))
        if isinstance(m, SessionEnd):
            break
        for node in to.get(type(m), []):
            other = next(n for n, o in nodes.items() if o is node)
            heard[other].add(type(m))
            queue.extend((other, answer) for answer in node.handle(m))
    else:
        raise AssertionError("the session did not end")
    for name in nodes:
        assert {key_expr(sid, t) for t in sent[name]} <= set(publishes(sid, name)), name
        assert {key_expr(sid, t) for t in heard[name]} <= set(subscribes(sid, name)), name
        assert sent[name], f"{name} sent nothing"
        rules = {r["id"]: r for r in ingress_rules(sid, name)}
        assert sorted(rules[f"{sid}.{name}.put"]["key_exprs"]) == sorted(publishes(sid, name))
    assert set().union(*sent.values()) >= {t for t in MESSAGE_TYPES if t.topic[0] in ("environment", "learner")} - {ServiceReport}


@pytest.mark.parametrize("cfg, kinds", [
    (SessionConfig(), {"attention": "AttentionNode", "teacher": "TeacherNode"}),
    (SessionConfig(attention="page", teacher="web"), {"attention": "PageAttentionNode", "teacher": "WebTeacherNode"}),
    (SessionConfig(runs=3), {"attention": "AttentionNode", "teacher": "TeacherNode", "learner": "LearnerNode"}),
])
def test_a_service_runs_the_core_its_kind_and_lanes_say(cfg, kinds):
    for name, cls in kinds.items():
        assert type(TOPOLOGY[name].core(cfg)).__name__ == cls


def test_the_table_names_the_services_and_what_each_owns():
    assert CRITICAL_PATH == ("environment", "teacher", "learner") and STEP_SERVICES == SERVICES[:4]
    cfg = SessionConfig(session="x", attention="noisy", false_negative=0.2, teacher="web", feedback_window=3.0)
    for name in TOPOLOGY:  # a service's own settings reach only it
        cmd = service_command(name, cfg)
        for other, o in TOPOLOGY.items():
            for f in o.owns:
                flag = "--" + f.replace("_", "-")
                if getattr(cfg, f) != getattr(SessionConfig(), f):
                    assert (flag in cmd) == (other == name), (name, flag)
