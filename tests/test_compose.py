"""docker-compose.yml validates and runs the same `amps service ...` command lines as `amps up`."""

import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from amps.engine.topology import TOPOLOGY
from amps.schemas.messages import SessionConfig
from amps.services.launcher import service_command

ROOT = Path(__file__).resolve().parent.parent
BUS_FLAGS = {"--connect", "--listen", "--mode", "--config", "--web-host", "--web-port"}


def compose_config(*overrides: str) -> dict:
    exe = shutil.which("docker-compose")
    assert exe, "docker-compose is missing: `make test` installs Debian's docker-compose package"
    files = [a for f in ("docker-compose.yml", *overrides) for a in ("-f", str(ROOT / f))]
    out = subprocess.run([exe, *files, "config"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    return yaml.safe_load(out.stdout)


def without_bus_flags(cmd: list[str]) -> list[str]:
    out, skip = [], False
    for tok in cmd:
        if skip:
            skip = False
        elif tok in BUS_FLAGS:
            skip = True
        else:
            out.append(tok)
    return out


def test_compose_config_is_valid_and_has_every_service():
    services = compose_config()["services"]
    assert set(services) == {"router", *TOPOLOGY}  # the topology's services, and the router
    assert services["router"]["image"] == "amps:latest" and services["router"]["command"][:2] == ["amps", "router"]
    assert any("/recordings" in str(v) for v in services["recorder"]["volumes"])
    for name in ("router", "environment", "attention", "teacher", "learner", "recorder"):
        assert services[name]["build"]["context"] == str(ROOT)


@pytest.mark.parametrize("name", list(TOPOLOGY))
def test_compose_runs_the_amps_up_command_line(name):
    service = compose_config()["services"][name]
    cmd = service["command"]
    assert cmd[cmd.index("--connect") + 1] == "tcp/router:7447"
    # Zenoh reads a config file by its extension: each secret is mounted as NAME.json5.
    assert cmd[cmd.index("--config") + 1] == f"/run/secrets/{name}.json5"
    assert service["secrets"] == [{"source": name, "target": f"{name}.json5"}]
    expected = service_command(name, SessionConfig(session="compose"), Path("/recordings/compose.mcap"))
    assert without_bus_flags(cmd) == expected


def test_noisy_override_swaps_only_the_attention_service():
    from amps.engine.topology import validate_config
    from amps.services.cli import service_parser
    from amps.services.session import session_config

    base, noisy = compose_config()["services"], compose_config("docker-compose.noisy.yml")["services"]
    for name in ("router", "environment", "teacher", "learner", "recorder"):
        assert base[name] == noisy[name]
    cmd = without_bus_flags(noisy["attention"]["command"])
    cfg = session_config(service_parser("attention").parse_args(cmd[3:]))
    assert (cfg.attention, cfg.false_negative, cfg.latency, cfg.flicker) == ("noisy", 0.2, 2, 5.0)
    assert cmd == service_command("attention", validate_config(cfg), None)


def test_the_compose_services_run_authenticated_and_access_controlled(tmp_path):
    """The compose command lines, each with its secret, against a router of `amps keys` (as `make
    compose-keys` makes them, with host paths): the session runs whole."""
    from helpers import amps, amps_popen, free_port, stop_all

    from amps.engine.storage import read

    port = free_port()
    made = amps("keys", tmp_path / "keys", "--session", "compose", "--router-listen", f"tcp/127.0.0.1:{port}")
    assert made.returncode == 0, made.stderr
    conf = compose_config()
    secrets = {name: Path(s["file"]) for name, s in conf["secrets"].items()}
    assert secrets["zenoh-router"] == ROOT / "deploy/keys/router.json5"
    local = {f"/run/secrets/{s.get('target', s['source'])}": str(tmp_path / "keys" / secrets[s["source"]].relative_to(ROOT / "deploy/keys"))
             for service in conf["services"].values() for s in service.get("secrets", [])}
    router = [local.get(a, a) for a in conf["services"]["router"]["command"]]
    assert router[:3] == ["amps", "router", "--config"] and router[3].endswith("router.json5")
    procs = {"router": amps_popen(*router[1:])}
    try:
        assert "authentication and access control on" in procs["router"].stdout.readline()
        for name in ("recorder", "environment", "attention", "teacher", "learner"):
            cmd = [local.get(a, a) for a in conf["services"][name]["command"]]
            cmd = [f"tcp/127.0.0.1:{port}" if a == "tcp/router:7447" else a for a in cmd]
            cmd = [str(tmp_path / "c.mcap") if a == "/recordings/compose.mcap" else a for a in cmd]
            procs[name] = amps_popen(*cmd[1:], "--episodes", 20)
        codes = {n: p.wait(120) for n, p in procs.items() if n != "router"}
    finally:
        stop_all(procs)
    assert set(codes.values()) == {0}, codes
    assert read(tmp_path / "c.mcap").complete


def test_compose_keys_name_the_router_secret_paths(tmp_path):
    import json
    import re

    target = (ROOT / "Makefile").read_text().split("compose-keys: $(STAMP)\n\t$(AMPS) ")[1].split("\n")[0].split()
    target[target.index("deploy/keys")] = str(tmp_path / "keys")
    from helpers import amps

    assert amps(*target).returncode == 0
    router = json.loads((tmp_path / "keys/router.json5").read_text())
    mounted = {f"/run/secrets/{s.get('target', s['source'])}" for s in compose_config()["services"]["router"]["secrets"]}
    assert router["transport"]["auth"]["usrpwd"]["dictionary_file"] in mounted
    assert router["listen"]["endpoints"] == ["tcp/0.0.0.0:7447"]
    assert re.search(r"compose\.teacher\.put", json.dumps(router["access_control"]))


@pytest.mark.parametrize("name", ["environment", "attention", "teacher", "learner", "recorder"])
def test_the_web_override_runs_amps_up_teacher_web(name):
    from amps.engine.topology import validate_config

    service = compose_config("docker-compose.web.yml")["services"][name]
    cfg = validate_config(SessionConfig(session="compose", teacher="web", away_pace=False))
    assert without_bus_flags(service["command"]) == service_command(name, cfg, Path("/recordings/compose.mcap"))
    if name == "teacher":
        cmd = service["command"]
        assert cmd[cmd.index("--web-port") + 1] == "8080"
        assert service["ports"] == ["127.0.0.1:8080:8080/tcp"]  # this machine only
