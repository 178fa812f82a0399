"""Rally (``rally-v1``): every robot drives to one marker.

=================  ============================================================
Props              one non-colliding target (the marker), radius 0.05, placed with
                   the robots without overlap
Observation slot   marker position minus own position
Lidar sees         nothing (all rays read the range)
Reward (global)    ``closer``: previous minus current mean distance of the robots
                   to the marker
Termination        none; episodes end at the time limit
=================  ============================================================

Version history: v1, the first.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from swarm_mj.config import Range, positive
from swarm_mj.scene import SceneProps
from swarm_mj.tasks import Task, TaskConfig

MARKER_RADIUS = 0.05


@dataclass(frozen=True)
class RallyConfig(TaskConfig):
    """Rally's constants; every field can be overridden in ``make_env``."""

    marker_radius: float = MARKER_RADIUS
    """Radius of the marker (drawn, never collided with)."""

    field_ranges: ClassVar[dict[str, Range]] = {"marker_radius": positive}


class Rally(Task):
    name = "rally"  # the entry point's name
    version = "rally-v1"
    Config = RallyConfig
    slot_bound = 2.0  # a difference of two positions in the 2 x 2 arena
    state_attrs = ("_prev",)  # saved and restored with the env's state: exact replays

    def props(self) -> SceneProps:
        return SceneProps(n_targets=1, target_radius=self.config.marker_radius)

    def bind(self, sim):
        super().bind(sim)
        self._prev = np.zeros(sim.num_worlds)

    def _mean_distance(self) -> np.ndarray:
        marker = self.sim.target_xy()  # [W, 1, 2]
        return np.linalg.norm(self.sim.agent_pos() - marker, axis=-1).mean(axis=1)

    def reset(self, ids, rng):
        self.place(ids, rng)  # robots and the marker, without overlap
        self._prev[ids] = self._mean_distance()[ids]

    def reward(self):  # pure: the named terms [W] and the events
        now = self._mean_distance()
        return {"closer": (self._prev - now).astype(np.float32)}, {"_now": now}

    def update(self, events, rng):  # state changes after the reward
        self._prev = events["_now"]

    def slot(self):
        return self.sim.target_xy() - self.sim.agent_pos()
