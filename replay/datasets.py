"""`amps export --minari`: recorded episodes as a Minari dataset (the Gymnasium ecosystem's format
for offline RL), written with Minari's own `create_dataset_from_buffers`.

Per episode: the observations are the cup's cell (y * width + x) before each push and after the
last (one more than the pushes; after a fall the cell it fell from, as the Gymnasium environment
`amps/CupTable-v0` has it), the actions, rewards, terminations and truncations as recorded, and
per step infos with the same keys every step (one row more, the reset's first): the feedback
(+1, -1, 0), its source (1 a person, 0 the oracle), the reaction time (ms, -1 none), the true and
the perceived attention, whether the cup fell, the lane and the episode. The dataset's env spec
is the cup table with the recording's own table, so `recover_environment()` gives it back; its
metadata name the algorithm, the session and the recording. Only episodes the recording holds to
their end are exported. Minari and its storage are imported here only (`amps experiment` and
every other command load neither).
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from amps.core.errors import ConfigError
from amps.engine.nodes import table_of
from amps.replay.steps import Steps
from amps.schemas.messages import SessionConfig

INFO_KEYS = ("feedback", "feedback_source", "reaction_ms", "true_attention", "perceived_attention", "fell", "lane", "episode",
             "participant")
"""The per-step infos of every episode (the same keys every step)."""
ROOT_ENV = "MINARI_DATASETS_PATH"
"""Where Minari keeps datasets (its own variable; default ~/.minari/datasets)."""


@dataclass
class Columns:
    """One lane's recorded steps, in (episode, step) order, as flat arrays."""

    episode: np.ndarray
    x: np.ndarray
    y: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_x: np.ndarray
    next_y: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    fell: np.ndarray
    feedback: np.ndarray
    source: np.ndarray
    reaction_ms: np.ndarray
    truth: np.ndarray
    perceived: np.ndarray
    ended: set[int]
    """The episodes the recording holds an end of."""


def of_steps(s: Steps, lane: int = 0) -> Columns:
    """The columns of one lane of a recording's lane table."""
    one = s.of_lane(lane)
    return Columns(one.episode, one.x, one.y, one.action, one.reward, one.next_x, one.next_y, one.terminated, one.truncated,
                   one.fell, one.feedback, (one.feedback_source == "web").astype(np.int64), one.reaction_ms, one.truth,
                   one.perceived, {int(e) for e in np.flatnonzero(~np.isnan(s.ends["ret"][lane]))})


def episodes(c: Columns, cfg: SessionConfig, lane: int = 0, participant: int = -1, between: tuple[int, int] | None = None) -> list[dict]:
    """Minari's episode buffers (as dicts) of one lane's columns: every episode recorded to its end
    (of `between`'s range only, if given: one part of a study participant's chain)."""
    table = table_of(cfg)
    out = []
    for e in sorted(c.ended):
        if between is not None and not between[0] <= e < between[1]:
            continue
        i = np.flatnonzero(c.episode == e)
        if not len(i):
            continue
        cells = table.state(c.x[i], c.y[i]).astype(np.int64)
        fell = c.fell[i].astype(bool)
        after = np.where(fell, cells, table.state(c.next_x[i], c.next_y[i]))  # a fall leaves the cell it fell from
        zero = np.zeros(1, np.int64)
        infos = {
            "feedback": np.concatenate([zero, c.feedback[i]]).astype(np.int64),
            "feedback_source": np.concatenate([zero, c.source[i]]).astype(np.int64),
            "reaction_ms": np.concatenate([[-1], c.reaction_ms[i]]).astype(np.int64),
            "true_attention": np.concatenate([[bool(c.truth[i[0]])], c.truth[i]]).astype(bool),
            "perceived_attention": np.concatenate([[bool(c.perceived[i[0]])], c.perceived[i]]).astype(bool),
            "fell": np.concatenate([[False], fell]),
            "lane": np.full(len(i) + 1, lane, np.int64),
            "episode": np.full(len(i) + 1, e, np.int64),
            "participant": np.full(len(i) + 1, participant, np.int64),
        }
        out.append({"observations": np.concatenate([cells[:1], after]).astype(np.int64),
                    "actions": c.action[i].astype(np.int64), "rewards": c.reward[i].astype(np.float64),
                    "terminations": c.terminated[i].astype(bool), "truncations": c.truncated[i].astype(bool),
                    "infos": infos})
    return out


def env_spec(cfg: SessionConfig):
    """The cup table the recording was made on, as a Gymnasium EnvSpec (recover_environment makes it)."""
    from gymnasium.envs.registration import EnvSpec  # lazy: only for a dataset

    from amps.core.tasks.gym import ENV_ID  # lazy: Gymnasium, only for a dataset

    t = table_of(cfg)
    return EnvSpec(id=ENV_ID, entry_point="amps.core.tasks.gym:CupTableEnv", max_episode_steps=None,
                   kwargs={"width": t.width, "depth": t.depth, "start": tuple(t.start), "goal": tuple(t.goal),
                           "max_pushes": t.max_pushes})


def write(dataset_id: str, buffers: list[dict], cfg: SessionConfig, description: str, root: Path | None = None):
    """Create Minari dataset `dataset_id` (in `root`, else Minari's own place) from episode buffers;
    the MinariDataset. ConfigError for an id Minari refuses or one that exists."""
    if root is not None:
        os.environ[ROOT_ENV] = str(root)
    try:
        import minari  # lazy: only `amps export --minari` loads Minari
        from minari.data_collector import EpisodeBuffer  # lazy: as minari
    except ImportError:
        raise ConfigError("--minari needs Minari: pip install -c constraints.txt -e '.[datasets]' (make installs it)") from None
    from gymnasium import spaces  # lazy: as minari

    if not re.fullmatch(r"([A-Za-z0-9_.-]+/)*[A-Za-z0-9_.-]+-v[0-9]+", dataset_id):
        raise ConfigError(f"--minari {dataset_id}: a Minari dataset id is [namespace/]name-vN, e.g. amps/demo-v0")
    if not buffers:
        raise ConfigError("no episode recorded to its end: nothing to export as a dataset")
    if dataset_id in minari.list_local_datasets():
        raise ConfigError(f"--minari {dataset_id}: a dataset of that id exists in {os.environ.get(ROOT_ENV, '~/.minari/datasets')} "
                          "(choose another id, or `minari delete` it)")
    t = table_of(cfg)
    eps = [EpisodeBuffer(id=k, observations=b["observations"], actions=b["actions"], rewards=list(b["rewards"]),
                         terminations=list(b["terminations"]), truncations=list(b["truncations"]), infos=b["infos"])
           for k, b in enumerate(buffers)]
    try:
        with warnings.catch_warnings():  # Minari's advice to name an e-mail and a code link: a local recording has neither
            warnings.simplefilter("ignore", UserWarning)
            return minari.create_dataset_from_buffers(
                dataset_id, eps, env=env_spec(cfg), eval_env=env_spec(cfg), algorithm_name=cfg.algorithm, author="amps",
                description=description, observation_space=spaces.Discrete(t.n_states), action_space=spaces.Discrete(5),
                data_format="hdf5")
    except ValueError as e:
        raise ConfigError(f"--minari {dataset_id}: {str(e).splitlines()[0]}") from None
