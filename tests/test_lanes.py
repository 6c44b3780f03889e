"""Many runs in one session (#15): lanes on the bus. Lane (condition, run r) of a session is run r
of the in-process runner for that condition, bit for bit; the recording verifies per lane,
exports per lane-step and resumes per lane; bad lane messages are dropped and counted."""

from __future__ import annotations

import collections
import json
import random

import msgspec
import numpy as np
import pandas as pd
import pytest
from helpers import amps, read_messages, rewrite, up

from amps.core.simulation import SimConfig, simulate
from amps.engine.cores import conditions_of
from amps.engine.nodes import learner_config_of, routes, table_of
from amps.engine.topology import TOPOLOGY
from amps.schemas.messages import (
    LaneAction,
    LaneAttention,
    LaneCheckpoint,
    LaneEpisodeEnd,
    LaneFeedback,
    LaneObservation,
    LaneTransition,
    SessionConfig,
    SessionEnd,
    decode,
    encode,
)

NOISY = dict(attention="noisy", false_negative=0.2, false_positive=0.1, latency=1, flicker=2.0)


def in_process(cfg: SessionConfig, tamper=lambda m: [m]):
    """The four lane cores wired in one process, every message through the codec; `tamper(m)` gives
    what is delivered in place of each message (a forger's additions first)."""
    nodes = [TOPOLOGY[n].core(cfg) for n in ("environment", "attention", "teacher", "learner")]
    to = routes(nodes)
    queue, log = collections.deque(nodes[0].start()), []
    while queue:
        m = queue.popleft()
        for d in tamper(decode(encode(m))):
            log.append(d)
            if isinstance(d, SessionEnd):
                return nodes, log
            for n in to.get(type(d), []):
                queue.extend(n.handle(d))
    raise AssertionError("the session did not end")


def expected(cfg: SessionConfig):
    return simulate(conditions_of(cfg), range(cfg.run, cfg.run + cfg.runs), SimConfig(seed=cfg.seed, episodes=cfg.episodes,
                                                                                       table=table_of(cfg)))


def recorded(log, cfg: SessionConfig):
    n = len(conditions_of(cfg)) * cfg.runs
    actions = np.full((n, cfg.episodes, cfg.max_pushes), -1)
    feedback = np.zeros((n, cfg.episodes, cfg.max_pushes), dtype=int)
    returns = np.full((n, cfg.episodes), np.nan)
    for m in log:
        h = m.header
        if isinstance(m, LaneAction):
            actions[m.lanes, h.episode, h.step] = m.action
        elif isinstance(m, LaneFeedback):
            feedback[m.lanes, h.episode, h.step] = m.value
        elif isinstance(m, LaneEpisodeEnd):
            returns[m.lanes, h.episode] = m.ret
    return actions, feedback, returns


@pytest.mark.parametrize("extra", [{}, NOISY], ids=["scheduled", "noisy"])
def test_every_lane_is_its_run_of_the_in_process_runner(extra):
    cfg = SessionConfig(session="lanes", conditions=("q/two-sessions", "ps/half", "amps/two-sessions", "amps/always"),
                        runs=5, run=3, episodes=30, seed=7, checkpoint_every=10, **extra)
    nodes, log = in_process(cfg)
    res = expected(cfg)
    actions, feedback, returns = recorded(log, cfg)
    assert np.array_equal(returns, res.returns)
    assert np.array_equal(actions, res.actions) and np.array_equal(feedback, res.feedback)
    assert [n.dropped for n in nodes] == [0, 0, 0, 0]
    assert sorted(m.header.episode for m in log if isinstance(m, LaneCheckpoint)) == [9, 19, 29]


def shuffled(cfg: SessionConfig, seed: int):
    """The four lane cores in one process, each message delivered at a random moment: only the
    order of what one core sends another is kept (as a Zenoh link keeps it); (nodes, messages sent)."""
    rng = random.Random(seed)
    nodes = [TOPOLOGY[n].core(cfg) for n in ("environment", "attention", "teacher", "learner")]
    to, by_name = routes(nodes), {n.name: n for n in nodes}
    links: dict[tuple[str, str], collections.deque] = collections.defaultdict(collections.deque)
    log = []

    def send(sender: str, msgs) -> bool:
        for m in msgs:
            m = decode(encode(m))
            log.append(m)
            if isinstance(m, SessionEnd):
                return True
            for n in to.get(type(m), []):
                links[(sender, n.name)].append(m)
        return False

    ended = send("environment", nodes[0].start())
    while not ended:
        busy = [k for k, q in links.items() if q]
        assert busy, "stalled: " + "; ".join(f"{n.name} waits for {n.waiting_for()}" for n in nodes)
        sender, receiver = rng.choice(busy)
        ended = send(receiver, by_name[receiver].handle(links[(sender, receiver)].popleft()))
    return nodes, log


