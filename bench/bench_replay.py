"""Benchmark: `amps replay verify` speed on a recording of at least 10,000 steps, against the live
session's own steps per second, measured in the same run.

    .venv/bin/python bench/bench_replay.py [--episodes 1700] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from amps.engine.storage import read  # noqa: E402
from amps.replay.steps import steps_of  # noqa: E402
from amps.replay.verify import verify  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--episodes", type=int, default=1700, help="AMPS needs about 6 steps an episode once it has learned")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        rec, js = Path(d) / "live.mcap", Path(d) / "live.json"
        subprocess.run([sys.executable, "-m", "amps.cli", "up", "--session", "benchverify", "--episodes", str(args.episodes),
                        "--router", "tcp/127.0.0.1:7591", "--record", str(rec), "--json", str(js)],
                       check=True, capture_output=True, timeout=900)
        live = json.loads(js.read_text())
        whole, core = [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            r = read(rec)
            t1 = time.perf_counter()
            v = verify(steps_of(r))
            t2 = time.perf_counter()
            assert v.identical, v.divergence
            whole.append(v.steps / (t2 - t0))
            core.append(v.steps / (t2 - t1))
    live_sps = live["steps_per_second"]
    w, c = statistics.median(whole), statistics.median(core)
    print(f"live session: {live['steps']:,} steps, {live['messages_recorded']:,} messages, {live_sps:,.0f} steps/s")
    print(f"verify, whole (read MCAP + re-drive + check): median {w:,.0f} steps/s of {args.repeats} = {w / live_sps:.1f}x live")
    print(f"verify, re-drive + check (file already read): median {c:,.0f} steps/s = {c / live_sps:.1f}x live")


if __name__ == "__main__":
    main()
