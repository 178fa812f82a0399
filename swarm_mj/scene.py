"""Compose one MuJoCo model: a walled arena, N robots and a task's props.

Composition uses MuJoCo's native ``MjSpec`` rather than dm_control's PyMJCF: it ships
with mujoco itself, compiles several times faster, and ``MjSpec.attach(prefix=...)``
scopes every robot's names as ``agent_K/NAME`` just as PyMJCF would. The compiled XML
(``Scene.xml``) is a complete, standalone model that recordings attach.

Geom groups encode what each geom is, so that a task chooses what its lidar sees by
group and never sees the robots themselves.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco

from swarm_mj.robots import FLOOR_BIT, PLANAR_JOINTS, RobotModel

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
    payload: Payload | None = None
    """A box that rests on the floor under gravity and that the robots push (Transport)."""
    goal_radius: float = 0.0
    """Radius of a flat, non-colliding goal disc (a mocap marker) on the floor; 0: none."""


@dataclass(frozen=True)
class Payload:
    """A pushable box: planar joints (x, y, yaw) and a vertical slide z, so that its weight
    presses it onto the floor, where Coulomb friction holds it. Its geom has priority 1:
    its friction, not the floor's (1), decides its contacts. A scene with a payload turns
    gravity on (floating robots have no z joint: they feel none) and uses the contact
    solver below, so that static friction holds; scenes without one are unchanged."""

    half_size: float
    """Half the side of its square footprint (m)."""
    half_height: float
    """Half its height (m); it rests with its centre at this height."""
    mass: float
    """kg."""
    friction: float
    """Sliding friction coefficient between it and the floor (a contact pair)."""
    noslip_iterations: int = 10
    """MuJoCo's noslip solver passes (``option/noslip_iterations``): soft contacts creep
    under a push below the friction limit, and noslip cuts the creep."""
    impratio: float = 10.0
    """Frictional-to-normal impedance ratio (``option/impratio``), with elliptic cones."""


@dataclass(frozen=True)
class Scene:
    """A compiled scene and the names in it."""

    model: mujoco.MjModel
    xml: str
    """The compiled model as standalone MJCF, for recordings and replay."""
    n_agents: int
    robot: RobotModel
    """The robot of a one-kind team; of a mixed team, its first kind (the evader's)."""
    props: SceneProps
    members: tuple[RobotModel, ...] = ()
    """The robot of every agent, for a mixed team; empty when every agent is ``robot``."""

    @property
    def agent_robots(self) -> tuple[RobotModel, ...]:
        """The robot model of agent k, for every agent."""
        return self.members or (self.robot,) * self.n_agents


def build_scene(
    robot: RobotModel,
    n_agents: int,
    props: SceneProps,
    physics_dt: float = 0.02,
    members: Sequence[RobotModel] | None = None,
) -> Scene:
    """Compile the arena with ``n_agents`` copies of ``robot`` and the task's props; with
    ``members`` (one model per agent, a mixed team) agent k is ``members[k]`` and ``robot``
    builds the evader."""
    members = tuple(members) if members is not None else ()
    agents = members or (robot,) * n_agents
    spec = mujoco.MjSpec()
    spec.modelname = f"swarm_{'mixed' if members else robot.name}_{n_agents}"
    spec.option.timestep = physics_dt
    # Floating robots need no gravity (ground friction is joint damping); a wheeled robot
    # needs its weight to press its wheels onto the floor. Props are mocap: unaffected, and
    # a robot without a z slide cannot fall.
    floor = robot.touches_floor or any(r.touches_floor for r in agents)
    spec.option.gravity = [0.0, 0.0, -9.81 if floor else 0.0]
    if props.payload is not None:
        _payload_options(spec, props.payload)
    # implicit in the damping, so the damped slide joints stay stable at this coarse step
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # The body-level BVH only pays off for bodies of many geoms; ours have one or a few, and
    # skipping it leaves the contacts bit-identical and a physics step about 20% faster.
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 640
    _add_arena(spec)
    for k in range(n_agents):
        _attach_robot(spec, agents[k], f"agent_{k}/", GROUP_ROBOT)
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
    if props.payload is not None:
        _add_payload(spec, props.payload)
    if props.goal_radius > 0:
        _add_goal(spec, props.goal_radius)
    model = spec.compile()
    return Scene(
        model=model,
        xml=spec.to_xml(),
        n_agents=n_agents,
        robot=robot,
        props=props,
        members=members,
    )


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


# --- the payload and goal of a pushing task (Transport) ---------------------------------------
PAYLOAD_RGBA = (0.6, 0.4, 0.25, 1.0)
GOAL_RGBA = (0.1, 0.75, 0.3, 0.35)


def _payload_options(spec: mujoco.MjSpec, payload: Payload) -> None:
    """Gravity for the payload's weight, and a contact solver under which static friction
    holds: elliptic cones, ``impratio`` and noslip passes."""
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = payload.impratio
    spec.option.noslip_iterations = payload.noslip_iterations


def _add_payload(spec: mujoco.MjSpec, payload: Payload) -> None:
    body = spec.worldbody.add_body(name="payload", pos=[0, 0, payload.half_height])
    for name, (kind, axis) in PLANAR_JOINTS.items():
        body.add_joint(name=f"payload/{name}", type=kind, axis=list(axis))
    body.add_joint(name="payload/z", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1])
    h = payload.half_size
    body.add_geom(
        name="payload/hull",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[h, h, payload.half_height],
        mass=payload.mass,
        # frictionless against robots and walls (condim 1, and its priority decides): a
        # push is a normal force, and friction on its faces cannot lift it or press a
        # wheeled robot down for traction
        condim=1,
        priority=1,
        rgba=list(PAYLOAD_RGBA),
        group=GROUP_OBSTACLE,  # the lidar sees it as it sees obstacles
        # robots and walls push it; its floor contact is the pair below
        contype=STATIC_CONTYPE,
        conaffinity=ROBOT_CONTYPE | STATIC_CONTYPE,
    )
    # an explicit pair: MuJoCo would otherwise take the larger of the two geoms' frictions
    # (the floor's is 1)
    f = payload.friction
    spec.add_pair(
        name="payload/floor",
        geomname1="arena/floor",
        geomname2="payload/hull",
        condim=3,
        friction=[f, f, 0.005, 0.0001, 0.0001],
    )


def _add_goal(spec: mujoco.MjSpec, radius: float) -> None:
    body = spec.worldbody.add_body(name="goal", pos=[0, 0, 0.001], mocap=True)
    body.add_geom(
        name="goal/disc",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[radius, 0.001, 0],
        rgba=list(GOAL_RGBA),
        group=GROUP_DECOR,
        contype=0,
        conaffinity=0,
    )
