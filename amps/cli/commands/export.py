"""`amps export`: a recording as Parquet (or CSV) tables and a feedback heat map, a Minari dataset, or a Foxglove file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from amps.cli.commands.common import given, refuse
from amps.cli.commands.recordings import read_recording
from amps.core.errors import ConfigError
from amps.engine.flags import non_negative_int, output_dir, output_file
from amps.engine.nodes import lane_count
from amps.replay.export import write
from amps.replay.steps import steps_of


def add(name: str, p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The flags of `amps export`."""
    ex = p
    ex.add_argument("recording", type=Path, help="a recording (with --minari also a study folder: one dataset of its participants)")
    ex.add_argument("--out", type=output_dir, help="folder for the tables and the heat map")
    ex.add_argument("--csv", action="store_true")
    ex.add_argument("--session")
    ex.add_argument("--minari", metavar="DATASET_ID",
                    help="write the recorded episodes as a Minari dataset of this id (e.g. amps/demo-v0) instead of tables")
    ex.add_argument("--minari-root", type=Path, metavar="DIR",
                    help="where Minari keeps datasets (default its own: $MINARI_DATASETS_PATH or ~/.minari/datasets)")
    ex.add_argument("--lane", type=non_negative_int,
                    help="a many-lane recording: with --minari this lane only (default: every lane); with --foxglove, the "
                         "lane drawn (default 0)")
    ex.add_argument("--foxglove", type=output_file(".mcap"), metavar="OUT.mcap",
                    help="write a copy of the recording with the channels Foxglove draws (the table, the cup, the push, the "
                         "log, the return) instead of tables")
    return {"export": ex}


def uncontested(rec):
    """The recording, unless a sequence number is recorded twice with other content: which copy the
    session used cannot be told, so no export takes one (verify fails on it too)."""
    if rec.contested:
        raise ConfigError(f"{rec.path}: contested: {len(rec.contested)} sequence number(s) recorded twice with different "
                          f"content, first {rec.contested[0]}: which copy the session used cannot be told, so none is exported")
    return rec


def check_lane(args, lanes: int) -> None:
    """--lane names one of the session's lanes; a session of one has no lane to choose."""
    if args.lane is None:
        return
    if lanes == 1:
        raise ConfigError(f"--lane: {args.recording} holds one lane")
    if args.lane >= lanes:
        raise ConfigError(f"--lane {args.lane}: the session has lanes 0..{lanes - 1}")


def cmd_minari(args) -> int:
    from amps.replay.datasets import episodes, of_steps  # lazy: Minari, only here
    from amps.replay.datasets import write as write_dataset  # lazy: as above

    if args.recording.is_dir():  # a study folder: its participants' live episodes, one dataset
        from amps.study.analyze import study_participants  # lazy: the study's folder, only here

        if args.lane is not None:
            raise ConfigError("--lane: a study folder's participants are one lane each")
        whole, problems = study_participants(args.recording)
        for line in problems:
            print(f"amps export: {line}", file=sys.stderr)
        buffers, cfg = [], None
        for k, (pid, p) in enumerate(sorted(whole.items())):
            cfg = cfg or p.config
            for part, a, b in p.ranges():
                buffers += episodes(of_steps(steps_of(part, pid)), part.session(pid).config, participant=k, between=(a, b))
        what = f"study folder {args.recording} (participants, in the order of `participant`: {', '.join(sorted(whole))})"
        if cfg is None:
            raise ConfigError(f"{args.recording}: no participant's recording whole: nothing to export")
    else:
        rec = uncontested(read_recording(args.recording))
        cfg = rec.session(args.session).config
        s = steps_of(rec, args.session)
        check_lane(args, s.lanes)
        lanes = [args.lane] if args.lane is not None else range(s.lanes)
        buffers = [b for k in lanes for b in episodes(of_steps(s, k), cfg, lane=k)]
        what = f"session {cfg.session} ({cfg.algorithm} on {cfg.schedule}, seed {cfg.seed}, run {cfg.run}) of {args.recording}"
    ds = write_dataset(args.minari, buffers, cfg, f"Episodes of {what}, recorded by amps.", args.minari_root)
    print(f"wrote Minari dataset {args.minari}: {ds.total_episodes} episodes, {ds.total_steps} steps "
          f"(minari.load_dataset({args.minari!r}){'; MINARI_DATASETS_PATH=' + str(args.minari_root) if args.minari_root else ''})")
    return 0


def cmd_export(args) -> int:
    rec = uncontested(read_recording(args.recording))
    paths = write(steps_of(rec, args.session), args.out, csv=args.csv)
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_foxglove(args) -> int:
    from amps.replay.foxglove import export as export_foxglove  # lazy: only this export

    rec = uncontested(read_recording(args.recording))
    check_lane(args, lane_count(rec.session(args.session).config))
    n = export_foxglove(rec, args.foxglove, args.session, args.lane or 0)
    print(f"wrote {args.foxglove}: {n:,} messages, the recording's and Foxglove's /table, /tf, /scene, /log, /plot/return, "
          "/plot/reward (open it in Foxglove or Lichtblick; layout: docs/foxglove-layout.json)")
    return 0


def run(name: str, args, parsers) -> int:
    p = parsers[name]
    if args.minari and args.foxglove:
        p.error("--minari and --foxglove: one export at a time")
    if args.foxglove:
        refuse(p, given(args, "out", "csv", "minari_root"), "--foxglove writes one MCAP file, not tables")
        return cmd_foxglove(args)
    if args.minari:
        refuse(p, given(args, "out", "csv"), "--minari writes a dataset, not tables")
        return cmd_minari(args)
    refuse(p, given(args, "minari_root", "lane"), "these go with --minari")
    if args.out is None:
        p.error("--out is required (or --minari DATASET_ID, or --foxglove OUT.mcap)")
    return cmd_export(args)
