"""Benchmark: one session over three hosts (network namespaces, TLS router; tests/hosts.py) with
0, 10 and 50 ms of delay on every link, one run (steps/s) and 100 runs in one session
(lane-steps/s): where lanes pay. Needs root (network namespaces).

    .venv/bin/python bench/hosts.py [--episodes 10] [--delays 0,10,50]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from hosts import PLACES, hosts, why_not  # noqa: E402
from test_security import make_certificates  # noqa: E402

from amps.engine.storage import read  # noqa: E402


def session(h, tmp: Path, sid: str, flags: list[str], delay: float) -> tuple[float, int]:
    """(seconds from start to the recorder's exit, steps or lane-steps recorded) of one session."""
    relays = []
    port = 7447
    if delay:
        port = 7448
        relays = [subprocess.Popen(h.cmd("router", sys.executable, str(ROOT / "tests/hosts.py"), "relay", h.router_ip(host),
                                         "7448", "127.0.0.1", "7447", str(delay)), stdout=subprocess.PIPE, text=True)
                  for host in ("robot", "learner")]
        for r in relays:
            r.stdout.readline()
    t0 = time.perf_counter()
    procs = {name: subprocess.Popen(h.amps(host, "service", name, "--session", sid, "--connect", f"tls/{h.router_ip(host)}:{port}",
                                           "--config", tmp / "keys" / sid / f"{name}.json5", *flags,
                                           *(["--record", tmp / f"{sid}.mcap"] if name == "recorder" else [])),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
             for name, host in PLACES.items()}
    codes = {n: p.wait(1800) for n, p in procs.items()}
    dt = time.perf_counter() - t0
    for r in relays:
        r.terminate()
        r.wait()
    assert set(codes.values()) == {0}, codes
    info = subprocess.run([sys.executable, "-m", "amps.cli", "info", tmp / f"{sid}.mcap", "--json"], capture_output=True,
                          text=True)
    steps = json.loads(info.stdout)["sessions"][0]["steps"] if info.returncode == 0 else 0
    assert read(tmp / f"{sid}.mcap").complete
    return dt, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--delays", default="0,10,50", help="ms per link, comma list")
    args = ap.parse_args()
    if why_not():
        sys.exit(f"bench/hosts.py: {why_not()}")
    delays = [float(d) for d in args.delays.split(",")]
    sids = [f"b{i}" for i in range(2 * len(delays))]
    with tempfile.TemporaryDirectory() as d, hosts(f"{os.getpid()}x{os.urandom(2).hex()}", 250) as h:
        tmp = Path(d)
        make_certificates(tmp / "certs", san="IP:10.250.1.1,IP:10.250.2.1,IP:127.0.0.1")
        subprocess.run([sys.executable, "-m", "amps.cli", "keys", tmp / "keys", *[a for s in sids for a in ("--session", s)],
                        "--tls", tmp / "certs", "--router-listen", "tls/0.0.0.0:7447"], check=True, capture_output=True)
        router = subprocess.Popen(h.amps("router", "router", "--config", tmp / "keys/router.json5"), stdout=subprocess.PIPE, text=True)
        router.stdout.readline()
        try:
            print("| delay per link | one run: steps, s, steps/s | --runs 100: lane-steps, s, lane-steps/s | ratio |")
            print("| ---: | ---: | ---: | ---: |")
            for i, ms in enumerate(delays):
                flags = ["--episodes", str(args.episodes), "--seed", "0"]
                t1, s1 = session(h, tmp, sids[2 * i], flags, ms / 1000)
                t2, s2 = session(h, tmp, sids[2 * i + 1], [*flags, "--runs", "100"], ms / 1000)
                print(f"| {ms:g} ms | {s1:,}, {t1:.2f} s, {s1 / t1:,.0f} | {s2:,}, {t2:.2f} s, {s2 / t2:,.0f} | "
                      f"{(s2 / t2) / (s1 / t1):.0f}x |", flush=True)
        finally:
            router.terminate()
            router.wait()


if __name__ == "__main__":
    main()
