"""Benchmark: the work of a step without the bus: the four pure cores of amps.engine.nodes fed each
other's messages in one process, each message encoded, decoded and stamped as the services do.

    .venv/bin/python bench/bench_nodes.py [--episodes 300] [--repeats 5]
        (prints microseconds per step per core, median of the repeats)
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections import deque
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from amps.engine.nodes import routes  # noqa: E402
from amps.engine.topology import TOPOLOGY  # noqa: E402
from amps.schemas.messages import LaneTransition, SessionConfig, decode, encode  # noqa: E402
from amps.services.runtime import stamped  # noqa: E402

CORES = ("environment", "attention", "teacher", "learner")


def one_session(episodes: int) -> dict[str, float]:
    """Seconds each core spent (decode, handle, stamp and encode what it publishes) per step."""
    cfg = SessionConfig(session="bench", episodes=episodes)
    nodes = {n: TOPOLOGY[n].core(cfg) for n in CORES}
    to = {t: [n.name for n in consumers] for t, consumers in routes(nodes.values()).items()}
    spent = dict.fromkeys(CORES, 0.0)
    queue, steps = deque(nodes["environment"].start()), 0
    while queue:
        msg = queue.popleft()
        steps += isinstance(msg, LaneTransition)
        data = encode(msg)
        for name in to.get(type(msg), ()):
            t0 = time.perf_counter()
            out = nodes[name].handle(decode(data))
            for m in out:
                encode(stamped(m, 0))
            spent[name] += time.perf_counter() - t0
            queue.extend(out)
    return {n: s / steps for n, s in spent.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    runs = [one_session(args.episodes) for _ in range(args.repeats)]
    print(f"{args.episodes}-episode AMPS session in one process, median of {args.repeats}")
    print("| core | us per step |")
    print("| --- | ---: |")
    for n in CORES:
        print(f"| {n} | {statistics.median(r[n] for r in runs) * 1e6:.0f} |")
    print(f"| all four | {statistics.median(sum(r.values()) for r in runs) * 1e6:.0f} |")


if __name__ == "__main__":
    main()
