"""Why AMPS can trail PS in the study's continuation with a teacher watching (#26 item 3).

    .venv/bin/python bench/study_cause.py [--runs 200] [--seed 7] [--participants 10]

Three measurements, each AMPS beside PS, all in process (the functions the study's continuation
uses), on the reading "the participant's own self watching always" and on the simulation's oracle:

1. From scratch under `always` (the simulation table): AUC of episodes 20-149.
2. Matched traits: for each simulated participant's traits of `amps study simulate --seed S`, both
   algorithms taught by that same teacher through the study's 20 live episodes and then continued
   (`--runs` learners each): the algorithm's effect with the teacher held fixed.
3. The groups as the study's between-subjects design draws them (participant k teaches AMPS if k is
   even): the same numbers, but each algorithm with its own five teachers, and their traits.

And per algorithm, at the start of the continuation (the learner after episode 19) and over it:
the share of the path's (cell, action) pairs seen, the share of path cells with a non-empty A_good
(and with a wrong action in A_good), and the share of watched continued steps on which AMPS's
candidates were the unseen actions (its exploration).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from amps.core.simulation import Condition, SimConfig, simulate  # noqa: E402
from amps.core.tasks.cup import (
    Outcomes,  # noqa: E402
    Table,  # noqa: E402
)
from amps.core.teacher import OracleConfig, true_label  # noqa: E402
from amps.study.analyze import continuation_schedule  # noqa: E402
from amps.study.protocol import EPISODES, path_cells, simulated_traits  # noqa: E402

TO = 150


def coverage(state: dict, table: Table) -> dict[str, float]:
    """Of the path's cells: the share of (cell, action) seen, of cells with a non-empty A_good, and
    of cells whose A_good holds an action the oracle calls bad; means over the lanes."""
    cells = np.array(path_cells(table))
    o = Outcomes(table)
    good = true_label(table, o.x, o.y, o.action, o.all.x, o.all.y, o.all.fell).reshape(table.n_states, -1) > 0
    seen = state["seen"][:, cells].astype(bool)
    a_good = (state["positive"] - state["negative"])[:, cells] > 0
    return {"seen": float(seen.mean()), "A_good": float(a_good.any(axis=2).mean()),
            "wrong_in_A_good": float((a_good & ~good[cells][None]).any(axis=2).mean())}


def run(algorithm: str, oracle: OracleConfig, attention: str, runs: int, seed: int) -> dict:
    sched = continuation_schedule(attention, TO)
    r = simulate([Condition(algorithm, sched)], range(runs), SimConfig(seed=seed, episodes=TO, oracle=oracle),
                 snapshot_after=[EPISODES - 1], with_candidates=True)
    taken = r.actions[:, EPISODES:] >= 0
    watched = taken & r.attended[:, EPISODES:, None]
    # AMPS's candidates while watched: all five (31), A_good, or the unseen actions; the share not
    # all five and not a subset that A_good could be is its exploration of unseen actions, bounded
    # below by "neither all five nor a single action".
    cand = r.candidates[:, EPISODES:]
    narrowed = watched & (cand != 31)
    return {"auc": r.returns[:, EPISODES:].sum(axis=1), "live_auc": r.returns[:, :EPISODES].sum(axis=1),
            "blocks": [float(r.returns[:, a:b].mean()) for a, b in ((20, 30), (30, 50), (50, 100), (100, 150))],
            "narrowed": float(narrowed.sum() / max(watched.sum(), 1)),
            "start": coverage(r.snapshots[EPISODES - 1], Table())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=7, help="the study seed whose simulated participants' traits are used")
    ap.add_argument("--participants", type=int, default=10)
    args = ap.parse_args()
    print("1. from scratch, the simulation's oracle, always: AUC 20-149 (mean over runs)")
    for a in ("amps", "ps"):
        s = simulate([Condition(a, "always")], range(args.runs), SimConfig(seed=0, episodes=TO))
        print(f"   {a:4s} {s.returns[:, EPISODES:].sum(axis=1).mean():9.1f}")
    traits = [simulated_traits(args.seed, k) for k in range(args.participants)]
    for teacher in ("self", "oracle"):
        print(f"\n2./3. study then the continuation with teacher {teacher}, attention always ({args.runs} learners per "
              "participant and algorithm)")
        print("   participant  traits                                   AMPS AUC   PS AUC   (AMPS - PS)")
        res = {}
        for k, t in enumerate(traits):
            live = OracleConfig(**t)
            # (the live part is always taught by the participant; the continuation's teacher is the reading's:
            # in process the teacher is one config, so for "oracle" the live part is too: see the doc)
            oracle = live if teacher == "self" else OracleConfig()
            res[k] = {a: run(a, oracle, "always", args.runs, 1000 + k) for a in ("amps", "ps")}
            d = res[k]
            print(f"   S{k + 1:02d} ({'AMPS' if k % 2 == 0 else 'PS  '})  fb {t['feedback_prob']:.2f} acc {t['accuracy']:.2f} "
                  f"conf {t['confusion']:.2f} cell {t['silent_cell']:3d}   {d['amps']['auc'].mean():8.1f} {d['ps']['auc'].mean():8.1f}"
                  f"   {d['amps']['auc'].mean() - d['ps']['auc'].mean():+8.1f}")
        matched = {a: np.mean([res[k][a]["auc"].mean() for k in res]) for a in ("amps", "ps")}
        grouped = {a: np.mean([res[k][a]["auc"].mean() for k in res if (k % 2 == 0) == (a == "amps")]) for a in ("amps", "ps")}
        print(f"   matched (every teacher teaches both): AMPS {matched['amps']:.1f}, PS {matched['ps']:.1f}; "
              f"AMPS ahead for {sum(res[k]['amps']['auc'].mean() > res[k]['ps']['auc'].mean() for k in res)} of {len(res)} teachers")
        print(f"   as the study's groups draw them (AMPS: S01, S03, ...; PS: S02, S04, ...): AMPS {grouped['amps']:.1f}, "
              f"PS {grouped['ps']:.1f}")
        conf = {g: np.mean([traits[k]["confusion"] for k in res if (k % 2 == 0) == (g == "amps")]) for g in ("amps", "ps")}
        acc = {g: np.mean([traits[k]["accuracy"] for k in res if (k % 2 == 0) == (g == "amps")]) for g in ("amps", "ps")}
        print(f"   the groups' teachers: confusion AMPS {conf['amps']:.3f} PS {conf['ps']:.3f}; accuracy AMPS {acc['amps']:.3f} "
              f"PS {acc['ps']:.3f}")
        for a in ("amps", "ps"):
            cov = {m: np.mean([res[k][a]["start"][m] for k in res]) for m in ("seen", "A_good", "wrong_in_A_good")}
            blocks = np.mean([res[k][a]["blocks"] for k in res], axis=0)
            print(f"   {a:4s} after episode 19: path pairs seen {cov['seen']:.2f}, path cells with A_good {cov['A_good']:.2f}, "
                  f"with a wrong action in A_good {cov['wrong_in_A_good']:.2f}; watched continued steps with narrowed "
                  f"candidates {np.mean([res[k][a]['narrowed'] for k in res]):.2f}; mean return 20-29/30-49/50-99/100-149: "
                  + " / ".join(f"{b:.1f}" for b in blocks))


if __name__ == "__main__":
    main()
