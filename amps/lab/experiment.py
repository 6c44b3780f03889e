"""Paper-style experiments (docs/design.md, "Experiments"): conditions over many runs, AUC statistics, reports."""

from __future__ import annotations

import math
from typing import Any, Sequence

from amps.core.attention.sensor import SensorConfig
from amps.core.simulation import Condition, SimConfig, SimResult, simulate
from amps.lab.stats import welch

PAPER_SCHEDULES = ("two-sessions", "half", "always")
PAPER_ALGORITHMS = ("amps", "ps")


def _finite(v: float) -> float | None:
    """JSON has no NaN: an undefined figure (e.g. unattended return under `always`) becomes null."""
    return None if math.isnan(v) else float(v)


def summarise(result: SimResult, condition: Condition) -> dict[str, Any]:
    """Per-condition figures: AUC mean/SD, returns attended/unattended, cups dropped unattended."""
    sl = result.lanes_of(condition)
    returns, attended, dropped = result.returns[sl], result.attended[sl], result.dropped[sl]
    auc = returns.sum(axis=1)
    unattended = ~attended
    return {
        "auc_mean": float(auc.mean()),
        "auc_sd": _finite(float(auc.std(ddof=1))) if len(auc) > 1 else None,
        "auc": auc.tolist(),
        "return_attended_mean": float(returns[attended].mean()) if attended.any() else None,
        "return_unattended_mean": float(returns[unattended].mean()) if unattended.any() else None,
        "dropped_unattended_mean": float((dropped & unattended).sum(axis=1).mean()),
        "dropped_mean": float(dropped.sum(axis=1).mean()),
        "returns": returns.tolist(),
    }


def run_schedules(
    schedules: Sequence[str], algorithms: Sequence[str], runs: int, config: SimConfig, progress: bool = False,
    sensor: SensorConfig | None = None,
) -> tuple[SimResult, dict[str, dict[str, Any]]]:
    """Simulate every (algorithm, schedule) in one batch and report each schedule like `report`."""
    conditions = [Condition(a, s, sensor) for s in schedules for a in algorithms]
    result = simulate(conditions, range(runs), config, progress=progress)
    return result, {s: report(result, s, algorithms, config, sensor) for s in schedules}


def report(result: SimResult, schedule: str, algorithms: Sequence[str], config: SimConfig,
           sensor: SensorConfig | None = None) -> dict[str, Any]:
    """The JSON document of one schedule (shape given in issue 2)."""
    algos = {a: summarise(result, Condition(a, schedule, sensor)) for a in algorithms}
    out: dict[str, Any] = {
        "schedule": schedule,
        "runs": len(result.runs),
        "episodes": config.episodes,
        "seed": config.seed,
        "attended": result.attended[result.lanes_of(Condition(algorithms[0], schedule, sensor))][0].tolist(),
        "attention": "noisy" if sensor else "scheduled",
        "sensor": sensor.__dict__ if sensor else None,
        "algorithms": algos,
        "comparison": {},
    }
    names = list(algorithms)
    for a, b in (("amps", "ps"), ("amps", "q"), ("ps", "q")):
        if a in names and b in names and len(result.runs) > 1:
            w = welch(algos[a]["auc"], algos[b]["auc"])
            out["comparison"][f"{a}_vs_{b}"] = w.__dict__
    return out


def _fmt(v: float, digits: int = 1) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def table_markdown(doc: dict[str, Any]) -> str:
    """The printed result table of one schedule, as Markdown."""
    lines = [
        f"schedule `{doc['schedule']}`, {doc['runs']} runs x {doc['episodes']} episodes, seed {doc['seed']}",
        "",
        "| algorithm | AUC mean | AUC SD | return attended | return unattended | cups dropped unattended / run |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name, a in doc["algorithms"].items():
        lines.append(
            f"| {name} | {_fmt(a['auc_mean'])} | {_fmt(a['auc_sd'])} | {_fmt(a['return_attended_mean'], 2)} | "
            f"{_fmt(a['return_unattended_mean'], 2)} | {_fmt(a['dropped_unattended_mean'], 2)} |"
        )
    if doc["comparison"]:
        lines += ["", "| comparison | increase of mean AUC | Welch t | df | p |", "| --- | ---: | ---: | ---: | ---: |"]
        for name, c in doc["comparison"].items():
            lines.append(
                f"| {name.replace('_vs_', ' vs ')} | {_fmt(c['increase_pct'])}% | {_fmt(c['t'], 2)} | "
                f"{_fmt(c['df'], 1)} | {c['p']:.2e} |"
            )
    return "\n".join(lines)
