"""Benchmark: what CPU-independent exp and log cost (amps.core.ieeemath against numpy's own kernels).

The `--paper` set in process (6 conditions x 100 runs x 100 episodes), interleaved: once with the
decision path as it is (amps.core.ieeemath), once with numpy's exp, log and logaddexp put back in its
place (the baseline: what the project computed before, whose bits depend on the CPU), and one
exp call on a (600, 5) array, the size of the paper set's action choice.

    .venv/bin/python bench/bench_math.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import time
import timeit
import types

import numpy as np

from amps.core import ieeemath, shaping
from amps.core.simulation import SimConfig
from amps.lab.experiment import PAPER_ALGORITHMS, PAPER_SCHEDULES, run_schedules

NUMPY_MATH = types.SimpleNamespace(exp=np.exp, log=np.log, logaddexp0=lambda y: np.logaddexp(0.0, y))


def paper_set(math) -> tuple[float, float]:
    """Seconds of one --paper set with `math` as the decision path's exp and log, and its total return."""
    shaping.ieeemath = math
    shaping._logc_tables.clear()
    try:
        t0 = time.perf_counter()
        result, _ = run_schedules(PAPER_SCHEDULES, PAPER_ALGORITHMS, 100, SimConfig(seed=0, episodes=100))
        return time.perf_counter() - t0, float(result.returns.sum())
    finally:
        shaping.ieeemath = ieeemath
        shaping._logc_tables.clear()


def main() -> None:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--repeats", type=int, default=7, help="interleaved pairs; medians are quoted")
    args = ap.parse_args()
    paper_set(ieeemath)  # warm up both
    paper_set(NUMPY_MATH)
    times: dict[str, list[float]] = {"ieeemath": [], "numpy": []}
    totals = set()
    for _ in range(args.repeats):
        for name, math in (("ieeemath", ieeemath), ("numpy", NUMPY_MATH)):
            t, total = paper_set(math)
            times[name].append(t)
            totals.add(total)
    x = -np.abs(np.random.default_rng(0).normal(size=(600, 5))) * 20
    x[::3, 2] = -np.inf  # the actions outside the candidate set
    per_call = {name: statistics.median(timeit.repeat(lambda f=f: f(x), number=2000, repeat=5)) / 2000 * 1e6
                for name, f in (("ieeemath", ieeemath.exp), ("numpy", np.exp))}
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"--paper set in process, median of {args.repeats} interleaved pairs (min, max):")
    for k, v in times.items():
        print(f"  {k:9s} {med[k]:.3f} s ({min(v):.3f}, {max(v):.3f})")
    print(f"  ratio     {med['ieeemath'] / med['numpy']:.2f}x   (total return {'the same' if len(totals) == 1 else 'differs'} both ways: "
          f"{sorted(totals)[0]:,.0f})")
    print(f"exp of a (600, 5) array: ieeemath {per_call['ieeemath']:.1f} us, numpy {per_call['numpy']:.1f} us "
          f"({per_call['ieeemath'] / per_call['numpy']:.2f}x)")


if __name__ == "__main__":
    main()
