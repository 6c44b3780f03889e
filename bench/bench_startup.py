"""Benchmark: `amps experiment` as a whole process, from start to printed table, against the bare
interpreter with numpy imported (the floor any numpy program pays), measured in the same run.

    .venv/bin/python bench/bench_startup.py [--repeats 7]

Prints the median wall time of each and their ratio; the command is the one issue #10 names:
`amps experiment --schedule two-sessions --algorithms amps,ps --runs 100 --episodes 100`.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

COMMAND = ["-m", "amps.cli", "experiment", "--schedule", "two-sessions", "--algorithms", "amps,ps", "--runs", "100",
           "--episodes", "100", "--no-progress"]
BASELINE = ["-c", "import numpy"]


def wall(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *args], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description="Time `amps experiment` as a whole process against `python -c 'import numpy'`.")
    ap.add_argument("--repeats", type=int, default=7, help="runs of each, interleaved; medians are quoted")
    args = ap.parse_args()
    cmd, base = [], []
    for _ in range(args.repeats):
        cmd.append(wall(COMMAND))
        base.append(wall(BASELINE))
    mc, mb = statistics.median(cmd), statistics.median(base)
    print(f"| | wall time, median of {args.repeats} (min, max) |")
    print("| --- | ---: |")
    print(f"| `amps experiment ... --algorithms amps,ps --runs 100 --episodes 100` | {mc:.2f} s ({min(cmd):.2f}, {max(cmd):.2f}) |")
    print(f"| `python -c 'import numpy'` | {mb:.2f} s ({min(base):.2f}, {max(base):.2f}) |")
    print(f"| ratio | {mc / mb:.1f}x |")


if __name__ == "__main__":
    main()
