"""Benchmark: steps per second of a whole `amps up` session with the recorder on, against the same
session with the recorder off, with `--pin`, the raw 3-hop Zenoh chain and the raw message pattern
of a step (bench/zenoh_chain.py), all measured in one run (interleaved, medians of --repeats).

    .venv/bin/python bench/bench_bus.py [--episodes 500] [--repeats 3] [--json F] [--plot F.png]
    .venv/bin/python bench/bench_bus.py --only "amps up, recorder" --repeats 10 --episodes 400
        (only the recorder on/off pairs: the recorder's cost with less noise)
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

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from bench.zenoh_chain import chain  # noqa: E402


def session(episodes: int, port: int, *flags: str) -> float:
    with tempfile.TemporaryDirectory() as d:
        js = Path(d) / "up.json"
        record = [] if "--no-record" in flags else ["--record", str(Path(d) / "r.mcap")]
        cmd = [sys.executable, "-m", "amps.cli", "up", "--session", f"bench{port}", "--episodes", str(episodes),
               "--router", f"tcp/127.0.0.1:{port}", *record, "--json", str(js), *flags]
        subprocess.run(cmd, check=True, capture_output=True, timeout=600)
        return json.loads(js.read_text())["steps_per_second"]


def replot(json_path: Path, path: Path) -> Path:
    """The figure again from a --json file."""
    doc = json.loads(json_path.read_text())
    return plot(doc["runs"], path, f"{doc['episodes']}-episode sessions, median of {doc['repeats']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chain-steps", type=int, default=3000)
    ap.add_argument("--only", action="append", default=[], metavar="TEXT",
                    help="run only the cases whose name contains TEXT (repeatable)")
    ap.add_argument("--json", type=Path, help="write every run's steps/s per case")
    ap.add_argument("--plot", type=Path, help="draw the cases as bars (medians) with every run")
    args = ap.parse_args()
    cases = {
        "amps up, recorder on": lambda p: session(args.episodes, p),
        "amps up, recorder off": lambda p: session(args.episodes, p, "--no-record"),
        "amps up --pin, recorder on": lambda p: session(args.episodes, p, "--pin"),
        "raw 3-hop chain": lambda p: chain(args.chain_steps, False, p),
        "raw 3-hop chain, one CPU": lambda p: chain(args.chain_steps, True, p),
        "raw step pattern, 4 processes": lambda p: chain(args.chain_steps, False, p, "step"),
        "raw step pattern + recorder-like sink": lambda p: chain(args.chain_steps, False, p, "step", sink=True),
        "raw step pattern + sink, one CPU": lambda p: chain(args.chain_steps, True, p, "step", sink=True),
    }
    if args.only:
        cases = {k: v for k, v in cases.items() if any(t in k for t in args.only)}
        if not cases:
            ap.error(f"no case matches {args.only}")
    got: dict[str, list[float]] = {k: [] for k in cases}
    port = 7600
    for _ in range(args.repeats):
        for name, fn in cases.items():
            port += 1
            got[name].append(fn(port))
            print(f"  {name}: {got[name][-1]:,.0f} steps/s", file=sys.stderr, flush=True)
    med = {k: statistics.median(v) for k, v in got.items()}
    on = med.get("amps up, recorder on")
    print(f"{args.episodes} episodes per session, median of {args.repeats}, cpus {sorted(os.sched_getaffinity(0))}")
    print("| case | steps/s (median) | runs | ratio to recorder-on session |")
    print("| --- | ---: | --- | ---: |")
    for k, v in med.items():
        runs = ", ".join(f"{x:,.0f}" for x in got[k])
        print(f"| {k} | {v:,.0f} | {runs} | {f'{v / on:.2f}' if on else '-'} |")
    ratios = {
        "--pin gain": ("amps up --pin, recorder on", "amps up, recorder on"),
        "recorder on / raw chain": ("amps up, recorder on", "raw 3-hop chain"),
        "recorder on / raw step pattern + sink": ("amps up, recorder on", "raw step pattern + recorder-like sink"),
        "recorder on / off": ("amps up, recorder on", "amps up, recorder off"),
    }
    for label, (a, b) in ratios.items():
        if a in got and b in got:
            pairs = statistics.median(x / y for x, y in zip(got[a], got[b]))
            print(f"{label}: {med[a] / med[b]:.3f} (ratio of medians), {pairs:.3f} (median of the {args.repeats} "
                  "back-to-back pairs)")
    if args.json:
        args.json.write_text(json.dumps({"episodes": args.episodes, "repeats": args.repeats, "runs": got}, indent=1))
    if args.plot:
        print(f"figure: {plot(got, args.plot, f'{args.episodes}-episode sessions, median of {args.repeats}')}")


TARGET = 1500.0
"""Issue #3's target for `amps up` with the recorder on, unpinned."""


def plot(got: dict[str, list[float]], path: Path, subtitle: str) -> Path:
    """Horizontal bars of the median steps/s per case, every run as a dot, the target as a line;
    the axis stops at 3,000; each bar says its median."""
    from amps.lab.plots import _pyplot, save  # lazy: only --plot draws

    plt = _pyplot()
    names = list(got)[::-1]
    top = 3000.0
    fig, ax = plt.subplots(figsize=(8, 0.42 * len(names) + 1.3))
    for i, name in enumerate(names):
        med, raw = statistics.median(got[name]), name.startswith("raw")
        ax.barh(i, min(med, top), color="#bbbbbb" if raw else "#1b7837", height=0.6)
        ax.plot([min(x, top) for x in got[name]], [i] * len(got[name]), "k.", markersize=4)
        ax.text(25, i, f"{med:,.0f}" + (" (bar off the axis)" if med > top else ""), va="center", ha="left",
                fontsize=8, color="black" if raw else "white", fontweight="bold")
    ax.axvline(TARGET, color="#b2182b", linestyle="--", linewidth=1)
    ax.text(TARGET + 30, -0.75, f"target {TARGET:,.0f}", color="#b2182b", fontsize=8, va="center")
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_xlim(0, top)
    ax.set_ylim(-1.1, len(names) - 0.5)
    ax.set_xlabel("steps per second (bars: median, dots: runs)")
    ax.set_title(f"The bus on this machine: {subtitle}", fontsize=10)
    return save(fig, path)


if __name__ == "__main__":
    main()
