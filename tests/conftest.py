"""Fixtures shared by the test modules."""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import CHROMIUM, CHROMIUM_ARGS

UNIT_MODULES = {"test_attention", "test_cup", "test_learner", "test_protocol", "test_randomness", "test_schemas",
                "test_shaping", "test_teacher", "test_layers"}
"""Modules whose every test runs in this process (no bus, no interpreter of its own, no browser):
the fast tier, `make test-fast`, with the tests marked `unit` one by one elsewhere."""


FIRST = ("image", "hosts", "browser", "bus", "unit")
"""The order the tiers start in: the longest first, so that on parallel workers the suite's wall
time is not one long tier started last. `make test` gives a worker a file at a time (`--dist
loadfile`: a module's fixtures are made once), so the tiers of a machine-wide resource, the Docker
engine (test_docker.py) and the network namespaces (test_hosts.py), each run on one worker."""


def pytest_collection_modifyitems(config, items):
    """Every test gets one tier: unit (in process), bus (sessions, services, interpreters of their
    own), browser (headless Chromium), hosts (network namespaces), image (a Docker engine)."""
    tiers = {}
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1]
        if item.get_closest_marker("unit") or module in UNIT_MODULES:
            tier = "unit"
        elif module == "test_docker":
            tier = "image"
        elif module == "test_hosts":
            tier = "hosts"
        elif "browser" in getattr(item, "fixturenames", ()):
            tier = "browser"
        else:
            tier = "bus"
        item.add_marker(getattr(pytest.mark, tier))
        tiers[item.nodeid] = tier
    items.sort(key=lambda item: FIRST.index(tiers[item.nodeid]))  # (a stable sort: each tier in file order)


PAGE_TIMEOUT_MS = 600_000
"""How long a page waits for an event before the test fails: long, because every wait is for an
event that comes (a window, the session's end), and a loaded 2-core machine can be ten times slower;
a service that dies fails the test sooner through its process."""


class Browser:
    """Playwright's Browser, whose pages wait PAGE_TIMEOUT_MS for what they wait for."""

    def __init__(self, browser):
        self._browser = browser

    def new_page(self, **kw):
        page = self._browser.new_page(**kw)
        page.set_default_timeout(PAGE_TIMEOUT_MS)
        return page

    def __getattr__(self, name):
        return getattr(self._browser, name)


@pytest.fixture(scope="session")
def browser():
    """Headless Chromium driven by Playwright, one per run (per worker; pages: see Browser)."""
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).exists(), "chromium is missing: `make test` installs Debian's chromium package"
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield Browser(b)
        b.close()
