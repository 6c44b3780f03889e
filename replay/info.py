"""`amps info`: what a recording holds."""

from __future__ import annotations

from collections import Counter
from typing import Any

import msgspec
import numpy as np

from amps.core.ieeemath import describe as describe_machine
from amps.engine.cores import conditions_of
from amps.engine.nodes import SENSOR_SETTINGS, lane_count
from amps.engine.storage import PLATFORM_RECORD, Recording
from amps.schemas.messages import SCHEMA_VERSION, LaneEpisodeEnd, LaneFeedback, LaneTransition, SessionEnd


def describe(rec: Recording) -> dict[str, Any]:
    """A JSON-ready summary of a recording."""
    topics = Counter(e.topic for e in rec.entries)
    sessions = []
    for sid, start in rec.sessions.items():
        mine = [e.msg for e in rec.entries if e.msg.header.session == sid]
        fb = Counter(v for m in mine if isinstance(m, LaneFeedback) for v in m.value)
        cfg = start.config
        ends = {m.header.episode: m for m in reversed(mine) if isinstance(m, LaneEpisodeEnd)
                and cfg.first_episode <= m.header.episode < cfg.episodes}  # one per episode, the first
        per = np.array([ends[e].ret for e in sorted(ends)]).T.sum(axis=1) if ends else np.zeros(lane_count(cfg))  # AUC per lane
        times = [e.log_time for e in rec.entries if e.msg.header.session == sid]
        sessions.append({
            "session": sid, "algorithm": cfg.algorithm, "schedule": cfg.schedule, "seed": cfg.seed, "run": cfg.run,
            "attention": cfg.attention, "teacher": cfg.teacher,
            "sensor": ({f: getattr(cfg, f) for f in SENSOR_SETTINGS} if cfg.attention != "scheduled" else None),
            "episodes_configured": cfg.episodes, "episodes_recorded": len(ends),
            "steps": sum(len(m.lanes) for m in mine if isinstance(m, LaneTransition)),
            "auc": float(per.mean()), "cups_dropped": int(sum(sum(m.dropped) for m in ends.values())),
            "feedback": {"positive": fb[1], "negative": fb[-1], "none": fb[0]},
            "ended": any(isinstance(m, SessionEnd) for m in mine),
            "duration_s": (max(times) - min(times)) / 1e9 if times else 0.0,
            "parent_recording": start.parent_recording, "parent_episode": start.parent_episode,
            "versions": start.versions, "config": msgspec.to_builtins(cfg), "logins": start.logins,
            "lanes": lane_count(cfg), "conditions": [c.name for c in conditions_of(cfg)], "runs": cfg.runs,
            "auc_per_condition": {c.name: float(per[i * cfg.runs:(i + 1) * cfg.runs].mean()) for i, c in enumerate(conditions_of(cfg))},
        })
    return {
        "path": str(rec.path), "bytes": rec.total_bytes, "messages": len(rec.entries),
        "format_version": rec.format_version, "schema_version": rec.schema_version,
        "converted": sum(e.upgraded for e in rec.entries),
        "finished_cleanly": rec.finished, "complete": rec.complete, "truncated": rec.truncated,
        "recovered_bytes": rec.recovered_bytes, "bad_messages": rec.bad_messages, "strays": rec.strays,
        "contested": rec.contested, "foreign": rec.foreign, "warnings": rec.warnings, "made_on": rec.metadata.get(PLATFORM_RECORD, {}),
        "topics": dict(sorted(topics.items())), "sessions": sessions,
    }


def render(doc: dict[str, Any]) -> str:
    """The human-readable form of `describe`."""
    lines = [f"{doc['path']}: {doc['messages']:,} messages, {doc['bytes']:,} bytes, format {doc['format_version']}, "
             f"schema {doc['schema_version']}, "
             + ("finished cleanly" if doc["finished_cleanly"] else "NOT finished cleanly")
             + ("" if doc["complete"] or not doc["finished_cleanly"] else " (recorder reports it incomplete)")]
    lines.append(f"  made on {describe_machine(doc['made_on'])}")
    if doc["converted"]:
        lines.append(f"  schema {doc['schema_version']}: {doc['converted']:,} messages converted on read to today's form "
                     f"(schema {SCHEMA_VERSION}), listed under today's topics")
    if doc["truncated"]:
        lines.append(f"  recovered {doc['recovered_bytes']:,} of {doc['bytes']:,} bytes")
    if doc["foreign"]:
        lines.append(f"  and {doc['foreign']:,} messages on channels outside amps/ (another tool's, e.g. an export's Foxglove "
                     "channels): not read")
    if doc["strays"]:
        lines.append(f"  left out {doc['strays']:,} stray messages (another login's, copies, past a publisher's count)")
    if doc["contested"]:
        lines.append(f"  CONTESTED: {len(doc['contested'])} sequence number(s) recorded twice with different content, "
                     f"first {doc['contested'][0]} (replay verify fails on it)")
    for s in doc["sessions"]:
        fb = s["feedback"]
        if s["lanes"] > 1:
            lines.append(f"session {s['session']}: {s['lanes']} lanes, {len(s['conditions'])} condition{'s' * (len(s['conditions']) != 1)} x {s['runs']} runs "
                         f"(from run {s['run']}), seed {s['seed']}, attention {s['attention']}")
            lines.append("  mean AUC per condition: " + ", ".join(f"{k} {v:.1f}" for k, v in s["auc_per_condition"].items()))
            lines.append(f"  episodes {s['episodes_recorded']} of {s['episodes_configured']}, lane-steps {s['steps']:,}, "
                         f"cups dropped {s['cups_dropped']} over the lanes, duration {s['duration_s']:.2f} s"
                         + ("" if s["ended"] else ", no session end"))
            lines.append(f"  feedback: {fb['positive']} good, {fb['negative']} bad, {fb['none']} none")
            continue
        lines += [
            f"session {s['session']}: {s['algorithm']} on {s['schedule']}, seed {s['seed']}, run {s['run']}, "
            f"attention {s['attention']}"
            + (" (" + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in s["sensor"].items()) + ")" if s["sensor"] else "")
            + f", teacher {s['teacher']}",
            f"  episodes {s['episodes_recorded']} of {s['episodes_configured']}, steps {s['steps']}, "
            f"AUC {s['auc']:.1f}, cups dropped {s['cups_dropped']}, duration {s['duration_s']:.2f} s"
            + ("" if s["ended"] else ", no session end"),
            f"  feedback: {fb['positive']} good, {fb['negative']} bad, {fb['none']} none",
        ]
        if s["logins"]:
            lines.append("  logins (Zenoh session ids): " + ", ".join(f"{k} {v[:8]}" for k, v in sorted(s["logins"].items())))
        if s["parent_recording"]:
            lines.append(f"  resumed from {s['parent_recording']} at episode {s['parent_episode']} (parent recording)")
    lines.append("  messages per topic:")
    width = max((len(t) for t in doc["topics"]), default=0)
    lines += [f"    {t:<{width}}  {n:>7,}" for t, n in doc["topics"].items()]
    return "\n".join(lines)
