"""What a session looks like in Foxglove (or Lichtblick), without an extension: the table as a
`foxglove.Grid`, the cup and the announced push as a `foxglove.SceneUpdate`, the frame as a
`foxglove.FrameTransform`, feedback, clicks, attention changes and episode ends in a
`foxglove.Log`, and the return per episode and the reward per step as JSON for the Plot panel.
Each channel is JSON with a JSON Schema named as the Foxglove type, the schema itself Foxglove's
own (from the pinned @foxglove/schemas 2.1.0, in amps/foxglove/: deploy/foxglove-schemas.sh).
One Drawer serves a recording's export (amps.replay.foxglove) and a live session's server
(amps.services.foxglove_live).

Coordinates: the table's frame `table`, cell (x, y) the unit square from (x, y) (north is +y, east
+x), the cup drawn at the cell's centre; a cup that fell is drawn where it fell, off the table.
"""

from __future__ import annotations

import base64
import json
from importlib import resources

from amps.core.tasks.cup import ACTIONS
from amps.engine.nodes import table_of
from amps.schemas.messages import (
    Click,
    LaneAction,
    LaneEpisodeEnd,
    LaneFeedback,
    LaneObservation,
    LaneTransition,
    LaneTrueAttention,
)

FRAME, WORLD = "table", "world"
TOPICS = {"grid": "/table", "tf": "/tf", "scene": "/scene", "log": "/log", "return": "/plot/return", "reward": "/plot/reward"}
"""The Foxglove channels an export adds (docs/foxglove-layout.json shows them)."""
COLORS = {"cell": (245, 245, 240), "goal": (255, 214, 90), "start": (190, 214, 240)}
STEP = {"north": (0, 1), "south": (0, -1), "east": (1, 0), "west": (-1, 0), "end": (0, 0)}
LEVEL = {"info": 2, "warning": 3}


def stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose(x: float, y: float, z: float = 0.0, yaw: tuple[float, float] = (0.0, 1.0)) -> dict:
    """A pose at (x, y, z), turned about z by the angle whose (sin, cos) of half is `yaw`."""
    return {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": yaw[0], "w": yaw[1]}}


def _rgba(r: int, g: int, b: int, a: float = 1.0) -> dict:
    return {"r": r / 255, "g": g / 255, "b": b / 255, "a": a}


def grid(cfg, t: int) -> dict:
    """The table as a foxglove.Grid of RGBA cells: the goal gold, the start blue."""
    table = table_of(cfg)
    data = bytearray()
    for y in range(table.depth):
        for x in range(table.width):
            c = COLORS["goal" if (x, y) == tuple(table.goal) else "start" if (x, y) == tuple(table.start) else "cell"]
            data += bytes((*c, 255))
    return {"timestamp": stamp(t), "frame_id": FRAME, "pose": _pose(0.0, 0.0), "column_count": table.width,
            "cell_size": {"x": 1.0, "y": 1.0}, "row_stride": 4 * table.width, "cell_stride": 4,
            "fields": [{"name": n, "offset": i, "type": 1} for i, n in enumerate(("red", "green", "blue", "alpha"))],
            "data": base64.b64encode(bytes(data)).decode()}


def _entity(t: int, eid: str, **shapes) -> dict:
    """A foxglove.SceneEntity with every list the schema requires (empty but for `shapes`)."""
    e = {"timestamp": stamp(t), "frame_id": FRAME, "id": eid, "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True,
         "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [], "triangles": [],
         "texts": [], "models": []}
    e.update(shapes)
    return e


def cup(t: int, x: int, y: int, fell: bool = False, episode: int = -1, step: int = -1) -> dict:
    """The cup at cell (x, y) (red where it fell), its entity's metadata naming the step it is drawn for."""
    color = _rgba(192, 57, 43) if fell else _rgba(139, 90, 43)
    e = _entity(t, "cup", spheres=[{"pose": _pose(x + 0.5, y + 0.5, 0.3), "size": {"x": 0.6, "y": 0.6, "z": 0.6}, "color": color}])
    e["metadata"] = [{"key": "episode", "value": str(episode)}, {"key": "step", "value": str(step)}]
    return {"deletions": [], "entities": [e]}


def arrow(t: int, x: int, y: int, action: str) -> dict:
    """The announced push from the cup's cell, or for `end` (stay) none: its entity deleted."""
    if action == "end":
        return {"deletions": [{"timestamp": stamp(t), "type": 0, "id": "push"}], "entities": []}
    dx, dy = STEP[action]
    half = {(1, 0): (0.0, 1.0), (0, 1): (0.7071067811865476, 0.7071067811865476),
            (-1, 0): (1.0, 0.0), (0, -1): (-0.7071067811865476, 0.7071067811865476)}[(dx, dy)]
    a = {"pose": _pose(x + 0.5, y + 0.5, 0.7, half), "shaft_length": 0.6, "shaft_diameter": 0.08, "head_length": 0.3,
         "head_diameter": 0.2, "color": _rgba(59, 111, 182, 0.9)}
    return {"deletions": [], "entities": [_entity(t, "push", arrows=[a])]}


def log(t: int, level: str, name: str, text: str) -> dict:
    return {"timestamp": stamp(t), "level": LEVEL[level], "message": text, "name": name, "file": "", "line": 0}


def _lane(msg, lane: int):
    """Index of `lane` in a lane message, or None."""
    return msg.lanes.index(lane) if lane in msg.lanes else None


class Drawer:
    """What one lane of a session draws in Foxglove, message by message (a recording's export and a
    live session's server share it): `begin(t)` the table and its frame, `on(msg, t)` the rest;
    each returns (kind, message) pairs, kind a key of TOPICS."""

    def __init__(self, cfg, lane: int = 0):
        self.cfg, self.lane = cfg, lane
        self.cell = tuple(table_of(cfg).start)
        """Where the cup is drawn now (an action announces its push from there)."""
        self.watching = None

    def begin(self, t: int) -> list[tuple[str, dict]]:
        return [("grid", grid(self.cfg, t)),
                ("tf", {"timestamp": stamp(t), "parent_frame_id": WORLD, "child_frame_id": FRAME,
                        "translation": {"x": 0.0, "y": 0.0, "z": 0.0}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}})]

    def _cup(self, t: int, x: int, y: int, fell: bool = False, episode: int = -1, step: int = -1) -> tuple[str, dict]:
        self.cell = (x, y)
        return "scene", cup(t, x, y, fell, episode, step)

    def on(self, m, t: int) -> list[tuple[str, dict]]:
        h = m.header
        i = _lane(m, self.lane) if hasattr(m, "lanes") else None
        match m:
            case LaneObservation() if i is not None and h.step == 0:  # an episode begins: the cup at the start
                return [self._cup(t, m.x[i], m.y[i], episode=h.episode, step=-1)]
            case LaneAction() if i is not None:  # announced from where the cup is drawn
                return [("scene", arrow(t, *self.cell, ACTIONS[m.action[i]]))]
            case LaneTransition() if i is not None:
                return [self._cup(t, m.next_x[i], m.next_y[i], m.fell[i], h.episode, h.step),
                        ("reward", {"episode": h.episode, "step": h.step, "reward": m.reward[i]})]
            case LaneFeedback() if i is not None and m.value[i] != 0:
                who = "a person" if m.source == "web" else "the oracle"
                return [("log", log(t, "info", "amps.teacher", f"episode {h.episode} step {h.step}: "
                                    f"{'Good (+1)' if m.value[i] > 0 else 'Bad (-1)'} from {who}"))]
            case LaneTrueAttention() if i is not None and m.attending[i] != self.watching:
                self.watching = m.attending[i]
                return [("log", log(t, "info", "amps.attention", f"episode {h.episode} step {h.step}: the teacher "
                                    + ("watches" if self.watching else "is away")))]
            case Click() if self.lane == 0:
                what = f"click {'Good' if m.value > 0 else 'Bad'} " + (f"taken ({m.reaction_ms} ms)" if m.accepted
                                                                     else f"refused ({m.reason})")
                return [("log", log(t, "info" if m.accepted else "warning", "amps.page",
                                    f"episode {h.episode} step {h.step}: {what}"))]
            case LaneEpisodeEnd() if i is not None:
                return [("return", {"episode": h.episode, "return": m.ret[i]}),
                        ("log", log(t, "info", "amps.environment", f"episode {h.episode} ended: return {m.ret[i]:g}"
                                    + (", the cup fell" if m.dropped[i] else "")))]
        return []


def foxglove_schema(name: str) -> dict:
    """Foxglove's own JSON Schema of type `name` (foxglove.Grid...), shipped in amps/foxglove/ from
    the pinned @foxglove/schemas (deploy/foxglove-schemas.sh; amps/foxglove/SOURCE names it)."""
    return json.loads(resources.files("amps").joinpath(f"foxglove/{name.removeprefix('foxglove.')}.json").read_text())


PLOT = {
    "return": ("amps.plot.Return", {"title": "amps.plot.Return", "type": "object", "required": ["episode", "return"],
                                    "properties": {"episode": {"type": "integer"}, "return": {"type": "number"}}}),
    "reward": ("amps.plot.Reward", {"title": "amps.plot.Reward", "type": "object", "required": ["episode", "step", "reward"],
                                    "properties": {"episode": {"type": "integer"}, "step": {"type": "integer"},
                                                   "reward": {"type": "number"}}}),
}
FOXGLOVE = {"grid": "foxglove.Grid", "tf": "foxglove.FrameTransform", "scene": "foxglove.SceneUpdate", "log": "foxglove.Log"}


def schemas() -> dict[str, tuple[str, dict]]:
    """Per channel kind: the schema's name and the schema (Foxglove's own for its types)."""
    return {**{k: (n, foxglove_schema(n)) for k, n in FOXGLOVE.items()}, **PLOT}


