"""Foxglove's 3D view of a recording: ``foxglove.SceneUpdate`` and ``foxglove.FrameTransforms``.

Foxglove draws a 3D scene only for its own schema names, exactly, so the channels carry
``foxglove.SceneUpdate`` and ``foxglove.FrameTransforms`` with JSON messages whose field
names are Foxglove's (``entities``, ``cubes``, ``pose.position``, ...). The JSON schemas
below are built from the same parts Foxglove's published ones are made of; they describe
only the fields this module writes (optional fields may be left out of a message).

Every world is its own frame, ``world_W``, placed side by side under ``swarm`` by the
frame transforms, so a batch of worlds shows as a row of arenas. Each scene message
carries everything of every world (walls included): Foxglove shows only the latest
message of a topic after a seek, so nothing may depend on an earlier one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from swarm_mj.scene import ARENA_HALF, HEIGHT, WALL_HALF_THICKNESS

ROOT_FRAME = "swarm"
WORLD_SPACING = 2 * (ARENA_HALF + 2 * WALL_HALF_THICKNESS) + 0.3
"""Distance between neighbouring worlds' centres in the root frame (metres)."""
WORLDS_PER_ROW = 8
DECIMALS = 4
"""Scene coordinates are rounded to 0.1 mm: ample for viewing, and smaller files. The
exact values are in ``/swarm/step``."""

AGENT_COLOURS = [(0.2, 0.45, 0.9), (0.1, 0.6, 0.85), (0.35, 0.3, 0.85), (0.15, 0.35, 0.6)]
EVADER_COLOUR = (0.9, 0.2, 0.2, 1.0)
OBSTACLE_COLOUR = (0.45, 0.45, 0.45, 1.0)
TARGET_COLOUR = (0.1, 0.75, 0.3, 1.0)
FLOCK_TARGET_COLOUR = (1.0, 0.7, 0.1, 1.0)
WALL_COLOUR = (0.3, 0.3, 0.35, 1.0)
FLOOR_COLOUR = (0.92, 0.92, 0.9, 1.0)
LIDAR_COLOUR = (0.95, 0.3, 0.3, 0.6)


# --- JSON schemas (jsonschema encoding), named as Foxglove names them -------------------------
def _obj(title: str | None, description: str, **properties: dict) -> dict[str, Any]:
    schema: dict[str, Any] = {
        "type": "object",
        "description": description,
        "properties": properties,
    }
    if title:
        schema["title"] = title
    return schema


def _num(description: str) -> dict[str, str]:
    return {"type": "number", "description": description}


def _array(items: dict, description: str) -> dict[str, Any]:
    return {"type": "array", "items": items, "description": description}


def _time(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }


