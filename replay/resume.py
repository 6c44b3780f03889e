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
from amps.engine.cores import conditions_of, warm_lanes
from amps.engine.nodes import continuation, lane_count, learner_config_of, learner_state, oracle_of, sensor_of, table_of
from amps.engine.storage import Recording, RecordingError, read_parent
from amps.lab.plots import COLORS, _pyplot, mean_band, save, shade_attended
from amps.replay.verify import proven_checkpoints
from amps.schemas.messages import LaneCheckpoint, SessionConfig


def resume(rec: Recording, from_episode: int, episodes: int, runs: int, schedule: str | None = None,
           seed: int | None = None, session: str | None = None, progress: bool = False,
           parent: Recording | None = None, oracle: OracleConfig | None = None, lane: int = 0) -> tuple[dict[str, Any], SimResult]:
    """R simulated continuations of lane `lane` of the recorded learner (the one lane of a session of
    one) from the start of `from_episode` to `episodes`.

    Everything the recording's config says of the lane carries over: algorithm, schedule, sensor
    (brought to its state at `from_episode` with the lane's recorded true attention), oracle, table
    and learner; the continuations draw the random numbers of runs r, r+1, ..., r+R-1 where r is the
    lane's run, so continuation 0 on the recorded settings is exactly the rest of the recorded lane.
    `schedule`, `seed` and `oracle` (the continuation's simulated teacher) override the recorded
    ones; the document names what was overridden. The checkpoint is the one the whole recording
    proves (every lane recomputed)."""
    start = rec.session(session)
    cfg = start.config
    n = lane_count(cfg)
    if not 0 <= lane < n:
        raise RecordingError(f"{rec.path}: --lane {lane}: the session has lanes 0..{n - 1}")
    if from_episode < 1:
        raise RecordingError("--from-episode must be at least 1 (episode 0 starts from a fresh learner: use amps experiment)")
    if episodes <= from_episode:
        raise RecordingError(f"--episodes {episodes} must be greater than --from-episode {from_episode}")
    cp = proven_checkpoint(rec, from_episode, cfg.session, parent)
    c = conditions_of(cfg)[lane // cfg.runs]
    run = cfg.run + lane % cfg.runs
    recorded_as = {"schedule": c.schedule, "seed": cfg.seed}
    overridden = {k: v for k, v in (("schedule", schedule), ("seed", seed)) if v is not None and v != recorded_as[k]}
    if oracle is not None and oracle != oracle_of(cfg):
        overridden["oracle"] = dataclasses.asdict(oracle)
    schedule = schedule or c.schedule
    sim = SimConfig(seed=cfg.seed if seed is None else seed, episodes=episodes, table=table_of(cfg),
                    oracle=oracle or oracle_of(cfg), learner=learner_config_of(cfg))
    history = rec.sensor_history(from_episode, cfg.session, parent)  # a noisy sensor's, up the chain of parents
    state = {k: v[lane:lane + 1] for k, v in learner_state(cp, n).items()}
    run_ids = range(run, run + runs)
    result = simulate([Condition(c.algorithm, schedule, sensor_of(cfg))], run_ids, sim, progress=progress,
                      learner_state=state, first_episode=from_episode, warm=lambda tracker: warm_lanes(tracker, history, lane))
    recorded = [m.ret[m.lanes.index(lane)] for m in rec.episode_ends(cfg.session) if m.header.episode < from_episode and lane in m.lanes]
    auc = result.returns.sum(axis=1)
    unattended = ~result.attended
    doc = {
        "recording": str(rec.path), "session": cfg.session, "lane": lane, "algorithm": c.algorithm, "run": run,
        "recorded_schedule": c.schedule, "schedule": schedule, "seed": sim.seed, "runs": runs,
        "run_ids": list(run_ids), "attention": cfg.attention, "sensor": msgspec.to_builtins(sensor_of(cfg)),
        "overridden": overridden,
        "from_episode": from_episode, "episodes": episodes, "recorded_returns": recorded,
        "recorded_attended": attended_episodes(c.schedule, from_episode).tolist(),
        "attended": result.attended[0].tolist(), "returns": result.returns.tolist(),
        "mean_return": result.returns.mean(axis=0).tolist(),
        "auc_continuation_mean": float(auc.mean()), "auc_continuation_sd": float(auc.std(ddof=1)) if runs > 1 else None,
        "dropped_unattended_mean": float((result.dropped & unattended).sum(axis=1).mean()),
        "checkpoint": {"episode": cp.header.episode, "tau": cp.tau[lane], "next_episode": cp.next_episode},
    }
    return doc, result


def proven_episodes(rec: Recording, session: str | None = None, parent: Recording | None = None) -> list[int]:
    """The episodes whose checkpoint the recording proves (one lane or many): recomputed from the
    recorded inputs bit for bit before the first divergence, of an episode the recording played to
    its end. A continuation (resume, crash recovery, the study) starts from one of them only; a
    checkpoint forged or stray on the bus is never one."""
    start = rec.session(session)
    if parent is None and start.config.first_episode > 0:
        parent = read_parent(rec, start)
    return proven_checkpoints(rec, start.config.session, parent)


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
