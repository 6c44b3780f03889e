"""`amps resume`: continue a recorded learner from any episode, in simulation or live on the bus."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from amps.core.attention.schedules import attended_episodes
from amps.core.simulation import Condition, SimConfig, SimResult, simulate
from amps.core.teacher import OracleConfig
from amps.engine.nodes import continuation, lane_count, learner_config_of, learner_state, oracle_of, sensor_of, table_of
from amps.engine.storage import Recording, RecordingError, read_parent
from amps.lab.plots import COLORS, _pyplot, mean_band, save, shade_attended
from amps.replay.lanes import lane_steps, verify_lanes
from amps.replay.verify import proven_checkpoints
from amps.schemas.messages import LaneCheckpoint, SessionConfig


def resume(rec: Recording, from_episode: int, episodes: int, runs: int, schedule: str | None = None,
           seed: int | None = None, session: str | None = None, progress: bool = False,
           parent: Recording | None = None, proven: bool = False,
           oracle: OracleConfig | None = None) -> tuple[dict[str, Any], SimResult]:
    """R simulated continuations of the recorded learner from the start of `from_episode` to `episodes`.

    Everything the recording's config says carries over: algorithm, schedule, sensor (brought to
    its state at `from_episode` with the recorded true attention), oracle, table and learner; the
    continuations draw the random numbers of runs r, r+1, ..., r+R-1 where r is the recorded run,
    so continuation 0 on the recorded settings is exactly the rest of the recorded session.
    `schedule`, `seed` and `oracle` (the continuation's simulated teacher) override the recorded
    ones; the document names what was overridden."""
    start = rec.session(session)
    cfg = start.config
    if from_episode < 1:
        raise RecordingError("--from-episode must be at least 1 (episode 0 starts from a fresh learner: use amps experiment)")
    if episodes <= from_episode:
        raise RecordingError(f"--episodes {episodes} must be greater than --from-episode {from_episode}")
    # (`proven`: the caller proved it on the recording this one is a view of, a lane of many)
    cp = rec.checkpoint_before(from_episode, cfg.session) if proven else proven_checkpoint(rec, from_episode, cfg.session, parent)
    overridden = {k: v for k, v in (("schedule", schedule), ("seed", seed)) if v is not None and v != getattr(cfg, k)}
    if oracle is not None and oracle != oracle_of(cfg):
        overridden["oracle"] = dataclasses.asdict(oracle)
    schedule = schedule or cfg.schedule
    sim = SimConfig(seed=cfg.seed if seed is None else seed, episodes=episodes, table=table_of(cfg),
                    oracle=oracle or oracle_of(cfg), learner=learner_config_of(cfg))
    truth = rec.true_attention(from_episode, cfg.session, parent)  # a noisy sensor's history, up the chain of parents
    run_ids = range(cfg.run, cfg.run + runs)
    result = simulate([Condition(cfg.algorithm, schedule, sensor_of(cfg))], run_ids, sim, progress=progress,
                      learner_state=learner_state(cp), first_episode=from_episode,
                      warm=lambda tracker: tracker.warm(*truth))
    recorded = [m.ret[0] for m in rec.episode_ends(cfg.session) if m.header.episode < from_episode]
    auc = result.returns.sum(axis=1)
    unattended = ~result.attended
    doc = {
        "recording": str(rec.path), "session": cfg.session, "algorithm": cfg.algorithm, "run": cfg.run,
        "recorded_schedule": cfg.schedule, "schedule": schedule, "seed": sim.seed, "runs": runs,
        "run_ids": list(run_ids), "attention": cfg.attention, "sensor": msgspec.to_builtins(sensor_of(cfg)),
        "overridden": overridden,
        "from_episode": from_episode, "episodes": episodes, "recorded_returns": recorded,
        "recorded_attended": attended_episodes(cfg.schedule, from_episode).tolist(),
        "attended": result.attended[0].tolist(), "returns": result.returns.tolist(),
        "mean_return": result.returns.mean(axis=0).tolist(),
        "auc_continuation_mean": float(auc.mean()), "auc_continuation_sd": float(auc.std(ddof=1)) if runs > 1 else None,
        "dropped_unattended_mean": float((result.dropped & unattended).sum(axis=1).mean()),
        "checkpoint": {"episode": cp.header.episode, "tau": cp.tau[0], "next_episode": cp.next_episode},
    }
    return doc, result


def proven_episodes(rec: Recording, session: str | None = None, parent: Recording | None = None) -> list[int]:
    """The episodes whose checkpoint the recording proves (one lane or many): recomputed from the
    recorded inputs bit for bit before the first divergence, of an episode the recording played to
    its end. A continuation (resume, crash recovery, the study) starts from one of them only; a
    checkpoint forged or stray on the bus is never one."""
    start = rec.session(session)
    cfg = start.config
    if parent is None and cfg.first_episode > 0:
        parent = read_parent(rec, start)
    if lane_count(cfg) == 1:
        return proven_checkpoints(rec, cfg.session, parent)
    v = verify_lanes(lane_steps(rec, cfg.session), parent)
    upto = v.divergence["episode"] if v.divergence else float("inf")
    ends = {m.header.episode for m in rec.episode_ends(cfg.session)}
    return sorted(e for e in rec.checkpoints(cfg.session) if e in ends and e < upto)


def proven_checkpoint(rec: Recording, from_episode: int, session: str | None = None,
                      parent: Recording | None = None) -> LaneCheckpoint:
    """The checkpoint a continuation from `from_episode` starts from, once the recording proves it
    (proven_episodes); RecordingError naming it otherwise."""
    cfg = rec.session(session).config
    cp = rec.checkpoint_before(from_episode, cfg.session)
    if from_episode - 1 not in proven_episodes(rec, cfg.session, parent):
        raise RecordingError(f"{rec.path}: the checkpoint of episode {from_episode - 1} is not the one this session's "
                             "learner made: recomputed from the recorded inputs it differs, or the recording never played "
                             "that episode to its end (amps replay verify names where)")
    return cp


def live_config(rec: Recording, from_episode: int, episodes: int, schedule: str | None, seed: int | None,
                new_session: str | None, session: str | None = None, **oracle) -> SessionConfig:
    """The config of a live session that continues the recording on the bus: the recorded config
    (algorithm, run, sensor, oracle, table, learner) with the new session id, episode range and
    parent; `schedule`, `seed` and `oracle` settings override."""
    start = rec.session(session)
    cfg = start.config
    proven_checkpoint(rec, from_episode, cfg.session)  # fail early, with the clear message
    return continuation(cfg, str(Path(rec.path).resolve()), from_episode, start.header.stamp_ns,
                        session=new_session or f"{cfg.session}-from{from_episode}", episodes=episodes,
                        schedule=schedule or cfg.schedule, seed=cfg.seed if seed is None else seed, **oracle)


def plot_resume(doc: dict[str, Any], path: str | Path) -> Path:
    """Recorded returns, then the simulated continuation's mean and 95% band, on one axis."""
    plt = _pyplot()
    n0 = doc["from_episode"]
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    shade_attended(ax, np.array(doc["recorded_attended"] + doc["attended"]))
    ax.plot(np.arange(n0), doc["recorded_returns"], color="0.2", lw=1.4, label=f"recorded ({doc['session']})")
    mean, half = mean_band(np.array(doc["returns"]))
    x = np.arange(n0, doc["episodes"])
    color = COLORS.get(doc["algorithm"], "C0")
    ax.plot(x, mean, color=color, lw=1.6, label=f"simulated continuation, mean of {doc['runs']} runs ({doc['schedule']})")
    ax.fill_between(x, mean - half, mean + half, color=color, alpha=0.25, lw=0)
    ax.axvline(n0 - 0.5, color="0.3", ls="--", lw=1)
    ax.set_xlabel("episode")
    ax.set_ylabel("return")
    ax.set_title(f"{doc['algorithm']} resumed at episode {n0} from {Path(doc['recording']).name}")
    ax.legend(loc="lower right", fontsize=8)
    return save(fig, path)
