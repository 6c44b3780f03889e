"""The `amps` command line: argument parsing only; the work is in the modules it calls."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from amps.attention import ScheduleError, validate_schedule
from amps.shaping import ALGORITHMS


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: `amps: error: ...` and exit code 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


def schedule_arg(text: str) -> str:
    try:
        return validate_schedule(text)
    except ScheduleError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def algorithms_arg(text: str) -> list[str]:
    names = [a.strip() for a in text.split(",") if a.strip()]
    bad = [a for a in names if a not in ALGORITHMS]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"unknown algorithm(s) {', '.join(bad) or text!r}; choose from {', '.join(ALGORITHMS)}")
    return list(dict.fromkeys(names))


def _number(text: str, kind: type, ok, what: str):
    """Parse a flag value of type `kind` satisfying `ok`, or an argparse error saying `what` it must be."""
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not ok(v):
        raise argparse.ArgumentTypeError(f"expected {what}, got {v}")
    return v


def positive_int(text: str) -> int:
    return _number(text, int, lambda v: v >= 1, "a positive integer")


def seed_arg(text: str) -> int:
    return _number(text, int, lambda v: v >= 0, "a non-negative integer seed")


def probability(text: str) -> float:
    return _number(text, float, lambda v: 0.0 <= v <= 1.0, "a probability in [0, 1]")


def add_experiment(sub) -> None:
    p = sub.add_parser("experiment", help="run conditions in-process over many runs and report AUC statistics")
    p.add_argument("--schedule", type=schedule_arg, default="two-sessions",
                   help="attention schedule: two-sessions, half, always, never, study, or ranges like 0-9,30-39")
    p.add_argument("--algorithms", type=algorithms_arg, default=["amps", "ps", "q"], help="comma list of q, ps, amps")
    p.add_argument("--runs", type=positive_int, default=100, help="independent runs per condition")
    p.add_argument("--episodes", type=positive_int, default=100, help="episodes per run")
    p.add_argument("--seed", type=seed_arg, default=0, help="session seed S")
    p.add_argument("--feedback-prob", type=probability, default=0.9, help="oracle: chance of feedback while attending")
    p.add_argument("--accuracy", type=probability, default=1.0, help="oracle: chance a label is right")
    p.add_argument("--attention", choices=("scheduled", "noisy"), default="scheduled",
                   help="what the learner perceives: the schedule's truth, or the truth through a noisy sensor")
    p.add_argument("--false-negative", type=float, default=0.0, help="noisy sensor: missed-attention rate")
    p.add_argument("--false-positive", type=float, default=0.0, help="noisy sensor: hallucinated-attention rate")
    p.add_argument("--latency", type=int, default=0, help="noisy sensor: lag in steps")
    p.add_argument("--flicker", type=float, default=0.0, help="noisy sensor: mean error-run length in steps (0: independent)")
    p.add_argument("--sweep", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="sweep false-negative, false-positive, latency, flicker or accuracy (repeat for a grid)")
    p.add_argument("--json", type=Path, help="write the results document here")
    p.add_argument("--plot", type=Path, help="write the figure here (PNG)")
    p.add_argument("--paper", action="store_true",
                   help="run AMPS and PS on two-sessions, half and always; write figures and a summary to --out")
    p.add_argument("--out", type=Path, default=Path("results/paper"), help="folder for --paper outputs")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def cmd_experiment(args) -> int:
    from amps.experiment import PAPER_ALGORITHMS, PAPER_SCHEDULES, run_schedules, table_markdown
    from amps.plots import learning_curves
    from amps.sensor import SensorConfig
    from amps.simulation import SimConfig
    from amps.teacher import OracleConfig

    config = SimConfig(seed=args.seed, episodes=args.episodes,
                       oracle=OracleConfig(feedback_prob=args.feedback_prob, accuracy=args.accuracy))
    sensor = (SensorConfig(args.false_negative, args.false_positive, args.latency, args.flicker)
              if args.attention == "noisy" else None)
    if args.sweep:
        return cmd_sweep(args, config, sensor)
    schedules = PAPER_SCHEDULES if args.paper else (args.schedule,)
    algorithms = PAPER_ALGORITHMS if args.paper else args.algorithms
    t0 = time.perf_counter()
    result, docs = run_schedules(schedules, algorithms, args.runs, config, progress=not args.no_progress, sensor=sensor)
    elapsed = time.perf_counter() - t0
    tables = [table_markdown(docs[s]) for s in schedules]
    print("\n\n".join(tables))
    print(f"\n{result.steps} steps in {elapsed:.2f} s ({result.steps / elapsed:,.0f} steps/s)")
    if args.paper:
        args.out.mkdir(parents=True, exist_ok=True)
        for s in schedules:
            learning_curves(docs[s], args.out / f"{s}.png")
            (args.out / f"{s}.json").write_text(json.dumps(docs[s]))
        (args.out / "summary.md").write_text("# AMPS vs PS\n\n" + "\n\n".join(tables) + "\n")
        print(f"wrote {args.out}/summary.md and one figure and JSON per schedule")
    else:
        write_outputs(docs[args.schedule], args.json, args.plot, learning_curves)
    return 0


def write_outputs(doc: dict, json_path: Path | None, plot_path: Path | None, plot) -> None:
    """Write a results document as JSON and draw its figure, where asked."""
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(doc))
        print(f"wrote {json_path}")
    if plot_path:
        plot(doc, plot_path)
        print(f"wrote {plot_path}")


def cmd_sweep(args, config, sensor) -> int:
    from amps.sweep import parse_sweep, run_sweep, sweep_figure, sweep_table

    sweeps = [parse_sweep(s) for s in args.sweep]
    if len({n for n, _ in sweeps}) != len(sweeps):
        raise ValueError("each parameter may be swept once")
    t0 = time.perf_counter()
    doc = run_sweep(sweeps, args.schedule, args.algorithms, args.runs, config, sensor, progress=not args.no_progress)
    elapsed = time.perf_counter() - t0
    print(sweep_table(doc))
    print(f"\n{doc['steps']} steps in {elapsed:.2f} s")
    write_outputs(doc, args.json, args.plot, sweep_figure)
    return 0


def add_up(sub) -> None:
    from schemas.messages import SessionConfig
    from services.bus import DEFAULT_ROUTER
    from services.session import add_session_flags

    p = sub.add_parser("up", help="run a whole session: embedded Zenoh router and every service as a process")
    add_session_flags(p, SessionConfig(session="amps"))
    p.add_argument("--record", type=Path, help="MCAP file (default recordings/<session>.mcap)")
    p.add_argument("--no-record", action="store_true", help="run without the recorder")
    p.add_argument("--json", type=Path, help="write the session summary here")
    p.add_argument("--router", default=DEFAULT_ROUTER, help="tcp endpoint of the embedded router")
    p.add_argument("--connect", metavar="ENDPOINT", help="join the router at ENDPOINT instead of embedding one")
    p.add_argument("--pin", action="store_true",
                   help="place environment, teacher and learner on one CPU; attention, recorder and router on the other")
    p.add_argument("--timeout", type=float, default=None, help="give up after this many seconds")


def cmd_up(args) -> int:
    from services.launcher import up
    from services.session import session_config

    services = tuple(s for s in args.services if not (args.no_record and s == "recorder"))
    cfg = session_config(args, services=services)
    record = None if args.no_record else (args.record or Path("recordings") / f"{cfg.session}.mcap")
    if record is not None:
        writable(record)
    if args.connect:
        return up(cfg, args.connect, record, args.json, args.pin, args.timeout, external=True)
    return up(cfg, args.router, record, args.json, args.pin, args.timeout)


def writable(path: Path) -> None:
    """Fail early, in one line, if a recording cannot be written at `path`."""
    import os

    if path.is_dir():
        raise ValueError(f"--record {path} is a directory; give a file name such as {path / 'session.mcap'}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if not os.access(path.parent, os.W_OK):
        raise OSError(f"cannot write a recording in {path.parent}")


def add_router(sub) -> None:
    from services.bus import DEFAULT_ROUTER

    p = sub.add_parser("router", help="run a standalone Zenoh router for several sessions or hosts")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help=f"default {DEFAULT_ROUTER}")


def add_replay(sub) -> None:
    from services.bus import add_bus_flags

    p = sub.add_parser("info", help="what a recording holds")
    p.add_argument("recording", type=Path)
    p.add_argument("--json", action="store_true", help="print JSON for machines")

    r = sub.add_parser("replay", help="verify a recording bit for bit, or play it onto the bus")
    rs = r.add_subparsers(dest="replay_command", required=True, parser_class=Parser)
    v = rs.add_parser("verify", help="re-drive a fresh learner from the recorded inputs and check every output")
    v.add_argument("recording", type=Path)
    v.add_argument("--session", help="which session of the file (if it holds several)")
    v.add_argument("--algorithm", choices=ALGORITHMS, help="counterfactual: re-drive with another algorithm")
    v.add_argument("--replace", action="append", default=[], metavar="FIELD=VALUE",
                   help="counterfactual: change a session setting, e.g. attention=noisy or confidence=0.8")
    v.add_argument("--json", type=Path, help="write the verdict or the counterfactual report here")
    pl = rs.add_parser("play", help="publish a recording onto the bus in recorded order")
    pl.add_argument("recording", type=Path)
    g = pl.add_mutually_exclusive_group()
    g.add_argument("--rate", type=float, default=1.0, help="speed factor on the recorded timing (default 1)")
    g.add_argument("--as-fast-as-possible", action="store_true")
    pl.add_argument("--topics", nargs="+", default=[], metavar="PATTERN", help="only keys matching, e.g. 'learner/*'")
    pl.add_argument("--start-episode", type=int, default=0)
    pl.add_argument("--session", dest="new_session", metavar="NEW_ID", help="publish under another session id")
    pl.add_argument("--loop", action="store_true")
    pl.add_argument("--wait-for", default="", metavar="SERVICES", help="comma list of services to wait for first, e.g. recorder")
    add_bus_flags(pl)

    rz = sub.add_parser("resume", help="continue a recorded learner from an episode, in simulation or live")
    rz.add_argument("recording", type=Path)
    rz.add_argument("--from-episode", type=positive_int, required=True)
    rz.add_argument("--episodes", type=positive_int, required=True, help="continue up to this episode count")
    rz.add_argument("--runs", type=positive_int, default=100)
    rz.add_argument("--schedule", type=schedule_arg, help="attention schedule of the continuation (default: recorded)")
    rz.add_argument("--seed", type=seed_arg)
    rz.add_argument("--session", help="which session of the file")
    rz.add_argument("--json", type=Path)
    rz.add_argument("--plot", type=Path)
    rz.add_argument("--live", action="store_true", help="continue as a new session over the bus with amps up")
    rz.add_argument("--record", type=Path, help="with --live: the new recording")
    rz.add_argument("--new-session", help="with --live: its session id")
    rz.add_argument("--router", default="tcp/127.0.0.1:7447", help="with --live: embedded router endpoint")
    rz.add_argument("--no-progress", action="store_true")

    ex = sub.add_parser("export", help="a recording as Parquet (or CSV) tables and a feedback heat map")
    ex.add_argument("recording", type=Path)
    ex.add_argument("--out", type=Path, required=True)
    ex.add_argument("--csv", action="store_true")
    ex.add_argument("--session")


def _read(path: Path):
    from replay.recording import read

    rec = read(path)
    for w in rec.warnings:
        print(f"amps: warning: {w}", file=sys.stderr)
    return rec


def _replacement(items: list[str]) -> dict:
    import msgspec

    from schemas.messages import SessionConfig

    fields = {f.name: f for f in msgspec.structs.fields(SessionConfig)}
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or name not in fields or name in ("session", "run", "services"):
            raise ValueError(f"--replace takes FIELD=VALUE with a session setting, got {item!r}")
        default = getattr(SessionConfig(), name)
        out[name] = type(default)(value) if not isinstance(default, tuple) else tuple(int(v) for v in value.split(","))
    return out


def cmd_info(args) -> int:
    from replay.info import describe, render

    doc = describe(_read(args.recording))
    print(json.dumps(doc, indent=2) if args.json else render(doc))
    return 0


def cmd_export(args) -> int:
    from replay.export import write
    from replay.steps import steps_of

    for p in write(steps_of(_read(args.recording), args.session), args.out, csv=args.csv):
        print(f"wrote {p}")
    return 0


def cmd_play(args) -> int:
    from replay.play import play, select
    from services.bus import config_from_args

    rec = _read(args.recording)
    entries = select(rec, args.topics, args.start_episode)
    if not entries:
        raise ValueError("no recorded message matches --topics/--start-episode")
    rate = None if args.as_fast_as_possible else args.rate
    if rate is not None and rate <= 0:
        raise ValueError(f"--rate must be positive, got {rate}")
    wait = [w for w in args.wait_for.split(",") if w]
    n = play(entries, config_from_args(args), rate, args.new_session, args.loop, wait)
    print(f"published {n} messages")
    return 0


def cmd_verify(args) -> int:
    from replay.steps import steps_of

    rec = _read(args.recording)
    changes = _replacement(args.replace)
    if args.algorithm:
        changes["algorithm"] = args.algorithm
    if changes:
        from replay.counterfactual import counterfactual

        c = counterfactual(rec, changes, args.session).summary()
        where = "never" if c["diverged_at"] is None else f"at episode {c['diverged_at'][0]}, step {c['diverged_at'][1]}"
        print(f"counterfactual {', '.join(f'{k}={v}' for k, v in changes.items())}: {c['decisions_differ']} decisions "
              f"differ before the trajectory changes; the trajectory changes {where}")
        for d in c["first_decisions_differ"][:10]:
            print(f"  episode {d['episode']} step {d['step']}: recorded action {d['recorded']['action']} from "
                  f"{d['recorded']['candidates']}, counterfactual {d['counterfactual']['action']} from {d['counterfactual']['candidates']}")
        print(f"  AUC recorded {c['recorded_auc']:.1f} -> counterfactual {c['auc']:.1f}; "
              f"cups dropped {c['recorded_dropped']} -> {c['dropped']} (continued with the oracle after the change)")
        if args.json:
            args.json.write_text(json.dumps(c))
        return 0
    from replay.verify import verify

    t0 = time.perf_counter()
    s = steps_of(rec, args.session)
    v = verify(s)
    dt = time.perf_counter() - t0
    if args.json:
        args.json.write_text(json.dumps({"identical": v.identical, "steps": v.steps, "checkpoints": v.checkpoints,
                                         "checked": v.checked, "seconds": dt,
                                         "divergence": v.divergence.__dict__ if v.divergence else None}))
    if v.identical:
        print(f"identical: session {v.session}, {v.steps} steps, {v.actions} actions and {v.checkpoints} checkpoints "
              f"recomputed bit for bit ({', '.join(v.checked)}) in {dt:.3f} s"
              + (" (truncated recording: checked what was recovered)" if s.cut or rec.truncated else ""))
        return 0
    print(f"session {v.session}: {v.divergence.line()}")
    return 1


def cmd_resume(args) -> int:
    rec = _read(args.recording)
    if args.live:
        from replay.resume import live_config
        from services.launcher import up

        cfg = live_config(rec, args.from_episode, args.episodes, args.schedule, args.seed, args.new_session, args.session)
        record = args.record or Path("recordings") / f"{cfg.session}.mcap"
        writable(record)
        return up(cfg, args.router, record, args.json, False)
    from replay.resume import plot_resume, resume

    doc, _ = resume(rec, args.from_episode, args.episodes, args.runs, args.schedule, args.seed, args.session,
                    progress=not args.no_progress)
    print(f"resumed {doc['session']} ({doc['algorithm']}) at episode {doc['from_episode']} from the checkpoint of "
          f"episode {doc['checkpoint']['episode']} (tau {doc['checkpoint']['tau']:.4f}); {doc['runs']} runs to "
          f"episode {doc['episodes']} on {doc['schedule']}: continuation AUC {doc['auc_continuation_mean']:.1f}"
          + (f" +- {doc['auc_continuation_sd']:.1f}" if doc["auc_continuation_sd"] is not None else "")
          + f", cups dropped unattended per run {doc['dropped_unattended_mean']:.2f}")
    if args.json:
        args.json.write_text(json.dumps(doc))
    if args.plot:
        plot_resume(doc, args.plot)
        print(f"wrote {args.plot}")
    return 0


def main(argv: list[str] | None = None) -> int:
    from replay.recording import RecordingError

    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["service"]:
        from services.cli import SERVICES, run_service

        if len(argv) < 2 or argv[1] in ("-h", "--help"):
            print(f"usage: amps service {{{','.join(SERVICES)}}} [flags]; `amps service NAME --help` lists them")
            return 0 if len(argv) >= 2 else 2
        return run_service(argv[1], argv[2:])
    parser = Parser(prog="amps", description="Attention-modified policy shaping: experiments and services.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    add_experiment(sub)
    add_up(sub)
    add_router(sub)
    add_replay(sub)
    sub.add_parser("service", help="run one service: amps service environment|attention|teacher|learner|recorder ...")
    args = parser.parse_args(argv)
    try:
        match args.command:
            case "experiment":
                return cmd_experiment(args)
            case "up":
                return cmd_up(args)
            case "info":
                return cmd_info(args)
            case "export":
                return cmd_export(args)
            case "resume":
                return cmd_resume(args)
            case "replay":
                return cmd_verify(args) if args.replay_command == "verify" else cmd_play(args)
            case "router":
                from services.bus import DEFAULT_ROUTER
                from services.launcher import router

                return router(args.listen or [DEFAULT_ROUTER])
    except KeyboardInterrupt:
        print("amps: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError, RecordingError) as e:
        print(f"amps: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
