"""`docker compose up` for real (#23): a Docker engine of the tests' own (tests/engine.py), the
image built with no registry but the package ones (deploy/base-image.sh, then the Dockerfile on
it), the default, noisy and web compose files run to their end, and each recording complete,
verified bit for bit, and equal to `amps up` with the same settings. The web file is taught by
headless Chromium through the published port."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest
from engine import engine, why_not
from helpers import Lines, amps, free_port, teach
from test_ieeemath import _content

from amps.engine.storage import read

ROOT = Path(__file__).resolve().parent.parent
BASE = "amps-base:bookworm"
BASE_CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "amps" / "base-bookworm.tar"
"""debootstrap's root file system, kept between runs on this machine (made again when missing)."""

pytestmark = [pytest.mark.skipif(bool(why_not()), reason=why_not() or ""), pytest.mark.image]


@pytest.fixture(scope="module")
def docker():
    """The environment (DOCKER_HOST) of an engine holding the built amps image."""
    folder = Path(tempfile.mkdtemp(prefix="amps-dk-", dir="/tmp"))  # short: a unix socket path has 108 bytes
    with contextlib.ExitStack() as stack:
        stack.callback(shutil.rmtree, folder, True)
        env = stack.enter_context(engine(folder / "engine"))
        base = subprocess.run([str(ROOT / "deploy/base-image.sh"), BASE], env={**env, "AMPS_BASE_CACHE": str(BASE_CACHE)},
                              capture_output=True, text=True, timeout=900)
        assert base.returncode == 0, base.stdout + base.stderr
        # The compose file's image, built as `make image` builds it, with the host's network (the
        # engine has no iptables to give a build container a way out).
        build = subprocess.run(["docker", "build", "--network", "host", "--build-arg", f"BASE={BASE}", "-t", "amps:latest", "."],
                               cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
        assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
        yield env


def compose_env(docker: dict, tmp_path: Path) -> dict[str, str]:
    keys, recs = tmp_path / "keys", tmp_path / "rec"
    recs.mkdir()
    made = amps("keys", keys, "--session", "compose", "--users-path", "/run/secrets/zenoh-users",
                "--router-listen", "tcp/0.0.0.0:7447")
    assert made.returncode == 0, made.stderr
    return {**docker, "AMPS_KEYS": str(keys), "AMPS_RECORDINGS": str(recs), "AMPS_ROUTER_PORT": str(free_port()),
            "AMPS_WEB_PORT": str(free_port()), "COMPOSE_PROJECT_NAME": f"amps{os.getpid()}{tmp_path.name[-3:].lower()}"}


def down(env: dict, files: list[str]) -> None:
    subprocess.run(["docker-compose", *files, "down", "--remove-orphans"], cwd=ROOT, env=env, capture_output=True, timeout=120)


def local_twin(tmp_path: Path, *flags: str) -> Path:
    """The same session by `amps up` on this machine."""
    rec = tmp_path / "local.mcap"
    out = amps("up", "--session", "compose", "--record", rec, "--router", f"tcp/127.0.0.1:{free_port()}", *flags, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return rec


def check(rec: Path) -> None:
    assert read(rec).complete
    v = amps("replay", "verify", rec)
    assert v.returncode == 0 and v.stdout.startswith("identical: session compose") and "bit for bit" in v.stdout, v.stdout


@pytest.mark.parametrize("override, flags", [
    (None, []),
    ("docker-compose.noisy.yml", ["--attention", "noisy", "--false-negative", "0.2", "--false-positive", "0.05",
                                  "--latency", "2", "--flicker", "5.0"]),
], ids=["default", "noisy"])
def test_compose_up_records_the_session_amps_up_records(docker, tmp_path, override, flags):
    env = compose_env(docker, tmp_path)
    files = ["-f", "docker-compose.yml"] + (["-f", override] if override else [])
    try:
        out = subprocess.run(["docker-compose", *files, "up", "--exit-code-from", "recorder"], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=600)
    finally:
        down(env, files)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    rec = Path(env["AMPS_RECORDINGS"]) / "compose.mcap"
    check(rec)
    assert read(rec).metadata["platform"]["python"].startswith("3.11")
    assert _content(rec) == _content(local_twin(tmp_path, *flags))


def test_the_image_runs_an_experiment_from_its_installed_package(docker):
    """The image's own install (the Dockerfile's COPY lines and pip command, the only install there
    is) holds the whole package: an experiment runs in it, from the venv's copy, not the sources'."""
    where = "import amps.replay, amps.services, amps.study; print(amps.services.__file__)"
    out = subprocess.run(["docker", "run", "--rm", "--network", "none", "-w", "/tmp", "amps:latest", "sh", "-c",
                          f"amps experiment --runs 2 --episodes 3 --no-progress && python -c '{where}'"],
                         env=docker, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "| amps |" in out.stdout, out.stdout[-2000:] + out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1].startswith("/opt/venv/lib/"), out.stdout


def test_compose_web_is_taught_through_the_published_port(docker, tmp_path, browser):
    env = compose_env(docker, tmp_path)
    files = ["-f", "docker-compose.yml", "-f", "docker-compose.web.yml"]
    p = subprocess.Popen(["docker-compose", *files, "up", "--exit-code-from", "recorder"], cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL)
    out = Lines(p.stdout)
    try:
        line = out.wait_for("amps teacher: teach at", timeout=300)
        url = line.split("teach at ")[1].split()[0]
        token = url.split("?", 1)[1]
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{env['AMPS_WEB_PORT']}/?{token}")
        clicked = teach(page, judge=lambda s: 1 if s["window"][1] % 2 == 0 else -1)
        state = page.evaluate("state")
        page.close()
        assert p.wait(300) == 0, (len(clicked), max(clicked, default=None), {k: state[k] for k in ("done", "phase", "episode")},
                                  out.text()[-6000:])
    finally:
        if p.poll() is None:
            p.kill()
        down(env, files)
    rec = Path(env["AMPS_RECORDINGS"]) / "compose.mcap"
    check(rec)
    from amps.schemas.messages import LaneFeedback

    given = {(m.header.episode, m.header.step): m.value[0] for m in read(rec).of(LaneFeedback) if m.value[0]}
    assert given == clicked and len(given) > 20, (len(given), len(clicked))
