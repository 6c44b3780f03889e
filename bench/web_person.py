"""A person teaching through the page, played by a script in headless Chromium: it clicks Good when
a push brought the cup closer to the goal (or onto it), Bad when it moved it away or off the table
(the oracle's rule, applied by reading the page), every window it sees.

    .venv/bin/python bench/web_person.py [--episodes 30] [--attention page]

Prints, per episode, the return and whether the cup reached the goal; then the session's summary,
`amps replay verify` of its recording, and how long it took. Not a test: it shows that a person can
teach the robot to the goal through the page in a few dozen episodes.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
from helpers import CHROMIUM, CHROMIUM_ARGS, Lines, amps_popen, free_port, teach  # noqa: E402


def good(push: dict, goal: list[int]) -> int:
    (fx, fy), (tx, ty) = push["from"], push["to"]
    if push["fell"]:
        return -1
    if push["direction"] == "end":
        return 1 if [fx, fy] == goal else -1
    before, after = abs(fx - goal[0]) + abs(fy - goal[1]), abs(tx - goal[0]) + abs(ty - goal[1])
    return 1 if after < before else -1


def main() -> None:
    from playwright.sync_api import sync_playwright

    ap = argparse.ArgumentParser(description="A scripted person teaches a session through the web page.")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--attention", default="scheduled", choices=("scheduled", "page"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        rec, js = Path(d) / "person.mcap", Path(d) / "person.json"
        t0 = time.monotonic()
        p = amps_popen("up", "--teacher", "web", "--attention", args.attention, "--session", "person",
                       "--router", f"tcp/127.0.0.1:{free_port()}", "--episodes", args.episodes,
                       "--schedule", f"0-{args.episodes - 1}", "--step-delay", "0.05", "--record", rec, "--json", js)
        err = Lines(p.stderr)
        url = err.wait_for("amps teacher: teach at").split("teach at ")[1].strip()
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = b.new_page()
            page.goto(url)
            clicks = len(teach(page, lambda st: good(st["push"], st["goal"])))
            b.close()
        p.wait(120)
        took = time.monotonic() - t0
        doc = json.loads(js.read_text())
        for e, r in enumerate(doc["returns"]):
            print(f"episode {e:3d}: return {r:7.1f}{'  goal' if r > 0 else ''}")
        goals = sum(r > 0 for r in doc["returns"])
        print(f"{clicks} clicks in {took:.0f} s; AUC {doc['auc']:.1f}; the cup reached the goal in {goals} of "
              f"{len(doc['returns'])} episodes (first in episode {next((e for e, r in enumerate(doc['returns']) if r > 0), None)})")
        out = subprocess.run([sys.executable, "-m", "amps.cli", "replay", "verify", str(rec)], capture_output=True, text=True)
        print(out.stdout.strip() or out.stderr.strip())


if __name__ == "__main__":
    main()
