"""The study's second table over several study seeds (#26 item 5).

For each seed, `amps study simulate --participants N --seed S` into a folder of its own, then
`amps study readings` of it.

    .venv/bin/python bench/study_seeds.py [--seeds 1-5] [--participants 10] [--runs 100] [--out results/study-seeds]

Prints, per reading, each seed's AMPS and PS M (SD) and Student's t, p, then how far they move
over the seeds (min-max of the means and of t), beside the paper; writes seeds.json.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
AMPS = [sys.executable, "-m", "amps.cli"]


def seeds_arg(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=seeds_arg, default=seeds_arg("1-5"))
    ap.add_argument("--participants", type=int, default=10)
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--out", type=Path, default=ROOT / "results/study-seeds")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    docs = {}
    for seed in args.seeds:
        folder = args.out / f"seed{seed}"
        shutil.rmtree(folder, ignore_errors=True)
        t0 = time.perf_counter()
        subprocess.run([*AMPS, "study", "simulate", "--participants", str(args.participants), "--seed", str(seed), "--folder",
                        str(folder)], check=True, capture_output=True, cwd=ROOT)
        t1 = time.perf_counter()
        subprocess.run([*AMPS, "study", "readings", str(folder), "--runs", str(args.runs), "--out", str(folder / "results")],
                       check=True, capture_output=True, cwd=ROOT)
        docs[seed] = json.loads((folder / "results" / "readings.json").read_text())
        print(f"seed {seed}: simulate {t1 - t0:.1f} s, readings {time.perf_counter() - t1:.1f} s", file=sys.stderr, flush=True)
    first = docs[args.seeds[0]]
    paper = first["paper"]["continuation"]
    print("| reading | seed | AMPS M (SD) | PS M (SD) | Student t(8), p | direction | significance |")
    print("|---|---|---|---|---|---|---|")
    summary = []
    for i, r0 in enumerate(first["readings"]):
        name = f"{r0['teacher']}{' *' if r0['default'] else ''} / {r0['attention']}"
        rows = [docs[s]["readings"][i] for s in args.seeds]
        for s, r in zip(args.seeds, rows):
            c = r["comparison"]
            print(f"| {name} | {s} | {c['amps']['mean']:,.1f} ({c['amps']['sd']:,.1f}) | {c['ps']['mean']:,.1f} "
                  f"({c['ps']['sd']:,.1f}) | {c['student']['t']:.3f}, p={c['student']['p']:.3f} | "
                  f"{'holds' if r['direction_holds'] else 'no'} | {'holds' if r['significance_holds'] else 'no'} |")
        am = [r["comparison"]["amps"]["mean"] for r in rows]
        pm = [r["comparison"]["ps"]["mean"] for r in rows]
        ts = [r["comparison"]["student"]["t"] for r in rows]
        summary.append({"teacher": r0["teacher"], "attention": r0["attention"], "default": r0["default"],
                        "amps_mean": [min(am), max(am)], "ps_mean": [min(pm), max(pm)], "t": [min(ts), max(ts)],
                        "direction_holds": sum(r["direction_holds"] for r in rows),
                        "significance_holds": sum(r["significance_holds"] for r in rows), "seeds": len(rows)})
    print(f"| the paper | | {paper['amps'][0]:,} ({paper['amps'][1]:,}) | {paper['ps'][0]:,} ({paper['ps'][1]:,}) | "
          f"{paper['t']}, p={paper['p']} | | |")
    print()
    print("| reading | AMPS mean over seeds | PS mean over seeds | Student t | direction holds | significance holds |")
    print("|---|---|---|---|---|---|")
    for m in summary:
        print(f"| {m['teacher']}{' *' if m['default'] else ''} / {m['attention']} | {m['amps_mean'][0]:,.0f}-{m['amps_mean'][1]:,.0f} | "
              f"{m['ps_mean'][0]:,.0f}-{m['ps_mean'][1]:,.0f} | {m['t'][0]:.2f} to {m['t'][1]:.2f} | "
              f"{m['direction_holds']} of {m['seeds']} | {m['significance_holds']} of {m['seeds']} |")
    (args.out / "seeds.json").write_text(json.dumps({"seeds": args.seeds, "per_seed": docs, "summary": summary}, indent=1))


if __name__ == "__main__":
    main()
