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


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def seed_arg(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer seed, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer seed, got {v}")
    return v


def probability(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {v}")
    return v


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
    p.add_argument("--json", type=Path, help="write the results document here")
    p.add_argument("--plot", type=Path, help="write the learning-curve figure here (PNG)")
    p.add_argument("--paper", action="store_true",
                   help="run AMPS and PS on two-sessions, half and always; write figures and a summary to --out")
    p.add_argument("--out", type=Path, default=Path("results/paper"), help="folder for --paper outputs")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def cmd_experiment(args) -> int:
    from amps.experiment import PAPER_ALGORITHMS, PAPER_SCHEDULES, run_schedules, table_markdown
    from amps.plots import learning_curves
    from amps.simulation import SimConfig
    from amps.teacher import OracleConfig

    config = SimConfig(seed=args.seed, episodes=args.episodes,
                       oracle=OracleConfig(feedback_prob=args.feedback_prob, accuracy=args.accuracy))
    schedules = PAPER_SCHEDULES if args.paper else (args.schedule,)
    algorithms = PAPER_ALGORITHMS if args.paper else args.algorithms
    t0 = time.perf_counter()
    result, docs = run_schedules(schedules, algorithms, args.runs, config, progress=not args.no_progress)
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
        doc = docs[args.schedule]
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(doc))
            print(f"wrote {args.json}")
        if args.plot:
            learning_curves(doc, args.plot)
            print(f"wrote {args.plot}")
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
                   help="place the step-path services on one CPU and the recorder and router on the other")
    p.add_argument("--timeout", type=float, default=None, help="give up after this many seconds")


def cmd_up(args) -> int:
    from services.launcher import up
    from services.session import session_config

    services = tuple(s for s in args.services if not (args.no_record and s == "recorder"))
    cfg = session_config(args, services=services)
    record = None if args.no_record else (args.record or Path("recordings") / f"{cfg.session}.mcap")
    if args.connect:
        return up(cfg, args.connect, record, args.json, args.pin, args.timeout, external=True)
    return up(cfg, args.router, record, args.json, args.pin, args.timeout)


def add_router(sub) -> None:
    from services.bus import DEFAULT_ROUTER

    p = sub.add_parser("router", help="run a standalone Zenoh router for several sessions or hosts")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help=f"default {DEFAULT_ROUTER}")


def main(argv: list[str] | None = None) -> int:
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
    sub.add_parser("service", help="run one service: amps service environment|attention|teacher|learner|recorder ...")
    args = parser.parse_args(argv)
    try:
        match args.command:
            case "experiment":
                return cmd_experiment(args)
            case "up":
                return cmd_up(args)
            case "router":
                from services.bus import DEFAULT_ROUTER
                from services.launcher import router

                return router(args.listen or [DEFAULT_ROUTER])
    except KeyboardInterrupt:
        print("amps: interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as e:
        print(f"amps: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
