"""`amps up`: a whole session, the embedded Zenoh router and every service as a process."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from amps.cli.commands.common import RESTARTS, given, refuse
from amps.engine.flags import (
    EMBEDDED_ROUTER,
    algorithms_arg,
    endpoint,
    existing_dir,
    free_router,
    non_negative_int,
    output_file,
    port_number,
    seconds,
)
from amps.engine.topology import SERVICES
from amps.lab.experiment import PAPER_ALGORITHMS, PAPER_SCHEDULES
from amps.replay.resume import proven_episodes
from amps.schemas.messages import SessionConfig
from amps.services.launcher import up
from amps.services.session import add_session_flags, session_config


def add(name: str, p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The flags of `amps up`."""
    add_session_flags(p, SessionConfig(session="amps"))
    p.add_argument("--record", type=output_file(".mcap"), help="MCAP file (default recordings/<session>.mcap)")
    p.add_argument("--no-record", action="store_true", help="run without the recorder")
    p.add_argument("--overwrite", action="store_true", help="replace a recording that exists (else amps up refuses it)")
    p.add_argument("--json", type=output_file(), help="write the session summary here")
    p.add_argument("--router", type=endpoint, default=None, help=f"endpoint of the embedded router (default: {EMBEDDED_ROUTER})")
    p.add_argument("--connect", type=endpoint, metavar="ENDPOINT", help="join the router at ENDPOINT instead of embedding one")
    p.add_argument("--credentials", type=existing_dir, metavar="DIR",
                   help="with --connect: the session's folder of `amps keys` (DIR/SESSION), for a router that authenticates")
    p.add_argument("--open-bus", action="store_true",
                   help="embedded router without authentication or access control (services as peers): "
                        "anyone who reaches the endpoint can join; for a machine of your own only")
    p.add_argument("--pin", action="store_true",
                   help="place environment, teacher and learner on one CPU; attention, recorder and router on the other")
    p.add_argument("--timeout", type=seconds, default=None, help="give up after this many seconds (default: no limit)")
    p.add_argument("--web-host", help="--teacher web: address of the teacher's page (default 127.0.0.1)")
    p.add_argument("--web-port", type=port_number, help="--teacher web: port of the page (default 0: any free one)")
    p.add_argument("--restart", type=non_negative_int, default=RESTARTS, metavar="N",
                   help="recover from a service that dies up to N times: continue from the last checkpoint into a "
                        f"new recording whose parent is the broken one (default {RESTARTS}; 0: stop at the first death)")
    p.add_argument("--algorithms", type=algorithms_arg, default=None,
                   help="many lanes: these algorithms on --schedule, --runs runs each (the conditions of amps experiment)")
    p.add_argument("--paper", action="store_true",
                   help="many lanes: the paper's six conditions (AMPS and PS on two-sessions, half, always), 100 runs each")
    p.set_defaults(runs=None)  # --runs: 1, or 100 with --paper
    return {name: p}


def check_up(p: argparse.ArgumentParser, args) -> None:
    if args.paper:
        refuse(p, given(args, "algorithms") + (["--conditions"] if args.conditions else [])
               + (["--schedule"] if args.schedule != "two-sessions" else []) + (["--algorithm"] if args.algorithm != "amps" else []),
               "--paper runs its own six conditions")
    elif args.algorithms:
        refuse(p, (["--conditions"] if args.conditions else []) + (["--algorithm"] if args.algorithm != "amps" else []),
               "--algorithms names the conditions (on --schedule)")
    elif args.conditions:
        refuse(p, (["--schedule"] if args.schedule != "two-sessions" else []) + (["--algorithm"] if args.algorithm != "amps" else []),
               "--conditions names each condition's algorithm and schedule")
    if args.no_record:
        refuse(p, given(args, "record"), "--no-record runs without a recording")
        if "recorder" in args.services and args.services != SERVICES:
            p.error("--no-record: --services names the recorder")
    elif "recorder" not in args.services:
        refuse(p, given(args, "record"), "--services has no recorder to write it")
    if args.first_episode > 0:
        parent = Path(args.parent_recording)
        if not parent.is_file():
            p.error(f"--parent-recording {parent}: no such file")
        if not args.no_record and record_path(args).resolve() == parent.resolve():
            p.error(f"--record {record_path(args)} is the parent recording: the session would overwrite what it resumes")
    if not args.no_record and "recorder" in args.services:  # a recording is the session's data: never replaced unasked
        record = record_path(args)
        if record.exists() and not args.overwrite:
            p.error(f"{'--record ' if args.record else ''}{record} exists (a recorded session): pass --overwrite to "
                    "replace it, or name another --record")
    if args.overwrite and (args.no_record or "recorder" not in args.services):
        p.error("--overwrite: there is no recording to replace (--no-record, or --services without the recorder)")
    if args.connect:
        refuse(p, given(args, "router", "open_bus"), "--connect joins an existing router; this goes with the embedded one")
    else:
        refuse(p, given(args, "credentials"), "--credentials goes with --connect (the embedded router makes its own)")
    if args.credentials:
        for name in (*args.services, "monitor"):
            if not (args.credentials / f"{name}.json5").is_file():
                p.error(f"--credentials {args.credentials}: no {name}.json5 (make them with `amps keys DIR --session "
                        f"{args.session}` and pass DIR/{args.session})")
    if args.teacher != "web":
        refuse(p, given(args, "web_host", "web_port"), "goes with --teacher web")


def record_path(args) -> Path:
    """The session's recording: --record, else recordings/SESSION.mcap."""
    return args.record or Path("recordings") / f"{args.session}.mcap"


def cmd_up(args) -> int:
    services = tuple(s for s in args.services if not (args.no_record and s == "recorder"))
    lanes = {"runs": args.runs if args.runs is not None else (100 if args.paper else 1)}
    if args.paper:
        lanes["conditions"] = tuple(f"{a}/{s}" for s in PAPER_SCHEDULES for a in PAPER_ALGORITHMS)
    elif args.algorithms:
        lanes["conditions"] = tuple(f"{a}/{args.schedule}" for a in args.algorithms)
    cfg = session_config(args, services=services, **lanes)
    record = record_path(args) if "recorder" in services else None
    if record is not None:
        record.parent.mkdir(parents=True, exist_ok=True)
        if args.overwrite:
            replace(record)
    web = [a for flag, v in (("--web-host", args.web_host), ("--web-port", args.web_port)) if v is not None for a in (flag, str(v))]
    if args.connect:
        return up(cfg, args.connect, record, args.json, args.pin, args.timeout, external=True, credentials=args.credentials,
                  restarts=args.restart, web=web, prove=proven_episodes)
    return up(cfg, args.router or free_router(), record, args.json, args.pin, args.timeout, secure=not args.open_bus,
              restarts=args.restart, web=web, prove=proven_episodes)


def run(name: str, args, parsers) -> int:
    check_up(parsers[name], args)
    return cmd_up(args)


def replace(record: Path) -> None:
    """--overwrite: the recording and the parts a restart continued it into (NAME.restartK.mcap), so
    no part of the old chain is left to be taken for this session's."""
    old = [p for p in (record, *sorted(record.parent.glob(f"{record.stem}.restart*.mcap"))) if p.exists() or p.is_symlink()]
    for p in old:
        if p.is_file() and not p.is_symlink():
            p.unlink()
    if len(old) > 1:
        print(f"amps up: --overwrite: removed {record} and the parts its restarts wrote "
              f"({', '.join(p.name for p in old[1:])})", file=sys.stderr, flush=True)
