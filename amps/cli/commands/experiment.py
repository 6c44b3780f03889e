"""`amps experiment`: conditions in process over many runs, their AUC statistics (no Zenoh, no MCAP)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from amps.cli.commands.common import given, refuse, write_json
from amps.core.attention.schedules import check_schedule_fits
from amps.engine.nodes import SENSOR_SETTINGS as SENSOR_FLAGS
from amps.engine.topology import validate_config
from amps.schemas.messages import SessionConfig
from amps.services.session import add_config_flags

ORACLE_SETTINGS = ("feedback_prob", "accuracy", "confusion")
"""The oracle's settings an experiment takes (its reaction time is recorded by a session alone)."""
from amps.core.attention.sensor import SensorConfig
from amps.core.errors import ConfigError
from amps.core.simulation import SimConfig
from amps.core.teacher import OracleConfig
from amps.engine.flags import algorithms_arg, output_dir, output_file, positive_int, runs_arg, schedule_arg, seed_arg
from amps.lab.experiment import PAPER_ALGORITHMS, PAPER_SCHEDULES, run_schedules, table_markdown
from amps.lab.plots import learning_curves
from amps.lab.sweep import parse_sweep, run_sweep, sweep_figure, sweep_table


def add(name: str, p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The flags of `amps experiment`."""
    p.add_argument("--schedule", type=schedule_arg, default=None,
                   help="attention schedule: two-sessions (default), half, always, never, study, or ranges like 0-9,30-39")
    p.add_argument("--algorithms", type=algorithms_arg, default=None, help="comma list of q, ps, amps (default amps,ps,q)")
    p.add_argument("--runs", type=runs_arg, default=100, help="independent runs per condition (default 100)")
    p.add_argument("--episodes", type=positive_int, default=100, help="episodes per run (default 100)")
    p.add_argument("--seed", type=seed_arg, default=0, help="session seed S (default 0)")
    add_config_flags(p, ORACLE_SETTINGS)
    p.add_argument("--attention", choices=("scheduled", "noisy"), default="scheduled",
                   help="what the learner perceives: the schedule's truth, or the truth through a noisy sensor")
    add_config_flags(p, SENSOR_FLAGS)
    p.add_argument("--sweep", action="append", default=[], metavar="NAME=V1,V2,...",
                   help="sweep false-negative, false-positive, latency, flicker (with --attention noisy) or accuracy; "
                        "repeat for a grid")
    p.add_argument("--json", type=output_file(), help="write the results document here")
    p.add_argument("--plot", type=output_file(".png", ".svg", ".pdf"), help="write the figure here (PNG)")
    p.add_argument("--paper", action="store_true",
                   help="run AMPS and PS on two-sessions, half and always; write figures and a summary to --out")
    p.add_argument("--out", type=output_dir, help="folder for --paper outputs (default results/paper)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return {name: p}


def check_experiment(p: argparse.ArgumentParser, args) -> None:
    if args.paper:
        refuse(p, given(args, "schedule", "algorithms", "sweep", "json", "plot"),
               "--paper runs its own set (AMPS and PS on two-sessions, half, always) into --out")
    else:
        refuse(p, given(args, "out"), "only --paper writes a folder")
    swept = [s.split("=")[0].strip().replace("-", "_") for s in args.sweep]
    sensor_sweeps = [s for s, name in zip(args.sweep, swept) if name in SENSOR_FLAGS]
    if args.attention != "noisy":
        refuse(p, given(args, *SENSOR_FLAGS) + [f"--sweep {s}" for s in sensor_sweeps],
               "noisy-sensor settings need --attention noisy")
    refuse(p, given(args, *(n for n in swept if n in (*SENSOR_FLAGS, "accuracy"))), "also swept by --sweep: give it once")
    if args.schedule and not args.paper:
        try:
            check_schedule_fits(args.schedule, args.episodes)
        except ConfigError as e:
            p.error(str(e))


def settings_config(args) -> SessionConfig:
    """The oracle and sensor settings given, through the one constructor of a session's config (its
    limits and rules: NaN, infinities, out of range, each one line)."""
    given = {k: getattr(args, k) for k in (*ORACLE_SETTINGS, *SENSOR_FLAGS) if getattr(args, k) is not None}
    return validate_config(SessionConfig(session="experiment", seed=args.seed, attention=args.attention, **given))


def cmd_experiment(args) -> int:
    settings_config(args)
    oracle = {k: getattr(args, k) for k in ORACLE_SETTINGS if getattr(args, k) is not None}
    config = SimConfig(seed=args.seed, episodes=args.episodes, oracle=OracleConfig(**oracle))
    sensor = None
    if args.attention == "noisy":
        given = {k: getattr(args, k) for k in SENSOR_FLAGS if getattr(args, k) is not None}
        sensor = SensorConfig(**given)
    if args.sweep:
        return cmd_sweep(args, config, sensor)
    schedules = PAPER_SCHEDULES if args.paper else (args.schedule or "two-sessions",)
    algorithms = PAPER_ALGORITHMS if args.paper else (args.algorithms or ["amps", "ps", "q"])
    t0 = time.perf_counter()
    result, docs = run_schedules(schedules, algorithms, args.runs, config, progress=not args.no_progress, sensor=sensor)
    elapsed = time.perf_counter() - t0
    tables = [table_markdown(docs[s]) for s in schedules]
    print("\n\n".join(tables))
    print(f"\n{result.steps} steps in {elapsed:.2f} s ({result.steps / elapsed:,.0f} steps/s)")
    if args.paper:
        out = args.out or Path("results/paper")
        out.mkdir(parents=True, exist_ok=True)
        for s in schedules:
            learning_curves(docs[s], out / f"{s}.png")
            (out / f"{s}.json").write_text(json.dumps(docs[s]))
        (out / "summary.md").write_text("# AMPS vs PS\n\n" + "\n\n".join(tables) + "\n")
        print(f"wrote {out}/summary.md and one figure and JSON per schedule")
    else:
        write_outputs(docs[schedules[0]], args.json, args.plot, learning_curves)
    return 0


def write_outputs(doc: dict, json_path: Path | None, plot_path: Path | None, figure) -> None:
    """Write a results document as JSON and draw its figure with `figure(doc, path)`, where asked
    (matplotlib loads only when a figure is drawn)."""
    if json_path:
        write_json(json_path, doc)
        print(f"wrote {json_path}")
    if plot_path:
        figure(doc, plot_path)
        print(f"wrote {plot_path}")


def cmd_sweep(args, config, sensor) -> int:
    sweeps = [parse_sweep(s) for s in args.sweep]
    if len({n for n, _ in sweeps}) != len(sweeps):
        raise ConfigError("each parameter may be swept once")
    t0 = time.perf_counter()
    doc = run_sweep(sweeps, args.schedule or "two-sessions", args.algorithms or ["amps", "ps", "q"], args.runs, config,
                    sensor, progress=not args.no_progress)
    elapsed = time.perf_counter() - t0
    print(sweep_table(doc))
    print(f"\n{doc['steps']} steps in {elapsed:.2f} s")
    write_outputs(doc, args.json, args.plot, sweep_figure)
    return 0


def run(name: str, args, parsers) -> int:
    check_experiment(parsers[name], args)
    return cmd_experiment(args)
