"""Verify a recording bit for bit: re-drive a fresh learner from the recorded inputs, and re-derive
every simulated source (environment, attention schedule, oracle), with the same cores, batched over
the recorded steps wherever the data allow."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from amps.attention import attended_episodes
from amps.cup import push
from amps.learner import Learner
from amps.lockstep import AttentionNode, checkpoint_fields, learner_config_of, oracle_of, table_of
from amps.randomness import Uniforms, purpose
from amps.shaping import algorithm_code, sample
from amps.teacher import feedback_for, true_label
from replay.steps import Steps


@dataclass(frozen=True)
class Divergence:
    """The first place where the recording and the recomputation disagree."""

    run: int
    episode: int
    step: int
    what: str
    recorded: str
    recomputed: str

    def line(self) -> str:
        return (f"diverges at (run {self.run}, episode {self.episode}, step {self.step}): {self.what}: "
                f"recorded {self.recorded}, recomputed {self.recomputed}")


@dataclass
class Verdict:
    session: str
    steps: int
    actions: int
    checkpoints: int
    checked: list[str]
    divergence: Divergence | None

    @property
    def identical(self) -> bool:
        return self.divergence is None


def uniforms_at(cfg, stream: str, episodes: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """The (seed, run, stream) uniforms of every recorded (episode, step), shape (K, purposes)."""
    return Uniforms(cfg.seed, [cfg.run], stream, cfg.max_pushes).gather(episodes, steps)[0]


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
    p = push(table, s.x, s.y, s.action)
    trunc = ~p.terminated & (s.step + 1 >= table.max_pushes)
    out = []
    for name, rec, got in (("transition next_x", s.next_x, p.x), ("transition next_y", s.next_y, p.y),
                           ("transition reward", s.reward, p.reward), ("transition terminated", s.terminated, p.terminated),
                           ("transition truncated", s.truncated, trunc), ("transition fell", s.fell, p.fell)):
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


def check_attention(s: Steps) -> list[tuple[int, str, str, str]]:
    """True attention from the schedule; perceived attention from the configured tracker."""
    truth = attended_episodes(s.config.schedule, s.config.episodes)[s.episode]
    out = []
    k = _first(truth != s.truth)
    if k is not None:
        out.append((k, "true attention", _fmt(s.truth[k]), _fmt(truth[k])))
    if s.config.attention == "scheduled":
        perceived = s.truth
    else:  # the tracker's own per-step perception, run over the recorded truth in step order
        tracker = AttentionNode(s.config)
        perceived = np.array([tracker.perceive(int(e), int(t), bool(x)) for e, t, x in zip(s.episode, s.step, s.truth)],
                             dtype=bool)
    k = _first(s.perceived != perceived)
    if k is not None:
        out.append((k, "perceived attention", _fmt(s.perceived[k]), _fmt(perceived[k])))
    return out


def check_teacher(s: Steps) -> list[tuple[int, str, str, str]]:
    """Oracle feedback recomputed from the recorded transitions and true attention."""
    cfg, table = s.config, table_of(s.config)
    u = uniforms_at(cfg, "teacher", s.episode, s.step)
    label = true_label(table, s.x, s.y, s.action, s.next_x, s.next_y, s.fell)
    fb = feedback_for(oracle_of(cfg), label, s.truth, u[:, purpose("teacher", "give")], u[:, purpose("teacher", "flip")])
    k = _first(fb != s.feedback)
    return [] if k is None else [(k, "feedback", _fmt(s.feedback[k]), _fmt(fb[k]))]


def replay_learner(s: Steps, learner: Learner | None = None):
    """Re-drive one learner lane through the recorded steps: returns the per-step snapshots it decided
    from (q, positive, negative, seen rows, tau) and the state after every episode."""
    cfg, table = s.config, table_of(s.config)
    lr = learner or Learner(np.array([algorithm_code(cfg.algorithm)]), table.n_states, learner_config_of(cfg))
    n = len(s)
    q = np.empty((n, 5))
    pos = np.empty((n, 5), dtype=np.int64)
    neg = np.empty((n, 5), dtype=np.int64)
    seen = np.empty((n, 5), dtype=bool)
    tau = np.empty(n)
    states = table.state(s.x, s.y)
    next_states = table.state(s.next_x, s.next_y)
    after: dict[int, dict[str, np.ndarray]] = {}
    true1 = np.array([True])
    ends = s.terminated | s.truncated
    for k in range(n):
        st = states[k : k + 1]
        a = s.action[k : k + 1]
        q[k], pos[k], neg[k], seen[k] = lr.q[0, st[0]], lr.positive[0, st[0]], lr.negative[0, st[0]], lr.seen[0, st[0]]
        tau[k] = lr.tau[0]
        if s.perceived[k]:  # mark_seen and hear are no-ops otherwise: skip the calls
            lr.mark_seen(st, a, s.perceived[k : k + 1])
        lr.learn(st, a, s.reward[k : k + 1], next_states[k : k + 1], s.terminated[k : k + 1], true1)
        if s.feedback[k]:
            lr.hear(st, a, s.feedback[k : k + 1])
        if ends[k]:
            lr.end_episode()
            after[int(s.episode[k])] = lr.state_dict()
    return (q, pos, neg, seen, tau), after, lr


def initial_learner(s: Steps) -> Learner:
    """A fresh learner, or for a resumed session the parent recording's checkpoint."""
    cfg = s.config
    lr = Learner(np.array([algorithm_code(cfg.algorithm)]), table_of(cfg).n_states, learner_config_of(cfg))
    if cfg.first_episode > 0:
        from amps.lockstep import checkpoint_state
        from replay.resume import checkpoint_before

        lr.load_state_dict(checkpoint_state(checkpoint_before(cfg.parent_recording, cfg.first_episode)))
    return lr


