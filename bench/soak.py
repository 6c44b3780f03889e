"""Soak: many `amps up` sessions at once on one secured `amps router` (authentication and access
control for all of them), round after round; every recording is read back and verified, and `amps
up`'s exit code is compared with what the file holds.

    .venv/bin/python bench/soak.py [--sessions 8] [--rounds 4] [--episodes 150]

Prints, per round, how many sessions exited 0, how many recordings were complete (every message
each service reported sending was recorded) and how many verified identical; then the totals.
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from amps.engine.storage import RecordingError, read  # noqa: E402
from amps.replay.steps import steps_of  # noqa: E402
from amps.replay.verify import verify  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one_round(n: int, episodes: int, folder: Path, r: int) -> tuple[int, int, int]:
    """`n` sessions at once on one secured `amps router` (credentials of `amps keys` for all of them)."""
    port = free_port()
    amps = [sys.executable, "-m", "amps.cli"]
    sids = [f"r{r}s{i}" for i in range(n)]
    keys = folder / f"keys{r}"
    subprocess.run([*amps, "keys", str(keys), *(a for sid in sids for a in ("--session", sid))], check=True,
                   stdout=subprocess.DEVNULL)
    router = subprocess.Popen([*amps, "router", "--config", str(keys / "router.json5"), "--listen", f"tcp/127.0.0.1:{port}"],
                              stdout=subprocess.PIPE, text=True)
    try:
        router.stdout.readline()
        procs = {sid: subprocess.Popen(
            [*amps, "up", "--connect", f"tcp/127.0.0.1:{port}", "--credentials", str(keys / sid), "--session", sid,
             "--episodes", str(episodes), "--seed", str(i), "--record", str(folder / f"{sid}.mcap"), "--timeout", "300"],
            stdout=subprocess.DEVNULL, stderr=open(folder / f"{sid}.log", "w")) for i, sid in enumerate(sids)}
        codes = {sid: p.wait(600) for sid, p in procs.items()}
    finally:
        router.terminate()
        router.wait(30)
    ok = complete = identical = 0
    for sid, code in codes.items():
        ok += code == 0
        if code != 0:  # say why: the session's own account of it
            lines = (folder / f"{sid}.log").read_text().splitlines()
            print(f"session {sid} exited {code}:", *[ln for ln in lines if "ERROR" in ln or "amps up" in ln or "WARNING" in ln][-8:],
                  sep="\n  ", file=sys.stderr)
        try:
            rec = read(folder / f"{sid}.mcap")
        except RecordingError:
            continue
        complete += rec.complete
        identical += verify(steps_of(rec)).identical and rec.complete
    return ok, complete, identical


def main() -> None:
    ap = argparse.ArgumentParser(description="Run many amps up sessions at once on one router, round after round, "
                                             "and check every recording.")
    ap.add_argument("--sessions", type=int, default=8, help="sessions at once (default 8)")
    ap.add_argument("--rounds", type=int, default=4, help="rounds (default 4)")
    ap.add_argument("--episodes", type=int, default=150, help="episodes per session (default 150)")
    args = ap.parse_args()
    totals = [0, 0, 0]
    with tempfile.TemporaryDirectory() as d:
        for r in range(args.rounds):
            got = one_round(args.sessions, args.episodes, Path(d), r)
            totals = [a + b for a, b in zip(totals, got)]
            print(f"round {r}: exit 0 {got[0]}/{args.sessions}, complete {got[1]}, verified identical {got[2]}", flush=True)
    n = args.sessions * args.rounds
    print(f"total: {n} sessions, exit 0 {totals[0]}, complete {totals[1]}, verified identical {totals[2]}")


if __name__ == "__main__":
    main()
