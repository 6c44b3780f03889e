"""`amps study run|survey|simulate|analyze`: the user study."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from amps.cli.commands.common import RESTARTS
from amps.core.errors import ConfigError
from amps.engine.flags import (
    EMBEDDED_ROUTER,
    Parser,
    boolean,
    delay,
    endpoint,
    existing_dir,
    free_router,
    non_negative_int,
    output_dir,
    port_number,
    positive_float,
    positive_int,
    runs_arg,
    seed_arg,
)
from amps.study.protocol import (
    ATTENTIONS,
    CONTINUE_TO,
    DEFAULT_FOLDER,
    DEFAULT_READING,
    EPISODES,
    RUNS,
    SIMULATED_FOLDER,
    TEACHERS,
    participant_id,
)


def add(name: str, st: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The subcommands of `amps study` and their flags."""
    def pid(text: str) -> str:
        try:
            return participant_id(text)
        except ConfigError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    ss = st.add_subparsers(dest="study_command", required=True, parser_class=Parser)
    r = ss.add_parser("run", help="a participant teaches at the web page on the study protocol (20 episodes)")
    r.add_argument("--participant", type=pid, required=True, help="participant id, e.g. P07 (also the session id)")
    r.add_argument("--algorithm", choices=("amps", "ps", "auto"), default="auto",
                   help="what the participant teaches; auto (default): the one fewer participants of the folder taught")
    r.add_argument("--folder", type=Path, default=DEFAULT_FOLDER, help=f"the study folder (default {DEFAULT_FOLDER})")
    r.add_argument("--seed", type=seed_arg, default=0, help="the study's seed; each participant's session seed derives from it")
    r.add_argument("--attention", choices=("scheduled", "page"), default="scheduled",
                   help="what the learner perceives: the protocol's schedule (default), or the page (visibility, idle, toggle)")
    r.add_argument("--feedback-window", type=positive_float, help="seconds the buttons are open after each push (default 3)")
    r.add_argument("--step-delay", type=delay, help="seconds a push stays on screen before the window opens (default 0.5)")
    r.add_argument("--away-pace", type=boolean, metavar="true|false",
                   help="while the participant is away, keep a watched step's pace (default true: the away episodes last "
                        "as long as watched ones, and the survey is answered then); false: full speed")
    r.add_argument("--study", type=Path, metavar="FILE",
                   help="the study's protocol as a TOML file (docs/study.toml; schema study.schema.json): the window, the "
                        "delay, the away pace, what the page shows, consent and instructions, the questionnaire")
    r.add_argument("--web-host", default="127.0.0.1", help="address of the teacher's and the survey's pages (default 127.0.0.1)")
    r.add_argument("--web-port", type=port_number, help="port of the teacher's page (default 0: any free one)")
    r.add_argument("--survey-port", type=port_number, default=0, help="port of the survey page (default 0: any free one)")
    r.add_argument("--router", type=endpoint, help=f"endpoint of the embedded router (default: {EMBEDDED_ROUTER})")
    r.add_argument("--connect", type=endpoint, metavar="ENDPOINT",
                   help="join this router instead of embedding one (amps study serve runs several participants on one)")
    r.add_argument("--credentials", type=existing_dir, metavar="DIR", help="with --connect: the session's folder of `amps keys`")
    r.add_argument("--restart", type=non_negative_int, default=RESTARTS, metavar="N",
                   help=f"recover from a service that dies up to N times (default {RESTARTS})")
    v = ss.add_parser("survey", help="the survey page of a participant alone (answers saved as given; Ctrl-C to stop)")
    v.add_argument("--participant", type=pid, required=True)
    v.add_argument("--folder", type=Path, default=DEFAULT_FOLDER, help=f"the study folder (default {DEFAULT_FOLDER})")
    v.add_argument("--web-host", default="127.0.0.1", help="address of the page (default 127.0.0.1)")
    v.add_argument("--web-port", type=port_number, default=0, help="port of the page (default 0: any free one)")
    m = ss.add_parser("simulate", help="simulated participants (oracles with person-like traits) over the bus into a folder")
    m.add_argument("--participants", type=positive_int, default=10, help="how many (default 10), half AMPS, half PS")
    m.add_argument("--seed", type=seed_arg, default=0, help="the study's seed: the traits and the sessions' seeds (default 0)")
    m.add_argument("--folder", type=Path, default=SIMULATED_FOLDER, help=f"the study folder (default {SIMULATED_FOLDER})")
    m.add_argument("--router", type=endpoint, help=f"endpoint of the embedded router (default: {EMBEDDED_ROUTER})")
    m.add_argument("--restart", type=non_negative_int, default=RESTARTS, metavar="N",
                   help=f"recover from a service that dies up to N times (default {RESTARTS})")
    sv = ss.add_parser("serve", help="several participants at once on one router, with the experimenter's dashboard")
    sv.add_argument("--participants", type=lambda t: [pid(x.strip()) for x in t.split(",") if x.strip()], required=True,
                    metavar="P01,P02,...", help="the participants (each its own session, token and recording)")
    sv.add_argument("--folder", type=Path, default=DEFAULT_FOLDER, help=f"the study folder (default {DEFAULT_FOLDER})")
    sv.add_argument("--seed", type=seed_arg, default=0, help="the study's seed")
    sv.add_argument("--study", type=Path, metavar="FILE", help="the study's protocol file (as for study run)")
    sv.add_argument("--attention", choices=("scheduled", "page"), default="scheduled", help="as for study run")
    sv.add_argument("--web-host", default="127.0.0.1", help="address of every page (default 127.0.0.1)")
    sv.add_argument("--dashboard-port", type=port_number, default=0, help="port of the dashboard (default 0: any free one)")
    sv.add_argument("--router", type=endpoint, help=f"endpoint of the study's router (default: {EMBEDDED_ROUTER})")
    a = ss.add_parser("analyze", help="the study's analysis of a folder: live AUC, continuation in simulation, t tests, figures")
    a.add_argument("folder", type=existing_dir)
    a.add_argument("--runs", type=runs_arg, default=RUNS, help=f"simulated continuations per participant (default {RUNS})")
    a.add_argument("--to-episode", type=positive_int, default=CONTINUE_TO,
                   help=f"continue each learner in simulation to this episode count (default {CONTINUE_TO})")
    a.add_argument("--teacher", choices=TEACHERS, default=DEFAULT_READING[0],
                   help=f"the continuation's teacher: none (nobody watches), oracle (the simulation experiment's) or self "
                        f"(the participant's own traits, a person's measured); default {DEFAULT_READING[0]}")
    a.add_argument("--attention", choices=ATTENTIONS,
                   help=f"when the continuation's teacher watches from episode {EPISODES}: {', '.join(ATTENTIONS)} "
                        f"(study: the study's alternation repeated); default {DEFAULT_READING[1]} with a teacher, never without")
    a.add_argument("--seed", type=seed_arg, help="seed of the continuations (default: each recording's own)")
    a.add_argument("--out", type=output_dir, default=Path("results/study"), help="folder for the results (default results/study)")
    g = ss.add_parser("readings", help="every reading of the study's continuation on one folder, beside the paper")
    g.add_argument("folder", type=existing_dir)
    g.add_argument("--runs", type=runs_arg, default=RUNS, help=f"simulated continuations per participant (default {RUNS})")
    g.add_argument("--to-episode", type=positive_int, default=CONTINUE_TO,
                   help=f"continue each learner in simulation to this episode count (default {CONTINUE_TO})")
    g.add_argument("--seed", type=seed_arg, help="seed of the continuations (default: each recording's own)")
    g.add_argument("--out", type=output_dir, default=Path("results/study"),
                   help="folder for readings.json and readings.md (default results/study)")
    return {"study": st, "run": r, "survey": v, "simulate": m, "serve": sv, "analyze": a, "readings": g}