def _checkpoint_difference(cp, state: dict[str, np.ndarray]) -> tuple[str, str, str] | None:
    """The first field (and index) where a recorded checkpoint differs from the recomputed state."""
    for field, got in checkpoint_fields(state).items():
        rec = getattr(cp, field)
        if rec == got:  # plain Python equality: exact, and fast on lists
            continue
        if isinstance(got, list):
            if len(rec) != len(got):
                return f"checkpoint {field} length", _fmt(len(rec)), _fmt(len(got))
            i = next(i for i, (a, b) in enumerate(zip(rec, got)) if a != b)
            return f"checkpoint {field}[{i}]", _fmt(rec[i]), _fmt(got[i])
        return f"checkpoint {field}", _fmt(rec), _fmt(got)
    return None


def check_learner(s: Steps) -> tuple[list[tuple[float, str, str, str]], int]:
    """Every action (candidates, probabilities, choice, tau) and every checkpoint, bit for bit."""
    cfg = s.config
    (q, pos, neg, seen, tau), after, _ = replay_learner(s, initial_learner(s))
    n = len(s)
    algos = np.full(n, algorithm_code(cfg.algorithm))
    u = uniforms_at(cfg, "learner", s.episode, s.step)
    snap = Learner.of_rows(algos, q, pos, neg, seen, tau, learner_config_of(cfg))
    cand, probs = snap.policy(np.zeros(n, dtype=np.int64), s.perceived, u[:, purpose("learner", "amps_coin")])
    actions = sample(probs, u[:, purpose("learner", "action")])
    out: list[tuple[float, str, str, str]] = []
    for name, rec, got in (("action candidates", s.candidates, cand), ("action probabilities", s.probs, probs)):
        k = _first((rec != got).any(axis=1)) if n else None
        if k is not None:
            out.append((k, name, _fmt(rec[k]), _fmt(got[k])))
    for name, rec, got in (("action", s.action, actions), ("action tau", s.tau, tau)):
        k = _first(rec != got)
        if k is not None:
            out.append((k, name, _fmt(rec[k]), _fmt(got[k])))
    last_step = {int(e): k for k, e in enumerate(s.episode)}
    checked = 0
    for e, state in sorted(after.items()):
        cp = s.checkpoints.get(e)
        k = last_step[e] + 0.5
        if cp is None:
            out.append((k, "checkpoint", "none", f"checkpoint after episode {e}"))
            break
        checked += 1
        bad = _checkpoint_difference(cp, state)
        if bad is not None:
            out.append((k, *bad))
            break
    return out, checked


def verify(s: Steps) -> Verdict:
    """Check a recorded session; the verdict names the first divergence in step order."""
    cfg = s.config
    found: list[tuple[float, int, str, str, str]] = []
    checked = ["learner", "environment", "attention"]
    if s.missing is not None:
        e, t, what = s.missing
        return Verdict(cfg.session, len(s), 0, 0, checked,
                       Divergence(cfg.run, e, t, f"{what} message", "none (missing from the recording)", f"a {what}"))
    for check in (check_environment, check_attention):
        found += [(k, i, *rest) for i, (k, *rest) in enumerate(check(s))]
    if cfg.teacher == "oracle":
        checked.append("teacher (oracle)")
        found += [(k, 10, *rest) for k, *rest in check_teacher(s)]
    learner_found, checkpoints = check_learner(s)
    found += [(k, 20 + i, *rest) for i, (k, *rest) in enumerate(learner_found)]
    if not found:
        return Verdict(cfg.session, len(s), len(s), checkpoints, checked, None)
    k, _, what, rec, got = min(found, key=lambda f: (f[0], f[1]))
    i = int(k)
    return Verdict(cfg.session, len(s), len(s), checkpoints, checked,
                   Divergence(cfg.run, int(s.episode[i]), int(s.step[i]), what, rec, got))
