"""Foxglove's and Rerun's view of a recording, in Foxglove's own schemas (protobuf).

The schemas and their encoders come from the Foxglove SDK (``foxglove-sdk``):
``foxglove.messages.SceneUpdate.get_schema()`` is registered as it is, and every message
is encoded by the SDK. Messages written at every control step are encoded once, as a
template whose moving numbers are placeholders; each step writes the new numbers into the
template's bytes with one numpy assignment for all worlds (protobuf doubles are fixed
8-byte fields) and prefixes the step's timestamp, also encoded by the SDK. So the cost of
a step does not grow with the number of primitives, and every byte but the numbers is the
SDK's own.

Every world is its own frame, ``world_W``, placed side by side under ``swarm`` by the
frame transforms, so a batch of worlds shows as a grid of arenas. Per control step:

- ``/foxglove/scene``, ``foxglove.SceneUpdate``: every world's robots and props (Foxglove's
  3D panel draws them). Each message carries all of them: Foxglove shows the latest
  message of a topic after a seek.
- ``/world_W/poses``, ``foxglove.PosesInFrame``: world W's robots, then its props (the
  channel's ``names`` metadata lists them), which Rerun turns into poses (it has no
  SceneUpdate decoder).
- ``/world_W/lidar``, ``foxglove.PointCloud``: where world W's lidar rays hit something
  (both draw it).

and per reset ``/foxglove/tf``, ``foxglove.FrameTransforms`` (each world's frame) and
``/foxglove/arena``, a ``foxglove.SceneUpdate`` of the floors and walls, which never move.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    PackedElementField,
    PackedElementFieldNumericType,
    PointCloud,
    Pose,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from swarm_mj.record.arrays import _varint
from swarm_mj.scene import ARENA_HALF, HEIGHT, WALL_HALF_THICKNESS

ROOT_FRAME = "swarm"
WORLD_SPACING = 2 * (ARENA_HALF + 2 * WALL_HALF_THICKNESS) + 0.3
"""Distance between neighbouring worlds' centres in the root frame (metres)."""
WORLDS_PER_ROW = 8

AGENT_COLOURS = [(0.2, 0.45, 0.9), (0.1, 0.6, 0.85), (0.35, 0.3, 0.85), (0.15, 0.35, 0.6)]
EVADER_COLOUR = (0.9, 0.2, 0.2, 1.0)
OBSTACLE_COLOUR = (0.45, 0.45, 0.45, 1.0)
TARGET_COLOUR = (0.1, 0.75, 0.3, 1.0)
FLOCK_TARGET_COLOUR = (1.0, 0.7, 0.1, 1.0)
WALL_COLOUR = (0.3, 0.3, 0.35, 1.0)
FLOOR_COLOUR = (0.92, 0.92, 0.9, 1.0)

SCHEMAS = {
    cls.get_schema().name: cls.get_schema()
    for cls in (SceneUpdate, FrameTransforms, PosesInFrame, PointCloud)
}
"""The SDK's schemas (``name``, ``encoding="protobuf"``, ``data``: a FileDescriptorSet)."""


def world_frame(world: int) -> str:
    return f"world_{world}"


def world_offset(world: int) -> tuple[float, float]:
    """Where world ``world``'s centre sits in the root frame: a grid, rows of 8."""
    row, col = divmod(world, WORLDS_PER_ROW)
    return col * WORLD_SPACING, -row * WORLD_SPACING


def timestamp(time_ns: int) -> Timestamp:
    sec, nsec = divmod(int(time_ns), 1_000_000_000)
    return Timestamp(sec=sec, nsec=nsec)


def frame_transforms(worlds: int, time_ns: int) -> bytes:
    """``foxglove.FrameTransforms``: every world's frame under the root frame."""
    stamp = timestamp(time_ns)
    transforms = []
    for w in range(worlds):
        x, y = world_offset(w)
        transforms.append(
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=ROOT_FRAME,
                child_frame_id=world_frame(w),
                translation=Vector3(x=x, y=y, z=0.0),
                rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            )
        )
    return FrameTransforms(transforms=transforms).encode()


