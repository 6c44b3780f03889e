"""`amps resume`: continue a recorded learner from any episode, in simulation or live on the bus."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from amps.attention import attended_episodes
from amps.lockstep import checkpoint_state, learner_config_of, oracle_of, table_of
from amps.simulation import Condition, SimConfig, SimResult, simulate
from replay.recording import Recording, RecordingError, read
from replay.steps import session_of
from schemas.messages import Checkpoint, SessionConfig


def checkpoint_before(rec: Recording | str | Path, episode: int, session: str | None = None) -> Checkpoint:
    """The learner checkpoint taken at the end of episode `episode - 1`."""
    rec = rec if isinstance(rec, Recording) else read(rec)
    sid = session_of(rec, session).config.session
    cps = {m.header.episode: m for m in rec.of(Checkpoint) if m.header.session == sid}
    if episode - 1 not in cps:
        have = f"episodes 0..{max(cps)}" if cps else "none"
        raise RecordingError(f"{rec.path}: no checkpoint at the end of episode {episode - 1} (checkpoints: {have})")
    return cps[episode - 1]


def resume(rec: Recording, from_episode: int, episodes: int, runs: int, schedule: str | None = None,
           seed: int | None = None, session: str | None = None, progress: bool = False) -> tuple[dict[str, Any], SimResult]:
    """R simulated runs continuing the recorded learner from the start of `from_episode` to `episodes`."""
    start = session_of(rec, session)
    cfg = start.config
    if from_episode < 1:
        raise RecordingError("--from-episode must be at least 1 (episode 0 starts from a fresh learner: use amps experiment)")
    if episodes <= from_episode:
        raise RecordingError(f"--episodes {episodes} must be greater than --from-episode {from_episode}")
    cp = checkpoint_before(rec, from_episode, cfg.session)
    schedule = schedule or cfg.schedule
    sim = SimConfig(seed=cfg.seed if seed is None else seed, episodes=episodes, table=table_of(cfg),
                    oracle=oracle_of(cfg), learner=learner_config_of(cfg))
    result = simulate([Condition(cfg.algorithm, schedule)], range(runs), sim, progress=progress,
                      learner_state=checkpoint_state(cp), first_episode=from_episode)
    ends = rec.episode_ends(cfg.session)
    recorded = [m.ret for m in ends if m.header.episode < from_episode]
    auc = result.returns.sum(axis=1)
    unattended = ~result.attended
    doc = {
        "recording": str(rec.path), "session": cfg.session, "algorithm": cfg.algorithm,
        "recorded_schedule": cfg.schedule, "schedule": schedule, "seed": sim.seed, "runs": runs,
        "from_episode": from_episode, "episodes": episodes, "recorded_returns": recorded,
        "recorded_attended": attended_episodes(cfg.schedule, from_episode).tolist(),
        "attended": result.attended[0].tolist(), "returns": result.returns.tolist(),
        "mean_return": result.returns.mean(axis=0).tolist(),
        "auc_continuation_mean": float(auc.mean()), "auc_continuation_sd": float(auc.std(ddof=1)) if runs > 1 else None,
        "dropped_unattended_mean": float((result.dropped & unattended).sum(axis=1).mean()),
        "checkpoint": {"episode": cp.header.episode, "tau": cp.tau, "next_episode": cp.next_episode},
    }
    return doc, result


def live_config(rec: Recording, from_episode: int, episodes: int, schedule: str | None, seed: int | None,
                new_session: str | None, session: str | None = None) -> SessionConfig:
    """The config of a live session that continues the recording on the bus."""
    cfg = session_of(rec, session).config
    checkpoint_before(rec, from_episode, cfg.session)  # fail early, with the clear message
    return msgspec.structs.replace(
        cfg, session=new_session or f"{cfg.session}-from{from_episode}", episodes=episodes,
        schedule=schedule or cfg.schedule, seed=cfg.seed if seed is None else seed,
        first_episode=from_episode, parent_recording=str(Path(rec.path).resolve()),
    )


def plot_resume(doc: dict[str, Any], path: str | Path) -> Path:
    """Recorded returns, then the simulated continuation's mean and 95% band, on one axis."""
    from amps.plots import COLORS, _pyplot, mean_band, save, shade_attended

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
