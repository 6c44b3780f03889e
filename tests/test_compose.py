"""docker-compose.yml validates and runs the same `amps service ...` command lines as `amps up`."""

import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from amps.schemas.messages import SessionConfig
from amps.services.launcher import service_command

ROOT = Path(__file__).resolve().parent.parent
BUS_FLAGS = {"--connect", "--listen", "--mode", "--config"}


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
    assert set(services) == {"router", "environment", "attention", "teacher", "learner", "recorder"}
    assert services["router"]["image"].startswith("eclipse/zenoh:")
    assert any("/recordings" in str(v) for v in services["recorder"]["volumes"])
    for name in ("environment", "attention", "teacher", "learner", "recorder"):
        assert services[name]["build"]["context"] == str(ROOT)


@pytest.mark.parametrize("name", ["environment", "attention", "teacher", "learner", "recorder"])
def test_compose_runs_the_amps_up_command_line(name):
    cmd = compose_config()["services"][name]["command"]
    assert cmd[cmd.index("--connect") + 1] == "tcp/router:7447"
    expected = service_command(name, SessionConfig(session="compose"), Path("/recordings/compose.mcap"))
    assert without_bus_flags(cmd) == expected


def test_noisy_override_swaps_only_the_attention_service():
    from amps.nodes import validate_config
    from amps.services.cli import service_parser
    from amps.services.session import session_config

    base, noisy = compose_config()["services"], compose_config("docker-compose.noisy.yml")["services"]
    for name in ("router", "environment", "teacher", "learner", "recorder"):
        assert base[name] == noisy[name]
    cmd = without_bus_flags(noisy["attention"]["command"])
    cfg = session_config(service_parser("attention").parse_args(cmd[3:]))
    assert (cfg.attention, cfg.false_negative, cfg.latency, cfg.flicker) == ("noisy", 0.2, 2, 5.0)
    assert cmd == service_command("attention", validate_config(cfg), None)
