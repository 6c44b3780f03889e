"""`amps export`: a recording as pandas tables (Parquet or CSV) and a feedback heat map: one lane or many, one shape."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.colors import LinearSegmentedColormap, TwoSlopeNorm
from matplotlib.patches import Circle, Polygon

from amps.core.tasks.cup import ACTIONS, MOVES
from amps.engine.cores import conditions_of
from amps.engine.nodes import table_of
from amps.lab.plots import _pyplot, save
from amps.replay.steps import Steps


def tables(s: Steps) -> dict[str, pd.DataFrame]:
    """One row per lane-step, per lane-episode and per feedback given (the lane, its condition and
    run as columns: one lane or many, one shape)."""
    cfg = s.config
    names = [c.name for c in conditions_of(cfg)]

    def who(lanes: np.ndarray) -> dict:
        return {"session": cfg.session, "lane": lanes, "condition": pd.Categorical.from_codes(lanes // cfg.runs, names),
                "run": cfg.run + lanes % cfg.runs}

    steps = pd.DataFrame({
        **who(s.lane), "episode": s.episode, "step": s.step, "x": s.x, "y": s.y,
        "state": table_of(cfg).state(s.x, s.y), "action": pd.Categorical.from_codes(s.action, ACTIONS),
        "perceived_attention": s.perceived, "true_attention": s.truth, "reward": s.reward,
        "next_x": s.next_x, "next_y": s.next_y, "terminated": s.terminated, "truncated": s.truncated,
        "fell": s.fell, "feedback": s.feedback, "feedback_source": pd.Categorical(s.feedback_source),
        "reaction_ms": s.reaction_ms, "tau": s.tau,
        **{f"p_{a}": s.probs[:, i] for i, a in enumerate(ACTIONS)},
        **{f"candidate_{a}": s.candidates[:, i] for i, a in enumerate(ACTIONS)},
    })
    le, ee = np.nonzero(~np.isnan(s.ends["ret"]))
    episodes = pd.DataFrame({
        **who(le), "episode": ee, "return": s.ends["ret"][le, ee], "steps": s.ends["steps"][le, ee],
        "dropped": s.ends["dropped"][le, ee] > 0, "truncated": s.ends["truncated"][le, ee] > 0,
    })
    attended = steps.groupby(["lane", "episode"])["true_attention"].first()
    episodes["true_attention"] = [attended.get((lane, e)) for lane, e in zip(le.tolist(), ee.tolist())]
    feedback = steps.loc[steps["feedback"] != 0, ["session", "lane", "condition", "run", "episode", "step", "x", "y", "state",
                                                   "action", "true_attention", "feedback", "feedback_source",
                                                   "reaction_ms"]].reset_index(drop=True)
    return {"steps": steps, "episodes": episodes, "feedback": feedback}


def write(s: Steps, out: Path, csv: bool = False) -> list[Path]:
    """Write the tables and the heat map into `out`; return the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, df in tables(s).items():
        p = out / f"{name}.{'csv' if csv else 'parquet'}"
        df.to_csv(p, index=False) if csv else df.to_parquet(p, index=False)
        paths.append(p)
    paths.append(heatmap(s, out / "feedback.png"))
    return paths


def heatmap(s: Steps, path: Path) -> Path:
    """Net feedback per cell and action over the table: per cell, the triangle against an edge is the
    push that way, the disc in the middle is `end` (the figure says so); green good, red bad, white none."""
    plt = _pyplot()

    table = table_of(s.config)
    net = np.zeros((table.width, table.depth, len(ACTIONS)))
    np.add.at(net, (s.x, s.y, s.action), s.feedback)
    lim = max(1.0, float(np.abs(net).max()))
    cmap = LinearSegmentedColormap.from_list("bad-none-good", ["#c0392b", "#ffffff", "#1e8449"])
    norm = TwoSlopeNorm(vmin=-lim, vcenter=0.0, vmax=lim)
    fig, ax = plt.subplots(figsize=(1.1 * table.width + 1.6, 1.1 * table.depth), dpi=110)
    for x in range(table.width):
        for y in range(table.depth):
            c = np.array([x, y], dtype=float)
            for a, (dx, dy) in enumerate(MOVES[:4]):
                d, p = np.array([dx, dy]) * 0.5, np.array([-dy, dx]) * 0.5
                tri = [c, c + d + p, c + d - p]
                ax.add_patch(Polygon(tri, closed=True, facecolor=cmap(norm(net[x, y, a])) if net[x, y, a] else "white",
                                     edgecolor="0.75", lw=0.5))
            ax.add_patch(Circle(c, 0.17, facecolor=cmap(norm(net[x, y, 4])) if net[x, y, 4] else "white",
                                edgecolor="0.5", lw=0.6))
    ax.add_patch(plt.Rectangle((table.goal[0] - 0.5, table.goal[1] - 0.5), 1, 1, fill=False, ec="gold", lw=3, label="goal"))
    ax.add_patch(plt.Rectangle((table.start[0] - 0.5, table.start[1] - 0.5), 1, 1, fill=False, ec="0.2", lw=2,
                               ls="--", label="start"))
    ax.set_xlim(-0.5, table.width - 0.5)
    ax.set_ylim(-0.5, table.depth - 0.5)
    ax.set_aspect("equal")
    ax.set_xticks(range(table.width))
    ax.set_yticks(range(table.depth))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    cfg = s.config
    what = f"{cfg.algorithm} on {cfg.schedule}" if s.lanes == 1 else f"{s.lanes} lanes ({', '.join(cfg.conditions) or cfg.algorithm})"
    ax.set_title(f"Net feedback per cell and action\n{cfg.session}: {what}", fontsize=9)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, label="good - bad clicks", shrink=0.8)
    ax.legend(loc="upper left", fontsize=7, bbox_to_anchor=(0, 1.0))
    fig.text(0.02, 0.005, "Each cell is cut into four triangles: the one against its north edge is the push north\n"
             "(likewise south, east and west); the circle in the middle is 'end'.",
             fontsize=7, va="bottom", ha="left", color="0.25")
    return save(fig, path, bottom=0.06)