def test_lane_cores_finish_whole_in_any_delivery_order():
    """The teacher judges actions beside the environment and the tracker perceives a step ahead, so
    messages of several steps are in flight at once: in any order the links allow, every session
    ends, drops nothing and equals the in-process runner (two one-push episodes in a row, q with
    few lanes, once stalled the teacher; perceptions made ahead for a step that never came were
    counted as drops)."""
    rng = random.Random(7)
    cases = [SessionConfig(session="lanes", algorithm="q", runs=3, episodes=150, seed=s) for s in range(3)]
    for i in range(24):
        conditions = ("q/two-sessions", "ps/half", "amps/two-sessions", "amps/always")[:rng.randint(1, 4)]
        cases.append(SessionConfig(session="lanes", conditions=conditions, runs=rng.randint(2, 6), run=rng.randint(0, 5),
                                   episodes=rng.randint(1, 20), seed=rng.randint(0, 99), checkpoint_every=rng.randint(1, 10),
                                   max_pushes=rng.choice([1, 2, 20]), **(NOISY if i % 2 else {})))
    for i, cfg in enumerate(cases):
        nodes, log = shuffled(cfg, seed=i)
        res = expected(cfg)
        actions, feedback, returns = recorded(log, cfg)
        assert np.array_equal(returns, res.returns) and np.array_equal(actions, res.actions), cfg
        assert np.array_equal(feedback, res.feedback), cfg
        assert [n.dropped for n in nodes] == [0, 0, 0, 0], (cfg, [n.dropped for n in nodes])


def test_lane_messages_that_disagree_with_the_step_are_dropped_and_counted():
    cfg = SessionConfig(session="lanes", conditions=("ps/two-sessions", "amps/two-sessions"), runs=4, episodes=12, seed=1)
    forged = collections.Counter()
    fakes: set[int] = set()

    def tamper(m):
        h, out = m.header, []
        if isinstance(m, LaneAction) and h.step == 1:  # short arrays, lanes that do not run, a lane out of range
            out = [LaneAction(header=h, lanes=m.lanes, action=m.action[:-1], candidates=m.candidates),
                   LaneAction(header=h, lanes=m.lanes[1:], action=m.action[1:], candidates=m.candidates[1:]),
                   LaneAction(header=h, lanes=[*m.lanes[:-1], 999], action=m.action, candidates=m.candidates)]
        elif isinstance(m, LaneTransition) and h.step == 0:  # a mask that leaves out a running lane, first
            fields = ("x", "y", "action", "reward", "next_x", "next_y", "terminated", "truncated", "fell")
            out = [LaneTransition(header=h, lanes=m.lanes[1:], **{f: getattr(m, f)[1:] for f in fields})]
        elif isinstance(m, LaneObservation) and h.step == 2:  # lanes not in order
            out = [LaneObservation(header=h, lanes=m.lanes[::-1], x=m.x[::-1], y=m.y[::-1])]
        elif isinstance(m, LaneAttention) and h.step == 2 and len(m.lanes) > 1:  # perceived ahead, but not for
            out = [LaneAttention(header=h, lanes=m.lanes[:-1], attending=m.attending[:-1])]  # every lane of step 1
        forged[type(m).__name__] += len(out)
        fakes.update(id(f) for f in out)
        return [*out, m]

    nodes, log = in_process(cfg, tamper)
    res = expected(cfg)
    honest = [m for m in log if id(m) not in fakes]
    actions, feedback, returns = recorded(honest, cfg)
    assert np.array_equal(returns, res.returns) and np.array_equal(actions, res.actions)  # no lane took a forged value
    env, att, teacher, learner = nodes
    assert env.mismatched == forged["LaneAction"] > 0  # each forged action: a disagreeing mask or length, counted
    assert teacher.mismatched == forged["LaneAction"] + forged["LaneObservation"]  # it judges the actions, in the cells observed
    assert att.mismatched == forged["LaneObservation"] > 0
    assert learner.mismatched == forged["LaneTransition"] + forged["LaneObservation"] + forged["LaneAttention"]
    assert forged["LaneAttention"] > 0
    assert all(n.dropped >= n.mismatched for n in nodes)


