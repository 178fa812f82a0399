"""The task contract: what a task file defines, and the placement every task shares.

A task sees the batched physics (``SimViews``: ``BatchSim``, or ``WarpSim`` on MuJoCo Warp)
and works on whole ``[W, ...]`` arrays. The env calls, per control step::

    task.control(t, rng)       # scripted props (evader, flocking target): state change
    sim.step(...)              # physics
    terms, events = task.reward()   # pure: the named global reward terms, [W] each
    task.update(events, rng)   # respawns and shaping memory: state change
    slot = task.slot()         # pure: [W, N, 2], the task slot of the observation

``reset(ids, rng)`` places robots and props in the worlds ``ids``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np

from swarm_mj.config import Range, check_fields
from swarm_mj.errors import ConfigError
from swarm_mj.robots import RobotModel
from swarm_mj.scene import (
    GROUP_OBSTACLE,
    GROUP_SCRIPTED,
    GROUP_TARGET,
    GROUP_WALL,
    SceneProps,
)
from swarm_mj.sim import SimViews, group_mask
from swarm_mj.spawn import check_fits, grid_spawn

LIDAR_GROUPS = {
    "walls": GROUP_WALL,
    "obstacles": GROUP_OBSTACLE,
    "targets": GROUP_TARGET,
    "evader": GROUP_SCRIPTED,
    "payload": GROUP_OBSTACLE,  # Transport's box: a movable obstacle
}
"""What a task's lidar may see, by name. Robots (own and teammates) are never seen."""


@dataclass(frozen=True)
class TaskConfig:
    """Fields every task has; task configs subclass it."""

    lidar_sees: tuple[str, ...] = ()
    """What the lidar rays hit, from LIDAR_GROUPS."""

    field_ranges: ClassVar[dict[str, Range]] = {}
    """Valid interval of each numeric field a config class adds (merged along the class
    hierarchy); every field is checked when the config is built."""

    def __post_init__(self):
        sees = self.lidar_sees
        if isinstance(sees, str) or not all(isinstance(s, str) for s in _iterable(sees)):
            raise ConfigError(
                f"{type(self).__name__}.lidar_sees = {sees!r} is invalid: must be a tuple of "
                f"names from {sorted(LIDAR_GROUPS)}"
            )
        object.__setattr__(self, "lidar_sees", tuple(sees))
        bad = [s for s in self.lidar_sees if s not in LIDAR_GROUPS]
        if bad:
            raise ConfigError(
                f"{type(self).__name__}.lidar_sees: unknown {bad}; choose from "
                f"{sorted(LIDAR_GROUPS)}"
            )
        ranges: dict[str, Range] = {}
        for cls in reversed(type(self).__mro__):
            ranges.update(vars(cls).get("field_ranges", {}))
        check_fields(self, ranges)


def _iterable(value) -> tuple:
    try:
        return tuple(value)
    except TypeError:
        return (None,)  # not a sequence: the caller reports it


TASKS: dict[str, type[Task]] = {}
"""Every registered task by name; a task file joins with ``@register_task``."""

T = TypeVar("T", bound="type[Task]")


def register_task(cls: T) -> T:
    """Class decorator: register a task under its ``name``, refusing a duplicate name."""
    if cls.name in TASKS and TASKS[cls.name] is not cls:
        raise TypeError(
            f"task name {cls.name!r} is registered twice ({TASKS[cls.name].__module__} and "
            f"{cls.__module__}): give one of them another name"
        )
    TASKS[cls.name] = cls
    return cls


