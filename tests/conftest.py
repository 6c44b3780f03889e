"""Fixtures shared by the tests."""

import pytest


@pytest.fixture
def zenoh_peer():
    """Open a Zenoh peer session (in this test process) connected to `endpoint`."""
    import zenoh

    from amps.bus import bus_config

    sessions = []

    def open_(endpoint: str):
        s = zenoh.open(bus_config([endpoint], ["tcp/127.0.0.1:0"], "peer"))
        sessions.append(s)
        return s

    yield open_
    for s in sessions:
        s.close()
