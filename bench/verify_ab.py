"""Benchmark: `replay verify` of this tree against another commit's, on the same recordings, in
interleaved pairs in one run (the order alternating): medians and their ratio. The recordings are
made once, by this tree: a long one-lane session and the paper's 600 lanes.

    .venv/bin/python bench/verify_ab.py --base REV [--pairs 5] [--episodes 1700]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ab import ROOT, free_port, linked_tree  # noqa: E402

TIME = """
import json, sys, time
from amps.engine.storage import read
import amps.replay.verify as v
rec = read(sys.argv[1])
times = []
for _ in range(3):  # as bench_replay.py measures: in one process, the file read; the median
    t1 = time.perf_counter()
    if hasattr(v, "verify_recording"):
        ok = v.verify_recording(rec)[1].identical
    else:  # before one recording model: one verifier per lane count
        from amps.engine.nodes import lane_count
        if lane_count(rec.session().config) > 1:
            from amps.replay.lanes import lane_steps, verify_lanes
            ok = verify_lanes(lane_steps(rec)).identical
        else:
            from amps.replay.steps import steps_of
            ok = v.verify(steps_of(rec)).identical
    times.append(time.perf_counter() - t1)
print(json.dumps({"ok": ok, "verify": sorted(times)[1], "module": v.__file__}))
"""


def timed(pythonpath: str | None, rec: Path) -> dict:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    out = subprocess.run([sys.executable, "-c", TIME, str(rec)], check=True, capture_output=True, text=True, env=env, timeout=900,
                         cwd=rec.parent)  # (not this tree: `python -c` imports from its folder first)
    return json.loads(out.stdout)


def record(d: Path, name: str, *flags: str) -> Path:
    rec = d / f"{name}.mcap"
    port = free_port()
    subprocess.run([sys.executable, "-m", "amps.cli", "up", "--session", name, "--router", f"tcp/127.0.0.1:{port}",
                    "--record", str(rec), *flags], check=True, capture_output=True, timeout=900, cwd=d)
    return rec


def main() -> None:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--base", required=True, help="the commit to compare with")
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=1700)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        subprocess.run(["git", "worktree", "add", "--detach", str(d / "base"), args.base], cwd=ROOT, check=True, capture_output=True)
        try:
            base = str(linked_tree(d / "base", d / "linked"))
            recs = {"one lane": record(d, "onelane", "--episodes", str(args.episodes)), "600 lanes (--paper)": record(d, "paper", "--paper")}
            for what, rec in recs.items():
                times: dict[str, list[float]] = {"base": [], "this": []}
                for i in range(args.pairs):
                    for side in (("base", "this") if i % 2 == 0 else ("this", "base")):
                        r = timed(base if side == "base" else None, rec)
                        assert r["ok"], (side, what)
                        assert (str(d) in r["module"]) == (side == "base"), r["module"]  # each side ran its own code
                        times[side].append(r["verify"])
                b, t = statistics.median(times["base"]), statistics.median(times["this"])
                print(f"{what}: verify (the file read; each process's median of 3) median of {args.pairs} processes: "
                      f"base {b:.3f} s, this {t:.3f} s, ratio {t / b:.2f}")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(d / "base")], cwd=ROOT, capture_output=True)


if __name__ == "__main__":
    main()
