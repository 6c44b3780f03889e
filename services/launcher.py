"""`amps up`: an embedded Zenoh router and every service as its own process, for one session."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from amps.lockstep import OWNED
from schemas.messages import EpisodeEnd, ServiceReport, SessionConfig, SessionEnd, SessionStart, decode, key_expr
from services.bus import bus_config, open_session
from services.runtime import stop_on_signals
from services.session import session_argv

CRITICAL_PATH = ("environment", "teacher", "learner")
"""--pin puts these on one CPU: learner -> environment -> teacher -> learner is the step's critical
path. The attention tracker answers the same transition in parallel, so it goes with the recorder
and the router on the other CPU (measured: ~15% faster than pinning all four step-path services)."""
PEER_LISTEN = "tcp/127.0.0.1:0"


def service_command(name: str, cfg: SessionConfig, record: Path | None = None) -> list[str]:
    """The `amps service NAME ...` command line of a service (session flags only; no bus flags).
    Only the attention service gets the attention settings: swapping the sensor changes no other
    service's command line."""
    others = tuple(f for owner, fields in OWNED.items() if owner != name for f in fields)
    cmd = ["amps", "service", name, *session_argv(cfg, exclude=others)]
    if name == "recorder":
        cmd += ["--record", str(record)]
    return cmd


def _die_with_parent() -> None:
    """In the child: get SIGTERM if the launcher dies (Linux), so no service outlives `amps up`."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def bus_flags(router: str) -> list[str]:
    return ["--connect", router, "--listen", PEER_LISTEN]


@dataclass
class Summary:
    """What the launcher heard on the bus."""

    returns: list[float] = field(default_factory=list)
    dropped: int = 0
    steps: int = 0
    start_ns: int = 0
    end_ns: int = 0
    recorded: int = -1
    bar: object = None
    """A progress bar over episodes (tqdm; silent when stderr is not a terminal)."""

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except Exception:
            return
        match msg:
            case SessionStart():
                self.start_ns = msg.header.stamp_ns
            case EpisodeEnd():
                self.returns.append(msg.ret)
                self.dropped += int(msg.dropped)
                if self.bar is not None:
                    self.bar.update(1)
                    self.bar.set_postfix(ret=f"{msg.ret:.0f}", dropped=self.dropped, refresh=False)
            case SessionEnd():
                self.steps, self.end_ns = msg.steps, msg.header.stamp_ns
            case ServiceReport(service="recorder"):
                self.recorded = msg.recorded


def router(listen: list[str]) -> int:
    """A standalone Zenoh router (a Python session in router mode) until SIGINT/SIGTERM."""
    done = threading.Event()
    stop_on_signals(done)
    with open_session(bus_config([], listen, "router")):
        print(f"amps router: listening on {', '.join(listen)}", flush=True)
        while not done.wait(0.2):
            pass
    return 0


def up(cfg: SessionConfig, router: str, record: Path | None, json_path: Path | None, pin: bool,
       timeout: float | None = None, external: bool = False) -> int:
    """Run one whole session; return an exit code (non-zero naming a service that died).

    With `external`, `router` names an existing router to join instead of embedding one.
    """
    names = list(cfg.services)
    conf = bus_config([router], [], "peer") if external else bus_config([], [router], "router")
    from tqdm import tqdm

    summary = Summary(bar=tqdm(total=cfg.episodes - cfg.first_episode, desc=f"session {cfg.session}",
                               unit="episode", disable=None, leave=False))
    procs: dict[str, subprocess.Popen] = {}
    cpus = sorted(os.sched_getaffinity(0))
    with open_session(conf) as session:
        subs = [session.declare_subscriber(key_expr(cfg.session, t), summary.on_sample)
                for t in (SessionStart, EpisodeEnd, SessionEnd)]
        subs.append(session.declare_subscriber(key_expr(cfg.session, ServiceReport, "recorder"), summary.on_sample))
        order = (["recorder"] if "recorder" in names else []) + [n for n in names if n != "recorder"]
        for name in order:
            cmd = service_command(name, cfg, record) + bus_flags(router)
            procs[name] = subprocess.Popen([sys.executable, "-m", "amps.cli", *cmd[1:]], stdin=subprocess.DEVNULL,
                                           preexec_fn=_die_with_parent)
            if pin and len(cpus) >= 2:
                os.sched_setaffinity(procs[name].pid, {cpus[0]} if name in CRITICAL_PATH else set(cpus[1:]))
        if pin and len(cpus) >= 2:
            os.sched_setaffinity(0, set(cpus[1:]))
        started = time.monotonic()
        failed = None
        try:
            while any(p.poll() is None for p in procs.values()):
                for name, p in procs.items():
                    if p.poll() not in (None, 0):
                        failed = f"service {name} exited with code {p.returncode}"
                        break
                if failed:
                    break
                if timeout and time.monotonic() - started > timeout:
                    failed = f"session did not finish within {timeout:.0f} s"
                    break
                time.sleep(0.05)
            else:
                bad = [f"{n} (code {p.returncode})" for n, p in procs.items() if p.returncode != 0]
                failed = f"service {', '.join(bad)} failed" if bad else None
        except KeyboardInterrupt:
            failed = "interrupted"
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            for p in procs.values():
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
        time.sleep(0.05)
        del subs
    summary.bar.close()
    if failed:
        print(f"amps up: error: {failed}; stopped the other services", file=sys.stderr)
        return 1
    elapsed = (summary.end_ns - summary.start_ns) / 1e9 if summary.end_ns > summary.start_ns else float("nan")
    sps = summary.steps / elapsed if elapsed == elapsed and elapsed > 0 else 0.0
    auc = float(sum(summary.returns))
    doc = {
        "session": cfg.session, "algorithm": cfg.algorithm, "schedule": cfg.schedule, "seed": cfg.seed,
        "episodes": len(summary.returns), "returns": summary.returns, "auc": auc, "dropped": summary.dropped,
        "steps": summary.steps, "seconds": elapsed, "steps_per_second": sps,
        "messages_recorded": summary.recorded, "recording": str(record) if record else "",
        "commands": {n: service_command(n, cfg, record) for n in names},
    }
    print(f"session {cfg.session}: {cfg.algorithm} on {cfg.schedule}, seed {cfg.seed}")
    print(f"  episodes {len(summary.returns)}, AUC {auc:.1f}, cups dropped {summary.dropped}")
    print(f"  {summary.steps} steps in {elapsed:.2f} s: {sps:,.0f} steps/s")
    if record:
        print(f"  {summary.recorded} messages recorded to {record}")
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(doc))
    return 0
