"""The physical limit of a 3-hop step on this bus: one small message A -> B -> C -> A over Zenoh.

    python bench/zenoh_chain.py --steps 3000 [--pin]    (prints steps/s; starts its own router and 3 processes)
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time

import zenoh

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from services.bus import bus_config  # noqa: E402
from services.runtime import publisher  # noqa: E402

NEXT = {"a": "b", "b": "c", "c": "a"}


def node(role: str, router: str, steps: int) -> None:
    with zenoh.open(bus_config([router], ["tcp/127.0.0.1:0"], "peer")) as s:
        pub = publisher(s, f"chain/{NEXT[role]}")
        done = threading.Event()

        def on_sample(sample: zenoh.Sample) -> None:
            n = int(sample.payload.to_bytes())
            if role == "a":
                n += 1
                if n > steps:
                    done.set()
                    return
            pub.put(str(n).encode())
            if n >= steps:
                done.set()

        sub = s.declare_subscriber(f"chain/{role}", on_sample)
        token = s.liveliness().declare_token(f"chain/alive/{role}")
        if role == "a":
            while len([r for r in s.liveliness().get("chain/alive/*", timeout=1.0) if r.ok]) < 3:
                time.sleep(0.05)
            time.sleep(0.3)
            t0 = time.perf_counter()
            pub.put(b"1")
            done.wait(120)
            print(f"{steps / (time.perf_counter() - t0):.1f}", flush=True)
        else:
            done.wait(180)
        del sub, token


def chain(steps: int, pin: bool, port: int) -> float:
    """Steps per second of the raw chain, measured by node A."""
    router = f"tcp/127.0.0.1:{port}"
    with zenoh.open(bus_config([], [router], "router")):
        procs = [subprocess.Popen([sys.executable, __file__, "--role", r, "--router", router, "--steps", str(steps)],
                                  stdout=subprocess.PIPE, text=True) for r in ("b", "c", "a")]
        if pin:
            cpu = sorted(os.sched_getaffinity(0))[0]
            for p in procs:
                os.sched_setaffinity(p.pid, {cpu})
        out = procs[-1].communicate(timeout=180)[0]
        for p in procs[:-1]:
            p.wait(30)
    return float(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=tuple(NEXT))
    ap.add_argument("--router", default="tcp/127.0.0.1:7490")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--pin", action="store_true")
    args = ap.parse_args()
    if args.role:
        node(args.role, args.router, args.steps)
    else:
        print(f"{chain(args.steps, args.pin, int(args.router.rsplit(':', 1)[1])):.0f} steps/s")


if __name__ == "__main__":
    main()
