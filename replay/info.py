"""`amps info`: what a recording holds."""

from __future__ import annotations

from collections import Counter
from typing import Any

import msgspec

from amps.nodes import SENSOR_FIELDS
from amps.storage import Recording
from amps.schemas.messages import EpisodeEnd, Feedback, SessionEnd, Transition


def describe(rec: Recording) -> dict[str, Any]:
    """A JSON-ready summary of a recording."""
    topics = Counter(e.topic for e in rec.entries)
    sessions = []
    for sid, start in rec.sessions.items():
        mine = [e.msg for e in rec.entries if e.msg.header.session == sid]
        fb = Counter(m.value for m in mine if isinstance(m, Feedback))
        cfg = start.config
        ends = list({m.header.episode: m for m in reversed(mine) if isinstance(m, EpisodeEnd)
                     and cfg.first_episode <= m.header.episode < cfg.episodes}.values())  # one per episode, the first
        times = [e.log_time for e in rec.entries if e.msg.header.session == sid]
        sessions.append({
            "session": sid, "algorithm": cfg.algorithm, "schedule": cfg.schedule, "seed": cfg.seed, "run": cfg.run,
            "attention": cfg.attention, "teacher": cfg.teacher,
            "sensor": ({f: getattr(cfg, f) for f in SENSOR_FIELDS[1:]} if cfg.attention != "scheduled" else None),
            "episodes_configured": cfg.episodes, "episodes_recorded": len(ends),
            "steps": sum(1 for m in mine if isinstance(m, Transition)),
            "auc": float(sum(m.ret for m in ends)), "cups_dropped": sum(int(m.dropped) for m in ends),
            "feedback": {"positive": fb[1], "negative": fb[-1], "none": fb[0]},
            "ended": any(isinstance(m, SessionEnd) for m in mine),
            "duration_s": (max(times) - min(times)) / 1e9 if times else 0.0,
            "parent_recording": start.parent_recording, "parent_episode": start.parent_episode,
            "versions": start.versions, "config": msgspec.to_builtins(cfg),
        })
    return {
        "path": str(rec.path), "bytes": rec.total_bytes, "messages": len(rec.entries),
        "format_version": rec.format_version, "schema_version": rec.schema_version,
        "finished_cleanly": rec.finished, "complete": rec.complete, "truncated": rec.truncated,
        "recovered_bytes": rec.recovered_bytes, "bad_messages": rec.bad_messages, "strays": rec.strays,
        "warnings": rec.warnings,
        "topics": dict(sorted(topics.items())), "sessions": sessions,
    }


def render(doc: dict[str, Any]) -> str:
    """The human-readable form of `describe`."""
    lines = [f"{doc['path']}: {doc['messages']:,} messages, {doc['bytes']:,} bytes, format {doc['format_version']}, "
             + ("finished cleanly" if doc["finished_cleanly"] else "NOT finished cleanly")
             + ("" if doc["complete"] or not doc["finished_cleanly"] else " (recorder reports it incomplete)")]
    if doc["truncated"]:
        lines.append(f"  recovered {doc['recovered_bytes']:,} of {doc['bytes']:,} bytes")
    for s in doc["sessions"]:
        fb = s["feedback"]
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
        if s["parent_recording"]:
            lines.append(f"  resumed from {s['parent_recording']} at episode {s['parent_episode']} (parent recording)")
    lines.append("  messages per topic:")
    width = max((len(t) for t in doc["topics"]), default=0)
    lines += [f"    {t:<{width}}  {n:>7,}" for t, n in doc["topics"].items()]
    return "\n".join(lines)
