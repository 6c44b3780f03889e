"""`amps study analyze`: the study's analysis of a folder of participant sessions.

Per participant: the AUC of its live episodes (from its recording), then its learner continued
from the last checkpoint in simulation `runs` times to `to_episode` (amps.replay.resume, the same
function as `amps resume`, so continuation r equals `amps resume` run r) and the mean AUC of that
continuation. Between the algorithms: mean, SD, Student's t with pooled variance (the study's t(8))
and Welch's t. The numbers are a function of the recordings (and `seed`, if given): run twice, the
same. Figures: the paper's 6(a), 6(b), 7 and 5 (FIGURES), drawn from the document alone.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from amps.core.attention.schedules import attended_episodes
from amps.core.errors import ConfigError
from amps.core.progress import progress_bar
from amps.core.tasks.cup import ACTIONS
from amps.core.teacher import OracleConfig, true_label
from amps.engine.nodes import ORACLE_FIELDS, oracle_of, table_of
from amps.lab.plots import COLORS, LABELS, _pyplot, save, shade_attended
from amps.lab.stats import student, welch
from amps.replay.resume import resume
from amps.replay.steps import steps_of
from amps.study import survey
from amps.study.protocol import (
    ALGORITHMS,
    ATTENTIONS,
    CONTINUE_TO,
    DEFAULT_READING,
    EPISODES,
    PAPER,
    READINGS,
    SCHEDULE,
    TEACHERS,
    Participant,
    hint,
    participant_seed,
    scan,
)


def check_reading(teacher: str, attention: str) -> None:
    """A reading of the continuation must be one of READINGS; ConfigError saying why not."""
    if teacher not in TEACHERS:
        raise ConfigError(f"--teacher {teacher}: one of {', '.join(TEACHERS)}")
    if attention not in ATTENTIONS:
        raise ConfigError(f"--attention {attention}: one of {', '.join(ATTENTIONS)}")
    if teacher == "none" and attention != "never":
        raise ConfigError(f"--teacher none has nobody to watch: --attention {attention} goes with a teacher (oracle or self)")
    if teacher != "none" and attention == "never":
        raise ConfigError(f"--teacher {teacher} with --attention never never watches: that is --teacher none")


def continuation_schedule(attention: str, to_episode: int) -> str:
    """The schedule of the live episodes (the study's), then the continuation's attention: the
    study's schedule itself when nobody watches after it, else its watched episodes and the
    continuation's (ATTENTIONS) as episode ranges."""
    if attention == "never":
        return SCHEDULE
    e = np.arange(EPISODES, to_episode)
    live = attended_episodes(SCHEDULE, EPISODES)
    later = live[e % EPISODES] if attention == "study" else attended_episodes(attention, to_episode)[EPISODES:]
    runs: list[list[int]] = []
    for i in np.flatnonzero(np.concatenate([live, later])).tolist():
        if runs and runs[-1][1] == i - 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ",".join(f"{a}-{b}" for a, b in runs)


def self_traits(p: Participant) -> OracleConfig:
    """The participant's own simulated self: a simulated participant's recorded traits; for a
    person, an oracle with the person's measured feedback probability (feedback given per watched
    step of the live session) and accuracy (the share of the person's labels that are the oracle's
    label of the same push; a confused or wrong click counts against it)."""
    cfg = p.config
    if cfg.teacher == "oracle":
        return oracle_of(cfg)
    watched = given = right = 0
    table = table_of(cfg)
    for part, a, b in p.ranges():
        s = steps_of(part, p.pid)
        keep = (s.episode >= a) & (s.episode < b) & s.truth
        fb = s.feedback[keep]
        label = true_label(table, s.x[keep], s.y[keep], s.action[keep], s.next_x[keep], s.next_y[keep], s.fell[keep])
        watched += int(keep.sum())
        given += int((fb != 0).sum())
        right += int(((fb != 0) & (fb == label)).sum())
    return OracleConfig(feedback_prob=given / watched if watched else 0.0, accuracy=right / given if given else 1.0)


def continuation_oracle(p: Participant, teacher: str) -> OracleConfig | None:
    """The continuation's teacher (None: the recorded one, which nobody watching leaves unused)."""
    return {"none": None, "oracle": OracleConfig(), "self": self_traits(p) if teacher == "self" else None}[teacher]


def live_feedback(p: Participant) -> int:
    """Feedback (good or bad) the participant gave in its live episodes."""
    return sum(int((s.feedback[(s.episode >= a) & (s.episode < b)] != 0).sum())
               for s, a, b in ((steps_of(part, p.pid), a, b) for part, a, b in p.ranges()))


def participant_numbers(p: Participant, runs: int, to_episode: int, teacher: str, seed: int | None,
                        attention: str | None = None) -> dict[str, Any]:
    """One participant's row: its live returns and AUC, and its simulated continuation under the
    reading (teacher, attention)."""
    attention = attention or ("never" if teacher == "none" else DEFAULT_READING[1])
    got = p.returns()
    live = [got[e] for e in range(EPISODES)]
    parent = p.parts[-2] if len(p.parts) > 1 else None
    seed = None if seed is None else participant_seed(seed, p.pid)  # participants still share no stream
    oracle = continuation_oracle(p, teacher)
    doc, result = resume(p.last, EPISODES, to_episode, runs, continuation_schedule(attention, to_episode), seed,
                         parent=parent, oracle=oracle)
    cfg = p.config
    return {
        "participant": p.pid, "algorithm": cfg.algorithm, "teacher": cfg.teacher, "seed": cfg.seed,
        "continuation_seed": doc["seed"], "continuation_teacher": teacher, "continuation_attention": attention,
        "continuation_oracle": dataclasses.asdict(oracle) if oracle is not None else None,
        "recordings": [str(r.path.name) for r in p.parts],
        "traits": {k: getattr(cfg, k) for k in ORACLE_FIELDS} if cfg.teacher == "oracle" else None,
        "live_returns": live, "live_auc": float(sum(live)),
        "live_feedback": live_feedback(p),
        "continuation_runs": doc["run_ids"], "continuation_auc": [float(sum(r)) for r in doc["returns"]],
        "continuation_auc_mean": doc["auc_continuation_mean"], "continuation_auc_sd": doc["auc_continuation_sd"],
        "continuation_mean_return": doc["mean_return"],
        "continuation_feedback_mean": float((result.feedback != 0).sum(axis=(1, 2)).mean()),
    }


def compare(rows: list[dict], key: str) -> tuple[dict[str, Any], list[str]]:
    """The two algorithms on one measure: n, mean, SD each; Student's and Welch's t where both have two."""
    out: dict[str, Any] = {}
    lines: list[str] = []
    for a in ALGORITHMS:
        v = [r[key] for r in rows if r["algorithm"] == a]
        out[a] = {"n": len(v), "mean": float(np.mean(v)) if v else None, "sd": float(np.std(v, ddof=1)) if len(v) > 1 else None}
    small = [a for a in ALGORITHMS if out[a]["n"] < 2]
    if small:
        lines = [f"{a}: {'no participants' if out[a]['n'] == 0 else 'one participant'}: no t tests between the algorithms"
                 for a in small]
        return out, lines
    a, b = ([r[key] for r in rows if r["algorithm"] == x] for x in ALGORITHMS)
    for name, test in (("student", student(a, b)), ("welch", welch(a, b))):
        out[name] = {"t": test.t, "df": test.df, "p": test.p}
    return out, lines


def feedback_counts(participants: list[Participant], width: int, depth: int) -> np.ndarray:
    """(2, width, depth, actions): the good and bad feedback given in the live sessions per cell and action."""
    out = np.zeros((2, width, depth, len(ACTIONS)), dtype=np.int64)
    for p in participants:
        for part, a, b in p.ranges():
            s = steps_of(part, p.pid)
            keep = (s.episode >= a) & (s.episode < b)
            for i, v in enumerate((1, -1)):
                sel = keep & (s.feedback == v)
                np.add.at(out[i], (s.x[sel], s.y[sel], s.action[sel]), 1)
    return out


def survey_counts(surveys: list[survey.Survey], width: int, depth: int) -> np.ndarray:
    """(3, width, depth, actions): the good, bad and neutral answers per cell and action."""
    out = np.zeros((3, width, depth, len(ACTIONS)), dtype=np.int64)
    for s in surveys:
        for a in s.answers:
            out[survey.ANSWERS.index(a.answer), a.x, a.y, ACTIONS.index(a.action)] += 1
    return out


def read_surveys(folder: Path, participants: dict[str, Participant]) -> tuple[list[survey.Survey], list[str]]:
    found, lines = [], []
    for path in sorted(folder.glob("*.survey.json")):
        try:
            s = survey.load(path)
        except ConfigError as e:
            lines.append(f"{e}: left out")
            continue
        if s.participant not in participants:
            lines.append(f"{path.name}: {s.participant} has no recording in the analysis: its answers are in the survey "
                         "heat maps only")
        if not s.complete:
            lines.append(f"{path.name}: {len(s.answers)} of {survey.total(s)} answered")
        found.append(s)
    for pid in participants:
        if not survey.path_of(folder, pid).is_file():
            lines.append(f"{pid}: no survey answers")
    return found, lines


def study_participants(folder: Path) -> tuple[dict[str, Participant], list[str]]:
    """The participants of a folder the analysis takes (every live episode and the checkpoint after
    the last recorded, an algorithm the study compares), and one line for each left out and why;
    ConfigError for a folder that holds neither a participant's recording nor a survey (the wrong
    folder: an analysis of it would say nothing and overwrite the results of one that did)."""
    if not folder.is_dir():
        raise ConfigError(f"{folder}: no such study folder")
    participants, problems = scan(folder)
    if not participants and not any(folder.glob("*.survey.json")):
        found = len(list(folder.glob("*.mcap")))
        raise ConfigError(f"{folder}: no participant's recording here ({found} *.mcap file(s), none on the study protocol "
                          f"as a participant's) and no survey: is this the study folder (amps study run/simulate --folder)?")
    if not participants:
        problems.append(f"{folder}: no participant's recording: the survey's answers only")
    whole = {}
    for pid, p in participants.items():
        if p.complete:
            whole[pid] = p
        else:
            problems.append(f"{pid}: {p.unfinished()} ({p.files()}): left out; {hint('run', pid, folder)} continues it")
    others = sorted({p.algorithm for p in whole.values()} - set(ALGORITHMS))
    for a in others:
        problems.append(f"{', '.join(q for q, p in whole.items() if p.algorithm == a)}: algorithm {a} is not one the study "
                        "compares: left out")
    return {k: p for k, p in whole.items() if p.algorithm in ALGORITHMS}, problems


def _check_to(to_episode: int) -> None:
    if to_episode <= EPISODES:
        raise ConfigError(f"--to-episode {to_episode} must be past the {EPISODES} live episodes")


def analyze(folder: Path, runs: int, to_episode: int, teacher: str = DEFAULT_READING[0], seed: int | None = None,
            attention: str | None = None) -> dict[str, Any]:
    """The analysis document of a study folder (see the module's doc) under one reading of the
    continuation (teacher, attention; READINGS); `attention` None: never without a teacher, else
    the default reading's."""
    _check_to(to_episode)
    attention = attention or ("never" if teacher == "none" else DEFAULT_READING[1])
    check_reading(teacher, attention)
    whole, problems = study_participants(folder)
    bar = progress_bar(len(whole), "participants", "participant")
    rows = []
    for p in whole.values():
        rows.append(participant_numbers(p, runs, to_episode, teacher, seed, attention))
        bar.update()
    bar.close()
    surveys, lines = read_surveys(folder, whole)
    problems += lines
    comparisons = {}
    for key in ("live_auc", "continuation_auc_mean"):
        comparisons[key], lines = compare(rows, key)
        problems += [line for line in lines if line not in problems]
    cfgs = [p.config for p in whole.values()]
    width, depth = (cfgs[0].width, cfgs[0].depth) if cfgs else (surveys[0].width, surveys[0].depth) if surveys else (6, 8)
    goal = list(cfgs[0].goal) if cfgs else list(surveys[0].goal) if surveys else [5, 3]
    return {
        "folder": str(folder), "runs": runs, "to_episode": to_episode, "teacher": teacher, "attention": attention,
        "default_reading": list(DEFAULT_READING), "seed": seed,
        "schedule": continuation_schedule(attention, to_episode), "live_episodes": EPISODES,
        "participants": rows, "comparisons": comparisons, "problems": problems, "paper": PAPER,
        "table": {"width": width, "depth": depth, "goal": goal},
        "survey_counts": survey_counts(surveys, width, depth).tolist(),
        "feedback_counts": feedback_counts(list(whole.values()), width, depth).tolist(),
        "surveys": [s.participant for s in surveys],
    }


SIGNIFICANCE = 0.05
"""The level at which a reading's t test is called significant, as the paper's would be (p 0.085: not)."""


def readings(folder: Path, runs: int, to_episode: int, seed: int | None = None) -> dict[str, Any]:
    """Every reading of the continuation (READINGS) on one folder: per reading, AMPS and PS M (SD)
    of the continuation's AUC, Student's and Welch's t and p, and whether the paper's direction
    (AMPS above PS) and its significance at SIGNIFICANCE (not significant) hold."""
    _check_to(to_episode)
    whole, problems = study_participants(folder)
    bar = progress_bar(len(whole) * len(READINGS), "continuations", "participant-reading")
    out = []
    live = None
    for teacher, attention in READINGS:
        rows = []
        for p in whole.values():
            rows.append(participant_numbers(p, runs, to_episode, teacher, seed, attention))
            bar.update()
        c, lines = compare(rows, "continuation_auc_mean")
        problems += [line for line in lines if line not in problems]
        if live is None:
            live, _ = compare(rows, "live_auc")
        out.append({"teacher": teacher, "attention": attention, "default": (teacher, attention) == DEFAULT_READING,
                    "schedule": continuation_schedule(attention, to_episode), "comparison": c,
                    "feedback_mean": {a: _mean([r["continuation_feedback_mean"] for r in rows if r["algorithm"] == a])
                                      for a in ALGORITHMS},
                    **verdict(c)})
    bar.close()
    return {"folder": str(folder), "runs": runs, "to_episode": to_episode, "seed": seed, "participants": sorted(whole),
            "live": live, "readings": out, "paper": PAPER, "problems": problems, "significance": SIGNIFICANCE}


def _mean(v: list[float]) -> float | None:
    return float(np.mean(v)) if v else None


def verdict(c: dict[str, Any]) -> dict[str, bool | None]:
    """Whether a comparison has the paper's direction (AMPS above PS) and its significance (Student's
    p on the same side of SIGNIFICANCE as the paper's); None without a t test."""
    if "student" not in c:
        return {"direction_holds": None, "significance_holds": None}
    paper_significant = PAPER["continuation"]["p"] < SIGNIFICANCE
    return {"direction_holds": bool(c["amps"]["mean"] > c["ps"]["mean"]),
            "significance_holds": bool((c["student"]["p"] < SIGNIFICANCE) == paper_significant)}


def readings_markdown(doc: dict[str, Any]) -> str:
    """The readings table beside the paper."""
    pc = doc["paper"]["continuation"]
    lines = [f"# Readings of the continuation: {doc['folder']}", "",
             f"{_n(len(doc['participants']), 'participant')}; episodes {EPISODES}-{doc['to_episode'] - 1} in simulation, "
             f"{_n(doc['runs'], 'run')} per participant; the default reading is marked *.", "",
             "| teacher | attention | AMPS M (SD) | PS M (SD) | Student t (df), p | Welch t (df), p | the paper's direction | "
             f"the paper's non-significance (p >= {doc['significance']:g}) | feedback per continuation, AMPS / PS |",
             "|---|---|---|---|---|---|---|---|---|"]

    def yes(v) -> str:
        return "-" if v is None else "holds" if v else "no"

    for r in doc["readings"]:
        c = r["comparison"]
        cell = {a: f"{_fmt(c[a]['mean'])} ({_fmt(c[a]['sd'])})" for a in ALGORITHMS}
        tests = {n: (f"{c[n]['t']:.3f} ({c[n]['df']:.1f}), p={c[n]['p']:.3f}" if n in c else "-") for n in ("student", "welch")}
        fb = r["feedback_mean"]
        lines.append(f"| {r['teacher']}{' *' if r['default'] else ''} | {r['attention']} | {cell['amps']} | {cell['ps']} | "
                     f"{tests['student']} | {tests['welch']} | {yes(r['direction_holds'])} | {yes(r['significance_holds'])} | "
                     f"{_fmt(fb['amps'], 0)} / {_fmt(fb['ps'], 0)} |")
    lines.append(f"| the paper | | {pc['amps'][0]:,} ({pc['amps'][1]:,}) | {pc['ps'][0]:,} ({pc['ps'][1]:,}) | "
                 f"{pc['t']} (8), p={pc['p']} | | AMPS above PS | not significant | |")
    if doc["problems"]:
        lines += ["", "Left out or noted:", ""] + [f"- {p}" for p in doc["problems"]]
    return "\n".join(lines) + "\n"


def _n(n: int, what: str) -> str:
    return f"{n} {what}{'' if n == 1 else 's'}"


def _fmt(x: float | None, digits: int = 1) -> str:
    return "-" if x is None else f"{x:,.{digits}f}"


def summary_markdown(doc: dict[str, Any]) -> str:
    """The results beside the study's."""
    rows = doc["participants"]
    counts = ", ".join(f"{sum(r['algorithm'] == a for r in rows)} {a}" for a in ALGORITHMS)
    lines = [f"# Study analysis of {doc['folder']}", "",
             f"{_n(len(rows), 'participant')} ({counts}); "
             f"live episodes 0-{EPISODES - 1}; continuation in simulation to episode {doc['to_episode']}, {_n(doc['runs'], 'run')} "
             f"per participant, reading: teacher {doc['teacher']}, attention {doc['attention']} (schedule {doc['schedule']})"
             + (" (the default reading: the simulation experiment's oracle on its two-sessions schedule, "
                "docs/design.md \"The study\")." if [doc["teacher"], doc["attention"]] == doc["default_reading"] else
                f"; the default reading is teacher {doc['default_reading'][0]}, attention {doc['default_reading'][1]}.")
             + ("" if doc["to_episode"] == CONTINUE_TO else
                f" The study's continuation is to episode {CONTINUE_TO}: its numbers below are not comparable with this one."),
             "",
             "| measure | AMPS M (SD) | PS M (SD) | Student t (df), p | Welch t (df), p | the study: AMPS | PS | t(8), p |",
             "|---|---|---|---|---|---|---|---|"]
    for key, name, paper in (("live_auc", f"AUC, live episodes 0-{EPISODES - 1}", PAPER["live"]),
                             ("continuation_auc_mean", f"AUC, episodes {EPISODES}-{doc['to_episode'] - 1} in simulation",
                              PAPER["continuation"])):
        c = doc["comparisons"][key]
        cell = {a: f"{_fmt(c[a]['mean'])} ({_fmt(c[a]['sd'])}), n={c[a]['n']}" for a in ALGORITHMS}
        tests = {n: (f"{c[n]['t']:.3f} ({c[n]['df']:.1f}), p={c[n]['p']:.3f}" if n in c else "-") for n in ("student", "welch")}
        lines.append(f"| {name} | {cell['amps']} | {cell['ps']} | {tests['student']} | {tests['welch']} | "
                     f"{paper['amps'][0]:,} ({paper['amps'][1]:,}) | {paper['ps'][0]:,} ({paper['ps'][1]:,}) | "
                     f"{paper['t']}, p={paper['p']} |")
    lines += ["", "| participant | algorithm | live teacher | its traits | live AUC | continuation teacher | "
              "continuation AUC M (SD) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        traits = ", ".join(f"{k} {v:g}" for k, v in r["traits"].items()) if r["traits"] else "a person"
        o = r["continuation_oracle"]
        then = ("none" if o is None else f"{r['continuation_teacher']} (feedback {o['feedback_prob']:g}, accuracy "
                f"{o['accuracy']:g}, confusion {o['confusion']:g})")
        lines.append(f"| {r['participant']} | {r['algorithm']} | {r['teacher']} | {traits} | {r['live_auc']:.1f} | {then} | "
                     f"{r['continuation_auc_mean']:.1f} ({_fmt(r['continuation_auc_sd'])}) |")
    if doc["problems"]:
        lines += ["", "Left out or noted:", ""] + [f"- {p}" for p in doc["problems"]]
    return "\n".join(lines) + "\n"


FIGURES = {"6a": "rewards.png", "6b": "first20.png", "7": "feedback_auc.png", "5": "heatmaps.png"}
"""The paper's figures a study folder gives, by the paper's number: 6(a) the mean return per
episode (live, then the continuation dashed), 6(b) each participant's live episodes, 7 the AUC
against the feedback given, 5 the survey's heat maps per action."""


def figure_data(doc: dict[str, Any]) -> dict[str, Any]:
    """What each figure draws, from the analysis document alone (written beside the figures as
    figures.json, so a reader can check a figure's numbers)."""
    rows = doc["participants"]
    by = {a: [r for r in rows if r["algorithm"] == a] for a in ALGORITHMS}
    def net(counts) -> dict:  # good minus bad over the answers, per cell and action (None: nobody judged)
        c = np.array(counts, dtype=float)
        n = c.sum(axis=0)
        score = np.where(n > 0, (c[0] - c[1]) / np.maximum(n, 1), np.nan)
        return {"score": [[[None if np.isnan(v) else float(v) for v in col] for col in plane] for plane in score],
                "answers": n.astype(int).tolist()}

    return {
        "6a": {a: {"live_mean": np.mean([r["live_returns"] for r in rs], axis=0).tolist(),
                   "continuation_mean": np.mean([r["continuation_mean_return"] for r in rs], axis=0).tolist()}
               for a, rs in by.items() if rs},
        "6b": {r["participant"]: {"algorithm": r["algorithm"], "returns": r["live_returns"]} for r in rows},
        "7": {r["participant"]: {"algorithm": r["algorithm"], "feedback": r["live_feedback"], "live_auc": r["live_auc"],
                                 "continuation_auc": r["continuation_auc_mean"]} for r in rows},
        "5": {"survey": net(doc["survey_counts"]), "feedback_given": net(doc["feedback_counts"])},
    }


def rewards_figure(doc: dict[str, Any], data: dict[str, Any], path: Path) -> Path:
    """Fig. 6(a): mean return per episode per algorithm, the live part over the participants, then
    their simulated continuation dashed; the episodes the teacher attends shaded."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.6), dpi=110)
    shade_attended(ax, attended_episodes(doc["schedule"], doc["to_episode"]))
    for a, d in data["6a"].items():
        color, k = COLORS[a], sum(r["algorithm"] == a for r in doc["participants"])
        ax.plot(np.arange(EPISODES), d["live_mean"], color=color, lw=2, label=f"{LABELS[a]}: live, mean of {k}")
        ax.plot(np.arange(EPISODES, doc["to_episode"]), d["continuation_mean"], color=color, lw=1.6, ls="--",
                label=f"{LABELS[a]}: simulated continuation ({_n(doc['runs'], 'run')} each)")
    ax.axvline(EPISODES - 0.5, color="0.3", lw=1)
    ax.text(EPISODES, ax.get_ylim()[0], "  simulated from here", fontsize=9, va="bottom", color="0.3")
    ax.set_xlabel("episode", fontsize=10)
    ax.set_ylabel("mean return", fontsize=10)
    ax.tick_params(labelsize=9)
    ax.set_title(f"Fig. 6(a): {_n(len(doc['participants']), 'participant')}, live episodes then simulation "
                 f"(continuation: teacher {doc['teacher']}, attention {doc['attention']})", fontsize=10)
    ax.set_xlim(-0.5, doc["to_episode"] - 0.5)
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    return save(fig, path)


def first20_figure(doc: dict[str, Any], data: dict[str, Any], path: Path) -> Path:
    """Fig. 6(b): every participant's return in each live episode, one line each, by algorithm."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(ALGORITHMS), figsize=(11, 4.2), dpi=110, sharey=True, squeeze=False)
    for ax, a in zip(axes[0], ALGORITHMS):
        shade_attended(ax, attended_episodes(SCHEDULE, EPISODES), label="the participant watches")
        mine = {p: d for p, d in data["6b"].items() if d["algorithm"] == a}
        for i, (pid, d) in enumerate(sorted(mine.items())):
            ax.plot(np.arange(EPISODES), d["returns"], lw=1.3, marker="o", ms=3, color=plt.get_cmap("tab10")(i % 10), label=pid)
        ax.set_title(f"Fig. 6(b): {LABELS[a]}, {_n(len(mine), 'participant')}", fontsize=10)
        ax.set_xlabel("live episode", fontsize=10)
        ax.set_xlim(-0.5, EPISODES - 0.5)
        ax.set_xticks(range(0, EPISODES, 2))
        ax.tick_params(labelsize=9)
        if mine:
            ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, framealpha=0.9)
    axes[0][0].set_ylabel("return", fontsize=10)
    return save(fig, path)


def feedback_auc_figure(doc: dict[str, Any], data: dict[str, Any], path: Path) -> Path:
    """Fig. 7: each participant's AUC against the feedback it gave in its live episodes, by algorithm:
    of the live episodes (left) and of the simulated continuation (right, its mean over the runs)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), dpi=110, squeeze=False)
    for ax, key, name in ((axes[0][0], "live_auc", f"live episodes 0-{EPISODES - 1}"),
                          (axes[0][1], "continuation_auc", f"episodes {EPISODES}-{doc['to_episode'] - 1} in simulation")):
        for a in ALGORITHMS:
            pts = [(d["feedback"], d[key], p) for p, d in data["7"].items() if d["algorithm"] == a]
            if not pts:
                continue
            ax.scatter([x for x, _, _ in pts], [y for _, y, _ in pts], color=COLORS[a], s=40, label=LABELS[a], zorder=3)
            for x, y, p in pts:
                ax.annotate(p, (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel("feedback given (good or bad), live episodes", fontsize=10)
        ax.set_ylabel(f"AUC, {name}", fontsize=10)
        ax.tick_params(labelsize=9)
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 7: area under the curve against the amount of feedback, per participant", fontsize=10)
    return save(fig, path)


def heatmaps_figure(doc: dict[str, Any], path: Path) -> Path:
    """Fig. 5: one panel per action, per cell the survey's good minus bad over its answers (green
    good, white neutral or split, red bad; grey where nobody judged), and the same of the feedback
    given in the sessions below; the goal outlined."""
    plt = _pyplot()
    t = doc["table"]
    data = figure_data(doc)["5"]
    rows = (("survey", data["survey"]), ("feedback given", data["feedback_given"]))
    fig, axes = plt.subplots(2, len(ACTIONS), figsize=(2.5 * len(ACTIONS) + 1.2, 6.8), dpi=110, squeeze=False)
    cmap = plt.get_cmap("RdYlGn").with_extremes(bad="0.8")
    im = None
    for i, (name, d) in enumerate(rows):
        score = np.array(d["score"], dtype=float)  # (None: nobody judged) as NaN
        for a, action in enumerate(ACTIONS):
            ax = axes[i, a]
            im = ax.imshow(np.ma.masked_invalid(score[:, :, a].T), origin="lower", cmap=cmap, vmin=-1, vmax=1,
                           extent=(-0.5, t["width"] - 0.5, -0.5, t["depth"] - 0.5))
            ax.add_patch(plt.Rectangle((t["goal"][0] - 0.5, t["goal"][1] - 0.5), 1, 1, fill=False, ec="k", lw=2))
            label = "stay" if action == "end" else action
            ax.set_title(f"{name}: {label}", fontsize=9)
            ax.set_xticks(range(t["width"]))
            ax.set_yticks(range(t["depth"]))
            ax.tick_params(labelsize=8)
    fig.colorbar(im, ax=axes, shrink=0.7, label="(good - bad) / answers: -1 bad, 0 neutral, +1 good; grey: none")
    fig.suptitle(f"Fig. 5: the survey ({len(doc['surveys'])} participants, top) and the feedback given in the sessions "
                 f"({len(doc['participants'])}, bottom) per action; x east, y north, the goal outlined", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write(doc: dict[str, Any], out: Path) -> list[Path]:
    """The results, the summary and the paper's figures (FIGURES) of an analysis into `out`; a
    figure with nothing to draw (no participant) is removed, not left from an earlier analysis."""
    out.mkdir(parents=True, exist_ok=True)
    data = figure_data(doc)
    (out / "results.json").write_text(json.dumps(doc, indent=1))
    (out / "figures.json").write_text(json.dumps(data, indent=1))
    (out / "summary.md").write_text(summary_markdown(doc))
    paths = [out / "results.json", out / "figures.json", out / "summary.md"]
    for key, draw in (("6a", rewards_figure), ("6b", first20_figure), ("7", feedback_auc_figure)):
        if doc["participants"]:
            paths.append(draw(doc, data, out / FIGURES[key]))
        else:
            (out / FIGURES[key]).unlink(missing_ok=True)
    paths.append(heatmaps_figure(doc, out / FIGURES["5"]))
    return paths