# --- templates: SDK-encoded bytes with placeholders for the numbers that move ----------------
_PLACEHOLDER = 0x7FE5_A5C3_0000_0000
"""Bit pattern of the k-th placeholder double (plus k): finite, and not a value that a
scene holds, so its 8 bytes are found exactly once in an encoded prototype."""


class _Slots:
    """Hands out distinct placeholder doubles, in the order the values will come."""

    def __init__(self) -> None:
        self.count = 0

    def __call__(self) -> float:
        value = struct.unpack("<d", struct.pack("<Q", _PLACEHOLDER + self.count))[0]
        self.count += 1
        return value


class _Templates:
    """Encoded prototypes laid end to end in one buffer; ``fill`` writes new values into
    every placeholder of every prototype at once and returns the encoded bodies."""

    def __init__(self, bodies: list[bytes], slots: list[int]):
        self.buffer = np.frombuffer(b"".join(bodies), dtype=np.uint8).copy()
        positions, self.bounds, start = [], [], 0
        for body, count in zip(bodies, slots, strict=True):
            for k in range(count):
                pattern = struct.pack("<Q", _PLACEHOLDER + k)
                at = body.find(pattern)
                if at < 0 or body.find(pattern, at + 1) >= 0:
                    raise RuntimeError("a placeholder is not found exactly once: a bug")
                positions.append(start + at)
            self.bounds.append((start, start + len(body)))
            start += len(body)
        self.index = (np.array(positions, dtype=np.intp)[:, None] + np.arange(8)).reshape(-1)
        self.source: np.ndarray | None = None
        self.lengths = [b - a for a, b in self.bounds]

    def share(self, sources: np.ndarray) -> None:
        """Placeholder k takes value ``sources[k]``: prototypes that repeat numbers (the
        poses repeat the scene's) read them from one short vector."""
        self.source = (np.asarray(sources, np.intp)[:, None] * 8 + np.arange(8)).reshape(-1)

    def fill(self, values: np.ndarray) -> list[memoryview]:
        """``values``: float64, every placeholder's value in prototype order (or the
        vector that ``share`` indexes). The bodies are views of one bytes copy."""
        raw = np.ascontiguousarray(values, dtype="<f8").view(np.uint8)
        self.buffer[self.index] = raw if self.source is None else raw[self.source]
        data = memoryview(self.buffer.tobytes())
        return [data[a:b] for a, b in self.bounds]


def _field_tag(encoded_with_one_empty_field: bytes, empty_tail: int) -> bytes:
    """The tag bytes of a length-delimited field, from the SDK's encoding of a message with
    only that field set to a value of ``empty_tail`` bytes (length prefix included)."""
    return encoded_with_one_empty_field[:-empty_tail]


_ENTITIES_TAG = _field_tag(SceneUpdate(entities=[SceneEntity()]).encode(), 1)
_DATA_TAG = _field_tag(PointCloud(data=b"\0").encode(), 2)


def _rgba(colour: tuple) -> Color:
    r, g, b, *a = colour
    return Color(r=r, g=g, b=b, a=a[0] if a else 1.0)


def _pose(x: float, y: float, z: float, qz: float = 0.0, qw: float = 1.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=0.0, y=0.0, z=qz, w=qw))


