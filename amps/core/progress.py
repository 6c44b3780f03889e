"""Progress bars on long work, shown only on a terminal (never in captured or piped stderr)."""

from __future__ import annotations

import sys


class _Silent:
    def update(self, n: int = 1) -> None:
        pass

    def set_postfix(self, **_) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int, desc: str, unit: str):
    """A tqdm bar on stderr when it is a terminal, else an object with the same methods that does nothing."""
    if not sys.stderr.isatty():
        return _Silent()
    from tqdm import tqdm  # lazy: tqdm costs ~60 ms of start-up, only worth it on a terminal

    return tqdm(total=total, desc=desc, unit=unit, leave=False)
