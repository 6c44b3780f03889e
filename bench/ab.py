"""Benchmark: `amps up` of this tree against another commit's, in interleaved pairs in one run
(the order alternating), medians and their ratio: what a change did to a whole session's speed.

    .venv/bin/python bench/ab.py --base REV [--pairs 6] [-- FLAGS OF amps up]
    .venv/bin/python bench/ab.py --base f944cd8 --pairs 6 -- --episodes 500
    .venv/bin/python bench/ab.py --base f944cd8 --pairs 3 -- --runs 100 --episodes 300

The other commit is checked out in a temporary git worktree and run with this tree's interpreter
and packages, its own code first on PYTHONPATH (the package's folders linked as `amps.*`).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SUBPACKAGES = ("schemas", "services", "replay", "study")
"""The folders the package maps to amps.* (pyproject.toml, [tool.setuptools.package-dir])."""


def linked_tree(worktree: Path, into: Path) -> Path:
    """A folder importable as `amps` from `worktree`'s files (its subpackages linked in)."""
    pkg = into / "amps"
    pkg.mkdir(parents=True)
    for f in (worktree / "amps").iterdir():
        (pkg / f.name).symlink_to(f)
    for d in SUBPACKAGES:
        (pkg / d).symlink_to(worktree / d)
    return into


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session(pythonpath: str | None, flags: list[str]) -> float:
    """One `amps up`: its steps (or lane-steps) per second, from its --json."""
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    with tempfile.TemporaryDirectory() as d:
        js = Path(d) / "up.json"
        port = free_port()
        subprocess.run([sys.executable, "-m", "amps.cli", "up", "--session", f"ab{port}", "--router", f"tcp/127.0.0.1:{port}",
                        "--record", str(Path(d) / "r.mcap"), "--json", str(js), *flags],
                       check=True, capture_output=True, env=env, cwd=d, timeout=900)
        doc = json.loads(js.read_text())
        return doc.get("lane_steps_per_second") or doc["steps_per_second"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--base", required=True, help="the commit to compare against (any git revision)")
    p.add_argument("--pairs", type=int, default=6)
    p.add_argument("flags", nargs=argparse.REMAINDER, help="after --: the flags of amps up (default --episodes 500)")
    args = p.parse_args()
    flags = [f for f in args.flags if f != "--"] or ["--episodes", "500"]
    with tempfile.TemporaryDirectory() as d:
        wt = Path(d) / "base"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(wt), args.base], check=True)
        try:
            base_path = str(linked_tree(wt, Path(d) / "pkg"))
            rates: dict[str, list[float]] = {"this tree": [], args.base: []}
            for i in range(args.pairs):
                order = (("this tree", None), (args.base, base_path))
                for name, path in order if i % 2 == 0 else order[::-1]:
                    rates[name].append(session(path, flags))
                    print(f"pair {i + 1}: {name} {rates[name][-1]:,.0f}/s", file=sys.stderr, flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], check=False)
    med = {k: statistics.median(v) for k, v in rates.items()}
    print(f"amps up {' '.join(flags)}, {args.pairs} interleaved pairs, steps (lane-steps) per second:")
    for k, v in rates.items():
        print(f"  {k}: median {med[k]:,.0f} ({', '.join(f'{x:,.0f}' for x in v)})")
    print(f"  ratio this tree / {args.base}: {med['this tree'] / med[args.base]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
