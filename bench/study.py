"""The study without people, timed: simulate the participants, then analyze them.

`amps study simulate --participants N` (simulated participants, each a whole session over the bus
into a study folder), then `amps study analyze --runs R --to-episode T` (each learner continued R
times in simulation), and the result beside the study's.

    .venv/bin/python bench/study.py [--participants 10] [--runs 100] [--to-episode 150] [--seed 0]

Prints the wall time of each command, per participant and per simulated continuation, and the
summary table (results in results/study-bench/ unless --out).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from amps.engine.storage import read  # noqa: E402
from amps.schemas.messages import LaneTransition  # noqa: E402

AMPS = [sys.executable, "-m", "amps.cli"]


def timed(args: list[str]) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.perf_counter()
    out = subprocess.run([*AMPS, *args], capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        sys.exit(f"{' '.join(args)} failed (exit {out.returncode}):\n{out.stderr[-3000:]}")
    return time.perf_counter() - t0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--participants", type=int, default=10)
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--to-episode", type=int, default=150)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "study-bench")
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="amps-study-")) / "simulated"
    try:
        t_sim, _ = timed(["study", "simulate", "--participants", str(args.participants), "--seed", str(args.seed),
                          "--folder", str(folder)])
        t_an, out = timed(["study", "analyze", str(folder), "--runs", str(args.runs), "--to-episode", str(args.to_episode),
                           "--out", str(args.out)])
        doc = json.loads((args.out / "results.json").read_text())
        live_steps = sum(len(read(p).of(LaneTransition)) for p in sorted(folder.glob("*.mcap")))
    finally:
        shutil.rmtree(folder.parent, ignore_errors=True)
    n, cont = len(doc["participants"]), args.runs * (args.to_episode - 20)
    print(f"amps study simulate --participants {args.participants}: {t_sim:.1f} s ({t_sim / args.participants:.2f} s per "
          f"participant, {live_steps} live steps recorded over the bus)")
    print(f"amps study analyze --runs {args.runs} --to-episode {args.to_episode}: {t_an:.1f} s for {n} participants x "
          f"{cont:,} continued episodes ({n * cont / t_an:,.0f} episodes/s)")
    print(f"total {t_sim + t_an:.1f} s\n")
    print(out.stdout.split("wrote ")[0].strip())


if __name__ == "__main__":
    main()
