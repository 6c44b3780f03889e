"""The bus runtime on real Zenoh sessions over 127.0.0.1: input threads, queries, message limits."""

from __future__ import annotations

import threading
import time

import msgspec
import pytest
import zenoh

from helpers import free_port
from schemas.messages import Feedback, Header
from services.bus import MAX_PAYLOAD, bus_config, open_session, pump, subscribe
from services.runtime import Outbox


@pytest.fixture
def pair():
    """Two peer sessions: `a` listens on a free port, `b` connects to it (low-latency transport)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    a = open_session(bus_config([], [endpoint], "peer"))
    b = open_session(bus_config([endpoint], [], "peer"))
    time.sleep(0.5)
    yield a, b
    b.close()
    a.close()


def test_input_thread_keeps_order_and_survives_a_failing_handler(pair, caplog):
    a, b = pair
    got, done = [], threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        n = int(sample.payload.to_bytes())
        if n == 3:
            raise RuntimeError("a bug in one handler call")
        got.append(n)
        if n == 199:
            done.set()

    sub = subscribe(a, "t/order", on_sample)
    time.sleep(0.3)
    pub = b.declare_publisher("t/order", congestion_control=zenoh.CongestionControl.BLOCK)
    for i in range(200):
        pub.put(str(i).encode())
    assert done.wait(20)
    assert got == [i for i in range(200) if i != 3]
    assert "failed on an input of sub t/order" in caplog.text
    del sub


def test_a_query_answered_from_an_input_thread_ends_before_its_timeout(pair):
    a, b = pair
    q = a.declare_queryable("t/config", zenoh.handlers.FifoChannel(4))
    pump(q.handler, lambda query: query.reply(query.key_expr, b"mine"), "config")
    time.sleep(0.3)
    replies, finished = [], threading.Event()

    def ask() -> None:
        replies.extend(r.ok.payload.to_bytes() for r in b.get("t/config", timeout=60.0) if r.ok)
        finished.set()

    threading.Thread(target=ask, daemon=True).start()
    # The final reply goes out when the query is dropped; holding it until the next query came
    # kept every get waiting for its whole timeout.
    assert finished.wait(30), "the get waited for its timeout: the query's final reply was never sent"
    assert replies == [b"mine"]
    del q


def test_outbox_refuses_a_message_over_the_bus_limit(pair):
    a, _ = pair
    out = Outbox(a, "big", "teacher")
    out.publish(Feedback(header=Header("big", 0, 0, 0), value=1))
    assert out.sent == {"amps/big/teacher/feedback": 1}

    class Huge(msgspec.Struct, frozen=True):
        header: Header
        blob: str

    Huge.topic = ("teacher", "huge")
    with pytest.raises(ValueError, match="over the bus's 32,768-byte message limit"):
        out.publish(Huge(header=Header("big", 0, 0, 0), blob="x" * MAX_PAYLOAD))
    assert sum(out.sent.values()) == 1
