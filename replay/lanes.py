"""Many-lane recordings (docs/design.md, "Lanes"): the recorded lanes as arrays, `verify` per lane,
`export` one row per lane-step, and one lane as a session of its own (`resume --lane`).

Verify re-runs the session's lanes with the in-process runner (the same parts in the same order
as the lane cores) from the recorded config, and compares every recorded step of every lane with
it: the first divergence names its lane, condition, run, episode and step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
import pandas as pd

from amps.core.simulation import SimConfig, simulate
from amps.core.tasks.cup import ACTIONS, push
from amps.engine.cores import conditions_of, warm_lanes
from amps.engine.nodes import aligned, checkpoint_of, lane_count, learner_config_of, learner_state, oracle_of, table_of
from amps.engine.storage import PLATFORM_RECORD, Entry, Recording, RecordingError
from amps.replay.verify import provenance
from amps.schemas.messages import (
    Header,
    LaneAction,
    LaneAttention,
    LaneCheckpoint,
    LaneEpisodeEnd,
    LaneFeedback,
    LaneObservation,
    LaneTransition,
    LaneTrueAttention,
    SessionConfig,
    SessionStart,
)


def is_lanes(start: SessionStart) -> bool:
    return lane_count(start.config) > 1


@dataclass
class LaneSteps:
    """Every recorded lane-step as (lanes, episodes, steps) arrays; -1 / NaN / False where none."""

    start: SessionStart
    action: np.ndarray
    candidates: np.ndarray
    feedback: np.ndarray
    perceived: np.ndarray
    truth: np.ndarray
    x: np.ndarray
    y: np.ndarray
    """The cup's cell each push started from (the transitions')."""
    obs_x: np.ndarray
    obs_y: np.ndarray
    """The cell each observation said the cup was in (the observations' own values)."""
    reward: np.ndarray
    next_x: np.ndarray
    next_y: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    fell: np.ndarray
    returns: np.ndarray
    """(lanes, episodes): the recorded return of each episode, NaN where no episode end was recorded."""
    ends: dict[str, np.ndarray] = field(default_factory=dict)
    """(lanes, episodes) of the episode ends' steps, dropped and truncated (-1 where none)."""
    checkpoints: dict[int, LaneCheckpoint] = field(default_factory=dict)
    present: dict[str, np.ndarray] = field(default_factory=dict)
    """Per message kind, (lanes, episodes, steps): whether the recording holds that lane-step."""
    bad: int = 0
    """Lane messages left out: arrays that disagree with their lanes, lanes out of range."""
    made_on: dict[str, str] = field(default_factory=dict)
    """Where the recording was made (its `platform` metadata; empty for files from before it)."""
    truncated_file: bool = False
    """The file was cut (read up to its last good chunk), or the session did not end (killed), or the recorder
    says it is incomplete: what it lacks from its first hole on is where it stops, not a divergence."""

    @property
    def config(self) -> SessionConfig:
        return self.start.config

    def lane_name(self, lane: int) -> str:
        cfg = self.config
        c = conditions_of(cfg)[lane // cfg.runs]
        return f"lane {lane} ({c.name}, run {cfg.run + lane % cfg.runs})"


def lane_steps(rec: Recording, session: str | None = None) -> LaneSteps:
    start = rec.session(session)
    cfg = start.config
    n, e, t = lane_count(cfg), cfg.episodes, cfg.max_pushes
    full = {k: np.full((n, e, t), v, dtype=d) for k, v, d in (
        ("action", -1, np.int8), ("candidates", 0, np.int8), ("feedback", 0, np.int8), ("perceived", False, bool), ("truth", False, bool),
        ("x", -1, np.int64), ("y", -1, np.int64), ("obs_x", -1, np.int64), ("obs_y", -1, np.int64), ("reward", np.nan, float), ("next_x", -1, np.int64),
        ("next_y", -1, np.int64), ("terminated", False, bool), ("truncated", False, bool), ("fell", False, bool))}
    present = {k: np.zeros((n, e, t), dtype=bool) for k in ("observation", "attention", "true_attention", "action",
                                                              "transition", "feedback")}
    returns = np.full((n, e), np.nan)
    ends = {k: np.full((n, e), -1, dtype=np.int64) for k in ("steps", "dropped", "truncated")}
    checkpoints: dict[int, LaneCheckpoint] = {}
    bad = 0
    for m in rec.of(LaneObservation, LaneAttention, LaneTrueAttention, LaneAction, LaneTransition, LaneFeedback,
                    LaneEpisodeEnd, LaneCheckpoint):
        h = m.header
        if h.session != cfg.session or not (0 <= h.episode < e and 0 <= h.step < t):
            continue
        lanes = np.asarray(m.lanes, dtype=np.int64)
        if not aligned(m) or (len(lanes) and lanes.max() >= n):  # never placed: the lane-steps it claims stay missing
            bad += 1
            continue
        at = (lanes, h.episode, h.step)
        match m:
            case LaneObservation():
                full["obs_x"][at], full["obs_y"][at], present["observation"][at] = m.x, m.y, True
            case LaneAttention():
                full["perceived"][at], present["attention"][at] = m.attending, True
            case LaneTrueAttention():
                full["truth"][at], present["true_attention"][at] = m.attending, True
            case LaneAction():
                full["action"][at], full["candidates"][at], present["action"][at] = m.action, m.candidates, True
            case LaneFeedback():
                full["feedback"][at], present["feedback"][at] = m.value, True
            case LaneTransition():
                for f in ("x", "y", "reward", "next_x", "next_y", "terminated", "truncated", "fell"):
                    full[f][at] = getattr(m, f)
                present["transition"][at] = True
            case LaneEpisodeEnd():
                if len(m.ret) == len(m.steps) == len(m.dropped) == len(m.truncated) == len(lanes):
                    returns[lanes, h.episode] = m.ret
                    for k in ends:
                        ends[k][lanes, h.episode] = getattr(m, k)
                else:
                    bad += 1
            case LaneCheckpoint():
                checkpoints[h.episode] = m
    # The tracker perceives a step ahead, for the lanes of the step before (amps.engine.cores.AttentionNode):
    # a lane's perception counts where the step's observation shows the lane runs.
    present["attention"] &= present["observation"]
    return LaneSteps(start=start, returns=returns, ends=ends, checkpoints=checkpoints, present=present, bad=bad,
                     truncated_file=rec.truncated or not rec.complete,
                     made_on=rec.metadata.get(PLATFORM_RECORD, {}), **full)


def _sim(cfg: SessionConfig, episodes: int, parent: Recording | None = None, snapshot_after: tuple[int, ...] = ()):
    """The session's lanes in process to `episodes`; a continued session (first_episode > 0) from its
    parent's lane checkpoint, its sensors warmed with the parent's true attention. The per-step arrays
    are padded to start at episode 0."""
    sim = SimConfig(seed=cfg.seed, episodes=episodes, table=table_of(cfg), oracle=oracle_of(cfg), learner=learner_config_of(cfg))
    runs, k = range(cfg.run, cfg.run + cfg.runs), cfg.first_episode
    if not k:
        return simulate(conditions_of(cfg), runs, sim, snapshot_after=snapshot_after, with_candidates=True)
    if parent is None:
        raise RecordingError("a continued many-lane session verifies with its parent recording (--parent)")
    state = learner_state(parent.checkpoint_before(k), lane_count(cfg))
    truths = parent.sensor_history(k)  # a noisy sensor's history, up the chain of parents
    res = simulate(conditions_of(cfg), runs, sim, learner_state=state, first_episode=k, warm=lambda tr: warm_lanes(tr, truths),
                   snapshot_after=snapshot_after, with_candidates=True)
    for name, fill in (("actions", -1), ("feedback", 0), ("perceived", False), ("candidates", 0), ("returns", np.nan),
                       ("attended", False), ("dropped", False)):
        a = getattr(res, name)
        pad = np.full((a.shape[0], k, *a.shape[2:]), fill, dtype=a.dtype if not np.isnan(fill) else float)
        setattr(res, name, np.concatenate([pad, a.astype(pad.dtype)], axis=1))
    return res


@dataclass
class LaneVerdict:
    identical: bool
    line: str
    lanes: int
    steps: int
    checkpoints: int
    divergence: dict | None = None
    incomplete_from: list[int] | None = None


def environment_of(cfg: SessionConfig, actions: np.ndarray) -> dict[str, np.ndarray]:
    """The table's answer to the given pushes ((lanes, episodes, steps), -1 where none): every
    transition's values, from cup.push (the environment's own rules)."""
    table = table_of(cfg)
    n, e_n, t_n = actions.shape
    out = {k: np.full(actions.shape, v, dtype=d) for k, v, d in (
        ("x", -1, np.int64), ("y", -1, np.int64), ("reward", np.nan, float), ("next_x", -1, np.int64),
        ("next_y", -1, np.int64), ("terminated", False, bool), ("truncated", False, bool), ("fell", False, bool))}
    for e in range(e_n):
        x, y = np.full(n, table.start[0]), np.full(n, table.start[1])
        for t in range(t_n):
            live = np.flatnonzero(actions[:, e, t] >= 0)
            if not len(live):
                break
            p = push(table, x[live], y[live], actions[live, e, t].astype(np.int64), t)
            for k, v in (("x", x[live]), ("y", y[live]), ("reward", p.reward), ("next_x", p.x), ("next_y", p.y),
                         ("terminated", p.terminated), ("truncated", p.truncated), ("fell", p.fell)):
                out[k][live, e, t] = v
            x[live], y[live] = p.x, p.y
    return out


def verify_lanes(ls: LaneSteps, parent: Recording | None = None) -> LaneVerdict:
    """Every recorded lane-step, episode end and checkpoint against the lanes re-run in process
    from the config: the learner's pushes and candidates, the attention (true and perceived), the
    teacher's feedback, the table's every value. A recording cut short (every lane-step it lacks
    comes after every one it holds) is identical for what it holds, and says where it stops."""
    cfg = ls.config
    res = _sim(cfg, cfg.episodes, parent, tuple(ls.checkpoints))  # one run, the state kept after each checkpointed episode
    n = lane_count(cfg)
    ran = res.actions >= 0  # the lane-steps the session should hold
    env = environment_of(cfg, res.actions)
    truth = np.broadcast_to(res.attended[:, :, None], ran.shape)
    order = lambda lane, e, t: (e, t, lane)  # noqa: E731
    holds = np.zeros(ran.shape, dtype=bool)
    for have in ls.present.values():
        holds |= have
    lacking = ran[..., None] & ~np.stack(list(ls.present.values()), axis=-1)
    first_lack = min((order(*b[:3]) for b in np.argwhere(lacking)), default=None)
    cut = first_lack is not None and ls.truncated_file
    found: list[tuple[int, int, int, str, str, str]] = []  # (episode, step, lane, what, recorded, recomputed)

    def first(mask: np.ndarray, what: str, rec_v=None, sim_v=None) -> None:
        bad = np.argwhere(mask)
        if len(bad):
            lane, e, t = min(bad.tolist(), key=lambda b: order(*b))
            found.append((e, t, lane, what, "-" if rec_v is None else str(rec_v[lane, e, t]),
                          "-" if sim_v is None else str(sim_v[lane, e, t])))

    for kind, have in ls.present.items():
        if not cut:
            first(ran & ~have, f"the recording lacks its {kind.replace('_', ' ')}")
        first(~ran & have, f"a {kind.replace('_', ' ')} for a lane-step the session never played")
    checks = [("action", "action", ls.action, res.actions), ("action", "candidate set", ls.candidates, res.candidates),
              ("feedback", "feedback", ls.feedback, res.feedback),
              ("attention", "perceived attention", ls.perceived, res.perceived),
              ("true_attention", "true attention", ls.truth, truth)]
    checks += [("transition", f"transition {k.replace('_', ' ')}", getattr(ls, k), env[k]) for k in env]
    checks += [("observation", f"observation {k}", getattr(ls, f"obs_{k}"), env[k]) for k in ("x", "y")]
    for kind, what, got, want in checks:
        m = ran & ls.present[kind] & (got != want)
        first(m, what, got, want)
    recomputed = {"return": res.returns, "steps": ran.sum(axis=2), "dropped": env["fell"].any(axis=2).astype(np.int64),
                  "truncated": env["truncated"].any(axis=2).astype(np.int64)}
    held = ~np.isnan(ls.returns)
    for k, want in recomputed.items():
        got = ls.returns if k == "return" else ls.ends[k]
        wrong = held & (got != want)
        if wrong.any():
            lane, e = min(np.argwhere(wrong).tolist(), key=lambda b: (b[1], b[0]))
            found.append((e, cfg.max_pushes, lane, f"episode {k}", str(got[lane, e]), str(want[lane, e])))
    unheld = ran.any(axis=2) & ~held  # lane-episodes the session played whose end the file lacks
    if not cut and unheld.any():
        lane, e = min(np.argwhere(unheld).tolist(), key=lambda b: (b[1], b[0]))
        found.append((e, cfg.max_pushes, lane, "the recording lacks its episode end", "-", "-"))
    for e, cp in sorted(ls.checkpoints.items()):
        state = res.snapshots.get(e)
        if state is None:  # a checkpoint of an episode the session never played
            found.append((e, cfg.max_pushes + 1, 0, "a checkpoint of an episode the session never played", "-", "-"))
            continue
        got = learner_state(cp, n)
        for k in ("q", "positive", "negative", "seen", "tau"):
            diff = np.flatnonzero(np.any((got[k] != state[k]).reshape(n, -1), axis=1))
            if len(diff):
                found.append((e, cfg.max_pushes + 1, int(diff[0]), f"checkpoint {k}", "-", "-"))
                break
    steps = int((ran & holds).sum())
    if not found:
        tail = (f"; the recording stops at episode {first_lack[0]}, step {first_lack[1]} (cut or killed: identical for what "
                "it holds)") if cut else ""
        tail += f"; {ls.bad} lane messages left out (arrays that disagree with their lanes)" if ls.bad else ""
        return LaneVerdict(True, f"identical: session {cfg.session}, {n} lanes, {steps:,} lane-steps and "
                                 f"{len(ls.checkpoints)} checkpoints recomputed bit for bit{tail}", n, steps, len(ls.checkpoints),
                           incomplete_from=list(first_lack[:2]) if cut else None)
    e, t, lane, what, recorded, recomputed_v = min(found)
    where = f"episode {e}" + (f", step {t}" if t < cfg.max_pushes else "")
    line = f"diverges at {ls.lane_name(lane)}, {where}: {what}" + (
        f" (recorded {recorded}, recomputed {recomputed_v})" if recorded != "-" else "")
    line += "; " + provenance(ls.made_on, not any(f[3] in ("action", "candidate set", "feedback") for f in found))
    return LaneVerdict(False, line, n, steps, len(ls.checkpoints),
                       {"lane": lane, "episode": e, "step": t if t < cfg.max_pushes else None, "what": what,
                        "recorded": recorded, "recomputed": recomputed_v})


def export_lanes(ls: LaneSteps, out: Path, csv: bool = False) -> list[Path]:
    """One row per recorded lane-step (lane, condition and run as columns), and one per lane-episode."""
    cfg = ls.config
    names = [c.name for c in conditions_of(cfg)]
    lane, e, t = np.nonzero(ls.present["transition"])
    cond = lane // cfg.runs
    steps = pd.DataFrame({
        "session": cfg.session, "lane": lane, "condition": pd.Categorical.from_codes(cond, names),
        "run": cfg.run + lane % cfg.runs, "episode": e, "step": t, "x": ls.x[lane, e, t], "y": ls.y[lane, e, t],
        "action": pd.Categorical.from_codes(ls.action[lane, e, t].astype(np.int64), ACTIONS),
        "perceived_attention": ls.perceived[lane, e, t], "true_attention": ls.truth[lane, e, t],
        "reward": ls.reward[lane, e, t], "next_x": ls.next_x[lane, e, t], "next_y": ls.next_y[lane, e, t],
        "terminated": ls.terminated[lane, e, t], "truncated": ls.truncated[lane, e, t], "fell": ls.fell[lane, e, t],
        "feedback": ls.feedback[lane, e, t],
    })
    le, ee = np.nonzero(~np.isnan(ls.returns))
    episodes = pd.DataFrame({"session": cfg.session, "lane": le, "condition": pd.Categorical.from_codes(le // cfg.runs, names),
                             "run": cfg.run + le % cfg.runs, "episode": ee, "return": ls.returns[le, ee]})
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, df in (("steps", steps), ("episodes", episodes)):
        p = out / f"lane_{name}.{'csv' if csv else 'parquet'}"
        df.to_csv(p, index=False) if csv else df.to_parquet(p, index=False)
        paths.append(p)
    return paths


def lane_recording(rec: Recording, lane: int, session: str | None = None, parent: Recording | None = None) -> Recording:
    """Lane `lane` of a many-lane recording as the recording of a one-lane session: its start (its
    condition's algorithm and schedule, its run), its true attention, episode ends and checkpoints.
    `amps resume --lane` resumes it as any recording. `parent`: the recording's parent, if already
    read (--parent)."""
    start = rec.session(session)
    cfg = start.config
    n = lane_count(cfg)
    if not 0 <= lane < n:
        raise RecordingError(f"{rec.path}: --lane {lane}: the session has lanes 0..{n - 1}")
    c = conditions_of(cfg)[lane // cfg.runs]
    # The view holds the lane's true attention over the whole chain of a continued session (a noisy
    # sensor's history), so it stands alone: no parent, as if it started at episode 0.
    one = msgspec.structs.replace(cfg, algorithm=c.algorithm, schedule=c.schedule, run=cfg.run + lane % cfg.runs, runs=1,
                                  conditions=(), first_episode=0, parent_recording="")
    ls = lane_steps(rec, session)

    def header(h):
        return msgspec.structs.replace(h, run=one.run)

    msgs: list = [msgspec.structs.replace(start, header=header(start.header), config=one, parent_recording="", parent_episode=-1)]
    for m in rec.sensor_history(cfg.episodes, session, parent):
        if lane in m.lanes:
            msgs.append(LaneTrueAttention(header=header(m.header), lanes=[0], attending=[bool(m.attending[m.lanes.index(lane)])]))
    for e in np.flatnonzero(~np.isnan(ls.returns[lane])):
        steps = int(ls.present["transition"][lane, e].sum())
        msgs.append(LaneEpisodeEnd(header=Header(session=cfg.session, run=one.run, episode=int(e), step=steps - 1), lanes=[0],
                                   ret=[float(ls.returns[lane, e])], steps=[steps], dropped=[bool(ls.fell[lane, e].any())],
                                   truncated=[bool(ls.truncated[lane, e].any())]))
    for cp in (ls.checkpoints[k] for k in sorted(ls.checkpoints)):
        st = learner_state(cp, n)
        msgs.append(checkpoint_of(header(cp.header), {k: v[lane:lane + 1] for k, v in st.items()}, cp.n_states, cp.seed))
    return Recording(path=rec.path, entries=[Entry(topic="", log_time=0, publish_time=0, msg=m, data=b"") for m in msgs],
                     metadata=rec.metadata, format_version=rec.format_version, schema_version=rec.schema_version,
                     finished=rec.finished)
