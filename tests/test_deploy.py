"""What a newcomer hits when deploying (#23 item 5): a refused login says so at once, in one line;
a service refuses another service's credentials; a service up but never ready is named for what
it waits for; two sessions on one machine need no port; `amps --version`."""

from __future__ import annotations

import re

import pytest
from helpers import Lines, amps, amps_popen, free_port, standalone_router, stop_all


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    """(endpoint, keys folder) of a router of `amps keys` for session `dep`."""
    tmp = tmp_path_factory.mktemp("secured")
    port = free_port()
    assert amps("keys", tmp / "keys", "--session", "dep", "--router-listen", f"tcp/127.0.0.1:{port}").returncode == 0
    assert amps("keys", tmp / "other", "--session", "dep").returncode == 0  # another router's credentials
    router = amps_popen("router", "--config", tmp / "keys/router.json5")
    try:
        assert "authentication and access control on" in router.stdout.readline()
        yield f"tcp/127.0.0.1:{port}", tmp
    finally:
        stop_all({"router": router})


@pytest.mark.parametrize("how, needle", [
    ("no credentials", "refused a login without credentials: give --credentials DIR/SESSION"),
    ("another router's credentials", "refused this login: it does not know these credentials"),
    ("no router there", "nothing answers at"),
])
def test_a_refused_login_is_one_line_at_once(secured, how, needle):
    endpoint, tmp = secured
    args = ["up", "--connect", endpoint, "--session", "dep", "--no-record", "--episodes", "3"]
    if how == "another router's credentials":
        args += ["--credentials", tmp / "other/dep"]
    if how == "no router there":
        args[2] = f"tcp/127.0.0.1:{free_port()}"
    out = amps(*args, timeout=60)
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("amps up:")]
    assert out.returncode == 2 and len(lines) == 1 and needle in lines[0], out.stderr[-2000:]


def test_a_service_refuses_another_services_credentials(secured):
    endpoint, tmp = secured
    out = amps("service", "teacher", "--session", "dep", "--connect", endpoint, "--config", tmp / "keys/dep/learner.json5")
    assert out.returncode == 2
    assert out.stderr.strip() == ("amps service teacher: error: --config holds the credentials of learner@dep, not of this "
                                  "service (teacher@dep): give each service its own file of `amps keys` (SESSION/teacher.json5)")


def test_a_service_up_but_not_ready_is_named_for_what_it_waits_for():
    """The learner's --services names a recorder the others do not: the environment says the learner
    is up but waits for its own list, not that the learner is missing."""
    with standalone_router() as (_, bus):
        procs = {}
        try:
            for name in ("attention", "teacher", "environment"):
                procs[name] = amps_popen("service", name, "--session", "sv", *bus, "--services", "environment,attention,teacher,learner")
            procs["learner"] = amps_popen("service", "learner", "--session", "sv", *bus,
                                          "--services", "environment,attention,teacher,learner,recorder")
            line = Lines(procs["environment"].stderr).wait_for("waiting for learner", timeout=60)
        finally:
            stop_all(procs)
    assert "learner (up, but not ready: it waits for a service of its own --services list" in line


def test_two_sessions_at_once_need_no_port(tmp_path):
    """Without --router the embedded router takes a free port, and says which."""
    procs = {n: amps_popen("up", "--session", n, "--episodes", "5", "--record", tmp_path / f"{n}.mcap") for n in ("one", "two")}
    try:
        outs = {n: p.communicate(timeout=120) for n, p in procs.items()}
    finally:
        stop_all(procs)
    ports = set()
    for n, (_, err) in outs.items():
        assert procs[n].returncode == 0, err[-2000:]
        ports.add(re.search(rf"session {n} on tcp/127\.0\.0\.1:(\d+)", err).group(1))
    assert len(ports) == 2


def test_version():
    out = amps("--version")
    assert out.returncode == 0 and re.fullmatch(r"amps \S+ \(numpy 2\.4\.6, eclipse-zenoh 1\.10\.2, math ieee-1, Python 3\.\S+\)\n",
                                                out.stdout), out.stdout


def test_a_service_with_another_routers_credentials_says_it_was_refused(secured):
    endpoint, tmp = secured
    out = amps("service", "teacher", "--session", "dep", "--connect", endpoint, "--config", tmp / "other/dep/teacher.json5")
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("amps service")]
    assert out.returncode == 2 and len(lines) == 1 and "refused this login: it does not know these credentials" in lines[0], out.stderr


def test_a_service_started_twice_is_refused_saying_it_may_run_twice(secured):
    """One session per Zenoh id (#25 item 2): the teacher's own file, while a teacher with it is up,
    is refused at once, in one line that names that cause among the others."""
    endpoint, tmp = secured
    first = amps_popen("service", "teacher", "--session", "dep", "--connect", endpoint, "--config", tmp / "keys/dep/teacher.json5")
    try:
        Lines(first.stderr).wait_for("amps.teacher INFO up in session dep")
        out = amps("service", "teacher", "--session", "dep", "--connect", endpoint, "--config", tmp / "keys/dep/teacher.json5",
                   timeout=60)
    finally:
        stop_all({"teacher": first})
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("amps service")]
    assert out.returncode == 2 and len(lines) == 1 and "this service is connected already" in lines[0], out.stderr
