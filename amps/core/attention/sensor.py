"""The noisy attention sensor (docs/design.md, "Attention"): the true attention, delayed and corrupted.

Errors come from a two-state Markov chain per lane (error / no error) whose long-run error rate is
the false-negative rate while the (delayed) truth is "attending" and the false-positive rate while
it is not; `flicker` is the mean length of a run of errors (0: errors independent from step to step).
Vectorised over lanes, with per-lane parameters, so a sweep runs as one batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amps.core.errors import ConfigError


@dataclass(frozen=True)
class SensorConfig:
    """How the perceived attention departs from the truth."""

    false_negative: float = 0.0
    """Long-run fraction of truly attended steps perceived as unattended."""
    false_positive: float = 0.0
    """Long-run fraction of truly unattended steps perceived as attended."""
    latency: int = 0
    """Steps by which the sensor lags the truth (before its first reading it perceives no one)."""
    flicker: float = 0.0
    """Mean run length of errors in steps (0: independent errors)."""

    def __post_init__(self) -> None:
        for name in ("false_negative", "false_positive"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ConfigError(f"{name.replace('_', '-')} must be in [0, 1), got {v}")
        if not 0 <= self.latency <= 10_000:
            raise ConfigError(f"latency must be >= 0 steps, got {self.latency}")
        if not (self.flicker == 0 or 1 <= self.flicker <= 1e6):  # (NaN too)
            raise ConfigError(f"flicker is a mean error-run length: 0 (independent) or >= 1 step, got {self.flicker}")
        worst = max(self.false_negative, self.false_positive)
        if self.flicker and worst / (1 - worst) > self.flicker:
            raise ConfigError(f"flicker {self.flicker} is too short for an error rate of {worst}: "
                             f"runs must average at least {worst / (1 - worst):.2f} steps")


def enter_stay(rate: np.ndarray, flicker: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P(error | no error before), P(error | error before) giving long-run `rate` and mean run `flicker`."""
    rate, flicker = np.asarray(rate, dtype=float), np.asarray(flicker, dtype=float)
    markov = flicker > 0
    f = np.where(markov, flicker, 1.0)
    stay = np.where(markov, 1.0 - 1.0 / f, rate)
    enter = np.where(markov, rate / np.maximum(1.0 - rate, 1e-300) / f, rate)
    return enter, stay


class NoisySensor:
    """Per-lane sensor state: the error chain and the latency line."""

    def __init__(self, configs: list[SensorConfig]):
        self.fn = np.array([c.false_negative for c in configs])
        self.fp = np.array([c.false_positive for c in configs])
        self.flicker = np.array([c.flicker for c in configs])
        self.latency = np.array([c.latency for c in configs], dtype=np.int64)
        self.error = np.zeros(len(configs), dtype=bool)
        depth = int(self.latency.max()) if len(configs) else 0
        self.line = np.zeros((len(configs), depth + 1), dtype=bool)  # line[:, d] = truth d steps ago

    def perceive(self, truth: np.ndarray, u: np.ndarray, lanes=None) -> np.ndarray:
        """Perceived attention of this step for the given lanes (None: all); only they advance."""
        sel = slice(None) if lanes is None else lanes
        perceived, after = self.peek(truth, u, sel)
        self.advance(sel, after)
        return perceived

    def peek(self, truth: np.ndarray, u: np.ndarray, lanes) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """What `perceive` would give for the given lanes, and the state they would have after it
        (rows aligned with `lanes`), without advancing them: `advance` does, for those that run."""
        old = self.line[lanes]
        line = np.empty_like(old)
        line[:, 1:] = old[:, :-1]
        line[:, 0] = truth
        latency = self.latency[lanes]
        delayed = line[np.arange(len(line)), latency]
        enter, stay = enter_stay(np.where(delayed, self.fn[lanes], self.fp[lanes]), self.flicker[lanes])
        error = np.asarray(u) < np.where(self.error[lanes], stay, enter)
        return delayed ^ error, (line, error)

    def advance(self, lanes, after: tuple[np.ndarray, np.ndarray]) -> None:
        """Give the lanes the state `peek` computed for them (rows aligned with `lanes`)."""
        self.line[lanes], self.error[lanes] = after
