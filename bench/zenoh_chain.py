"""The physical limits of a step on this bus, with no work done: Python processes passing tiny
messages over Zenoh with the services' publisher settings and callbacks.

- `chain`: one message A -> B -> C -> A (three hops, three processes).
- `step`: the message pattern of one lockstep step of an `amps up` session (docs/design.md, "The lockstep protocol"), four
  processes (learner, environment, attention, teacher) plus, with `--sink`, a fifth that subscribes
  to everything like the recorder:
  learner -> action -> environment -> transition -> {learner, teacher, attention};
  attention -> true attention (next step) -> teacher and perceived attention (next step) -> learner;
  teacher -> feedback -> learner, which acts again once it has the transition, the feedback and the
  perceived attention of the next step.

    python bench/zenoh_chain.py [--shape chain|step] [--sink] [--steps 3000] [--pin]
        (prints steps/s; starts its own router and the processes)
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
from amps.engine.bus import bus_config, publisher  # noqa: E402

NEXT = {"a": "b", "b": "c", "c": "a"}
STEP_ROLES = ("learner", "environment", "attention", "teacher")
STEP_INPUTS = {
    "learner": ("transition", "feedback", "attention"), "environment": ("action",),
    "attention": ("transition",), "teacher": ("transition", "true"), "sink": ("**",),
}
"""What each process of the `step` shape subscribes to (under `raw/step/`)."""


def _chain_node(s: zenoh.Session, role: str, steps: int, done: threading.Event):
    pub = publisher(s, f"chain/{NEXT[role]}")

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

    return [s.declare_subscriber(f"chain/{role}", on_sample)], lambda: pub.put(b"1")


def _step_node(s: zenoh.Session, role: str, steps: int, done: threading.Event, prefix: str):
    """One process of the `step` shape; returns its subscribers and (learner) the first action."""
    pubs = {t: publisher(s, f"{prefix}/{t}") for t in ("action", "transition", "true", "attention", "feedback")}
    have: dict[str, set[int]] = {t: set() for t in ("transition", "feedback", "attention", "true")}
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        topic = str(sample.key_expr).rsplit("/", 1)[1]
        n = int(sample.payload.to_bytes())
        with lock:
            if n >= steps and role != "learner":  # the closing action, passed on as a transition: all stop
                if role == "environment":
                    pubs["transition"].put(str(n).encode())
                if role != "sink" or topic == "transition":
                    done.set()
                return
            if role == "environment":  # (the sink only hears)
                pubs["transition"].put(str(n).encode())
            elif role == "attention":
                pubs["true"].put(str(n + 1).encode())
                pubs["attention"].put(str(n + 1).encode())
            elif role == "teacher":
                have[topic].add(n)
                if n in have["transition"] and (n == 0 or n in have["true"]):
                    have["transition"].discard(n)
                    have["true"].discard(n)
                    pubs["feedback"].put(str(n).encode())
            elif role == "learner":  # act on step n + 1 once step n is answered and n + 1 is perceived
                have[topic].add(n)
                k = max(have["feedback"], default=-1)
                if k >= 0 and k in have["transition"] and k + 1 in have["attention"]:
                    have["transition"].discard(k)
                    have["feedback"].discard(k)
                    have["attention"].discard(k + 1)
                    pubs["action"].put(str(k + 1).encode())
                    if k + 1 >= steps:
                        done.set()

    subs = [s.declare_subscriber(f"{prefix}/{t}", on_sample) for t in STEP_INPUTS[role]]
    return subs, lambda: pubs["action"].put(b"0")


def node(role: str, router: str, steps: int, shape: str, procs: int) -> None:
    with zenoh.open(bus_config([router], ["tcp/127.0.0.1:0"], "peer")) as s:
        done = threading.Event()
        if shape == "chain":
            subs, first = _chain_node(s, role, steps, done)
        else:
            subs, first = _step_node(s, role, steps, done, "raw/step")
        token = s.liveliness().declare_token(f"raw/alive/{role}")
        if role in ("a", "learner"):
            while len([r for r in s.liveliness().get("raw/alive/*", timeout=1.0) if r.ok]) < procs:
                time.sleep(0.05)
            time.sleep(0.3)
            t0 = time.perf_counter()
            first()
            done.wait(120)
            print(f"{steps / (time.perf_counter() - t0):.1f}", flush=True)
        else:
            done.wait(180)
        time.sleep(0.2)  # let the last messages leave before the session closes
        del subs, token


def chain(steps: int, pin: bool, port: int, shape: str = "chain", sink: bool = False) -> float:
    """Steps per second of the raw shape, measured by its first process (A, or the learner)."""
    router = f"tcp/127.0.0.1:{port}"
    roles = list(reversed(NEXT)) if shape == "chain" else [*(["sink"] if sink else []), *STEP_ROLES[::-1]]
    with zenoh.open(bus_config([], [router], "router")):
        procs = [subprocess.Popen([sys.executable, __file__, "--role", r, "--router", router, "--steps", str(steps),
                                   "--shape", shape, "--procs", str(len(roles))], stdout=subprocess.PIPE, text=True)
                 for r in roles]
        if pin:
            cpu = sorted(os.sched_getaffinity(0))[0]
            for p in procs:
                os.sched_setaffinity(p.pid, {cpu})
        out = procs[-1].communicate(timeout=180)[0]
        for p in procs[:-1]:
            p.wait(30)
    return float(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--shape", choices=("chain", "step"), default="chain")
    ap.add_argument("--sink", action="store_true", help="step shape: add a process that hears every message")
    ap.add_argument("--role", choices=(*NEXT, *STEP_INPUTS))
    ap.add_argument("--procs", type=int, default=3, help=argparse.SUPPRESS)
    ap.add_argument("--router", default="tcp/127.0.0.1:7490")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--pin", action="store_true")
    args = ap.parse_args()
    if args.role:
        node(args.role, args.router, args.steps, args.shape, args.procs)
    else:
        port = int(args.router.rsplit(":", 1)[1])
        print(f"{chain(args.steps, args.pin, port, args.shape, args.sink):.0f} steps/s")


if __name__ == "__main__":
    main()
