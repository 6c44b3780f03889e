"""One table says per service its cores, inputs, outputs and bus rights (amps.engine.topology): the wiring,
the access control and the command lines follow from it, and it is consistent."""

from __future__ import annotations

import pytest

from amps.engine.topology import CRITICAL_PATH, SERVICES, TOPOLOGY
from amps.schemas.messages import MESSAGE_TYPES, ServiceReport, SessionConfig, SessionEnd, key_expr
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


def test_access_control_is_the_table():
    sid = "t"
    for name, s in TOPOLOGY.items():
        put = next(r for r in ingress_rules(sid, name) if r["id"] == f"{sid}.{name}.put")
        assert sorted(put["key_exprs"]) == sorted(publishes(sid, name))
        assert set(publishes(sid, name)) == {key_expr(sid, t, name) if t is ServiceReport else key_expr(sid, t)
                                            for t in s.outputs}
        sub = next(r for r in ingress_rules(sid, name) if r["id"] == f"{sid}.{name}.sub")
        want = ["amps/t/**"] if name == "recorder" else sorted({key_expr(sid, t) for t in s.inputs})
        assert sub["key_exprs"] == subscribes(sid, name) == want


@pytest.mark.parametrize("cfg, kinds", [
    (SessionConfig(), {"attention": "AttentionNode", "teacher": "TeacherNode"}),
    (SessionConfig(attention="page", teacher="web"), {"attention": "PageAttentionNode", "teacher": "WebTeacherNode"}),
    (SessionConfig(runs=3), {"attention": "AttentionNode", "teacher": "TeacherNode", "learner": "LearnerNode"}),
])
def test_a_service_runs_the_core_its_kind_and_lanes_say(cfg, kinds):
    for name, cls in kinds.items():
        assert type(TOPOLOGY[name].core(cfg)).__name__ == cls


def test_the_table_names_the_services_and_what_each_owns():
    assert tuple(TOPOLOGY) == SERVICES and CRITICAL_PATH == ("environment", "teacher", "learner")
    cfg = SessionConfig(session="x", attention="noisy", false_negative=0.2, teacher="web", feedback_window=3.0)
    for name in TOPOLOGY:  # a service's own settings reach only it
        cmd = service_command(name, cfg)
        for other, o in TOPOLOGY.items():
            for f in o.owns:
                flag = "--" + f.replace("_", "-")
                if getattr(cfg, f) != getattr(SessionConfig(), f):
                    assert (flag in cmd) == (other == name), (name, flag)