@dataclass(frozen=True)
class SceneSpec:
    """What the views draw: sizes and counts of one env's robots and props."""

    n_agents: int
    robot_radius: float
    n_obstacles: int = 0
    obstacle_radius: float = 0.0
    n_targets: int = 0
    target_radius: float = 0.0
    evader: bool = False
    flock_target: bool = False
    flock_target_radius: float = 0.0
    payload_half_size: float = 0.0
    """Half the side of Transport's payload box; 0: no payload."""
    payload_half_height: float = 0.0
    goal_radius: float = 0.0
    """Radius of the goal disc; 0: no goal."""
    agent_shapes: tuple[tuple, ...] = ()
    """Of a mixed team, each agent's own geometry: ``(primitive, sx, sy, sz, rgba)`` with
    primitive ``"cylinder"`` or ``"cube"`` (``agent_shapes``); empty: every robot a cylinder
    of diameter ``2 robot_radius``."""

    @property
    def pose_names(self) -> list[str]:
        """Who is who in ``/world_W/poses``: robots, then props."""
        names = [f"agent_{k}" for k in range(self.n_agents)]
        names += ["evader"] * self.evader + [f"obstacle_{k}" for k in range(self.n_obstacles)]
        names += [f"target_{k}" for k in range(self.n_targets)]
        names += ["flock_target"] * self.flock_target
        names += ["payload"] * (self.payload_half_size > 0)
        return names + ["goal"] * (self.goal_radius > 0)


PROP_KINDS = ("evader", "obstacles", "targets", "flock_target", "payload", "goal")
"""The props, in the order of ``/world_W/poses`` (after the robots)."""