def _duration(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "duration",
        "description": description,
        "properties": {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }


def _vector3(description: str) -> dict[str, Any]:
    return _obj(
        "foxglove.Vector3",
        description,
        x=_num("x coordinate length"),
        y=_num("y coordinate length"),
        z=_num("z coordinate length"),
    )


def _quaternion(description: str) -> dict[str, Any]:
    return _obj(
        "foxglove.Quaternion",
        description,
        x=_num("x value"),
        y=_num("y value"),
        z=_num("z value"),
        w=_num("w value"),
    )


def _pose(description: str) -> dict[str, Any]:
    return _obj(
        "foxglove.Pose",
        description,
        position=_vector3("Point denoting position in 3D space"),
        orientation=_quaternion("Quaternion denoting orientation in 3D space"),
    )


def _color(description: str) -> dict[str, Any]:
    return _obj(
        "foxglove.Color",
        description,
        r=_num("Red value between 0 and 1"),
        g=_num("Green value between 0 and 1"),
        b=_num("Blue value between 0 and 1"),
        a=_num("Alpha value between 0 and 1"),
    )


def _shape(title: str, what: str, noun: str, **extra: dict) -> dict[str, Any]:
    return _obj(
        title,
        f"A primitive representing {what}",
        pose=_pose(f"Position of the center of the {noun} and orientation of the {noun}"),
        size=_vector3(f"Size of the {noun} along each axis"),
        **extra,
        color=_color(f"Color of the {noun}"),
    )


_LINE_TYPE = {
    "title": "foxglove.LineType",
    "description": "Drawing primitive to use for lines",
    "oneOf": [
        {"title": "LINE_STRIP", "const": 0},
        {"title": "LINE_LOOP", "const": 1},
        {"title": "LINE_LIST", "const": 2},
    ],
}
LINE_LIST = 2

_SCENE_ENTITY = _obj(
    "foxglove.SceneEntity",
    "A visual element in a 3D scene. An entity may be composed of multiple primitives which "
    "all share the same frame of reference.",
    timestamp=_time("Timestamp of the entity"),
    frame_id={"type": "string", "description": "Frame of reference"},
    id={"type": "string", "description": "Identifier for the entity"},
    lifetime=_duration("Length of time after which the entity is removed; zero: never"),
    frame_locked={"type": "boolean", "description": "Whether the entity follows its frame"},
    metadata=_array(
        _obj(
            "foxglove.KeyValuePair",
            "A key with its associated value",
            key={"type": "string"},
            value={"type": "string"},
        ),
        "Additional user-provided metadata associated with the entity",
    ),
    cubes=_array(
        _shape("foxglove.CubePrimitive", "a cube or rectangular prism", "cube"), "Cube primitives"
    ),
    spheres=_array(
        _shape("foxglove.SpherePrimitive", "a sphere or ellipsoid", "sphere"), "Sphere primitives"
    ),
    cylinders=_array(
        _shape(
            "foxglove.CylinderPrimitive",
            "a cylinder or truncated cone",
            "cylinder",
            bottom_scale=_num("0-1, bottom face diameter ratio"),
            top_scale=_num("0-1, top face diameter ratio"),
        ),
        "Cylinder primitives",
    ),
    lines=_array(
        _obj(
            "foxglove.LinePrimitive",
            "A primitive representing a series of points connected by lines",
            type=_LINE_TYPE,
            pose=_pose("Origin of lines relative to reference frame"),
            thickness=_num("Line thickness"),
            scale_invariant={"type": "boolean", "description": "Thickness in screen pixels (true)"},
            points=_array(
                _obj(
                    "foxglove.Point3", "A point in 3D space", x=_num("x"), y=_num("y"), z=_num("z")
                ),
                "Points along the line",
            ),
            color=_color("Solid color to use for the whole line"),
            colors=_array(_color("Per-point color"), "Per-point colors"),
            indices=_array(
                {"type": "integer", "minimum": 0}, "Indices into the points and colors arrays"
            ),
        ),
        "Line primitives",
    ),
)

SCENE_UPDATE_SCHEMA = _obj(
    "foxglove.SceneUpdate",
    "An update to the entities displayed in a 3D scene",
    deletions=_array(
        _obj(
            "foxglove.SceneEntityDeletion",
            "Command to remove previously published entities",
            timestamp=_time("Timestamp of the deletion"),
            type={
                "title": "foxglove.SceneEntityDeletionType",
                "oneOf": [{"title": "MATCHING_ID", "const": 0}, {"title": "ALL", "const": 1}],
            },
            id={"type": "string"},
        ),
        "Scene entities to delete",
    ),
    entities=_array(_SCENE_ENTITY, "Scene entities to add or replace"),
)

FRAME_TRANSFORMS_SCHEMA = _obj(
    "foxglove.FrameTransforms",
    "An array of FrameTransform messages",
    transforms=_array(
        _obj(
            "foxglove.FrameTransform",
            "A transform between two reference frames in 3D space",
            timestamp=_time("Timestamp of transform"),
            parent_frame_id={"type": "string"},
            child_frame_id={"type": "string"},
            translation=_vector3("Translation component of the transform"),
            rotation=_quaternion("Rotation component of the transform"),
        ),
        "Array of transforms",
    ),
)


# --- messages ---------------------------------------------------------------------------
def foxglove_time(ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _rgba(colour: tuple) -> dict[str, float]:
    r, g, b, *a = colour
    return {"r": r, "g": g, "b": b, "a": a[0] if a else 1.0}


def _vec(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": x, "y": y, "z": z}


IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
ZERO_DURATION = {"sec": 0, "nsec": 0}
_DRAWN = ("agent_pos", "evader_pos", "obstacles", "targets", "flock_target")


def _pose_xy(x: float, y: float, z: float) -> dict[str, Any]:
    return {"position": _vec(x, y, z), "orientation": IDENTITY}


def world_frame(world: int) -> str:
    return f"world_{world}"


def world_offset(world: int) -> tuple[float, float]:
    """Where world ``world``'s centre sits in the root frame: a grid, rows of 8."""
    row, col = divmod(world, WORLDS_PER_ROW)
    return col * WORLD_SPACING, -row * WORLD_SPACING


def frame_transforms(worlds: int, time_ns: int) -> dict[str, Any]:
    """``foxglove.FrameTransforms``: every world's frame under the root frame."""
    stamp = foxglove_time(time_ns)
    transforms = []
    for w in range(worlds):
        x, y = world_offset(w)
        transforms.append(
            {
                "timestamp": stamp,
                "parent_frame_id": ROOT_FRAME,
                "child_frame_id": world_frame(w),
                "translation": _vec(x, y, 0.0),
                "rotation": IDENTITY,
            }
        )
    return {"transforms": transforms}


class SceneBuilder:
    """Turns the logged poses of one control step into one ``foxglove.SceneUpdate``.

    The arena (floor and walls) is built once; robots, props and lidar rays per call.
    """

    def __init__(
        self,
        *,
        n_agents: int,
        robot_radius: float,
        obstacle_radius: float,
        target_radius: float,
        flock_target_radius: float,
        lidar_rays: np.ndarray,
        worlds: int,
        lidar: bool = True,
    ):
        self.n_agents = n_agents
        self.robot_radius = robot_radius
        self.obstacle_radius = obstacle_radius
        self.target_radius = target_radius
        self.flock_target_radius = flock_target_radius
        self.rays = np.asarray(lidar_rays, dtype=np.float64)
        self.worlds = worlds
        self.lidar = lidar
        self._arena = self._arena_cubes()
        self._agent_colours = [
            _rgba((*AGENT_COLOURS[k % len(AGENT_COLOURS)], 1.0)) for k in range(n_agents)
        ]
        self._evader = _rgba(EVADER_COLOUR)
        self._obstacle = _rgba(OBSTACLE_COLOUR)
        self._target = _rgba(TARGET_COLOUR)
        self._target_size = _vec(2 * target_radius, 2 * target_radius, 0.01)
        self._flock_target = _rgba(FLOCK_TARGET_COLOUR)
        self._lidar_colour = _rgba(LIDAR_COLOUR)
        self._ray_indices: list[int] | None = None

    @staticmethod
    def _arena_cubes() -> list[dict[str, Any]]:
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
            {
                "pose": _pose_xy(0.0, 0.0, -0.005),
                "size": _vec(long_side, long_side, 0.01),
                "color": _rgba(FLOOR_COLOUR),
            }
        ]
        cubes += [
            {
                "pose": _pose_xy(x, y, 2 * HEIGHT),
                "size": _vec(sx, sy, 4 * HEIGHT),
                "color": _rgba(WALL_COLOUR),
            }
            for (x, y), (sx, sy) in walls
        ]
        return cubes

    def _spheres(self, xy: list, diameter: float, colour: dict) -> list[dict[str, Any]]:
        size = _vec(diameter, diameter, diameter)
        return [
            {
                "pose": {"position": _vec(x, y, HEIGHT), "orientation": IDENTITY},
                "size": size,
                "color": colour,
            }
            for x, y in xy
        ]

    def _discs(
        self, xy: list, quat_zw: list | None, size: dict, colours: list[dict[str, float]]
    ) -> list[dict[str, Any]]:
        if quat_zw is None:
            quat_zw = [(0.0, 1.0)] * len(xy)
        return [
            {
                "pose": {
                    "position": _vec(x, y, HEIGHT),
                    "orientation": {"x": 0.0, "y": 0.0, "z": qz, "w": qw},
                },
                "size": size,
                "bottom_scale": 1.0,
                "top_scale": 1.0,
                "color": c,
            }
            for (x, y), (qz, qw), c in zip(xy, quat_zw, colours, strict=True)
        ]

    def update(
        self, time_ns: int, pose: dict[str, np.ndarray], lidar: np.ndarray | None
    ) -> dict[str, Any]:
        """The scene of every world at one instant.

        ``pose`` holds the [W, ...] arrays the writer logs (``agent_pos``, ``agent_yaw``,
        optional ``evader_pos``, ``obstacles``, ``targets``, ``flock_target``); ``lidar`` the
        [W, N, R] ray readings, drawn as line segments from each robot.
        """
        stamp = foxglove_time(time_ns)
        worlds = self.worlds
        # whole-batch numpy first, then plain lists: the per-primitive loop stays cheap
        xy = {k: np.round(pose[k][:worlds], DECIMALS).tolist() for k in _DRAWN if k in pose}
        quat = {
            k: np.round(
                np.stack([np.sin(0.5 * pose[k][:worlds]), np.cos(0.5 * pose[k][:worlds])], axis=-1),
                DECIMALS,
            ).tolist()
            for k in ("agent_yaw", "evader_yaw")
            if k in pose
        }
        if self.lidar and lidar is not None:
            rays = self._ray_points(pose["agent_pos"][:worlds], np.asarray(lidar)[:worlds])
        robot_size = _vec(2 * self.robot_radius, 2 * self.robot_radius, 2 * self.robot_radius)
        entities = []
        for w in range(worlds):
            frame = world_frame(w)

            def entity(name: str, frame=frame, **primitives) -> dict[str, Any]:
                return {
                    "timestamp": stamp,
                    "frame_id": frame,
                    "id": f"{frame}/{name}",
                    "lifetime": ZERO_DURATION,
                    "frame_locked": True,
                    **primitives,
                }

            entities.append(entity("arena", cubes=self._arena))
            entities.append(
                entity(
                    "agents",
                    cylinders=self._discs(
                        xy["agent_pos"][w], quat["agent_yaw"][w], robot_size, self._agent_colours
                    ),
                )
            )
            if "evader_pos" in xy:
                entities.append(
                    entity(
                        "evader",
                        cylinders=self._discs(
                            [xy["evader_pos"][w]],
                            [quat["evader_yaw"][w]],
                            robot_size,
                            [self._evader],
                        ),
                    )
                )
            if "obstacles" in xy:
                entities.append(
                    entity(
                        "obstacles",
                        spheres=self._spheres(
                            xy["obstacles"][w], 2 * self.obstacle_radius, self._obstacle
                        ),
                    )
                )
            if "targets" in xy:
                targets = xy["targets"][w]
                entities.append(
                    entity(
                        "targets",
                        cylinders=self._discs(
                            targets, None, self._target_size, [self._target] * len(targets)
                        ),
                    )
                )
            if "flock_target" in xy:
                entities.append(
                    entity(
                        "flock_target",
                        spheres=self._spheres(
                            [xy["flock_target"][w]],
                            2 * self.flock_target_radius,
                            self._flock_target,
                        ),
                    )
                )
            if self.lidar and lidar is not None:
                points, indices = rays[w]
                entities.append(
                    entity(
                        "lidar",
                        lines=[
                            {
                                "type": LINE_LIST,
                                "pose": {"position": _vec(0.0, 0.0, 0.0), "orientation": IDENTITY},
                                "thickness": 1.0,
                                "scale_invariant": True,
                                "points": points,
                                "color": self._lidar_colour,
                                "indices": indices,
                            }
                        ],
                    )
                )
        return {"deletions": [], "entities": entities}

    def _ray_points(self, origins: np.ndarray, readings: np.ndarray) -> list[tuple[list, list]]:
        """Per world, one LINE_LIST's points and indices: each robot's origin once, then
        the end of every ray (the hit, or the range); index pairs join them."""
        worlds, n, r = readings.shape
        if self._ray_indices is None or len(self._ray_indices) != 2 * n * r:
            pairs = np.stack([np.repeat(np.arange(n), r), n + np.arange(n * r)], axis=1)
            self._ray_indices = pairs.reshape(-1).tolist()
        points = np.empty((worlds, n + n * r, 2))
        points[:, :n] = origins
        ends = points[:, n:].reshape(worlds, n, r, 2)
        np.multiply(readings[..., None], self.rays, out=ends)
        ends += origins[:, :, None]
        np.round(points, DECIMALS, out=points)
        return [
            ([{"x": x, "y": y, "z": HEIGHT} for x, y in world], self._ray_indices)
            for world in points.tolist()
        ]