def run(name: str, args, parsers) -> int:
    from amps.study.run import run_participant, serve_survey, simulate  # lazy: Zenoh and aiohttp, only here

    router = (getattr(args, "router", None) or free_router()) if args.study_command in ("run", "simulate", "serve") else None
    match args.study_command:
        case "serve":
            from amps.study.serve import serve_study  # lazy: as above

            flags = ["--attention", args.attention, "--web-host", args.web_host]
            if args.study is not None:
                flags += ["--study", str(args.study)]
            return serve_study(args.folder, args.participants, args.seed, router, flags, args.web_host, args.dashboard_port)
        case "run":
            if (args.connect is None) != (args.credentials is None):
                raise ConfigError("--connect and --credentials go together (the router's, and the session's keys)")
            if args.connect is not None and args.router is not None:
                raise ConfigError("--router (an embedded one) or --connect (another's), not both")
            settings = {k: getattr(args, k) for k in ("feedback_window", "step_delay", "away_pace") if getattr(args, k) is not None}
            study = None
            if args.study is not None:
                from amps.study.studyfile import load as load_study  # lazy: only with a study file

                if settings:
                    raise ConfigError(f"{', '.join('--' + k.replace('_', '-') for k in settings)}: --study {args.study} sets "
                                      "the protocol's settings (change them in the file)")
                study = load_study(args.study)
                settings = study.settings()
            web = ["--web-host", args.web_host] + (["--web-port", str(args.web_port)] if args.web_port is not None else [])
            return run_participant(args.folder, args.participant, args.algorithm, args.seed, router, web, args.web_host,
                                   args.survey_port, args.restart, attention=args.attention, study=study,
                                   connect=args.connect, credentials=args.credentials, **settings)
        case "survey":
            return serve_survey(args.folder, args.participant, args.web_host, args.web_port)
        case "simulate":
            return simulate(args.folder, args.participants, args.seed, router, args.restart)
    from amps.study.analyze import analyze, readings, readings_markdown, summary_markdown, write  # lazy: the replay modules

    if args.study_command == "readings":
        doc = readings(args.folder, args.runs, args.to_episode, args.seed)
        for line in doc["problems"]:
            print(f"amps study readings: {line}", file=sys.stderr)
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "readings.json").write_text(json.dumps(doc, indent=1))
        (args.out / "readings.md").write_text(readings_markdown(doc))
        print(readings_markdown(doc))
        print(f"wrote {args.out / 'readings.json'}, {args.out / 'readings.md'}")
        return 0
    doc = analyze(args.folder, args.runs, args.to_episode, args.teacher, args.seed, args.attention)
    for line in doc["problems"]:
        print(f"amps study analyze: {line}", file=sys.stderr)
    paths = write(doc, args.out)
    print(summary_markdown(doc))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
