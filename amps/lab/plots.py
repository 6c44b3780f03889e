"""Figures: learning curves with 95% confidence bands and the attended episodes shaded."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from amps.lab.stats import ci95

COLORS = {"amps": "#1b7837", "ps": "#2166ac", "q": "#b2182b"}
LABELS = {"amps": "AMPS", "ps": "Policy shaping", "q": "Q-learning"}


def _pyplot():
    """matplotlib.pyplot on the Agg backend; imported on first use (lazy: ~0.5 s of start-up that
    only a command drawing a figure should pay)."""
    import matplotlib  # lazy: start-up

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: start-up

    return plt


def mean_band(returns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean over runs and the half-width of its 95% confidence interval."""
    returns = np.asarray(returns, dtype=float)
    return returns.mean(axis=0), ci95(returns)


def shade_attended(ax, attended: np.ndarray, label: str = "teacher attending") -> None:
    """Grey spans behind the curves for every block of attended episodes."""
    attended = np.asarray(attended, dtype=bool)
    e, first = 0, True
    while e < len(attended):
        if attended[e]:
            start = e
            while e < len(attended) and attended[e]:
                e += 1
            ax.axvspan(start - 0.5, e - 0.5, color="0.88", zorder=0, label=label if first else None)
            first = False
        else:
            e += 1


def learning_curves(doc: dict[str, Any], path: str | Path, title: str | None = None) -> Path:
    """Save the learning-curve figure of one schedule's experiment document."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    shade_attended(ax, np.asarray(doc["attended"]))
    for name, a in doc["algorithms"].items():
        r = np.asarray(a["returns"], dtype=float)
        mean, half = mean_band(r)
        x = np.arange(len(mean))
        color = COLORS.get(name)
        ax.plot(x, mean, color=color, lw=1.6, label=f"{LABELS.get(name, name)} (AUC {a['auc_mean']:.0f})")
        ax.fill_between(x, mean - half, mean + half, color=color, alpha=0.25, lw=0)
    ax.axhline(96, color="0.4", ls=":", lw=1, label="best return (96)")
    ax.set_xlabel("episode")
    ax.set_ylabel("mean return (95% CI)")
    ax.set_title(title or f"Schedule {doc['schedule']}: {doc['runs']} runs, seed {doc['seed']}")
    ax.set_xlim(-0.5, doc["episodes"] - 0.5)
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    return save(fig, path)


def save(fig, path: str | Path, bottom: float = 0.0) -> Path:
    """Lay out (keeping `bottom` of the height free, for a caption), write (creating the folder) and close a figure."""
    plt = _pyplot()
    fig.tight_layout(rect=(0, bottom, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
