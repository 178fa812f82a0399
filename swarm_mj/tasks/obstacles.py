"""The static obstacles that Flocking and Pursuit share: one config, one set of constants.

=================  ============================================================
Props              5 static spheres, radius 0.1 (mocap bodies that robots collide
                   with), placed anew each episode by ``Task.place`` without
                   overlap; lidar sees them when ``lidar_sees`` has "obstacles"
=================  ============================================================

Not a task (it registers nothing): a task with obstacles subclasses ``ObstacleConfig``
for its config and ``ObstacleTask`` for the props; ``BatchSim.obstacle_xy`` reads the
obstacles' positions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from swarm_mj.config import Range, at_least, positive
from swarm_mj.scene import SceneProps
from swarm_mj.tasks.base import Task, TaskConfig

N_OBSTACLES = 5
OBSTACLE_RADIUS = 0.1


@dataclass(frozen=True)
class ObstacleConfig(TaskConfig):
    """The obstacle fields of a task config; every field can be overridden in ``make_env``."""

    n_obstacles: int = N_OBSTACLES
    """Static obstacles in the arena."""
    obstacle_radius: float = OBSTACLE_RADIUS
    """Radius of each obstacle (a sphere)."""

    field_ranges: ClassVar[dict[str, Range]] = {
        "n_obstacles": at_least(0),
        "obstacle_radius": positive,
    }


class ObstacleTask(Task):
    """A task whose arena holds the static obstacles of its ``ObstacleConfig``."""

    config: ObstacleConfig

    def obstacle_props(self, **other_props: Any) -> SceneProps:
        """The scene props: the obstacles plus the task's ``other_props``."""
        c = self.config
        return SceneProps(
            n_obstacles=c.n_obstacles, obstacle_radius=c.obstacle_radius, **other_props
        )
