"""Verify a recording bit for bit: re-drive a fresh learner from the recorded inputs, and re-derive
every simulated source (environment, attention schedule, oracle), with the same cores, batched over
the recorded steps wherever the data allow."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from amps.core.ieeemath import MATH_VERSION, describe, machine, ulps
from amps.core.lanes import COIN, DRAW, Agent, Oracle, Tracker
from amps.core.learner import Learner
from amps.core.shaping import algorithm_code, sample
from amps.core.tasks.cup import Push, push
from amps.engine.cores import checkpointed, conditions_of, session_lanes, warm_lanes
from amps.engine.nodes import checkpoint_of, learner_config_of, learner_state, table_of
from amps.engine.storage import Recording
from amps.replay.steps import Steps, steps_of
from amps.schemas.messages import SessionConfig

OLD_MATH_ULPS = 16
"""A recording made with numpy's own exp and log (before amps.core.ieeemath) verifies with its
decisions exact and its action probabilities within this many units in the last place."""
DECISIONS = ("action", "action candidates", "feedback")
DECIDED, LATER = 5, 30
"""The order of the learner's findings at one lane-step: its decision after the attention it decided
on and before the push; the rest (checkpoints, the lanes of a step) after everything else."""
NEVER_PLAYED = "none: the session never played"


@dataclass(frozen=True)
class Divergence:
    """The first place where the recording and the recomputation disagree."""

    run: int
    episode: int
    step: int
    what: str
    recorded: str
    recomputed: str
    where: str = ""
    """Where the recording was made and where it is verified, and whether every decision still matches."""
    lane: int = 0
    who: str = ""
    """The lane for people (Steps.lane_name): `run R` for one lane, `lane L: condition, run R` for many."""

    def line(self) -> str:
        return (f"diverges at ({self.who or f'run {self.run}'}, episode {self.episode}, step {self.step}): {self.what}: "
                f"recorded {self.recorded}, recomputed {self.recomputed}" + (f"; {self.where}" if self.where else ""))


def provenance(made_on: dict[str, str], decisions_match: bool) -> str:
    """Where a diverging recording was made, where it is verified, and whether its decisions hold."""
    decided = ("every decision (action, candidates, feedback) still matches" if decisions_match
               else "decisions (action, candidates or feedback) differ")
    return f"recorded on {describe(made_on)}; verified on {describe(machine())}; {decided}"


@dataclass
class Verdict:
    """One of three: identical (the whole session); identical for what is recorded, the recording
    stopping short at `incomplete_from`; or diverging at the first real difference."""

    session: str
    steps: int
    actions: int
    checkpoints: int
    checked: list[str]
    divergence: Divergence | None
    incomplete_from: tuple[int, int] | None = None
    recovered: str = ""
    """What the recording holds of the session, said for people (when it is incomplete)."""
    teacher: str = "oracle"
    """The session's teacher kind: a person's feedback (web) is taken as recorded, not re-derived."""
    comparison: str = ""
    """How the probabilities were compared when not bit for bit (a recording of the old math), for people."""
    lanes: int = 1

    @property
    def identical(self) -> bool:
        return self.divergence is None

    @property
    def complete(self) -> bool:
        return self.incomplete_from is None

    @property
    def bit_for_bit(self) -> bool:
        """Identical, and every value compared exactly (not under the old math's comparison)."""
        return self.identical and not self.comparison

    def line(self) -> str:
        """The verdict of an identical session, for people."""
        exact = "recomputed" if self.comparison else "recomputed bit for bit"
        many = self.lanes > 1
        steps = f"{self.lanes} lanes, {self.steps:,} lane-steps, {self.actions:,}" if many else f"{self.steps} steps, {self.actions}"
        what = (f"session {self.session}, {steps} actions and {self.checkpoints} checkpoints "
                f"{exact} ({', '.join(self.checked)})")
        if self.teacher == "web":
            what += "; the teacher is a person (web page): their feedback is taken as recorded, not re-derived"
        if self.comparison:
            what += f"; {self.comparison}"
        verdict = "equivalent" if self.comparison else "identical"
        if self.complete:
            return f"{verdict}: {what}"
        e, t = self.incomplete_from
        return (f"{verdict} for what is recorded: {what}; the recording is incomplete from episode {e}, step {t} "
                f"({self.recovered})")


def _first(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if len(idx) else None


def _fmt(v) -> str:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (np.generic,)):
        v = v.item()
    return json.dumps(v)


def groups(s: Steps) -> list[slice]:
    """The rows of each recorded (episode, step), in step order (a lane's rows ascend within it)."""
    if not len(s):
        return []
    cut = np.flatnonzero((np.diff(s.episode) != 0) | (np.diff(s.step) != 0)) + 1
    bounds = [0, *cut.tolist(), len(s)]
    return [slice(a, b) for a, b in zip(bounds, bounds[1:])]


def chain(s: Steps) -> tuple[np.ndarray, np.ndarray]:
    """The cup's cell before each lane-step as the recording's own chain says: the start cell at
    step 0, else the cell its lane's step before ended in. What the learner decided from and the
    teacher judged; the recorded cell is checked against it."""
    table = table_of(s.config)
    before = previous_rows(s)
    cx = np.where(before >= 0, s.next_x[before], s.x)  # (a step whose step before is not recorded: check_lanes_of_steps)
    cy = np.where(before >= 0, s.next_y[before], s.y)
    return np.where(s.step == 0, table.start[0], cx), np.where(s.step == 0, table.start[1], cy)


def previous_rows(s: Steps) -> np.ndarray:
    """The row of each lane-step's step before in its lane (-1 at an episode's first step, or where
    the recording holds none)."""
    cfg = s.config
    pos = np.full((s.lanes, cfg.episodes, cfg.max_pushes), -1)
    pos[s.lane, s.episode, s.step] = np.arange(len(s))
    return np.where(s.step > 0, pos[s.lane, s.episode, np.maximum(s.step - 1, 0)], -1)


def check_environment(s: Steps, cells: tuple[np.ndarray, np.ndarray]) -> list[tuple[int, str, str, str]]:
    """Each recorded cell the chain's (`cells`), each transition recomputed from its cell and the
    action it says was applied (batched over lane-steps), and each observation the cell."""
    table = table_of(s.config)
    out = []
    cx, cy = cells
    k = _first((s.x != cx) | (s.y != cy))
    if k is not None:
        out.append((k, "cup cell", _fmt([int(s.x[k]), int(s.y[k])]), _fmt([int(cx[k]), int(cy[k])])))
    p = push(table, s.x, s.y, s.applied, s.step)
    for name, rec, got in (("transition next_x", s.next_x, p.x), ("transition next_y", s.next_y, p.y),
                           ("transition reward", s.reward, p.reward), ("transition terminated", s.terminated, p.terminated),
                           ("transition truncated", s.truncated, p.truncated), ("transition fell", s.fell, p.fell)):
        k = _first(rec != got)
        if k is not None:
            out.append((k, name, _fmt(rec[k]), _fmt(got[k])))
    seen = s.obs_x >= 0  # (an older schema observed an episode's start only)
    k = _first(seen & ((s.obs_x != s.x) | (s.obs_y != s.y)))
    if k is not None:
        out.append((k, "observation", _fmt([int(s.obs_x[k]), int(s.obs_y[k])]), _fmt([int(s.x[k]), int(s.y[k])])))
    return out


def check_attention(s: Steps, parent: Recording | None = None) -> list[tuple[int, str, str, str]]:
    """True attention from the schedule; perceived attention from the configured tracker (for a
    continued session, its sensor brought to where the parent's was), step by step over the lanes."""
    cfg = s.config
    tracker = Tracker(cfg.seed, cfg.episodes, cfg.max_pushes, session_lanes(cfg))
    if cfg.first_episode > 0 and parent is not None:
        warm_lanes(tracker, parent.sensor_history(cfg.first_episode))
    truth = tracker.truth_table[s.lane, s.episode]
    out = []
    k = _first(truth != s.truth)
    if k is not None:
        out.append((k, "true attention", _fmt(s.truth[k]), _fmt(truth[k])))
    if tracker.sensor is None:
        perceived = s.truth
    else:  # the tracker's own perception, run over the recorded truth in step order
        perceived = np.empty(len(s), dtype=bool)
        for g in groups(s):
            perceived[g] = tracker.perceive(int(s.episode[g.start]), int(s.step[g.start]), s.truth[g], s.lane[g])
    k = _first(s.perceived != perceived)
    if k is not None:
        out.append((k, "perceived attention", _fmt(s.perceived[k]), _fmt(perceived[k])))
    return out


def check_teacher(s: Steps, cells: tuple[np.ndarray, np.ndarray]) -> list[tuple[int, str, str, str]]:
    """Oracle feedback recomputed from the recorded actions, their cells and true attention."""
    cfg = s.config
    oracle = Oracle(cfg.seed, table_of(cfg), session_lanes(cfg))
    fb = oracle.replayed(s, table_of(cfg).state(*cells))
    out = []
    k = _first(fb != s.feedback)
    if k is not None:
        out.append((k, "feedback", _fmt(s.feedback[k]), _fmt(fb[k])))
    rt = oracle.replayed_reactions(s, s.feedback)  # a simulated participant's, from its own stream
    stamped = np.full(len(s), s.detailed) | (s.reaction_ms >= 0)
    k = _first(stamped & (rt != s.reaction_ms))
    if k is not None:
        out.append((k, "feedback reaction time (ms)", _fmt(s.reaction_ms[k]), _fmt(rt[k])))
    return out


def replay_learner(s: Steps, agent: Agent, cells: tuple[np.ndarray, np.ndarray]):
    """Re-drive every lane's learner through the recorded lane-steps with the learner's own part of
    the step (Agent.commit of the recorded action, Agent.learn, Agent.end_episode once no lane's
    episode goes on: what Agent.decide and the learner node do), a step at a time over its lanes:
    returns the per-row snapshots it decided from (q, positive, negative, seen rows, tau) and the
    state after every episode. The decisions themselves are then evaluated for all rows at once
    (check_learner); whether a step holds the lanes that ran is check_lanes_of_steps'."""
    lr, table = agent.learner, agent.table
    n = len(s)
    q = np.empty((n, 5))
    pos = np.empty((n, 5), dtype=np.int64)
    neg = np.empty((n, 5), dtype=np.int64)
    seen = np.empty((n, 5), dtype=bool)
    tau = np.empty(n)
    states = table.state(*cells)
    next_states = table.state(s.next_x, s.next_y)
    after: dict[int, dict[str, np.ndarray]] = {}
    ended = (s.terminated | s.truncated).tolist()
    starts: dict[int, np.ndarray] = {}  # tau changes only where an episode ends: each episode's, at its start
    tq, tp, tn, ts = lr.tables()
    rows = lr.row_index(states, s.lane)
    for g in groups(s):
        lanes, st, r = s.lane[g], states[g], rows[g]
        q[g], pos[g], neg[g], seen[g] = tq.take(r, axis=0), tp.take(r, axis=0), tn.take(r, axis=0), ts.take(r, axis=0)
        e = s.episode[g.start]
        if e not in starts:
            starts[e] = lr.tau.copy()
        agent.commit(st, s.action[g], s.perceived[g], lanes)
        p = Push(x=s.next_x[g], y=s.next_y[g], reward=s.reward[g], terminated=s.terminated[g], fell=s.fell[g],
                 truncated=s.truncated[g], state=next_states[g])
        agent.learn(st, s.action[g], p, s.feedback[g], lanes)
        if all(ended[g]):  # no lane's episode goes on
            agent.end_episode()
            after[int(e)] = lr.state_dict()
    if n:
        episodes = sorted(starts)
        tau[:] = np.stack([starts[e] for e in episodes])[np.searchsorted(episodes, s.episode), s.lane]
    return (q, pos, neg, seen, tau), after


def check_lanes_of_steps(s: Steps) -> list[tuple[int, str, str, str]]:
    """Each recorded (episode, step) holds exactly the lanes that ran in it: every lane at an
    episode's first step, then those whose step before did not end their episode (the recording's
    last step may stop short: where it stops, Steps says)."""
    cfg = s.config
    if not len(s):
        return []
    ended = s.terminated | s.truncated
    before = previous_rows(s)
    has_next = np.zeros(len(s), dtype=bool)
    has_next[before[before >= 0]] = True
    if s.incomplete_from is not None:  # what comes from where the recording stops is not there to check
        ie, it = s.incomplete_from
        excused = (s.episode > ie) | ((s.episode == ie) & (s.step + 1 >= it))
    else:
        excused = np.zeros(len(s), dtype=bool)
    out = []
    k = _first((s.step > 0) & (before < 0))
    if k is not None:
        out.append((k, "a lane-step whose step before is not recorded", "recorded", "none"))
    k = _first((before >= 0) & ended[np.maximum(before, 0)])
    if k is not None:
        out.append((k, "a lane-step after its lane's episode ended", "recorded", "none"))
    start = s.step == 0
    counts = np.bincount(s.episode[start], minlength=cfg.episodes)
    short = np.flatnonzero((counts > 0) & (counts < s.lanes))
    if len(short):
        k = int(np.flatnonzero(start & (s.episode == short[0]))[0])
        out.append((k, "the lanes at the episode's start", str(int(counts[short[0]])), str(s.lanes)))
    k = _first(~ended & ~has_next & ~excused)
    if k is not None:
        out.append((k, "the lane's next step", "none", f"step {int(s.step[k]) + 1}"))
    return out


def initial_agent(s: Steps, parent: Recording | None = None) -> Agent:
    """A fresh learner of every lane, or for a continued session the learner of its parent's checkpoint."""
    cfg = s.config
    agent = Agent(cfg.seed, table_of(cfg), learner_config_of(cfg), session_lanes(cfg))
    if cfg.first_episode > 0:
        if parent is None:
            raise ValueError("a resumed session is verified from its parent recording")
        agent.learner.load_state_dict(learner_state(parent.checkpoint_before(cfg.first_episode), s.lanes))
    return agent


def _checkpoint_difference(cp, state: dict[str, np.ndarray], cfg: SessionConfig) -> tuple[str, str, str, int] | None:
    """The first field (and index) where a recorded checkpoint differs from the recomputed state
    (and the session's table and seed), and the lane it is of."""
    n_states = table_of(cfg).n_states
    want = checkpoint_of(cp.header, state, n_states, cfg.seed)
    per_lane = {"q": n_states * 5, "positive": n_states * 5, "negative": n_states * 5, "seen": n_states * 5, "tau": 1}
    for field in ("n_states", "seed", "lanes", "q", "positive", "negative", "seen", "tau", "next_episode"):
        rec, got = getattr(cp, field), getattr(want, field)
        if rec == got:  # plain Python equality: exact, and fast on lists
            continue
        if isinstance(got, list):
            if len(rec) != len(got):
                return f"checkpoint {field} length", _fmt(len(rec)), _fmt(len(got)), 0
            i = next(i for i, (a, b) in enumerate(zip(rec, got)) if a != b)
            return f"checkpoint {field}[{i}]", _fmt(rec[i]), _fmt(got[i]), i // per_lane.get(field, len(got) or 1)
        return f"checkpoint {field}", _fmt(rec), _fmt(got), 0
    return None


def check_episode_ends(s: Steps) -> list[tuple[float, str, str, str]]:
    """Each recorded episode end (return, steps, dropped, truncated) against its lane-episode's
    recorded steps, where the recording holds the episode to its last step; and an episode played
    to its end whose end the recording lacks (of a recording whole to the session's end)."""
    cfg = s.config
    ended = s.terminated | s.truncated
    out: list[tuple[float, str, str, str]] = []
    if not len(s):
        return out
    key = s.lane * cfg.episodes + s.episode
    size = s.lanes * cfg.episodes
    last = np.full(size, -1)
    last[key] = np.arange(len(s))  # (rows ascend: the last row of each lane-episode)
    whole = np.zeros(size, dtype=bool)
    whole[key[ended]] = True
    want = {"ret": np.bincount(key, weights=s.reward, minlength=size), "steps": np.bincount(key, minlength=size),
            "dropped": np.bincount(key, weights=s.fell, minlength=size) > 0,
            "truncated": np.bincount(key, weights=s.truncated, minlength=size) > 0}
    got = {k: v.ravel() for k, v in s.ends.items()}
    held = ~np.isnan(got["ret"])
    for k in ("ret", "steps", "dropped", "truncated"):
        w = want[k].astype(got[k].dtype)
        bad = np.flatnonzero(whole & held & (got[k] != w))
        if len(bad):
            i = min(bad, key=lambda b: last[b])
            out.append((last[i] + 0.25, f"episode end {'return' if k == 'ret' else k}", _fmt(got[k][i]), _fmt(w[i])))
    lacking = np.flatnonzero(whole & ~held)
    if len(lacking) and s.incomplete_from is None:
        i = min(lacking, key=lambda b: last[b])
        out.append((last[i] + 0.25, "episode end", "none", f"the end of episode {i % cfg.episodes}"))
    return out


def check_session(s: Steps) -> list[tuple[float, str, str, str]]:
    """What the file says of the session besides its steps, against them: each feedback's source
    the session's teacher, the session's end (its episodes and steps) the rows it ends, the
    recorder's report, the metadata's config the session start's, each publisher's stamps in order."""
    cfg = s.config
    out: list[tuple[float, str, str, str]] = []
    k = _first(s.feedback_source != cfg.teacher)
    if k is not None:
        out.append((k, "feedback source (the session's teacher)", _fmt(s.feedback_source[k]), _fmt(cfg.teacher)))
    end = len(s) - 0.1 if len(s) else 0  # (after the last step)
    m = s.ended_with
    if m is not None and s.incomplete_from is None:
        if m.steps != len(s):
            out.append((end, "session end steps", _fmt(m.steps), _fmt(len(s))))
        elif m.episodes != cfg.episodes:
            out.append((end, "session end episodes", _fmt(m.episodes), _fmt(cfg.episodes)))
    if s.recorder.get("complete") == "false" and s.incomplete_from is None and s.missing is None:
        out.append((end, "the recorder's report", "incomplete", "every message of the session recorded (complete)"))
    if s.metadata_config is not None and s.metadata_config != cfg:
        differs = [f for f in cfg.__struct_fields__ if getattr(s.metadata_config, f) != getattr(cfg, f)]
        out.append((end, f"metadata config ({', '.join(differs)})", "the file's metadata", "the session start's"))
    if s.stamp_disorder is not None:
        who, seq, before = s.stamp_disorder
        out.append((end, f"{who}'s stamps (seq {seq} earlier than seq {before})", "out of order", "in order"))
    return out


def check_learner(s: Steps, cells: tuple[np.ndarray, np.ndarray], parent: Recording | None = None
                  ) -> tuple[list[tuple[float, int, str, str, str]], int, str]:
    """Every action (candidates, probabilities, choice, tau) and every checkpoint, bit for bit; and
    how the probabilities compared if not bit for bit (a recording of numpy's own exp and log)."""
    cfg = s.config
    agent = initial_agent(s, parent)
    (q, pos, neg, seen, tau), after = replay_learner(s, agent, cells)
    out = [(k, LATER, *rest) for k, *rest in check_lanes_of_steps(s)]
    n = len(s)
    algos = np.array([algorithm_code(c.algorithm) for c in conditions_of(cfg)])[s.lane // cfg.runs]
    u = agent.uniforms.gather(s.episode, s.step, s.lane)
    snap = Learner.of_rows(algos, q, pos, neg, seen, tau, learner_config_of(cfg))
    cand, probs = snap.policy(np.zeros(n, dtype=np.int64), s.perceived, u[:, COIN])
    actions = sample(probs, u[:, DRAW])
    comparison = ""
    # (many lanes record no probabilities or tau: what is recorded is compared; Steps.detailed)
    has_probs = np.full(n, s.detailed) | ~np.isnan(s.probs).any(axis=1)
    has_tau = np.full(n, s.detailed) | ~np.isnan(s.tau)
    for name, rec, got, where in (("action candidates", s.candidates, cand, np.ones(n, dtype=bool)),
                                  ("action probabilities", s.probs, probs, has_probs)):
        differs = (rec != got).any(axis=1) & where if n else np.zeros(0, dtype=bool)
        if name == "action probabilities" and differs.any() and not s.made_on:
            # Made before recordings named their math: numpy's own exp and log, whose last bit
            # depends on the CPU. Within the tolerance that is not a divergence; beyond it, the
            # first step beyond it is.
            far = np.where(where, ulps(rec, got).max(axis=1), 0)
            if far.max() <= OLD_MATH_ULPS:
                comparison = (f"every decision bit for bit, action probabilities within {OLD_MATH_ULPS} units in the last "
                              f"place (largest {int(far.max())}; {int(differs.sum())} of {n} steps differ): a recording "
                              f"made with numpy's own exp and log, before recordings named their math; verified with "
                              f"math {MATH_VERSION}, the same bits on every CPU")
                continue
            name = f"action probabilities (more than {OLD_MATH_ULPS} units in the last place from the old math's)"
            differs = far > OLD_MATH_ULPS
        k = _first(differs) if n else None
        if k is not None:
            out.append((k, DECIDED, name, _fmt(rec[k]), _fmt(got[k])))
    for order, name, rec, got, where in (
            (DECIDED, "action", s.action, actions, np.ones(n, dtype=bool)), (DECIDED, "action tau", s.tau, tau, has_tau),
            (LATER, "transition action (the one the environment applied)", s.applied, s.action, np.ones(n, dtype=bool))):
        k = _first(where & (rec != got))
        if k is not None:
            out.append((k, order, name, _fmt(rec[k]), _fmt(got[k])))
    last_row = {int(e): k for k, e in enumerate(s.episode)}
    checked = 0
    final = max(after, default=None)
    for e, state in sorted(after.items()):
        cp = s.checkpoints.get(e)
        k = last_row[e] + 0.5
        if cp is None and e == final and s.incomplete_from is not None:
            break  # the recording stops before the last episode's checkpoint: incomplete, not different
        if cp is None and not checkpointed(cfg, e):
            continue
        if cp is None:
            out.append((k, LATER, "checkpoint", "none", f"checkpoint after episode {e}"))
            break
        checked += 1
        bad = _checkpoint_difference(cp, state, cfg)
        if bad is not None:
            out.append((k, LATER, *bad))
            break
    # A checkpoint of an episode the recording never played (a cut file may hold the one of the
    # episode after its last whole step): nothing it could be recomputed from.
    reach = max(after, default=s.config.first_episode - 1) + (1 if s.incomplete_from is not None else 0)
    never = [e for e in sorted(s.checkpoints) if e not in after and e > reach or e < s.config.first_episode]
    if never and len(s):
        out.append((len(s) - 0.5, LATER, "checkpoint", f"one of episode {never[0]}", f"{NEVER_PLAYED} that episode"))
    return out, checked, comparison


def verify(s: Steps, parent: Recording | None = None) -> Verdict:
    """Check a recorded session, one lane or many: every lane re-driven from the recorded inputs,
    each source re-derived where it is simulated (the environment, the schedule, the noisy sensor,
    the oracle) and taken as recorded where it is a person's (web feedback, the page's attention).
    The verdict names the first divergence in step order."""
    cfg = s.config
    found: list[tuple] = []  # (row, order, what, recorded, recomputed[, lane])
    checked = ["learner", "environment", "attention"]
    if s.missing is not None:
        e, t, what = s.missing
        return Verdict(cfg.session, len(s), 0, 0, checked,
                       Divergence(cfg.run, e, t, f"{what} message", "none (missing from the recording)",
                                  f"{'an' if what[0] in 'AEIOU' else 'a'} {what}", lane=s.missing_lane,
                                  who=s.lane_name(s.missing_lane)), lanes=s.lanes)
    cells = chain(s)
    if cfg.attention == "page":  # perceived from live page signals, true from a person's toggle
        checked[checked.index("attention")] = "attention from the page taken as recorded"
    else:
        found += [(k, i, *rest) for i, (k, *rest) in enumerate(check_attention(s, parent))]
    # In step order; at one lane-step, what came first in it: the attention the learner decided on,
    # the decision, the cell and the push, the teacher's feedback, the episode's end, then the rest.
    found += [(k, 10 + i, *rest) for i, (k, *rest) in enumerate(check_environment(s, cells))]
    if cfg.teacher == "oracle":
        checked.append("teacher (oracle)")
        found += [(k, 20, *rest) for k, *rest in check_teacher(s, cells)]
    checked.append("episode ends")
    found += [(k, 25, *rest) for k, *rest in check_episode_ends(s)]
    learner_found, checkpoints, comparison = check_learner(s, cells, parent)
    found += [(k, order + i, *rest) for i, (k, order, *rest) in enumerate(learner_found)]
    checked.append("the session's end, the recorder's report, the metadata and the stamps")
    found += [(k, 40 + i, *rest) for i, (k, *rest) in enumerate(check_session(s))]
    if not found:
        return Verdict(cfg.session, len(s), len(s), checkpoints, checked, None, s.incomplete_from, recovered(s), cfg.teacher,
                       comparison, lanes=s.lanes)
    k, _, what, rec, got, *lane = min(found, key=lambda f: (f[0], f[1]))
    i = min(int(k), len(s) - 1)
    lane = lane[0] if lane else int(s.lane[i])
    where = provenance(s.made_on, not any(f[2] in DECISIONS for f in found))
    return Verdict(cfg.session, len(s), len(s), checkpoints, checked,
                   Divergence(cfg.run, int(s.episode[i]), int(s.step[i]), what, rec, got, where, lane, s.lane_name(lane)),
                   s.incomplete_from, recovered(s), cfg.teacher, comparison, lanes=s.lanes)


def verify_recording(rec: Recording, session: str | None = None, parent: Recording | None = None) -> tuple[Steps, Verdict]:
    """The lane table of a session of `rec` and its verdict."""
    s = steps_of(rec, session)
    return s, verify(s, parent)


def proven_checkpoints(rec: Recording, session: str | None = None, parent: Recording | None = None) -> list[int]:
    """The episodes whose recorded checkpoint a session's recording proves (one lane or many):
    recomputed from the recorded inputs bit for bit, before the first divergence, of an episode the
    recording played to its end for every lane. A continuation (resume, crash recovery, the study)
    starts from one of them only; a checkpoint forged or stray on the bus is never one."""
    s, v = verify_recording(rec, session, parent)
    d = v.divergence
    # (a checkpoint of an episode never played is no reason to doubt the ones before it)
    upto = d.episode if d is not None and not d.recomputed.startswith(NEVER_PLAYED) else float("inf")
    played = set(s.episode.tolist())
    ends = s.episode_ends
    return sorted(e for e in s.checkpoints if e in played and len(ends.get(e, ())) == s.lanes and e < upto)


def recovered(s: Steps) -> str:
    """How much of the session a recording holds, in words, when it holds less than the session
    ("" when it holds it to its end)."""
    cfg = s.config
    if s.incomplete_from is None and s.missing is None:
        return ""
    done = sum(len(lanes) == s.lanes for lanes in s.episode_ends.values())
    file = "a truncated or corrupt file, read up to its last good chunk" if s.truncated_file else "no session end recorded"
    steps = "lane-steps" if s.lanes > 1 else "steps"
    return f"{file}: {len(s)} whole {steps} and {done} of {cfg.episodes - cfg.first_episode} episodes recorded"
