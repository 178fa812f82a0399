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
frame transforms, so a batch of worlds shows as a grid of arenas. Per step:

- ``/foxglove/scene``, ``foxglove.SceneUpdate``: every world's arena, robots, props and
  lidar rays (Foxglove's 3D panel). Each message carries everything (walls included):
  Foxglove shows only the latest message of a topic after a seek.
- ``/world_W/robots`` and ``/world_W/props``, ``foxglove.PosesInFrame``: the robots' and
  the props' poses (Rerun turns them into poses; it has no SceneUpdate decoder).
- ``/world_W/lidar``, ``foxglove.PointCloud``: where the rays hit something.

and ``/foxglove/tf``, ``foxglove.FrameTransforms``, at every reset.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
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
LIDAR_COLOUR = (0.95, 0.3, 0.3, 0.6)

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

    def __init__(self):
        self.count = 0

    def __call__(self) -> float:
        value = struct.unpack("<d", struct.pack("<Q", _PLACEHOLDER + self.count))[0]
        self.count += 1
        return value


def _varint(n: int) -> bytes:
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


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
                    raise AssertionError("a placeholder is not found exactly once")
                positions.append(start + at)
            self.bounds.append((start, start + len(body)))
            start += len(body)
        self.index = (np.array(positions, dtype=np.intp)[:, None] + np.arange(8)).reshape(-1)
        self.lengths = [b - a for a, b in self.bounds]

    def fill(self, values: np.ndarray) -> list[bytes]:
        """``values``: float64, every placeholder's value in prototype order."""
        self.buffer[self.index] = np.ascontiguousarray(values, dtype="<f8").view(np.uint8)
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
    """What the scene draws: sizes and counts of one env's robots and props."""

    n_agents: int
    robot_radius: float
    n_obstacles: int = 0
    obstacle_radius: float = 0.0
    n_targets: int = 0
    target_radius: float = 0.0
    evader: bool = False
    flock_target: bool = False
    flock_target_radius: float = 0.0
    lidar_rays: int = 0
    """Rays per robot drawn in the scene (0: none)."""

    @property
    def has_props(self) -> bool:
        return bool(self.evader or self.n_obstacles or self.n_targets or self.flock_target)


class SceneBuilder:
    """One control step's Foxglove messages for the first ``worlds`` worlds of a batch.

    ``update(time_ns, values)`` takes the [W, ...] arrays the writer logs (``agent_pos``,
    ``agent_yaw``, optional ``evader_pos``, ``evader_yaw``, ``obstacles``, ``targets``,
    ``flock_target``) and the lidar ray ends [W, N, R, 2], and returns the messages by kind:
    ``scene`` (bytes), ``robots``, ``props`` and ``lidar`` (one bytes per world).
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
        n, r = s.n_agents, s.lidar_rays
        self._ray_pairs = None
        if r:
            pairs = np.stack([np.repeat(np.arange(n), r), n + np.arange(n * r)], axis=1)
            self._ray_pairs = pairs.reshape(-1).tolist()
        # every prototype in one template: the scene's entities kind-major (every world's
        # arena, every world's agents, ...), then every world's robots and props poses
        self.kinds = ["agents"]
        self.kinds += ["evader"] * s.evader + ["obstacles"] * bool(s.n_obstacles)
        self.kinds += ["targets"] * bool(s.n_targets) + ["flock_target"] * s.flock_target
        self.kinds += ["lidar"] * bool(r)
        bodies, slots, shapes = [], [], {}
        for kind in ["arena", *self.kinds]:
            for w in range(worlds):
                slot = _Slots()
                bodies.append(self._entity(w, kind, slot))
                slots.append(slot.count)
            shapes[kind] = slot.count
        self._n_entities = len(bodies)
        self._poses = ["robots"] + ["props"] * s.has_props
        for kind in self._poses:
            for w in range(worlds):
                slot = _Slots()
                bodies.append(self._poses_body(w, kind, slot))
                slots.append(slot.count)
            shapes[kind] = slot.count
        self._template = _Templates(bodies, slots)
        self._heads: dict[int, list[bytes]] = {}
        # writable views of the template's values, one per kind: [W, ...]
        self._values = np.zeros(sum(slots))
        self._view, start = {}, 0
        for kind, count in shapes.items():
            self._view[kind] = self._values[start : start + worlds * count].reshape(worlds, -1)
            start += worlds * count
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
        self._data_heads = [_DATA_TAG + _varint(12 * k) for k in range(n * r + 1)]

    # --- prototypes ---------------------------------------------------------------------
    def _entity(self, world: int, kind: str, slot: _Slots) -> bytes:
        s, frame = self.spec, world_frame(world)
        d = 2 * s.robot_radius
        robot_size = Vector3(x=d, y=d, z=d)
        parts: dict = {}
        if kind == "arena":
            parts["cubes"] = self._arena()
        elif kind == "agents":
            parts["cylinders"] = [
                CylinderPrimitive(
                    pose=_pose(slot(), slot(), HEIGHT, slot(), slot()),
                    size=robot_size,
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=_rgba((*AGENT_COLOURS[k % len(AGENT_COLOURS)], 1.0)),
                )
                for k in range(s.n_agents)
            ]
        elif kind == "evader":
            parts["cylinders"] = [
                CylinderPrimitive(
                    pose=_pose(slot(), slot(), HEIGHT, slot(), slot()),
                    size=robot_size,
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=_rgba(EVADER_COLOUR),
                )
            ]
        elif kind == "obstacles":
            o = 2 * s.obstacle_radius
            parts["spheres"] = [
                SpherePrimitive(
                    pose=_pose(slot(), slot(), HEIGHT),
                    size=Vector3(x=o, y=o, z=o),
                    color=_rgba(OBSTACLE_COLOUR),
                )
                for _ in range(s.n_obstacles)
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
        elif kind == "flock_target":
            f = 2 * s.flock_target_radius
            parts["spheres"] = [
                SpherePrimitive(
                    pose=_pose(slot(), slot(), HEIGHT),
                    size=Vector3(x=f, y=f, z=f),
                    color=_rgba(FLOCK_TARGET_COLOUR),
                )
            ]
        elif kind == "lidar":
            n = s.n_agents + s.n_agents * s.lidar_rays
            parts["lines"] = [
                LinePrimitive(
                    type=LinePrimitiveLineType.LineList,
                    pose=_pose(0.0, 0.0, 0.0),
                    thickness=1.0,
                    scale_invariant=True,
                    points=[Point3(x=slot(), y=slot(), z=HEIGHT) for _ in range(n)],
                    color=_rgba(LIDAR_COLOUR),
                    indices=self._ray_pairs,
                )
            ]
        # the timestamp is left out here: each message prefixes its own
        return SceneEntity(
            frame_id=frame,
            id=f"{frame}/{kind}",
            lifetime=Duration(sec=0, nsec=0),  # zero: until replaced
            frame_locked=True,
            **parts,
        ).encode()

    @staticmethod
    def _arena() -> list[CubePrimitive]:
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

    def _poses_body(self, world: int, kind: str, slot: _Slots) -> bytes:
        s = self.spec
        if kind == "robots":
            poses = [_pose(slot(), slot(), HEIGHT, slot(), slot()) for _ in range(s.n_agents)]
        else:  # props: evader, obstacles, targets, flocking target, in this order
            poses = [_pose(slot(), slot(), HEIGHT, slot(), slot()) for _ in range(s.evader)]
            count = s.n_obstacles + s.n_targets + int(s.flock_target)
            poses += [_pose(slot(), slot(), HEIGHT) for _ in range(count)]
        return PosesInFrame(frame_id=world_frame(world), poses=poses).encode()

    # --- per step -------------------------------------------------------------------------
    def update(
        self, time_ns: int, pose: dict[str, np.ndarray], lidar: np.ndarray | None
    ) -> dict[str, bytes | list[bytes]]:
        """The messages of one instant; ``lidar`` the [W, N, R] readings (metres) or None."""
        s, w, view = self.spec, self.worlds, self._view
        stamp = timestamp(time_ns)
        xy = pose["agent_pos"][:w]
        agents = view["agents"].reshape(w, s.n_agents, 4)
        _planar(agents, xy, pose["agent_yaw"][:w])
        view["robots"][:] = view["agents"]
        props = []
        if s.evader:
            _planar(
                view["evader"].reshape(w, 1, 4),
                pose["evader_pos"][:w, None],
                pose["evader_yaw"][:w, None],
            )
            props.append(view["evader"])
        for key in ("obstacles", "targets", "flock_target"):
            if key in view:
                view[key][:] = pose[key][:w].reshape(w, -1)
                props.append(view[key])
        if props:
            view["props"][:] = np.concatenate(props, axis=1) if len(props) > 1 else props[0]
        ends = None
        if s.lidar_rays and lidar is not None:
            ends = self.ray_ends(xy, lidar[:w])  # [W, N, R, 2]
            rays = view["lidar"].reshape(w, -1, 2)
            rays[:, : s.n_agents] = xy
            rays[:, s.n_agents :] = ends.reshape(w, -1, 2)
        bodies = self._template.fill(self._values)
        n = self._n_entities
        ts_entity = SceneEntity(timestamp=stamp).encode()
        heads = self._heads.get(len(ts_entity))
        if heads is None:
            heads = [
                _ENTITIES_TAG + _varint(len(ts_entity) + k) for k in self._template.lengths[:n]
            ]
            self._heads[len(ts_entity)] = heads
        pieces = [b""] * (3 * n)
        pieces[0::3] = heads
        pieces[1::3] = [ts_entity] * n
        pieces[2::3] = bodies[:n]
        ts_poses = PosesInFrame(timestamp=stamp).encode()
        out: dict[str, bytes | list[bytes]] = {"scene": b"".join(pieces)}
        for k, kind in enumerate(self._poses):
            out[kind] = [ts_poses + body for body in bodies[n + k * w : n + (k + 1) * w]]
        if ends is not None:
            out["lidar"] = self._clouds(stamp, lidar[:w], ends)
        return out

    def ray_ends(self, origins: np.ndarray, readings: np.ndarray) -> np.ndarray:
        """[W, N, R, 2]: where every ray ends (its hit, or its range), in the world frame."""
        ends = readings[..., None] * self.rays
        ends += origins[:, :, None]
        return ends

    def _clouds(self, stamp: Timestamp, readings: np.ndarray, ends: np.ndarray) -> list[bytes]:
        """Per world, a PointCloud of the ray ends that hit something (before the range)."""
        w = readings.shape[0]
        hit = readings < self.max_range
        points = np.empty((*ends.shape[:-1], 3), dtype="<f4")
        points[..., :2] = ends
        points[..., 2] = HEIGHT
        counts = hit.reshape(w, -1).sum(axis=1).tolist()
        data = points[hit].tobytes()
        ts = PointCloud(timestamp=stamp).encode()
        out, start = [], 0
        for world in range(w):
            stop = start + 12 * counts[world]
            out.append(ts + self._cloud_heads[world] + self._data_heads[counts[world]])
            out[-1] += data[start:stop]
            start = stop
        return out


PROP_KINDS = ("evader", "obstacles", "targets", "flock_target")
"""The order of the props in ``/world_W/props``."""


def _planar(out: np.ndarray, xy: np.ndarray, yaw: np.ndarray) -> None:
    """``out`` [W, K, 4] := x, y and the quaternion's z, w of headings about the vertical."""
    half = 0.5 * yaw
    out[..., :2] = xy
    np.sin(half, out=out[..., 2])
    np.cos(half, out=out[..., 3])
