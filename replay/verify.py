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
from amps.engine.nodes import LANE0, checkpoint_of, lane_of, learner_config_of, learner_state, table_of
from amps.engine.storage import Recording
from amps.replay.steps import Steps, steps_of

OLD_MATH_ULPS = 16
"""A recording made with numpy's own exp and log (before amps.core.ieeemath) verifies with its
decisions exact and its action probabilities within this many units in the last place."""
DECISIONS = ("action", "action candidates", "feedback")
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

    def line(self) -> str:
        return (f"diverges at (run {self.run}, episode {self.episode}, step {self.step}): {self.what}: "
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
        what = (f"session {self.session}, {self.steps} steps, {self.actions} actions and {self.checkpoints} checkpoints "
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


def check_environment(s: Steps) -> list[tuple[int, str, str, str]]:
    """Transitions recomputed from the recorded cells and actions (batched over steps)."""
    table = table_of(s.config)
    p = push(table, s.x, s.y, s.action, s.step)
    out = []
    for name, rec, got in (("transition next_x", s.next_x, p.x), ("transition next_y", s.next_y, p.y),
                           ("transition reward", s.reward, p.reward), ("transition terminated", s.terminated, p.terminated),
                           ("transition truncated", s.truncated, p.truncated), ("transition fell", s.fell, p.fell)):
        k = _first(rec != got)
        if k is not None:
            out.append((k, name, _fmt(rec[k]), _fmt(got[k])))
    # The cell of each step is the start cell (step 0) or the previous step's next cell.
    prev_x = np.where(s.step == 0, table.start[0], np.roll(s.next_x, 1))
    prev_y = np.where(s.step == 0, table.start[1], np.roll(s.next_y, 1))
    k = _first((s.x != prev_x) | (s.y != prev_y))
    if k is not None:
        out.append((k, "cup cell", _fmt([int(s.x[k]), int(s.y[k])]), _fmt([int(prev_x[k]), int(prev_y[k])])))
    return out


def check_attention(s: Steps, parent: Recording | None = None) -> list[tuple[int, str, str, str]]:
    """True attention from the schedule; perceived attention from the configured tracker (for a
    resumed session, its sensor brought to where the parent's was)."""
    cfg = s.config
    tracker = Tracker(cfg.seed, cfg.episodes, cfg.max_pushes, [lane_of(cfg)])
    if cfg.first_episode > 0 and parent is not None:
        tracker.warm(*parent.true_attention(cfg.first_episode))
    truth = tracker.truth_table[0, s.episode]
    out = []
    k = _first(truth != s.truth)
    if k is not None:
        out.append((k, "true attention", _fmt(s.truth[k]), _fmt(truth[k])))
    if tracker.sensor is None:
        perceived = s.truth
    else:  # the tracker's own per-step perception, run over the recorded truth in step order
        perceived = np.array([tracker.perceive(int(e), int(t), np.array([x]), LANE0)[0]
                              for e, t, x in zip(s.episode, s.step, s.truth)], dtype=bool)
    k = _first(s.perceived != perceived)
    if k is not None:
        out.append((k, "perceived attention", _fmt(s.perceived[k]), _fmt(perceived[k])))
    return out


def check_teacher(s: Steps) -> list[tuple[int, str, str, str]]:
    """Oracle feedback recomputed from the recorded transitions and true attention."""
    cfg = s.config
    table = table_of(cfg)
    oracle = Oracle(cfg.seed, table, [lane_of(cfg)])
    fb = oracle.replayed(s)
    out = []
    k = _first(fb != s.feedback)
    if k is not None:
        out.append((k, "feedback", _fmt(s.feedback[k]), _fmt(fb[k])))
    rt = oracle.replayed_reactions(s, s.feedback)  # a simulated participant's, from its own stream
    k = _first(rt != s.reaction_ms)
    if k is not None:
        out.append((k, "feedback reaction time (ms)", _fmt(s.reaction_ms[k]), _fmt(rt[k])))
    return out


def replay_learner(s: Steps, agent: Agent):
    """Re-drive one learner lane through the recorded steps with the learner's own part of the step
    (Agent.commit of the recorded action, Agent.learn, Agent.end_episode: what Agent.decide and the
    learner node do): returns the per-step snapshots it decided from (q, positive, negative, seen
    rows, tau) and the state after every episode. The decisions themselves are then evaluated for
    all steps at once (check_learner, with Learner.policy and shaping.sample)."""
    lr, table = agent.learner, agent.table
    n = len(s)
    q = np.empty((n, 5))
    pos = np.empty((n, 5), dtype=np.int64)
    neg = np.empty((n, 5), dtype=np.int64)
    seen = np.empty((n, 5), dtype=bool)
    tau = np.empty(n)
    states = table.state(s.x, s.y)
    after: dict[int, dict[str, np.ndarray]] = {}
    next_states = table.state(s.next_x, s.next_y)
    ends = s.terminated | s.truncated
    for k in range(n):
        st, sl = states[k], slice(k, k + 1)
        q[k], pos[k], neg[k], seen[k] = lr.q[0, st], lr.positive[0, st], lr.negative[0, st], lr.seen[0, st]
        tau[k] = lr.tau[0]
        agent.commit(states[sl], s.action[sl], s.perceived[sl], LANE0)
        p = Push(x=s.next_x[sl], y=s.next_y[sl], reward=s.reward[sl], terminated=s.terminated[sl], fell=s.fell[sl],
                 truncated=s.truncated[sl], state=next_states[sl])
        agent.learn(states[sl], s.action[sl], p, s.feedback[sl], LANE0)
        if ends[k]:
            agent.end_episode()
            after[int(s.episode[k])] = lr.state_dict()
    return (q, pos, neg, seen, tau), after


def initial_agent(s: Steps, parent: Recording | None = None) -> Agent:
    """A fresh learner, or for a resumed session the learner of its parent's checkpoint."""
    cfg = s.config
    agent = Agent(cfg.seed, table_of(cfg), learner_config_of(cfg), [lane_of(cfg)])
    if cfg.first_episode > 0:
        if parent is None:
            raise ValueError("a resumed session is verified from its parent recording")
        agent.learner.load_state_dict(learner_state(parent.checkpoint_before(cfg.first_episode)))
    return agent


def _checkpoint_difference(cp, state: dict[str, np.ndarray]) -> tuple[str, str, str] | None:
    """The first field (and index) where a recorded checkpoint differs from the recomputed state."""
    want = checkpoint_of(cp.header, state, cp.n_states, cp.seed)
    for field in ("lanes", "q", "positive", "negative", "seen", "tau", "next_episode"):
        rec, got = getattr(cp, field), getattr(want, field)
        if rec == got:  # plain Python equality: exact, and fast on lists
            continue
        if isinstance(got, list):
            if len(rec) != len(got):
                return f"checkpoint {field} length", _fmt(len(rec)), _fmt(len(got))
            i = next(i for i, (a, b) in enumerate(zip(rec, got)) if a != b)
            return f"checkpoint {field}[{i}]", _fmt(rec[i]), _fmt(got[i])
        return f"checkpoint {field}", _fmt(rec), _fmt(got)
    return None


def check_learner(s: Steps, parent: Recording | None = None) -> tuple[list[tuple[float, str, str, str]], int, str]:
    """Every action (candidates, probabilities, choice, tau) and every checkpoint, bit for bit; and
    how the probabilities compared if not bit for bit (a recording of numpy's own exp and log)."""
    cfg = s.config
    agent = initial_agent(s, parent)
    (q, pos, neg, seen, tau), after = replay_learner(s, agent)
    n = len(s)
    algos = np.full(n, algorithm_code(cfg.algorithm))
    u = agent.uniforms.gather(s.episode, s.step)
    snap = Learner.of_rows(algos, q, pos, neg, seen, tau, learner_config_of(cfg))
    cand, probs = snap.policy(np.zeros(n, dtype=np.int64), s.perceived, u[:, COIN])
    actions = sample(probs, u[:, DRAW])
    out: list[tuple[float, str, str, str]] = []
    comparison = ""
    for name, rec, got in (("action candidates", s.candidates, cand), ("action probabilities", s.probs, probs)):
        differs = (rec != got).any(axis=1) if n else np.zeros(0, dtype=bool)
        if name == "action probabilities" and differs.any() and not s.made_on:
            # Made before recordings named their math: numpy's own exp and log, whose last bit
            # depends on the CPU. Within the tolerance that is not a divergence; beyond it, the
            # first step beyond it is.
            far = ulps(rec, got).max(axis=1)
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
            out.append((k, name, _fmt(rec[k]), _fmt(got[k])))
    for name, rec, got in (("action", s.action, actions), ("action tau", s.tau, tau)):
        k = _first(rec != got)
        if k is not None:
            out.append((k, name, _fmt(rec[k]), _fmt(got[k])))
    last_step = {int(e): k for k, e in enumerate(s.episode)}
    checked = 0
    final = max(after, default=None)
    for e, state in sorted(after.items()):
        cp = s.checkpoints.get(e)
        k = last_step[e] + 0.5
        if cp is None and e == final and s.incomplete_from is not None:
            break  # the recording stops before the last episode's checkpoint: incomplete, not different
        if cp is None:
            out.append((k, "checkpoint", "none", f"checkpoint after episode {e}"))
            break
        checked += 1
        bad = _checkpoint_difference(cp, state)
        if bad is not None:
            out.append((k, *bad))
            break
    # A checkpoint of an episode the recording never played (a cut file may hold the one of the
    # episode after its last whole step): nothing it could be recomputed from.
    reach = max(after, default=s.config.first_episode - 1) + (1 if s.incomplete_from is not None else 0)
    never = [e for e in sorted(s.checkpoints) if e not in after and e > reach or e < s.config.first_episode]
    if never and len(s):
        out.append((len(s) - 0.5, "checkpoint", f"one of episode {never[0]}", f"{NEVER_PLAYED} that episode"))
    return out, checked, comparison


def verify(s: Steps, parent: Recording | None = None) -> Verdict:
    """Check a recorded session; the verdict names the first divergence in step order."""
    cfg = s.config
    found: list[tuple[float, int, str, str, str]] = []
    checked = ["learner", "environment", "attention"]
    if s.missing is not None:
        e, t, what = s.missing
        return Verdict(cfg.session, len(s), 0, 0, checked,
                       Divergence(cfg.run, e, t, f"{what} message", "none (missing from the recording)",
                                  f"{'an' if what[0] in 'AEIOU' else 'a'} {what}"))
    if cfg.attention == "page":  # perceived from live page signals, true from a person's toggle
        checked[checked.index("attention")] = "attention from the page taken as recorded"
        attention = []
    else:
        attention = check_attention(s, parent)
    for i, (k, *rest) in enumerate(check_environment(s) + attention):
        found.append((k, i, *rest))
    if cfg.teacher == "oracle":
        checked.append("teacher (oracle)")
        found += [(k, 10, *rest) for k, *rest in check_teacher(s)]
    learner_found, checkpoints, comparison = check_learner(s, parent)
    found += [(k, 20 + i, *rest) for i, (k, *rest) in enumerate(learner_found)]
    if not found:
        return Verdict(cfg.session, len(s), len(s), checkpoints, checked, None, s.incomplete_from, recovered(s), cfg.teacher,
                       comparison)
    k, _, what, rec, got = min(found, key=lambda f: (f[0], f[1]))
    i = int(k)
    where = provenance(s.made_on, not any(f[2] in DECISIONS for f in found))
    return Verdict(cfg.session, len(s), len(s), checkpoints, checked,
                   Divergence(cfg.run, int(s.episode[i]), int(s.step[i]), what, rec, got, where), s.incomplete_from,
                   recovered(s), cfg.teacher, comparison)


def proven_checkpoints(rec: Recording, session: str | None = None, parent: Recording | None = None) -> list[int]:
    """The episodes whose recorded checkpoint a one-lane session's recording proves: recomputed
    from the recorded inputs bit for bit, before the first divergence, of an episode the recording
    played to its end. A continuation (resume, crash recovery) starts from one of them only."""
    s = steps_of(rec, session)
    v = verify(s, parent)
    d = v.divergence
    # (a checkpoint of an episode never played is no reason to doubt the ones before it)
    upto = d.episode if d is not None and not d.recomputed.startswith(NEVER_PLAYED) else float("inf")
    played = set(s.episode.tolist())
    return sorted(e for e in s.checkpoints if e in played and e in s.episode_ends and e < upto)


def recovered(s: Steps) -> str:
    """How much of the session a recording holds, in words."""
    cfg = s.config
    done = len(s.episode_ends)
    file = "a truncated or corrupt file, read up to its last good chunk" if s.truncated_file else "no session end recorded"
    return f"{file}: {len(s)} whole steps and {done} of {cfg.episodes - cfg.first_episode} episodes recorded"
