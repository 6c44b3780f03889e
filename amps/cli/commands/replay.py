"""`amps replay verify|play`: a recording re-driven bit for bit (or as a counterfactual), or played onto the bus."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from amps.cli.commands.common import given, refuse, write_json
from amps.cli.commands.recordings import parent_of, read_recording
from amps.core.errors import ConfigError
from amps.core.shaping import ALGORITHMS
from amps.engine.flags import Parser, add_bus_flags, non_negative_int, output_file, positive_float, seconds, session_id
from amps.engine.nodes import SENSOR_SETTINGS as SENSOR_FLAGS
from amps.engine.topology import SERVICES
from amps.replay.counterfactual import counterfactual
from amps.replay.verify import verify_recording
from amps.schemas.messages import LaneObservation, LaneTransition, SessionConfig

PLAY_WAIT = 30.0
"""Seconds `replay play --wait-for` waits for the named services (--wait-timeout)."""


def _replace_help() -> str:
    return ("counterfactual: change a session setting, FIELD=VALUE, e.g. attention=noisy or confidence=0.8; "
            "repeat it or join several with commas (attention=noisy,false_negative=0.3)")


def add(name: str, p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The subcommands of `amps replay` and their flags."""
    r = p
    rs = r.add_subparsers(dest="replay_command", required=True, parser_class=Parser)
    v = rs.add_parser("verify", help="re-drive a fresh learner from the recorded inputs and check every output")
    v.add_argument("recording", type=Path)
    v.add_argument("--session", help="which session of the file (if it holds several)")
    v.add_argument("--algorithm", choices=ALGORITHMS, help="counterfactual: re-drive with another algorithm")
    v.add_argument("--replace", action="append", default=[], metavar="FIELD=VALUE[,FIELD=VALUE]", help=_replace_help())
    v.add_argument("--parent", type=Path, metavar="PATH", help="a resumed session's parent recording, if it moved")
    v.add_argument("--json", type=output_file(), help="write the verdict or the counterfactual report here")
    pl = rs.add_parser("play", help="publish a recording onto the bus in recorded order")
    pl.add_argument("recording", type=Path)
    g = pl.add_mutually_exclusive_group()
    g.add_argument("--rate", type=positive_float, default=1.0, help="speed factor on the recorded timing (default 1)")
    g.add_argument("--as-fast-as-possible", action="store_true")
    pl.add_argument("--topics", nargs="+", default=[], metavar="PATTERN", help="only keys matching, e.g. 'learner/*'")
    pl.add_argument("--start-episode", type=non_negative_int, default=0, help="skip the episodes before this one")
    pl.add_argument("--session", dest="new_session", type=session_id, metavar="NEW_ID", help="publish under another session id")
    pl.add_argument("--loop", action="store_true", help="start again at the end, until interrupted")
    pl.add_argument("--wait-for", default="", metavar="SERVICES", help="comma list of services to wait for first, e.g. recorder (or watch: an `amps watch`)")
    pl.add_argument("--wait-timeout", type=seconds, help=f"seconds to wait for --wait-for (default {PLAY_WAIT:g})")
    pl.add_argument("--require-listener", action="store_true",
                    help="exit 1 if no subscriber heard any message (default: say so and exit 0)")
    add_bus_flags(pl)
    return {"replay": r, "verify": v, "play": pl}


def check_play(p: argparse.ArgumentParser, args) -> None:
    wait = [w for w in args.wait_for.split(",") if w]

    known = (*SERVICES, "watch")  # `amps watch` declares itself too
    unknown = [w for w in wait if w not in known]
    if unknown:
        p.error(f"--wait-for {','.join(unknown)}: not a service; choose from {', '.join(known)}")
    if not wait:
        refuse(p, given(args, "wait_timeout"), "goes with --wait-for")
    if args.loop:
        refuse(p, given(args, "require_listener"), "--loop plays until interrupted: check for a listener without it")


REPLACEABLE = ("algorithm", "schedule", "seed", "alpha", "gamma", "tau", "tau_decay", "confidence", "unseen_prob",
               "feedback_prob", "accuracy", "confusion", "attention", *SENSOR_FLAGS)
"""Settings a counterfactual may change: what decides and what the simulated sources do. The table,
the episodes, the session and run are what was recorded."""


def replacements(items: list[str]) -> dict:
    """--replace FIELD=VALUE items (repeated, or joined by commas) as typed config changes."""

    parts: list[str] = []
    for item in items:
        for piece in item.split(","):
            if "=" in piece or not parts:
                parts.append(piece)
            else:  # a comma inside a value, as in schedule=0-9,30-39
                parts[-1] += "," + piece
    out = {}
    for part in parts:
        name, sep, value = part.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or not value.strip():
            raise ConfigError(f"--replace takes FIELD=VALUE, got {part!r}")
        if name not in REPLACEABLE:
            raise ConfigError(f"--replace {name}: not a setting a counterfactual can change; choose from {', '.join(REPLACEABLE)}")
        if name in out:
            raise ConfigError(f"--replace {name} is given twice")
        kind = type(getattr(SessionConfig(), name))
        try:
            out[name] = kind(value.strip())
        except ValueError:
            raise ConfigError(f"--replace {name}: expected a {kind.__name__}, got {value!r}") from None
    return out


