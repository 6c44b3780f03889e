"""Benchmark: the `--paper` set (AMPS and PS on two-sessions, half, always; 100 runs x 100 episodes)
vectorised over runs, against the same work one run at a time through the same core.

    .venv/bin/python bench/bench_experiment.py [--runs 100] [--episodes 100] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

from amps.core.simulation import Condition, SimConfig, simulate
from amps.lab.experiment import PAPER_ALGORITHMS, PAPER_SCHEDULES, run_schedules


def main() -> None:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5, help="timings of the batched set; the median is quoted")
    args = ap.parse_args()
    config = SimConfig(seed=0, episodes=args.episodes)

    batched = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        result, _ = run_schedules(PAPER_SCHEDULES, PAPER_ALGORITHMS, args.runs, config)
        batched.append(time.perf_counter() - t0)

    t0 = time.perf_counter()
    for s in PAPER_SCHEDULES:
        for a in PAPER_ALGORITHMS:
            for r in range(args.runs):
                one = simulate([Condition(a, s)], [r], config)
                lane = result.lanes_of(Condition(a, s)).start + r
                assert (one.returns[0] == result.returns[lane]).all(), "one-at-a-time run differs from its batch lane"
    sequential = time.perf_counter() - t0

    med = statistics.median(batched)
    print(f"--paper set: {len(PAPER_SCHEDULES) * len(PAPER_ALGORITHMS)} conditions x {args.runs} runs x {args.episodes} episodes, "
          f"{result.steps:,} steps")
    print(f"batched over runs : median {med:.3f} s of {args.repeats} (min {min(batched):.3f}, max {max(batched):.3f})")
    print(f"one run at a time : {sequential:.3f} s (same core, same numbers: every run checked equal)")
    print(f"speed-up          : {sequential / med:.1f}x")


if __name__ == "__main__":
    main()