def test_a_lanes_session_over_the_bus_verifies_exports_and_resumes_per_lane(tmp_path):
    doc, rec, out = up(tmp_path, "--conditions", "q/two-sessions,ps/two-sessions,amps/two-sessions", "--runs", 5,
                       "--episodes", 25, "--seed", 4, "--checkpoint-every", 10, session="lanes")
    cfg = SessionConfig(session="lanes", conditions=("q/two-sessions", "ps/two-sessions", "amps/two-sessions"), runs=5,
                        episodes=25, seed=4)
    res = expected(cfg)
    msgs = [m for _, m, _ in read_messages(rec)]
    actions, feedback, returns = recorded(msgs, cfg)
    assert np.array_equal(returns, res.returns) and np.array_equal(actions, res.actions)
    assert np.array_equal(feedback, res.feedback)
    assert sorted(m.header.episode for m in msgs if isinstance(m, LaneCheckpoint)) == [9, 19, 24]
    assert doc["lanes"] == 15 and doc["lane_auc"] == res.returns.sum(axis=1).tolist()
    assert doc["algorithm"] is None and doc["conditions"].keys() == {"q/two-sessions", "ps/two-sessions", "amps/two-sessions"}
    assert doc["steps"] == res.steps  # every lane-step, counted by the environment
    assert "15 lanes (3 conditions x 5 runs)" in out.stdout

    v = amps("replay", "verify", rec, "--json", tmp_path / "v.json")
    assert v.returncode == 0 and f"15 lanes, {res.steps:,} lane-steps, {res.steps:,} actions and 3 checkpoints recomputed bit for bit" in v.stdout
    info = amps("info", rec)
    assert "15 lanes, 3 conditions x 5 runs" in info.stdout and "ps/two-sessions" in info.stdout

    e = amps("export", rec, "--out", tmp_path / "x")
    assert e.returncode == 0, e.stderr
    steps = pd.read_parquet(tmp_path / "x" / "steps.parquet")
    assert len(steps) == res.steps and set(steps["condition"]) == {"q/two-sessions", "ps/two-sessions", "amps/two-sessions"}
    lane7 = steps[steps["lane"] == 7].sort_values(["episode", "step"])
    assert (lane7["run"] == 2).all() and (lane7["condition"] == "ps/two-sessions").all()
    assert lane7["action"].cat.codes.tolist() == [a for a in res.actions[7].ravel() if a >= 0]

    # Lane 7 resumed at episode 10: its continuation 0 is the rest of what the session recorded for it.
    js = tmp_path / "r.json"
    r = amps("resume", rec, "--lane", 7, "--from-episode", 10, "--episodes", 25, "--runs", 3, "--json", js, "--no-progress")
    assert r.returncode == 0, r.stderr
    assert json.loads(js.read_text())["returns"][0] == res.returns[7, 10:].tolist()
    assert amps("resume", rec, "--from-episode", 10, "--episodes", 25).returncode == 2

    # One lane's value changed in the file (its push, the table's reward, the cell the environment
    # saw): verify names the lane, its condition and run, the episode and step, and the value.
    def one_changed(kind, at, lane, field, how):
        def transform(topic, m):
            if isinstance(m, kind) and (m.header.episode, m.header.step) == at and lane in m.lanes:
                i, values = m.lanes.index(lane), getattr(m, field)
                return msgspec.structs.replace(m, **{field: [*values[:i], how(values[i]), *values[i + 1:]]})
            return m
        return transform

    for name, kind, at, lane, field, how, said in (
        ("action", LaneAction, (3, 2), 11, "action", lambda a: (a + 1) % 5, "(lane 11: amps/two-sessions, run 1, episode 3, step 2): action: recorded"),
        ("reward", LaneTransition, (2, 1), 4, "reward", lambda r: r + 5.0,
         "(lane 4: q/two-sessions, run 4, episode 2, step 1): transition reward: recorded"),
        ("seen", LaneObservation, (2, 2), 9, "x", lambda x: x + 1, "(lane 9: ps/two-sessions, run 4, episode 2, step 2): observation: recorded"),
    ):
        rewrite(rec, tmp_path / f"{name}.mcap", one_changed(kind, at, lane, field, how))
        v = amps("replay", "verify", tmp_path / f"{name}.mcap")
        assert v.returncode == 1 and f"diverges at {said}" in v.stdout, (name, v.stdout)

    # A feedback whose values disagree with its lanes is never placed: its lane-steps are missing, not a traceback.
    def short(topic, m):
        if isinstance(m, LaneFeedback) and (m.header.episode, m.header.step) == (1, 0):
            return msgspec.structs.replace(m, value=m.value[:-1])
        return m

    rewrite(rec, tmp_path / "short.mcap", short)
    for cmd in (["replay", "verify"], ["export", "--out", tmp_path / "sx"]):
        r = amps(*cmd[:2], tmp_path / "short.mcap", *cmd[2:]) if cmd[0] == "replay" else amps(cmd[0], tmp_path / "short.mcap", *cmd[1:])
        assert "Traceback" not in r.stderr, r.stderr
    v = amps("replay", "verify", tmp_path / "short.mcap")
    assert v.returncode == 1 and "episode 1, step 0): Feedback message: recorded none" in v.stdout

    # A checkpoint's Q-table changed: named by its episode and the first lane that differs.
    def q(topic, m):
        if isinstance(m, LaneCheckpoint) and m.header.episode == 19:
            return msgspec.structs.replace(m, q=[*m.q[:240 * 6], m.q[240 * 6] + 1.0, *m.q[240 * 6 + 1:]])
        return m

    rewrite(rec, tmp_path / "q.mcap", q)
    v = amps("replay", "verify", tmp_path / "q.mcap")
    assert v.returncode == 1 and "diverges at (lane 6: ps/two-sessions, run 1, episode 19, step" in v.stdout and "): checkpoint q[" in v.stdout, v.stdout

    # A file cut short is identical for what it holds, and says where it stops.
    data = rec.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    v = amps("replay", "verify", tmp_path / "cut.mcap")
    assert v.returncode == 3 and "identical for what is recorded" in v.stdout and "incomplete from episode" in v.stdout, v.stdout
    # A counterfactual re-drives every lane: the lanes' sources are simulated, so the changed
    # session is the in-process run of the changed config, lane for lane (here its mean per episode).
    r = amps("replay", "verify", rec, "--replace", "confidence=0.6,unseen_prob=0.5", "--json", tmp_path / "cf.json")
    assert r.returncode == 0 and "15 lanes (the mean return over them)" in r.stdout, r.stdout + r.stderr
    cf = json.loads((tmp_path / "cf.json").read_text())
    changed = msgspec.structs.replace(cfg, confidence=0.6, unseen_prob=0.5)
    again = simulate(conditions_of(changed), range(5), SimConfig(seed=4, episodes=25, table=table_of(changed),
                                                                 learner=learner_config_of(changed)))
    assert cf["recorded_returns"] == res.returns.mean(axis=0).tolist() and cf["returns"] == again.returns.mean(axis=0).tolist()
    first = min(zip(*np.nonzero(again.actions != res.actions)), key=lambda k: (k[1], k[2], k[0]))
    assert cf["diverged_at"] == [int(first[1]), int(first[2])] and int(first[0]) in cf["diverged_lanes"], (cf["diverged_at"], first)
    r = amps("replay", "verify", rec, "--algorithm", "q")  # the conditions name the algorithms: it would change nothing
    assert r.returncode == 2 and "algorithm: the session's conditions (q/two-sessions" in r.stderr, r.stderr


