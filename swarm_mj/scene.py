"""Compose one MuJoCo model: a walled arena, N robots and a task's props.

Composition uses MuJoCo's native ``MjSpec`` rather than dm_control's PyMJCF: it ships
with mujoco itself, compiles several times faster, and ``MjSpec.attach(prefix=...)``
scopes every robot's names as ``agent_K/NAME`` just as PyMJCF would. The compiled XML
(``Scene.xml``) is a complete, standalone model that recordings attach.

Geom groups encode what each geom is, so that a task chooses what its lidar sees by
group and never sees the robots themselves.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco

from swarm_mj.robots import FLOOR_BIT, RobotModel

ARENA_HALF = 1.0
"""The arena's inner faces are at x, y = +-ARENA_HALF."""
WALL_HALF_THICKNESS = 0.05
HEIGHT = 0.05
"""Height of every robot and prop centre: rays cast at this height cut spheres at their
equator, so planar distances are exact."""

# Geom groups (mjNGROUP = 6): what a geom is, for lidar masks and rendering.
GROUP_ROBOT = 0
GROUP_WALL = 1
GROUP_OBSTACLE = 2
GROUP_TARGET = 3
GROUP_SCRIPTED = 4  # the evader and the flocking target
GROUP_DECOR = 5  # floor and markers: never seen by lidar; only wheels touch the floor

# Collision bits: robots collide with robots and with the static world (walls, obstacles);
# walls and obstacles do not collide with each other. Targets collide with nothing.
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 1, 1 | 2
STATIC_CONTYPE, STATIC_CONAFFINITY = 2, 1

EVADER_RGBA = (0.9, 0.2, 0.2, 1.0)


@dataclass(frozen=True)
class SceneProps:
    """The props a task puts in the arena."""

    n_obstacles: int = 0
    """Static obstacles (spheres, moved per episode as mocap bodies)."""
    obstacle_radius: float = 0.1
    n_targets: int = 0
    """Non-colliding targets (mocap), seen by lidar when the task says so."""
    target_radius: float = 0.05
    evader: bool = False
    """A scripted robot built from the same robot file as the agents."""
    flock_target: bool = False
    """A non-colliding scripted marker (mocap) that the flock follows."""
    flock_target_radius: float = 0.05


@dataclass(frozen=True)
class Scene:
    """A compiled scene and the names in it."""

    model: mujoco.MjModel
    xml: str
    """The compiled model as standalone MJCF, for recordings and replay."""
    n_agents: int
    robot: RobotModel
    props: SceneProps


def build_scene(
    robot: RobotModel, n_agents: int, props: SceneProps, physics_dt: float = 0.02
) -> Scene:
    """Compile the arena with ``n_agents`` copies of ``robot`` and the task's props."""
    spec = mujoco.MjSpec()
    spec.modelname = f"swarm_{robot.name}_{n_agents}"
    spec.option.timestep = physics_dt
    # Floating robots need no gravity (ground friction is joint damping); a wheeled robot
    # needs its weight to press its wheels onto the floor. Props are mocap: unaffected.
    spec.option.gravity = [0.0, 0.0, -9.81 if robot.touches_floor else 0.0]
    # implicit in the damping, so the damped slide joints stay stable at this coarse step
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # The body-level BVH only pays off for bodies of many geoms; ours have one or a few, and
    # skipping it leaves the contacts bit-identical and a physics step about 20% faster.
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 640
    _add_arena(spec)
    for k in range(n_agents):
        _attach_robot(spec, robot, f"agent_{k}/", GROUP_ROBOT)
    for k in range(props.n_obstacles):
        _add_mocap_sphere(
            spec,
            f"obstacle_{k}",
            props.obstacle_radius,
            GROUP_OBSTACLE,
            (0.45, 0.45, 0.45, 1.0),
            collide=True,
        )
    for k in range(props.n_targets):
        _add_mocap_sphere(
            spec,
            f"target_{k}",
            props.target_radius,
            GROUP_TARGET,
            (0.1, 0.75, 0.3, 1.0),
            collide=False,
        )
    if props.flock_target:
        _add_mocap_sphere(
            spec,
            "flock_target",
            props.flock_target_radius,
            GROUP_SCRIPTED,
            (1.0, 0.7, 0.1, 1.0),
            collide=False,
        )
    if props.evader:
        _attach_robot(spec, robot, "evader/", GROUP_SCRIPTED, recolour=EVADER_RGBA)
    model = spec.compile()
    return Scene(model=model, xml=spec.to_xml(), n_agents=n_agents, robot=robot, props=props)


def _add_arena(spec: mujoco.MjSpec) -> None:
    world = spec.worldbody
    world.add_light(
        name="arena/light",
        pos=[0, 0, 3],
        dir=[0, 0, -1],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
    )
    world.add_camera(name="arena/top", pos=[0, 0, 3.2], quat=[1, 0, 0, 0], fovy=45)
    world.add_geom(
        name="arena/floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[1.2, 1.2, 0.05],
        rgba=[0.92, 0.92, 0.9, 1],
        group=GROUP_DECOR,
        contype=FLOOR_BIT,  # only wheels and casters carry this bit
        conaffinity=FLOOR_BIT,
    )
    long_side = ARENA_HALF + 2 * WALL_HALF_THICKNESS
    offset = ARENA_HALF + WALL_HALF_THICKNESS
    walls = {
        "north": ([0, offset, HEIGHT], [long_side, WALL_HALF_THICKNESS, 2 * HEIGHT]),
        "south": ([0, -offset, HEIGHT], [long_side, WALL_HALF_THICKNESS, 2 * HEIGHT]),
        "east": ([offset, 0, HEIGHT], [WALL_HALF_THICKNESS, long_side, 2 * HEIGHT]),
        "west": ([-offset, 0, HEIGHT], [WALL_HALF_THICKNESS, long_side, 2 * HEIGHT]),
    }
    for side, (pos, size) in walls.items():
        world.add_geom(
            name=f"arena/wall_{side}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=pos,
            size=size,
            rgba=[0.3, 0.3, 0.35, 1],
            group=GROUP_WALL,
            contype=STATIC_CONTYPE,
            conaffinity=STATIC_CONAFFINITY,
        )


def _attach_robot(
    spec: mujoco.MjSpec,
    robot: RobotModel,
    prefix: str,
    group: int,
    recolour: tuple | None = None,
) -> None:
    child = robot.spec()
    for geom in child.geoms:
        geom.group = group
        # keep the floor bit of wheels and casters; robot-robot and robot-world bits are ours
        geom.contype = ROBOT_CONTYPE | (geom.contype & FLOOR_BIT)
        geom.conaffinity = ROBOT_CONAFFINITY | (geom.conaffinity & FLOOR_BIT)
        if recolour is not None:
            geom.rgba = list(recolour)
    frame = spec.worldbody.add_frame(name=f"{prefix}mount", pos=[0, 0, HEIGHT])
    spec.attach(child, prefix=prefix, frame=frame)


def _add_mocap_sphere(
    spec: mujoco.MjSpec, name: str, radius: float, group: int, rgba: tuple, collide: bool
) -> None:
    body = spec.worldbody.add_body(name=name, pos=[0, 0, HEIGHT], mocap=True)
    body.add_geom(
        name=f"{name}/hull",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[radius, 0, 0],
        rgba=list(rgba),
        group=group,
        contype=STATIC_CONTYPE if collide else 0,
        conaffinity=STATIC_CONAFFINITY if collide else 0,
    )
