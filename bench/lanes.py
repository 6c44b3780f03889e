"""Many runs in one session, timed: recorded lane-steps per second over the bus against the same lanes in process.

For L = 1, 10, 100 and 600 lanes (`amps up`, `amps up --runs 10`, `--runs 100`, `--paper`), each
run once here, in one run of this script: the wall time of the whole `amps up` (router, five
services, recording, read back), the CPU of its process tree, the session's own lane-steps per
second, the recording's size (MB per 1,000 lane-episodes), `amps replay verify` (bit for bit
against the in-process runner), and `amps experiment` on the same lanes in process.

    .venv/bin/python bench/lanes.py [--episodes 100] [--seed 0] [--repeats 3]

Medians over --repeats; the ratio is bus time over in-process time.
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
from helpers import free_port  # noqa: E402

AMPS = [sys.executable, "-m", "amps.cli"]
CASES = [("1 lane", []), ("10 lanes", ["--runs", "10"]), ("100 lanes", ["--runs", "100"]), ("600 lanes (--paper)", ["--paper"])]


def run(args: list[str]) -> tuple[float, float, subprocess.CompletedProcess]:
    """(wall s, CPU s of the process and its children, result)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([*AMPS, *args], capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode != 0:
        sys.exit(f"{' '.join(args)} failed (exit {out.returncode}):\n{out.stderr[-3000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), out


def topic_bytes(path: Path) -> Counter:
    from mcap.reader import make_reader

    sizes: Counter = Counter()
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(log_time_order=False):
            sizes[ch.topic.split("/", 2)[2]] += len(m.data)
    return sizes


def cores_in_one_process(runs: int, episodes: int, seed: int) -> tuple[float, int]:
    """(seconds, bus steps) of the four lane cores of `amps up --runs N` passing the session's
    messages in one process, every message encoded and decoded as on the bus: the work of a session
    without Zenoh, the processes and the recorder."""
    from amps.engine.nodes import routes
    from amps.engine.topology import TOPOLOGY
    from amps.schemas.messages import LaneFeedback, SessionConfig, SessionEnd, decode, encode

    cfg = SessionConfig(session="bench", runs=runs, episodes=episodes, seed=seed)
    t0 = time.perf_counter()
    nodes = [TOPOLOGY[n].core(cfg) for n in ("environment", "attention", "teacher", "learner")]
    to, queue, steps = routes(nodes), list(nodes[0].start()), 0
    while queue:
        m = decode(encode(queue.pop(0)))
        if isinstance(m, SessionEnd):
            return time.perf_counter() - t0, steps
        steps += isinstance(m, LaneFeedback)
        for n in to.get(type(m), []):
            queue.extend(n.handle(m))
    raise SystemExit("the in-process session did not end")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="amps-lanes-"))
    rows = []
    for name, flags in CASES:
        walls, cpus, inproc, sps, per_service = [], [], [], [], {}
        for k in range(args.repeats):
            rec, js = tmp / f"{k}.mcap", tmp / f"{k}.json"
            wall, cpu, out = run(["up", *flags, "--episodes", str(args.episodes), "--seed", str(args.seed), "--session", "bench",
                                "--router", f"tcp/127.0.0.1:{free_port()}", "--record", str(rec), "--json", str(js),
                                ])
            doc = json.loads(js.read_text())
            for line in out.stderr.splitlines():  # each service says its CPU at its end
                m = re.search(r"amps\.(\w+) INFO (?:finished|wrote).*, ([0-9.]+) s of CPU", line)
                if m:
                    per_service.setdefault(m.group(1), []).append(float(m.group(2)))
            walls.append(wall)
            cpus.append(cpu)
            sps.append(doc["steps_per_second"])
            exp = ["experiment", "--episodes", str(args.episodes), "--seed", str(args.seed), "--no-progress"]
            exp += ["--paper", "--out", str(tmp / "paper")] if "--paper" in flags else [
                "--algorithms", "amps", "--runs", flags[1] if flags else "1"]
            w, _, _ = run(exp)
            inproc.append(w)
        steps, lanes = doc["steps"], doc.get("lanes", 1)
        verify = subprocess.run([*AMPS, "replay", "verify", str(rec)], capture_output=True, text=True, cwd=ROOT)
        mb = rec.stat().st_size / 1e6
        sizes = topic_bytes(rec)
        biggest = ", ".join(f"{t} {b / 1e6:.1f} MB" for t, b in sizes.most_common(3))
        services = ", ".join(f"{k} {statistics.median(v):.2f}" for k, v in sorted(per_service.items()))
        rows.append((name, lanes, steps, statistics.median(walls), statistics.median(cpus), statistics.median(sps),
                     statistics.median(inproc), mb, mb / (lanes * args.episodes / 1000), verify.returncode == 0,
                     (biggest, services)))
    print(f"{args.episodes} episodes, seed {args.seed}, median of {args.repeats} (this machine: {len(__import__('os').sched_getaffinity(0))} CPUs)\n")
    print("| lanes | lane-steps | amps up, end to end | CPU (all processes) | session lane-steps/s | end-to-end lane-steps/s "
          "| amps experiment | ratio | recording | MB / 1,000 lane-episodes | verify |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for name, _lanes, steps, wall, cpu, sps, inproc, mb, per, ok, _ in rows:
        print(f"| {name} | {steps:,} | {wall:.2f} s | {cpu:.2f} s | {sps:,.0f} | {steps / wall:,.0f} | {inproc:.2f} s | "
              f"{wall / inproc:.1f}x | {mb:.2f} MB | {per:.2f} | {'identical' if ok else 'DIVERGES'} |")
    print("\nthe four lane cores in one process, every message through the codec (no Zenoh, no processes, no recorder):")
    for name, flags in CASES:
        if flags[:1] == ["--runs"]:
            runs = int(flags[1])
            times = [cores_in_one_process(runs, args.episodes, args.seed) for _ in range(args.repeats)]
            secs, steps = statistics.median(t for t, _ in times), times[0][1]
            print(f"  {name}: {secs:.2f} s for {steps:,} bus steps ({secs / steps * 1e3:.2f} ms a step)")
    print("\nlargest topics in the recording (JSON bytes before compression), and CPU seconds per service:")
    for name, *_, (biggest, services) in rows:
        print(f"  {name}: {biggest}\n    CPU: {services}")


if __name__ == "__main__":
    main()