class SceneBuilder:
    """One control step's Foxglove messages for the first ``worlds`` worlds of a batch.

    ``update(time_ns, pose, lidar)`` takes the [W, ...] arrays the writer logs
    (``agent_pos``, ``agent_yaw``, optional ``evader_pos``, ``evader_yaw``, ``obstacles``,
    ``targets``, ``flock_target``) and the [W, N, R] lidar readings, and returns the
    messages: ``scene`` (bytes), ``poses`` and ``lidar`` (one bytes per world).
    ``arena(time_ns)`` is the static scene, for every reset.
    """

    def __init__(
        self,
        spec: SceneSpec,
        worlds: int,
        lidar_directions: np.ndarray | None = None,
        lidar_range: float = np.inf,
    ):
        self.spec = spec
        self.worlds = worlds
        self.rays = None if lidar_directions is None else np.asarray(lidar_directions, float)
        self.max_range = lidar_range
        """Readings at or beyond this are misses: no point in the cloud."""
        s = spec
        # one template for everything: the scene's entities kind-major (every world's
        # agents, every world's evader, ...), then every world's poses
        self.kinds = ["agents", *(k for k in PROP_KINDS if self._count(k))]
        bodies, slots, shapes = [], [], {}
        for kind in [*self.kinds, "poses"]:
            for w in range(worlds):
                slot = _Slots()
                bodies.append(
                    self._poses_body(w, slot) if kind == "poses" else self._entity(w, kind, slot)
                )
                slots.append(slot.count)
            shapes[kind] = slot.count
        self._n_entities = len(self.kinds) * worlds
        self._template = _Templates(bodies, slots)
        self._heads: dict[int, list[bytes]] = {}
        # the scene's values, a writable [W, slots] view per kind; the poses repeat them,
        # world by world, kind by kind: x, y (and qz, qw of a heading) of each
        n_scene = sum(slots[: self._n_entities])
        self._values = np.zeros(n_scene)
        self._view, start, first = {}, 0, {}
        for kind in self.kinds:
            count = shapes[kind]
            first[kind] = start
            self._view[kind] = self._values[start : start + worlds * count].reshape(worlds, -1)
            start += worlds * count
        poses = [
            first[kind] + w * shapes[kind] + np.arange(shapes[kind])
            for w in range(worlds)
            for kind in self.kinds
        ]
        self._template.share(np.concatenate([np.arange(n_scene), *poses]))
        self._cloud_heads = [
            PointCloud(
                frame_id=world_frame(w),
                pose=_pose(0.0, 0.0, 0.0),
                point_stride=12,
                fields=[
                    PackedElementField(
                        name=axis, offset=4 * k, type=PackedElementFieldNumericType.Float32
                    )
                    for k, axis in enumerate("xyz")
                ],
            ).encode()
            for w in range(worlds)
        ]
        n, r = s.n_agents, 0 if self.rays is None else len(self.rays)
        self._data_heads = [_DATA_TAG + _varint(12 * k) for k in range(n * r + 1)]
        self._points = np.empty((worlds, n, r, 3), dtype="<f4")
        self._points[..., 2] = HEIGHT

    def _count(self, kind: str) -> int:
        s = self.spec
        return {
            "agents": s.n_agents,
            "evader": int(s.evader),
            "obstacles": s.n_obstacles,
            "targets": s.n_targets,
            "flock_target": int(s.flock_target),
            "payload": int(s.payload_half_size > 0),
            "goal": int(s.goal_radius > 0),
        }[kind]

    # --- prototypes ---------------------------------------------------------------------
    def _entity(self, world: int, kind: str, slot: _Slots) -> bytes:
        """An entity of ``kind`` in world ``world``, its moving numbers as placeholders:
        x, y (and the heading's quaternion z, w for robots) of each primitive, in order."""
        s, frame = self.spec, world_frame(world)
        d = 2 * s.robot_radius
        parts: dict = {}
        if kind == "agents" and s.agent_shapes:
            return _entity(frame, kind, **self._team_primitives(slot))
        if kind in ("payload", "goal"):
            return _entity(frame, kind, **_transport_primitives(s, kind, slot))
        if kind in ("agents", "evader"):
            colours = (
                [(*AGENT_COLOURS[k % len(AGENT_COLOURS)], 1.0) for k in range(s.n_agents)]
                if kind == "agents"
                else [EVADER_COLOUR]
            )
            parts["cylinders"] = [
                CylinderPrimitive(
                    pose=_pose(slot(), slot(), HEIGHT, slot(), slot()),
                    size=Vector3(x=d, y=d, z=d),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=_rgba(colour),
                )
                for colour in colours
            ]
        elif kind == "targets":
            t = 2 * s.target_radius
            parts["cylinders"] = [
                CylinderPrimitive(
                    pose=_pose(slot(), slot(), HEIGHT),
                    size=Vector3(x=t, y=t, z=0.01),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=_rgba(TARGET_COLOUR),
                )
                for _ in range(s.n_targets)
            ]
        else:  # obstacles, flock_target: spheres
            radius, colour, count = (
                (s.obstacle_radius, OBSTACLE_COLOUR, s.n_obstacles)
                if kind == "obstacles"
                else (s.flock_target_radius, FLOCK_TARGET_COLOUR, 1)
            )
            o = 2 * radius
            parts["spheres"] = [
                SpherePrimitive(
                    pose=_pose(slot(), slot(), HEIGHT),
                    size=Vector3(x=o, y=o, z=o),
                    color=_rgba(colour),
                )
                for _ in range(count)
            ]
        return _entity(frame, kind, **parts)

    def _team_primitives(self, slot: _Slots) -> dict[str, list]:
        """A mixed team's robots, each its kind's primitive and size, in agent order (the
        placeholders are found by value, so cylinders and cubes may interleave)."""
        parts: dict[str, list] = {"cylinders": [], "cubes": []}
        for primitive, sx, sy, sz, rgba in self.spec.agent_shapes:
            pose, size = _pose(slot(), slot(), HEIGHT, slot(), slot()), Vector3(x=sx, y=sy, z=sz)
            if primitive == "cube":
                parts["cubes"].append(CubePrimitive(pose=pose, size=size, color=_rgba(rgba)))
            else:
                parts["cylinders"].append(
                    CylinderPrimitive(
                        pose=pose, size=size, bottom_scale=1.0, top_scale=1.0, color=_rgba(rgba)
                    )
                )
        return {k: v for k, v in parts.items() if v}

    def _poses_body(self, world: int, slot: _Slots) -> bytes:
        poses = []
        for kind in self.kinds:
            heading = kind in ("agents", "evader", "payload")
            for _ in range(self._count(kind)):
                if heading:
                    poses.append(_pose(slot(), slot(), HEIGHT, slot(), slot()))
                else:
                    poses.append(_pose(slot(), slot(), HEIGHT))
        return PosesInFrame(frame_id=world_frame(world), poses=poses).encode()

    def arena(self, time_ns: int) -> bytes:
        """``foxglove.SceneUpdate`` of every world's floor and walls."""
        stamp = timestamp(time_ns)
        cubes = _arena_cubes()
        return SceneUpdate(
            entities=[
                SceneEntity(
                    timestamp=stamp,
                    frame_id=world_frame(w),
                    id=f"{world_frame(w)}/arena",
                    lifetime=Duration(sec=0, nsec=0),
                    frame_locked=True,
                    cubes=cubes,
                )
                for w in range(self.worlds)
            ]
        ).encode()

    # --- per step -------------------------------------------------------------------------
    def update(
        self, time_ns: int, pose: dict[str, np.ndarray], lidar: np.ndarray | None
    ) -> dict[str, bytes | list[bytes]]:
        """The messages of one instant; ``lidar`` the [W, N, R] readings (metres) or None."""
        w, view = self.worlds, self._view
        stamp = timestamp(time_ns)
        xy = pose["agent_pos"][:w]
        _planar(view["agents"].reshape(w, -1, 4), xy, pose["agent_yaw"][:w])
        for kind in self.kinds[1:]:
            if kind == "evader":
                e = view["evader"].reshape(w, 1, 4)
                _planar(e, pose["evader_pos"][:w, None], pose["evader_yaw"][:w, None])
            elif kind == "payload":
                p = view["payload"].reshape(w, 1, 4)
                _planar(p, pose["payload_pos"][:w, None], pose["payload_yaw"][:w, None])
            else:
                view[kind][:] = pose[kind][:w].reshape(w, -1)
        bodies = self._template.fill(self._values)
        n = self._n_entities
        ts_entity = SceneEntity(timestamp=stamp).encode()
        heads = self._heads.get(len(ts_entity))
        if heads is None:
            heads = [
                _ENTITIES_TAG + _varint(len(ts_entity) + k) for k in self._template.lengths[:n]
            ]
            self._heads[len(ts_entity)] = heads
        pieces: list[bytes | memoryview] = [b""] * (3 * n)
        pieces[0::3] = heads
        pieces[1::3] = [ts_entity] * n
        pieces[2::3] = bodies[:n]
        ts_poses = PosesInFrame(timestamp=stamp).encode()
        out: dict[str, bytes | list[bytes]] = {
            "scene": b"".join(pieces),
            "poses": [ts_poses + body for body in bodies[n:]],
        }
        if self.rays is not None and lidar is not None:
            out["lidar"] = self._clouds(stamp, xy, lidar[:w])
        return out

    def _clouds(self, stamp: Timestamp, origins: np.ndarray, readings: np.ndarray) -> list[bytes]:
        """Per world, a PointCloud of where the rays hit something (before their range)."""
        points = self._points
        ends = readings[..., None] * self.rays
        ends += origins[:, :, None]
        points[..., :2] = ends  # float32 x, y; z was set once
        hit = (readings < self.max_range).reshape(-1)
        data = np.compress(hit, points.reshape(-1, 3), axis=0).tobytes()
        ts = PointCloud(timestamp=stamp).encode()
        heads, starts = self._cloud_heads, self._data_heads
        if self.worlds == 1:
            return [ts + heads[0] + starts[len(data) // 12] + data]
        counts = hit.reshape(self.worlds, -1).sum(axis=1).tolist()  # world-major, as data
        out, start = [], 0
        for world, count in enumerate(counts):
            stop = start + 12 * count
            out.append(ts + heads[world] + starts[count] + data[start:stop])
            start = stop
        return out


def _entity(frame: str, kind: str, **primitives) -> bytes:
    # the timestamp is left out: each message prefixes its own
    return SceneEntity(
        frame_id=frame,
        id=f"{frame}/{kind}",
        lifetime=Duration(sec=0, nsec=0),  # zero: until replaced
        frame_locked=True,
        **primitives,
    ).encode()


def _arena_cubes() -> list[CubePrimitive]:
    offset = ARENA_HALF + WALL_HALF_THICKNESS
    long_side = 2 * (ARENA_HALF + 2 * WALL_HALF_THICKNESS)
    thick = 2 * WALL_HALF_THICKNESS
    walls = [
        ((0.0, offset), (long_side, thick)),
        ((0.0, -offset), (long_side, thick)),
        ((offset, 0.0), (thick, long_side)),
        ((-offset, 0.0), (thick, long_side)),
    ]
    cubes = [
        CubePrimitive(
            pose=_pose(0.0, 0.0, -0.005),
            size=Vector3(x=long_side, y=long_side, z=0.01),
            color=_rgba(FLOOR_COLOUR),
        )
    ]
    cubes += [
        CubePrimitive(
            pose=_pose(x, y, 2 * HEIGHT),
            size=Vector3(x=sx, y=sy, z=4 * HEIGHT),
            color=_rgba(WALL_COLOUR),
        )
        for (x, y), (sx, sy) in walls
    ]
    return cubes


PAYLOAD_COLOUR = (0.6, 0.4, 0.25, 1.0)
GOAL_COLOUR = (0.1, 0.75, 0.3, 0.35)


def _transport_primitives(s: SceneSpec, kind: str, slot: _Slots) -> dict[str, list]:
    """Transport's payload (a box with a heading: x, y, qz, qw) or goal (a flat disc: x, y)."""
    if kind == "payload":
        side, height = 2 * s.payload_half_size, 2 * s.payload_half_height
        pose = _pose(slot(), slot(), s.payload_half_height, slot(), slot())
        size = Vector3(x=side, y=side, z=height)
        return {"cubes": [CubePrimitive(pose=pose, size=size, color=_rgba(PAYLOAD_COLOUR))]}
    d = 2 * s.goal_radius
    goal = CylinderPrimitive(
        pose=_pose(slot(), slot(), 0.001),
        size=Vector3(x=d, y=d, z=0.002),
        bottom_scale=1.0,
        top_scale=1.0,
        color=_rgba(GOAL_COLOUR),
    )
    return {"cylinders": [goal]}


def _planar(out: np.ndarray, xy: np.ndarray, yaw: np.ndarray) -> None:
    """``out`` [W, K, 4] := x, y and the quaternion's z, w of headings about the vertical."""
    half = 0.5 * yaw
    out[..., :2] = xy
    np.sin(half, out=out[..., 2])
    np.cos(half, out=out[..., 3])


def agent_shapes(model: Any, n_agents: int, radii: np.ndarray) -> tuple[tuple, ...]:
    """Each agent's own geometry for the scene: its base body's largest geom, a box drawn
    as a cube of its size, anything else as a cylinder of the robot's footprint radius, in
    the geom's colour."""
    shapes = []
    for k in range(n_agents):
        body = model.body(f"agent_{k}/base").id
        first, count = model.body_geomadr[body], model.body_geomnum[body]
        geoms = range(first, first + count)
        g = max(geoms, key=lambda i: model.geom_rbound[i]) if count else -1
        rgba = tuple(float(c) for c in model.geom_rgba[g]) if g >= 0 else (0.2, 0.45, 0.9, 1.0)
        if g >= 0 and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            sx, sy, sz = (2 * float(v) for v in model.geom_size[g])
            shapes.append(("cube", sx, sy, sz, rgba))
        else:
            d = 2 * float(radii[k])
            shapes.append(("cylinder", d, d, d, rgba))
    return tuple(shapes)