def test_one_condition_of_one_run_is_the_one_lane_session(tmp_path):
    for flags, algorithm, schedule in ((["--algorithms", "ps"], "ps", "two-sessions"), (["--conditions", "q/always"], "q", "always")):
        doc, _, _ = up(tmp_path / algorithm, *flags, "--episodes", 8, "--seed", 2, session=algorithm)
        assert (doc["algorithm"], doc["schedule"]) == (algorithm, schedule)
        res = simulate(conditions_of(SessionConfig(algorithm=algorithm, schedule=schedule)), [0], SimConfig(seed=2, episodes=8))
        assert doc["returns"] == res.returns[0].tolist()


def test_the_paper_set_of_600_lanes_with_a_noisy_sensor_is_recorded_whole(tmp_path):
    """600 lanes: a checkpoint of 600 Q-tables (about 3 MB of JSON) is one message, delivered and recorded whole."""
    doc, rec, _ = up(tmp_path, "--paper", "--episodes", 6, "--checkpoint-every", 3, "--seed", 5, "--attention", "noisy",
                     "--false-negative", 0.2, "--latency", 1, session="paper")
    msgs = [m for _, m, _ in read_messages(rec)]
    cps = [m for m in msgs if isinstance(m, LaneCheckpoint)]
    assert [c.header.episode for c in cps] == [2, 5] and all(len(c.q) == 600 * 48 * 5 for c in cps)
    assert len(encode(cps[-1])) > 1_000_000
    v = amps("replay", "verify", rec)
    assert v.returncode == 0 and "600 lanes" in v.stdout and "2 checkpoints" in v.stdout, v.stdout + v.stderr
    assert doc["lanes"] == 600 and set(doc["conditions"]) == {f"{a}/{s}" for a in ("amps", "ps")
                                                             for s in ("two-sessions", "half", "always")}