def cmd_play(args) -> int:
    from amps.engine.bus import config_from_args  # lazy: Zenoh, only for bus commands
    from amps.replay.play import play, select  # lazy: Zenoh, only for bus commands

    rec = read_recording(args.recording)

    episodes = max((m.header.episode for m in rec.of(LaneObservation, LaneTransition)), default=-1)
    if args.start_episode > episodes:
        raise ConfigError(f"--start-episode {args.start_episode}: the recording holds episodes 0..{episodes}")
    entries = select(rec, args.topics, args.start_episode)
    if not entries:
        raise ConfigError("no recorded message matches --topics/--start-episode")
    rate = None if args.as_fast_as_possible else args.rate
    wait = [w for w in args.wait_for.split(",") if w]
    n, heard = play(entries, config_from_args(args), rate, args.new_session, args.loop, wait, args.wait_timeout or PLAY_WAIT)
    if not heard:
        print(f"published {n} messages, but no subscriber heard any of them", file=sys.stderr)
        return 1 if args.require_listener else 0
    print(f"published {n} messages")
    return 0


INCOMPLETE = 3
"""`replay verify`'s exit code for a recording identical for what it holds but short of its
session's end (a cut file, a killed or stopped session, a file of no steps): what it lacks was not
checked, so it is not 0 (identical, the whole session) nor 1 (a divergence)."""


def cmd_verify(args) -> int:
    rec = read_recording(args.recording)
    parent = parent_of(rec, args.session, args.parent)
    changes = replacements(args.replace)
    if args.algorithm:
        if "algorithm" in changes:
            raise ConfigError("--algorithm and --replace algorithm=...: give the algorithm once")
        changes["algorithm"] = args.algorithm

    if changes:
        return counterfactual_report(rec, changes, args.session, parent, args.json)
    if rec.contested:  # which of two messages the session used cannot be told: nothing to compare against
        sid = rec.session(args.session).config.session
        if args.json:
            write_json(args.json, {"identical": False, "contested": rec.contested})
        print(f"session {sid}: contested: {len(rec.contested)} sequence number(s) recorded twice with different content, "
              f"first {rec.contested[0]}: which one the session used cannot be told")
        return 1
    t0 = time.perf_counter()
    s, v = verify_recording(rec, args.session, parent)
    dt = time.perf_counter() - t0
    if args.json:
        write_json(args.json, {"identical": v.identical, "bit_for_bit": v.bit_for_bit, "comparison": v.comparison or None,
                               "made_on": s.made_on, "lanes": v.lanes, "steps": v.steps, "checkpoints": v.checkpoints,
                               "checked": v.checked, "seconds": dt, "complete": v.complete,
                               "incomplete_from": v.incomplete_from, "recovered": v.recovered or None, "left_out": s.bad,
                               "divergence": v.divergence.__dict__ if v.divergence else None})
    if v.identical:
        print(v.line() + (f"; {s.bad} lane messages left out (arrays that disagree with their lanes)" if s.bad else "")
              + f" (verified in {dt:.3f} s)")
        return 0 if v.complete else INCOMPLETE
    print(f"session {v.session}: {v.divergence.line()}")
    return 1


def counterfactual_report(rec, changes: dict, session: str | None, parent, json_path: Path | None) -> int:
    c = counterfactual(rec, changes, session, parent).summary()
    many = c["lanes"] > 1
    where = "never" if c["diverged_at"] is None else f"at episode {c['diverged_at'][0]}, step {c['diverged_at'][1]}" + (
        f" (lane{'s' * (len(c['diverged_lanes']) > 1)} {', '.join(map(str, c['diverged_lanes']))})" if many else "")
    print(f"counterfactual {', '.join(f'{k}={v}' for k, v in changes.items())}: {c['decisions_differ']} decisions "
          f"differ before the trajectory changes; the trajectory changes {where}")
    for d in c["first_decisions_differ"][:10]:
        lane = f" lane {d['lane']}" if many else ""
        print(f"  episode {d['episode']} step {d['step']}{lane}: {difference(d['recorded'], d['counterfactual'])}")
    over = f" and {c['lanes']} lanes (the mean return over them)" if many else ""
    print(f"  over {c['compared_episodes']} episodes{over}: AUC recorded {c['recorded_auc']:.1f} -> counterfactual "
          f"{c['auc']:.1f}; cups dropped {c['recorded_dropped']} -> {c['dropped']} (continued with the oracle after the change)"
          + (f"; the recording ends after episode {c['compared_episodes'] - 1}, so both cover episodes "
             f"0..{c['compared_episodes'] - 1}" if c["compared_episodes"] < c["configured_episodes"] else ""))
    if json_path:
        write_json(json_path, c)
    return 0


def difference(recorded: dict, counterfactual: dict) -> str:
    """What differs between two decisions, and only that."""
    out = []
    if recorded["candidates"] != counterfactual["candidates"]:
        out.append(f"candidates {recorded['candidates']} -> {counterfactual['candidates']}")
    if recorded["probs"] != counterfactual["probs"]:
        out.append("probabilities " + ", ".join(f"{a}: {p:.4g} -> {q:.4g}" for a, p, q in
                                                zip(("north", "south", "east", "west", "end"), recorded["probs"],
                                                    counterfactual["probs"]) if p != q))
    out.append(f"action {recorded['action']}" + (f" -> {counterfactual['action']}"
                                                   if recorded["action"] != counterfactual["action"] else " (same)"))
    return "; ".join(out)


def run(name: str, args, parsers) -> int:
    if args.replay_command == "play":
        check_play(parsers["play"], args)
        return cmd_play(args)
    return cmd_verify(args)
