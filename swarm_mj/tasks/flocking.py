"""Flocking (``flocking-v1``): move as a well-spaced flock around a moving target.

=================  ============================================================
Props              5 static obstacles, radius 0.1, placed anew each episode
                   (``tasks/obstacles.py``, shared with Pursuit);
                   a non-colliding flocking target (mocap) on a scripted path
Target path        a circle of radius 0.6 about the origin, counter-clockwise,
                   starting at (0, -0.6), one lap per 200 control steps
                   (about 0.19 m/s)
Observation slot   own position minus the target's position (2)
Lidar sees         obstacles
Reward (global, summed over robots)
  ``collision``    -0.1 per teammate a robot touches (centres within 2 radii)
  ``spacing``      previous minus current value of the mean over teammates of
                   (|p_i - p_j| - 0.2)^2: shaping towards even spacing
  ``target``       previous minus current distance to the target: shaping
                   towards the target
Termination        none; episodes end at the time limit
=================  ============================================================

Starting point: VMAS ``flocking`` with lidar range 0.35, as TAC used it. Departures, on
purpose: the desired spacing is 0.2 rather than 0.1 (with radius-0.05 robots, 0.1 is
touching, so the optimum sat on the collision boundary); the ``target`` shaping term is
added, since without it nothing rewards the flock for staying around the target that
the slot reports; the target moves on a closed path inside the walls.

Version history: v1, the first.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from swarm_mj.config import Range, at_least, between, non_negative
from swarm_mj.scene import ARENA_HALF, SceneProps
from swarm_mj.tasks.base import register_task
from swarm_mj.tasks.obstacles import ObstacleConfig, ObstacleTask

PATH_RADIUS = 0.6
PATH_PERIOD_STEPS = 200
DESIRED_SPACING = 0.2
COLLISION_PENALTY = 0.1


@dataclass(frozen=True)
class FlockingConfig(ObstacleConfig):
    """Flocking's constants; every field can be overridden in ``make_env``."""

    lidar_sees: tuple[str, ...] = ("obstacles",)
    """What the lidar rays hit."""
    path_radius: float = PATH_RADIUS
    """Radius of the target's circular path about the origin."""
    path_period_steps: int = PATH_PERIOD_STEPS
    """Control steps per lap of the target."""
    desired_spacing: float = DESIRED_SPACING
    """Centre distance between teammates that the spacing term rewards."""
    collision_penalty: float = COLLISION_PENALTY
    """Penalty per teammate touched, per step."""

    field_ranges: ClassVar[dict[str, Range]] = {
        "path_radius": between(0.0, ARENA_HALF, high_inclusive=False),  # inside the walls
        "path_period_steps": at_least(1),
        "desired_spacing": non_negative,
        "collision_penalty": non_negative,
    }


@register_task
class Flocking(ObstacleTask):
    name = "flocking"
    version = "flocking-v1"
    state_attrs = ("_prev_spacing", "_prev_target")
    Config = FlockingConfig
    config: FlockingConfig
    slot_bound = 2.0  # both points lie in the [-1, 1]^2 arena

    def props(self) -> SceneProps:
        return self.obstacle_props(flock_target=True)

    def bind(self, sim):
        super().bind(sim)
        self._prev_spacing = np.zeros((sim.num_worlds, self.n_agents))
        self._prev_target = np.zeros((sim.num_worlds, self.n_agents))

    def path(self, t: np.ndarray) -> np.ndarray:
        """[W, 2] target position at episode step t."""
        phase = 2 * np.pi * t / self.config.path_period_steps
        r = self.config.path_radius
        return np.stack([r * np.sin(phase), -r * np.cos(phase)], axis=-1)

    def target_pos(self) -> np.ndarray:
        return self.sim.mocap_pos[:, self.sim.flock_target_mocap, :2]

    def reset(self, ids, rng):
        self.place(ids, rng)
        self.sim.mocap_pos[ids, self.sim.flock_target_mocap, :2] = self.path(np.zeros(len(ids)))
        spacing, target = self._potentials()
        self._prev_spacing[ids], self._prev_target[ids] = spacing[ids], target[ids]

    def control(self, t, rng):
        self.sim.mocap_pos[:, self.sim.flock_target_mocap, :2] = self.path(t + 1)

    def _potentials(self) -> tuple[np.ndarray, np.ndarray]:
        """[W, N] spacing potential and distance to target, at the current state."""
        pos = self.sim.agent_pos()
        n = self.n_agents
        gap = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
        err = (gap - self.config.desired_spacing) ** 2
        err[:, np.arange(n), np.arange(n)] = 0.0
        spacing = err.sum(axis=2) / max(n - 1, 1)
        target = np.linalg.norm(pos - self.target_pos()[:, None], axis=-1)
        return spacing, target

    def reward(self):
        spacing, target = self._potentials()
        touching = self.agent_collisions(self.sim.agent_pos())
        terms = {
            "collision": (-self.config.collision_penalty * touching.sum(axis=1)),
            "spacing": (self._prev_spacing - spacing).sum(axis=1),
            "target": (self._prev_target - target).sum(axis=1),
        }
        terms = {k: v.astype(np.float32) for k, v in terms.items()}
        events = {
            "agent_collisions": touching.sum(axis=1) // 2,
            "_spacing": spacing,
            "_target": target,
        }
        return terms, events

    def update(self, events, rng):
        self._prev_spacing, self._prev_target = events["_spacing"], events["_target"]

    def slot(self):
        return self.sim.agent_pos() - self.target_pos()[:, None]