@pytest.mark.parametrize("args, why", [
    (["--runs", "0"], "--runs 0: expected a whole number >= 1"),  # the limit on the field
    (["--runs", "600", "--algorithms", "amps,ps"], "1200 lanes (2 conditions x 600 runs)"),
    (["--runs", "2", "--teacher", "web"], "a person teaches one run at a time"),
    (["--runs", "2", "--conditions", "amps"], "expected a comma list of algorithm/schedule"),
    (["--runs", "2", "--conditions", "foo/half"], "unknown algorithm 'foo'"),
    (["--runs", "2", "--conditions", "amps/sometimes"], "unknown attention schedule 'sometimes'"),
    (["--paper", "--algorithms", "amps"], "--paper runs its own six conditions"),
    (["--algorithms", "amps,ps", "--conditions", "q/half"], "--algorithms names the conditions"),
    (["--runs", "2", "--checkpoint-every", "-1"], "--checkpoint-every -1: expected a whole number >= 0"),
    (["--checkpoint-every", "5"], "one lane checkpoints every episode"),
    (["--conditions", "amps/half,,ps/half", "--runs", "2"], "expected a comma list of algorithm/schedule"),
])
def test_lane_counts_the_config_cannot_give_are_one_line(args, why):
    r = amps("up", "--no-record", *args)
    assert r.returncode == 2 and why in r.stderr and "Traceback" not in r.stderr, r.stderr


def killed_after(tmp_path, session: str, flags: list, victim: str, after: tuple[int, ...]) -> dict:
    """A lanes session whose `victim` is killed once the learner's lane checkpoint of each episode
    in `after` (or a later one) is on the bus; its summary, after it ended well."""
    from helpers import killed

    waits = [lambda m, at=at: isinstance(m, LaneCheckpoint) and m.header.episode >= at for at in after]
    code, text, _, summary = killed(tmp_path, session, flags, victim, f"amps/{session}/learner/lane_checkpoint", waits)
    assert code == 0, text[-3000:]
    return summary


