"""Counter-based randomness (docs/design.md, "Randomness"): every uniform is a function of
(seed, run, stream, episode, step, purpose), so batched runs, services, replay and
resume draw the same numbers without sharing generator state."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from amps.core.errors import ConfigError

MAX_SEED = 9_223_372_036_854_775_807  # 2^63 - 1: an int64
"""The largest seed: what a session's config (and so a recording and the bus) can carry; the
in-process runner takes the same, so every seed it runs can also run over the bus."""

BLOCK_EPISODES = 64
"""Episodes per generator block: one SeedSequence per (seed, run, stream, block)."""

STREAMS: dict[str, tuple[int, tuple[str, ...]]] = {
    "learner": (0, ("amps_coin", "action")),
    "teacher": (1, ("give", "flip")),
    "sensor": (2, ("noise",)),
    "confusion": (3, ("mirror",)),
    "reaction": (4, ("delay",)),
}
"""Stream name -> (stream id, the purposes drawn at every step)."""


def purpose(stream: str, name: str) -> int:
    """Column index of `name` among the per-step uniforms of `stream`."""
    return STREAMS[stream][1].index(name)


def block_uniforms(seed: int, run: int, stream: str, block: int, steps: int) -> np.ndarray:
    """Uniforms of one block, shape (BLOCK_EPISODES, steps, purposes)."""
    stream_id, purposes = STREAMS[stream]
    ss = np.random.SeedSequence([seed, run, stream_id, block])
    return np.random.Generator(np.random.PCG64(ss)).random((BLOCK_EPISODES, steps, len(purposes)))


class Uniforms:
    """Per-step uniforms of one stream for a set of runs, materialised a block at a time."""

    def __init__(self, seed: int, runs: Sequence[int], stream: str, steps: int):
        if seed < 0:
            raise ConfigError(f"seed must be a non-negative integer, got {seed}")
        if stream not in STREAMS:
            raise ConfigError(f"unknown random stream {stream!r}; known: {', '.join(STREAMS)}")
        self.seed = int(seed)
        self.runs = [int(r) for r in runs]
        self.stream = stream
        self.steps = int(steps)
        self._block = -1
        self._data = np.empty((0,))

    def _load(self, block: int) -> np.ndarray:
        if block != self._block:
            self._data = np.stack(
                [block_uniforms(self.seed, r, self.stream, block, self.steps) for r in self.runs]
            )
            self._block = block
        return self._data

    def block(self, block: int) -> np.ndarray:
        """Uniforms of one block for every run, shape (runs, BLOCK_EPISODES, steps, purposes)."""
        return self._load(block)

    def episode(self, episode: int) -> np.ndarray:
        """Uniforms of one episode for every run, shape (runs, steps, purposes)."""
        block, within = divmod(int(episode), BLOCK_EPISODES)
        return self._load(block)[:, within]

    def gather(self, episodes: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """Uniforms of many (episode, step) pairs for every run, shape (runs, pairs, purposes);
        one generator per block, whatever the order of the pairs."""
        blocks, within = np.divmod(np.asarray(episodes), BLOCK_EPISODES)
        steps = np.asarray(steps)
        out = np.empty((len(self.runs), len(blocks), len(STREAMS[self.stream][1])))
        for b in np.unique(blocks):
            sel = blocks == b
            out[:, sel] = self._load(int(b))[:, within[sel], steps[sel]]
        return out

    def at(self, episode: int, step: int) -> np.ndarray:
        """Uniforms of one step for every run, shape (runs, purposes)."""
        return self.episode(episode)[:, step]
