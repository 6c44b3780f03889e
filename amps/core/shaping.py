"""Action selection: Boltzmann Q, policy shaping (PS) and attention-modified PS (AMPS)."""

from __future__ import annotations

import numpy as np

from amps.core import ieeemath
from amps.core.errors import ConfigError

ALGORITHMS = ("q", "ps", "amps")
"""Plain Q-learning, policy shaping, attention-modified policy shaping; index = algorithm code."""
Q, PS, AMPS = range(3)


def algorithm_code(name: str) -> int:
    """Code of an algorithm name; ValueError naming the choices otherwise."""
    try:
        return ALGORITHMS.index(name)
    except ValueError:
        raise ConfigError(f"unknown algorithm {name!r}; choose from {', '.join(ALGORITHMS)}") from None


_LOGC_SPAN = 1024
"""log_confidence keeps a table of its values for |delta| <= this, per confidence."""
_logc_tables: dict[float, np.ndarray] = {}


def _log_confidence(delta: np.ndarray, confidence: float) -> np.ndarray:
    k = ieeemath.log(confidence / (1.0 - confidence))
    return -ieeemath.logaddexp0(-np.asarray(delta, dtype=np.float64) * k)


def log_confidence(delta: np.ndarray, confidence: float) -> np.ndarray:
    """log Pr_c = log(C^d / (C^d + (1-C)^d)) = -log(1 + ((1-C)/C)^d), without overflow, with the
    CPU-independent exp and log of amps.core.ieeemath (as everything that decides an action).

    delta is a count balance (integers): looked up in a table of the same function's values for
    |delta| <= _LOGC_SPAN, computed beyond it, so the bits do not depend on which way."""
    table = _logc_tables.get(confidence)
    if table is None:
        table = _logc_tables[confidence] = _log_confidence(np.arange(-_LOGC_SPAN, _LOGC_SPAN + 1), confidence)
    delta = np.asarray(delta)
    if delta.dtype.kind not in "iu":
        return _log_confidence(delta, confidence)
    inside = np.abs(delta) <= _LOGC_SPAN
    out = table.take(np.where(inside, delta + _LOGC_SPAN, 0))
    if not inside.all():
        out = np.where(inside, out, _log_confidence(delta, confidence))
    return out


def feedback_confidence(delta: np.ndarray, confidence: float) -> np.ndarray:
    """Pr_c(a): probability that action a is right given its feedback balance delta."""
    return ieeemath.exp(log_confidence(delta, confidence))


# Row reductions over the few action columns, written column by column: numpy's axis-1 reductions
# cost ~10x more per call on (lanes, 5) arrays. Same left-to-right order, so the same bits.
def row_max(a: np.ndarray) -> np.ndarray:
    """Maximum of each row."""
    out = a[:, 0]
    for j in range(1, a.shape[1]):
        out = np.maximum(out, a[:, j])
    return out


def row_sum(a: np.ndarray) -> np.ndarray:
    """Sum of each row, left to right."""
    out = a[:, 0]
    for j in range(1, a.shape[1]):
        out = out + a[:, j]
    return out


def row_any(a: np.ndarray) -> np.ndarray:
    """Whether any entry of each row is true."""
    out = a[:, 0]
    for j in range(1, a.shape[1]):
        out = out | a[:, j]
    return out


def candidate_sets(
    algorithm: np.ndarray, attended: np.ndarray, seen: np.ndarray, good: np.ndarray,
    u_coin: np.ndarray, unseen_prob: float = 0.5,
) -> np.ndarray:
    """Candidate actions per lane (bool, shape (lanes, actions)) by the rules of AMPS (docs/design.md, "PS and AMPS").

    Q and PS lanes always get every action. AMPS lanes: attended -> with probability
    `unseen_prob` the unseen actions, else the approved ones; unattended -> the approved ones;
    an empty choice falls back to every action.
    """
    algorithm = np.asarray(algorithm)
    attended = np.asarray(attended, dtype=bool)
    explore = attended & (np.asarray(u_coin) < unseen_prob)
    chosen = np.where(explore[:, None], ~seen, good)
    empty = ~row_any(chosen)
    use_all = (algorithm != AMPS) | empty
    return np.where(use_all[:, None], True, chosen)


def action_probs(
    algorithm: np.ndarray, q: np.ndarray, delta: np.ndarray, tau: np.ndarray,
    candidates: np.ndarray, confidence: float,
) -> np.ndarray:
    """Pr(a) proportional to Pr_q(a) * Pr_c(a) over the candidates (Pr_q alone for plain Q)."""
    return shaped_probs(algorithm, q, log_confidence(delta, confidence), tau, candidates)


def shaped_probs(algorithm: np.ndarray, q: np.ndarray, logc: np.ndarray, tau: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """`action_probs` given log Pr_c already (the learner keeps it beside its counts).

    Computed in log space with the maximum subtracted, so large Q / tau and large |delta| are safe.
    """
    logits = q / np.asarray(tau)[:, None]
    shaped = np.asarray(algorithm) != Q
    logits = np.where(shaped[:, None], logits + logc, logits)
    logits = np.where(candidates, logits, -np.inf)
    w = ieeemath.exp(logits - row_max(logits)[:, None])
    return w / row_sum(w)[:, None]


def sample(probs: np.ndarray, u: np.ndarray) -> np.ndarray:
    """First index whose cumulative probability exceeds u, per lane (never a zero-probability action).

    The cumulative sums add the columns left to right, as always; kept in place, one row of the
    transpose at a time."""
    u = np.asarray(u)
    pt = probs.T
    positive = pt > 0
    cum = pt[0].copy()
    idx = (cum <= u).astype(np.int64)
    last = np.zeros(len(probs), dtype=np.int64)
    for j in range(1, pt.shape[0]):
        cum += pt[j]
        idx += cum <= u
        last[positive[j]] = j
    np.minimum(idx, last, out=idx)
    return idx
