"""The protocol refuses what is not for it: strays that are well-formed and inside the session
(another session's end, a checkpoint that ends early, a future step's transition or feedback, a step
past the push limit) are dropped and counted by the nodes, and the session is the clean run."""

from __future__ import annotations

from collections import deque

import pytest

from amps.core.simulation import Condition, SimConfig, simulate
from amps.engine.nodes import routes
from amps.engine.topology import TOPOLOGY
from amps.schemas.messages import (
    Header,
    LaneAction,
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

EPISODES = 12
CFG = SessionConfig(session="p", episodes=EPISODES, seed=3)


def run(strays=(), after: int = 5):
    """An in-process session wired by the nodes' inputs; after the `after`-th transition, every
    message of `strays` is delivered to its consumers (as a stray on the bus would be)."""
    nodes = {n: TOPOLOGY[n].core(CFG) for n in ("environment", "attention", "teacher", "learner")}
    to = routes(nodes.values())
    for name, node in nodes.items():  # every node hears session ends (the environment's own stay local)
        if name != "environment":
            to.setdefault(SessionEnd, []).append(node)
    queue, returns, transitions, ended = deque(nodes["environment"].start()), [], 0, False
    while queue:
        msg = decode(encode(queue.popleft()))  # through the codec, as on the bus
        if isinstance(msg, LaneEpisodeEnd):
            returns.append(msg.ret[0])
        if isinstance(msg, SessionEnd) and msg.header.session == "p":
            ended = True
        if isinstance(msg, LaneTransition):
            transitions += 1
            if transitions == after:
                queue.extend(strays)
        for node in to.get(type(msg), ()):
            queue.extend(node.handle(msg))
    return returns, ended, {n: node.dropped for n, node in nodes.items()}


def clean() -> list[float]:
    return simulate([Condition("amps", "two-sessions")], [0], SimConfig(seed=3, episodes=EPISODES)).returns[0].tolist()


def h(episode: int, step: int, session: str = "p") -> Header:
    return Header(session=session, run=0, episode=episode, step=step)


def test_the_in_process_session_is_the_clean_run():
    returns, ended, dropped = run()
    assert returns == clean() and ended and sum(dropped.values()) == 0


STRAYS = {
    "another session's end": [SessionEnd(header=h(EPISODES, 0, "someone-else"), episodes=EPISODES, steps=1)],
    "this session's end, too early": [SessionEnd(header=h(EPISODES, 0), episodes=EPISODES, steps=1)],
    "a checkpoint for the last episode": [LaneCheckpoint(header=h(EPISODES - 1, 0), lanes=[0], n_states=48, q=[0.0] * 240,
                                                         positive=[0] * 240, negative=[0] * 240, seen=[False] * 240, tau=[0.5],
                                                     next_episode=EPISODES, seed=3)],
    "a future transition that ends its episode": [
        LaneTransition(header=h(0, 12), lanes=[0], x=[2], y=[1], action=[4], reward=[0.0], next_x=[2], next_y=[1], terminated=[True],
                       truncated=[False], fell=[False])],
    "a step past the push limit": [
        LaneTransition(header=h(0, 25), lanes=[0], x=[2], y=[1], action=[0], reward=[-1.0], next_x=[2], next_y=[2],
                       terminated=[False], truncated=[False], fell=[False]),
        LaneFeedback(header=h(0, 20), lanes=[0], value=[1])],
    # every step after the one being answered (one for that step itself races the real teacher's:
    # only the bus's access control, which lets nobody but the teacher put feedback, settles that)
    "pre-seeded feedback for every future step": [LaneFeedback(header=h(e, t), lanes=[0], value=[1]) for e in range(EPISODES)
                                                  for t in range(20) if (e, t) > (0, 0)],
    "feedback for a lane the session does not have, at every step": [
        LaneFeedback(header=h(e, t), lanes=[1], value=[1]) for e in range(EPISODES) for t in range(20)],
    "the next episode's first observation while this one runs": [LaneObservation(header=h(1, 0), lanes=[0], x=[2], y=[1])],
    "every episode's first observation, off the start, while the one before runs": [
        LaneObservation(header=h(e, 0), lanes=[0], x=[0], y=[7]) for e in range(1, EPISODES)],
    "an observation of two lanes": [LaneObservation(header=h(0, 2), lanes=[0, 1], x=[2, 2], y=[1, 1])],
    "an action for a step far ahead": [LaneAction(header=h(5, 3), lanes=[0], action=[1], candidates=[2], probs=[[0, 1, 0, 0, 0]],
                                                  tau=[0.5])],
    "a transition of two lanes": [LaneTransition(header=h(0, 1), lanes=[0, 1], x=[2, 2], y=[1, 1], action=[0, 0], reward=[-1.0, -1.0],
                                                 next_x=[2, 2], next_y=[2, 2], terminated=[False] * 2, truncated=[False] * 2,
                                                 fell=[False] * 2)],
}


@pytest.mark.parametrize("kind", list(STRAYS))
def test_a_stray_inside_the_session_changes_nothing(kind):
    returns, ended, dropped = run(STRAYS[kind], after=1)
    assert returns == clean() and ended, kind
    assert sum(dropped.values()) >= 1, dropped


def test_the_sessions_end_heard_before_its_last_transition_ends_the_node_with_that_episode():
    """Seen once under 5% packet loss: the attention service heard the session's end before the
    last episode's final transition, dropped the end, and waited 10 s for another. Its own end
    heard during its last episode is kept and ends the node with that episode; heard earlier (a
    forged one), it is dropped and ends nothing."""
    from amps.engine.cores import LearnerNode
    from amps.schemas.messages import LaneAttention, LaneObservation

    cfg = SessionConfig(session="p", episodes=2, seed=3)
    node = LearnerNode(cfg)

    def play(e):  # one one-push episode: observed, perceived, acted on; returns the answers to give
        [act] = node.handle(LaneObservation(header=h(e, 0), lanes=[0], x=[2], y=[1])) or node.handle(
            LaneAttention(header=h(e, 0), lanes=[0], attending=[True]))
        return [LaneTransition(header=h(e, 0), lanes=[0], x=[2], y=[0], action=act.action, reward=[-1.0], next_x=[2], next_y=[1],
                               terminated=[True], truncated=[False], fell=[False]), LaneFeedback(header=h(e, 0), lanes=[0], value=[0])]

    end = SessionEnd(header=h(2, 0), episodes=2, steps=2)
    answers = play(0)
    node.handle(end)  # during episode 0 of 2: not yet possible, dropped
    assert node.dropped == 1 and not node.end_heard
    for m in answers:
        node.handle(m)
    answers = play(1)
    assert not node.finished
    node.handle(end)  # during the last episode: kept
    assert node.dropped == 1 and node.end_heard and not node.finished
    for m in answers:
        node.handle(m)
    assert node.finished