class Task:
    """Base of every task: subclasses set the class attributes and the hooks below."""

    name: ClassVar[str]
    version: ClassVar[str]
    former_versions: ClassVar[dict[int, dict[str, Any]]] = {}
    """Earlier versions whose rules this code still gives with some config overrides:
    version number -> those overrides (their Gymnasium ids stay registered)."""
    Config: ClassVar[type[TaskConfig]]
    state_attrs: ClassVar[tuple[str, ...]] = ()
    """Per-world arrays a task keeps between steps (shaping memory, headings): what
    ``get_state`` / ``set_state`` save and restore, so that replays are exact."""
    extra_fields: ClassVar[dict[str, int]] = {}
    """Observation fields the task adds after the shared layout, name -> size; the env
    appends them in this order, filled from ``extra_obs``, bounded by ``extra_bounds``."""
    robots: tuple[RobotModel, ...] = ()
    """The robot model of every agent, set by the env before ``props``: for a task whose
    props depend on the robots (Transport's payload mass)."""

    sim: SimViews
    """The compiled batch of worlds the task acts in (``bind``)."""

    def __init__(self, config: TaskConfig, n_agents: int, robot_radius: float | np.ndarray):
        self.config = config
        self.n_agents = n_agents
        self.agent_radii, self.robot_radius = _team_radii(robot_radius, n_agents)
        """Each robot's footprint radius [N]; ``robot_radius`` is one kind's (of a mixed
        team, its first kind: the evader's)."""
        # ``sim`` (the compiled batch) is set by ``bind``, before any hook that reads it

    @property
    def slot_bound(self) -> float:
        """Bound on each task-slot component, for the observation space: a task sets it as a
        class attribute (``slot_bound = 2.0``) or a property of its config."""
        return 0.0

    @property
    def lidar_mask(self) -> np.ndarray:
        return group_mask(*(LIDAR_GROUPS[s] for s in self.config.lidar_sees))

    # --- hooks ----------------------------------------------------------------------------
    def props(self) -> SceneProps:
        return SceneProps()

    def check_placement(self, props: SceneProps) -> None:
        """Refuse a config whose robots and props cannot all be placed: the env calls it
        before it compiles the scene (seconds for a large team), ``bind`` once more."""
        check_fits(np.concatenate([np.full(n, r) for _, n, r in self._spawn_kinds(props)]))

    def bind(self, sim: SimViews) -> None:
        """Attach to the compiled batch; allocate per-world task state. A config whose
        robots and props cannot all be placed fails here, when the env is built."""
        self.sim = sim
        self.check_placement(sim.scene.props)

    def reset(self, ids: np.ndarray, rng: np.random.Generator) -> None:
        self.place(ids, rng)

    def control(self, t: np.ndarray, rng: np.random.Generator) -> None:
        """Drive scripted props for the step from episode step ``t`` [W] to t + 1."""

    def reward(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        raise NotImplementedError

    def update(self, events: dict[str, np.ndarray], rng: np.random.Generator) -> None:
        """Respawns and shaping memory, after the reward of a step."""

    def slot(self) -> np.ndarray:
        return np.zeros((self.sim.num_worlds, self.n_agents, 2))

    def extra_obs(self) -> dict[str, np.ndarray]:
        """Pure: each of ``extra_fields``, [W, N, size]."""
        return {}

    @property
    def extra_bounds(self) -> dict[str, float]:
        """Bound on each component of each extra field, for the observation space."""
        return dict.fromkeys(self.extra_fields, np.inf)

    def terminated(self) -> np.ndarray:
        """No task ends early by default: episodes end at the time limit."""
        return np.zeros(self.sim.num_worlds, dtype=bool)

    def get_state(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name).copy() for name in self.state_attrs}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        for name in self.state_attrs:
            setattr(self, name, np.array(state[name], copy=True))

    # --- shared placement -----------------------------------------------------------------
    def place(self, ids: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Place agents, obstacles, targets and the evader without overlap in worlds ``ids``.

        Returns the positions written, by kind, for subclasses that keep state from them.
        """
        sim, props = self.sim, self.sim.scene.props
        kinds = self._spawn_kinds()
        radii = np.concatenate([np.full(n, r) for _, n, r in kinds])
        pos = grid_spawn(rng, len(ids), radii)
        placed, start = {}, 0
        for kind, n, _ in kinds:
            placed[kind] = pos[:, start : start + n]
            start += n
        rows = ids[:, None]
        sim.qpos[rows, sim.agent_qpos.reshape(-1)] = placed["agents"].reshape(len(ids), -1)
        sim.qvel[rows, sim.agent_dof.reshape(-1)] = 0.0
        # a random heading: it matters for robots that drive along it
        sim.qpos[rows, sim.agent_yaw_qpos] = rng.uniform(-np.pi, np.pi, (len(ids), self.n_agents))
        if props.n_obstacles:
            sim.mocap_pos[rows, sim.obstacle_mocap, :2] = placed["obstacles"]
        if props.n_targets:
            sim.mocap_pos[rows, sim.target_mocap, :2] = placed["targets"]
        if props.evader:
            sim.qpos[rows, sim.evader_qpos] = placed["evader"][:, 0]
        return placed

    def _spawn_kinds(
        self, props: SceneProps | None = None
    ) -> list[tuple[str, int, float | np.ndarray]]:
        """(kind, count, radius) of everything ``place`` spawns, in spawn order (the agents'
        radius is each agent's, [N])."""
        props = self.sim.scene.props if props is None else props
        return [
            ("agents", self.n_agents, self.agent_radii),
            ("obstacles", props.n_obstacles, props.obstacle_radius),
            ("targets", props.n_targets, props.target_radius),
            ("evader", int(props.evader), self.robot_radius),
        ]

    # --- helpers the tasks share ----------------------------------------------------------
    def agent_collisions(self, pos: np.ndarray) -> np.ndarray:
        """[W, N] number of teammates each robot touches (centres within their two radii)."""
        gap = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
        r = self.agent_radii
        touching = gap < (r[:, None] + r[None, :]) + 1e-3  # r + r == 2 r exactly
        return touching.sum(axis=2) - 1  # minus itself


def _team_radii(robot_radius: float | np.ndarray, n_agents: int) -> tuple[np.ndarray, float]:
    """[N] radii and the one radius of ``robot_radius``: a float (one kind, kept as it is)
    or each agent's radius (a mixed team; the first is the evader's kind)."""
    radii = np.asarray(robot_radius, dtype=np.float64)
    if radii.ndim == 0:
        one = float(radii) if isinstance(robot_radius, np.ndarray) else robot_radius
        return np.full(n_agents, radii), one
    if radii.shape != (n_agents,):
        raise ValueError(f"robot_radius: {radii.shape} radii for {n_agents} agents")
    return radii.copy(), float(radii[0])
