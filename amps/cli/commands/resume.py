"""`amps resume`: continue a recorded learner from an episode, in simulation or live over the bus."""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path

import msgspec

from amps.cli.commands.common import RESTARTS, given, refuse, write_json
from amps.cli.commands.recordings import parent_of, read_recording
from amps.core.errors import ConfigError
from amps.core.teacher import OracleConfig
from amps.engine.flags import (
    EMBEDDED_ROUTER,
    endpoint,
    free_router,
    non_negative_int,
    output_file,
    positive_int,
    runs_arg,
    schedule_arg,
    seed_arg,
    session_id,
)
from amps.engine.nodes import lane_count, oracle_of
from amps.engine.storage import lineage
from amps.engine.topology import validate_config
from amps.replay.resume import live_config, proven_episodes, resume
from amps.services.session import add_config_flags

TEACHER_FLAGS = ("feedback_prob", "accuracy", "confusion", "silent_cell")
"""The continuation's oracle, if not the recorded one (a reading of the study's continuation)."""


def add(name: str, p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The flags of `amps resume`."""
    rz = p
    rz.add_argument("recording", type=Path)
    rz.add_argument("--from-episode", type=positive_int, required=True)
    rz.add_argument("--episodes", type=positive_int, required=True, help="continue up to this episode count")
    rz.add_argument("--runs", type=runs_arg, help="simulated continuations (default 100)")
    rz.add_argument("--schedule", type=schedule_arg, help="attention schedule of the continuation (default: recorded)")
    rz.add_argument("--seed", type=seed_arg, help="session seed of the continuation (default: recorded)")
    rz.add_argument("--session", help="which session of the file")
    rz.add_argument("--lane", type=non_negative_int, help="a many-lane recording: the lane to resume (its run of its condition)")
    rz.add_argument("--parent", type=Path, metavar="PATH", help="the recording's own parent, if it is resumed and moved")
    rz.add_argument("--json", type=output_file(), help="write the document (with --live: the session summary)")
    rz.add_argument("--plot", type=output_file(".png", ".svg", ".pdf"), help="draw the recorded and simulated returns")
    rz.add_argument("--live", action="store_true", help="continue as a new session over the bus with amps up")
    rz.add_argument("--record", type=output_file(".mcap"), help="with --live: the new recording")
    rz.add_argument("--new-session", type=session_id, help="with --live: its session id")
    rz.add_argument("--router", type=endpoint, help=f"with --live: embedded router endpoint (default: {EMBEDDED_ROUTER})")
    rz.add_argument("--no-progress", action="store_true")
    add_config_flags(rz.add_argument_group("the continuation's oracle"), TEACHER_FLAGS, default_is="the recorded one")
    return {"resume": rz}


def teacher_changes(args) -> dict:
    """The oracle settings given for the continuation."""
    return {k: getattr(args, k) for k in TEACHER_FLAGS if getattr(args, k) is not None}


def check_resume(p: argparse.ArgumentParser, args) -> None:
    if args.live:
        refuse(p, given(args, "runs", "plot", "no_progress"), "--live runs one session on the bus, not simulations")
    else:
        refuse(p, given(args, "record", "new_session", "router"), "these go with --live")


def cmd_resume(args) -> int:
    rec = read_recording(args.recording)
    many = lane_count(rec.session(args.session).config) > 1
    if many and args.live:
        raise ConfigError("--live continues a one-lane session; a lane of many resumes in simulation")
    if many != (args.lane is not None):
        raise ConfigError(f"{args.recording} holds {'many lanes: choose one with --lane K' if many else 'one lane: no --lane'}")
    if args.live and args.parent is not None:
        raise ConfigError("--parent goes with a resume in simulation; live, each service finds every recording of the "
                          "chain at the path it names or beside its child")
    parent = parent_of(rec, args.session, args.parent)
    if args.live:
        from amps.services.launcher import up  # lazy: Zenoh, only for bus commands

        cfg = live_config(rec, args.from_episode, args.episodes, args.schedule, args.seed, args.new_session, args.session,
                          **teacher_changes(args))
        record = args.record or Path("recordings") / f"{cfg.session}.mcap"
        chain = lineage(rec, args.session)
        same = [p for p in chain if record.exists() and os.path.samefile(record, p)]  # a link to one counts
        if same:
            which = "the recording it resumes" if same[0] == chain[0] else "a recording of the chain it continues"
            raise ConfigError(f"--record {record} is {which}: give the new session another file")
        rec.sensor_history(args.from_episode, args.session)  # the sensor's history is whole, before any service starts
        record.parent.mkdir(parents=True, exist_ok=True)
        start = rec.session(args.session).config
        over = [f"{k} {getattr(cfg, k)}" for k in ("schedule", "seed", *TEACHER_FLAGS) if getattr(cfg, k) != getattr(start, k)]
        print(f"resuming {start.session} of {rec.path} at episode {args.from_episode} as session {cfg.session} to "
              f"episode {args.episodes}" + (f"; overridden: {', '.join(over)}" if over else ""), flush=True)
        return up(cfg, args.router or free_router(), record, args.json, False, restarts=RESTARTS, prove=proven_episodes)

    changes = teacher_changes(args)
    start = rec.session(args.session).config
    if changes:  # the limits of each setting, and what it needs (an oracle, a cell of the table), in one line

        validate_config(msgspec.structs.replace(start, **changes))
    oracle = OracleConfig(**{**dataclasses.asdict(oracle_of(start)), **changes}) if changes else None
    doc, _ = resume(rec, args.from_episode, args.episodes, args.runs or 100, args.schedule, args.seed, args.session,
                    progress=not args.no_progress, parent=parent, oracle=oracle, lane=args.lane or 0)
    over = "; overridden: " + ", ".join(f"{k} {v}" for k, v in doc["overridden"].items()) if doc["overridden"] else ""
    print(f"resumed {doc['session']} ({doc['algorithm']}, run {doc['run']}, attention {doc['attention']}) at episode "
          f"{doc['from_episode']} from the checkpoint of episode {doc['checkpoint']['episode']} (tau "
          f"{doc['checkpoint']['tau']:.4f}){over}; {doc['runs']} runs to episode {doc['episodes']} on {doc['schedule']}: "
          f"continuation AUC {doc['auc_continuation_mean']:.1f}"
          + (f" +- {doc['auc_continuation_sd']:.1f}" if doc["auc_continuation_sd"] is not None else "")
          + f", cups dropped unattended per run {doc['dropped_unattended_mean']:.2f}")
    if args.json:
        write_json(args.json, doc)
        print(f"wrote {args.json}")
    if args.plot:
        from amps.replay.resume import plot_resume  # lazy: matplotlib, only to draw

        plot_resume(doc, args.plot)
        print(f"wrote {args.plot}")
    return 0


def run(name: str, args, parsers) -> int:
    check_resume(parsers[name], args)
    return cmd_resume(args)
