"""Sweeps: the same experiment over a grid of sensor noise or teacher accuracy, as one batch."""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any, Sequence

import numpy as np

from amps.core.attention.sensor import SensorConfig
from amps.core.errors import ConfigError
from amps.core.simulation import Condition, SimConfig, simulate
from amps.lab.plots import COLORS, LABELS, _pyplot, save
from amps.lab.stats import ci95

SWEEPABLE = {"false-negative": float, "false-positive": float, "latency": int, "flicker": float, "accuracy": float}
SENSOR_PARAMS = ("false-negative", "false-positive", "latency", "flicker")


def parse_sweep(text: str) -> tuple[str, list]:
    """`name=v1,v2,...` -> (name, values); ValueError naming what is wrong."""
    name, sep, values = text.partition("=")
    name = name.strip().replace("_", "-")
    if not sep or name not in SWEEPABLE:
        raise ConfigError(f"--sweep takes NAME=v1,v2,... with NAME one of {', '.join(SWEEPABLE)}; got {text!r}")
    try:
        vals = [SWEEPABLE[name](v) for v in values.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--sweep {name}: values must be numbers, got {values!r}") from None
    if not vals:
        raise ConfigError(f"--sweep {name}: give at least one value")
    return name, vals


def grid(sweeps: Sequence[tuple[str, list]]) -> list[dict[str, Any]]:
    """Every combination of the swept values, first sweep varying slowest."""
    names = [n for n, _ in sweeps]
    return [dict(zip(names, combo)) for combo in itertools.product(*(v for _, v in sweeps))]


def condition_at(algorithm: str, schedule: str, base: SensorConfig | None, point: dict[str, Any]) -> Condition:
    """The condition of one grid point: sensor parameters and accuracy taken from the point."""
    swept = {p.replace("-", "_"): v for p, v in point.items() if p in SENSOR_PARAMS}
    sensor = dataclasses.replace(base or SensorConfig(), **swept) if swept or base is not None else None
    return Condition(algorithm, schedule, sensor=sensor, accuracy=point.get("accuracy"))


def run_sweep(sweeps, schedule: str, algorithms: Sequence[str], runs: int, config: SimConfig,
              base: SensorConfig | None = None, progress: bool = False) -> dict[str, Any]:
    """Simulate every grid point x algorithm; a JSON-ready document of per-point statistics."""
    points = grid(sweeps)
    conds = [(p, a, condition_at(a, schedule, base, p)) for p in points for a in algorithms]
    unique = list(dict.fromkeys(c for _, _, c in conds))
    result = simulate(unique, range(runs), config, progress=progress)
    rows = []
    for p, a, c in conds:
        sl = result.lanes_of(c)
        auc = result.returns[sl].sum(axis=1)
        dropped = (result.dropped[sl] & ~result.attended[sl]).sum(axis=1)
        mask = result.actions[sl] >= 0
        truth = np.repeat(result.attended[sl][:, :, None], mask.shape[2], axis=2)
        wrong = (result.perceived[sl] != truth) & mask
        rows.append({
            **p, "algorithm": a, "auc_mean": float(auc.mean()), "auc_sd": float(auc.std(ddof=1)) if runs > 1 else None,
            "auc_ci95": _ci(auc), "dropped_unattended_mean": float(dropped.mean()), "dropped_ci95": _ci(dropped),
            "perceived_wrong_attended": _rate(wrong & truth, mask & truth),
            "perceived_wrong_unattended": _rate(wrong & ~truth, mask & ~truth),
        })
    return {"schedule": schedule, "runs": runs, "episodes": config.episodes, "seed": config.seed,
            "sweeps": {n: v for n, v in sweeps}, "algorithms": list(algorithms), "points": rows,
            "steps": result.steps}


def _ci(x: np.ndarray) -> float:
    return float(ci95(x))


def _rate(num: np.ndarray, den: np.ndarray) -> float | None:
    d = int(den.sum())
    return float(num.sum() / d) if d else None


def sweep_table(doc: dict[str, Any]) -> str:
    """Markdown table of a sweep document."""
    names = list(doc["sweeps"])
    head = "| " + " | ".join(names) + " | algorithm | AUC mean | AUC SD | cups dropped unattended / run |"
    lines = [f"sweep on `{doc['schedule']}`, {doc['runs']} runs x {doc['episodes']} episodes, seed {doc['seed']}", "",
             head, "|" + " ---: |" * len(names) + " --- | ---: | ---: | ---: |"]
    for r in doc["points"]:
        lines.append("| " + " | ".join(str(r[n]) for n in names) + f" | {r['algorithm']} | {r['auc_mean']:.1f} | "
                     f"{r['auc_sd'] if r['auc_sd'] is None else round(r['auc_sd'], 1)} | {r['dropped_unattended_mean']:.2f} |")
    return "\n".join(lines)


def sweep_figure(doc: dict[str, Any], path) -> None:
    """AUC and cups dropped unattended against the first swept parameter, one line per algorithm
    (95% CI band), one column per value of the second swept parameter."""
    plt = _pyplot()
    names = list(doc["sweeps"])
    xname = names[0]
    cols = doc["sweeps"][names[1]] if len(names) > 1 else [None]
    fig, axes = plt.subplots(2, len(cols), figsize=(4.2 * len(cols), 6.4), dpi=110, squeeze=False, sharex=True, sharey="row")
    for j, cv in enumerate(cols):
        for a in doc["algorithms"]:
            rows = [r for r in doc["points"] if r["algorithm"] == a and (cv is None or r[names[1]] == cv)]
            x = np.array([r[xname] for r in rows], dtype=float)
            for i, (key, ci) in enumerate((("auc_mean", "auc_ci95"), ("dropped_unattended_mean", "dropped_ci95"))):
                y, h = np.array([r[key] for r in rows]), np.array([r[ci] for r in rows])
                ax = axes[i, j]
                ax.plot(x, y, "o-", color=COLORS.get(a), label=LABELS.get(a, a), lw=1.6, ms=4)
                ax.fill_between(x, y - h, y + h, color=COLORS.get(a), alpha=0.2, lw=0)
        axes[0, j].set_title(f"{names[1]} = {cv}" if cv is not None else f"schedule {doc['schedule']}", fontsize=10)
        axes[1, j].set_xlabel(xname)
    axes[0, 0].set_ylabel("AUC (sum of returns), 95% CI")
    axes[1, 0].set_ylabel("cups dropped while unattended / run")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{doc['runs']} runs x {doc['episodes']} episodes on {doc['schedule']}, seed {doc['seed']}", fontsize=10)
    save(fig, path)