@pytest.mark.parametrize("victim", ["learner", "attention"])
def test_a_killed_service_of_a_lanes_session_continues_from_the_last_lane_checkpoint(tmp_path, victim):
    """kill -9 mid-session: `amps up` continues every lane from the last lane checkpoint (noisy sensors
    warmed over the chain's true attention), and every lane ends as the uninterrupted run."""
    from amps.engine.storage import read

    flags = ["--conditions", "ps/two-sessions,amps/two-sessions", "--runs", 6, "--episodes", 60, "--seed", 8,
             "--checkpoint-every", 5, "--attention", "noisy", "--false-negative", 0.2, "--latency", 1, "--flicker", 2.0]
    summary = killed_after(tmp_path, "lk", flags, victim, after=(14,))
    (restart,) = summary["restarts"]
    assert restart["continued_from_episode"] >= 15 and restart["continued_from_episode"] % 5 == 0, restart
    cfg = SessionConfig(session="lk", conditions=("ps/two-sessions", "amps/two-sessions"), runs=6, episodes=60, seed=8,
                        attention="noisy", false_negative=0.2, latency=1, flicker=2.0)
    clean = simulate(conditions_of(cfg), range(6), SimConfig(seed=8, episodes=60))
    assert summary["lane_auc"] == clean.returns.sum(axis=1).tolist()
    child = read(restart["recording"])
    assert child.session().config.first_episode == restart["continued_from_episode"]
    # The broken part (its last observation has no push) is identical for what it holds.
    v = amps("replay", "verify", tmp_path / "lk.mcap")
    assert v.returncode == 3 and "identical for what is recorded" in v.stdout and "incomplete from episode" in v.stdout, v.stdout + v.stderr
    v = amps("replay", "verify", restart["recording"])
    assert v.returncode == 0 and "identical" in v.stdout, v.stdout + v.stderr


def test_a_noisy_lanes_session_killed_twice_warms_its_sensors_over_the_whole_chain(tmp_path):
    """The second continuation of a noisy many-lane session warms every lane's sensor with the true
    attention of its parent and its grandparent: every lane still ends as the uninterrupted run,
    the last part verifies, and one lane of it resumes as that lane of the clean run."""
    # A sensor whose errors come in long runs (flicker 100) remembers well beyond one part of the chain.
    flags = ["--runs", 8, "--episodes", 50, "--seed", 3, "--checkpoint-every", 5, "--attention", "noisy",
             "--false-negative", 0.45, "--false-positive", 0.45, "--latency", 1, "--flicker", 100.0]
    # The second kill at the first continuation's first checkpoint: a short middle part.
    summary = killed_after(tmp_path, "k2", flags, "attention", after=(9, 14))
    assert len(summary["restarts"]) == 2, summary["restarts"]
    assert (summary["algorithm"], summary["schedule"]) == ("amps", "two-sessions")  # one condition
    cfg = SessionConfig(session="k2", runs=8, episodes=50, seed=3, attention="noisy", false_negative=0.45,
                        false_positive=0.45, latency=1, flicker=100.0)
    clean = simulate(conditions_of(cfg), range(8), SimConfig(seed=3, episodes=50))
    assert summary["returns"] == clean.returns.mean(axis=0).tolist() and summary["auc"] == sum(summary["returns"])  # over the lanes
    assert summary["lane_auc"] == clean.returns.sum(axis=1).tolist()
    last = summary["restarts"][-1]["recording"]
    v = amps("replay", "verify", last)
    assert v.returncode == 0 and "identical" in v.stdout, v.stdout + v.stderr
    r = amps("resume", last, "--lane", 2, "--from-episode", 45, "--episodes", 50, "--runs", 1, "--json", tmp_path / "r.json")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "r.json").read_text())["returns"][0] == clean.returns[2, 45:].tolist()


def test_a_noisy_lanes_counterfactual_is_the_changed_sensors_run(tmp_path):
    """--replace of the sensor on a noisy many-lane recording: every lane's tracker perceives the
    recorded true attention through the changed sensor; the session is the in-process run of the
    changed config, lane for lane."""
    _, rec, _ = up(tmp_path, "--runs", 3, "--episodes", 15, "--seed", 2, "--attention", "noisy", "--false-negative", 0.2,
                   "--latency", 1, session="cfn")
    r = amps("replay", "verify", rec, "--replace", "false_negative=0.4,flicker=3.0", "--json", tmp_path / "cf.json")
    assert r.returncode == 0 and "3 lanes (the mean return over them)" in r.stdout, r.stdout + r.stderr
    cf = json.loads((tmp_path / "cf.json").read_text())
    cfg = msgspec.structs.replace(SessionConfig(session="cfn", runs=3, episodes=15, seed=2, attention="noisy", false_negative=0.2,
                                                latency=1), false_negative=0.4, flicker=3.0)
    run = simulate(conditions_of(cfg), range(3), SimConfig(seed=2, episodes=15, table=table_of(cfg), learner=learner_config_of(cfg)))
    assert cf["lanes"] == 3 and cf["returns"] == run.returns.mean(axis=0).tolist() and cf["diverged_at"] is not None
