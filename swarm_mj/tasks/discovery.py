"""Discovery (``discovery-v1``): find and cover targets together.

=================  ============================================================
Props              7 targets, radius 0.05, non-colliding (robots pass over them)
Observation slot   zeros (2) - Discovery has no task-specific vector
Lidar sees         targets
Covering rule      a target is covered when at least 2 robots have their centre
                   within 0.25 of its centre
Reward (global)    ``covering``: +1 per target covered this step
Respawn            a covered target moves, in the same step, to the best of 8
                   uniform candidates: the one farthest outside every robot's
                   covering range (no rejection loop)
Termination        none; episodes end at the time limit
=================  ============================================================

Starting point: VMAS ``discovery`` as TAC used it (15 lidar rays cut to 12, the redundant
position vector replaced by zeros). Departure: the reward counts covered targets once each
rather than VMAS's per-agent sum, so the shared return reads as "targets discovered".

Version history: v1, the first.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from swarm_mj.config import Range, at_least, positive
from swarm_mj.scene import SceneProps
from swarm_mj.spawn import farthest_candidate, uniform_in_arena
from swarm_mj.tasks.base import Task, TaskConfig, register_task

N_TARGETS = 7
TARGET_RADIUS = 0.05
COVERING_RANGE = 0.25
AGENTS_TO_COVER = 2
RESPAWN_CANDIDATES = 8


@dataclass(frozen=True)
class DiscoveryConfig(TaskConfig):
    """Discovery's constants; every field can be overridden in ``make_env``."""

    lidar_sees: tuple[str, ...] = ("targets",)
    """What the lidar rays hit."""
    n_targets: int = N_TARGETS
    """Number of targets in the arena at any time."""
    target_radius: float = TARGET_RADIUS
    covering_range: float = COVERING_RANGE
    """Centre distance within which a robot counts towards covering a target."""
    agents_to_cover: int = AGENTS_TO_COVER
    """Robots needed within range at once to cover a target."""

    field_ranges: ClassVar[dict[str, Range]] = {
        "n_targets": at_least(1),
        "target_radius": positive,
        "covering_range": positive,
        "agents_to_cover": at_least(1),
    }


@register_task
class Discovery(Task):
    name = "discovery"
    version = "discovery-v1"
    Config = DiscoveryConfig
    config: DiscoveryConfig

    def props(self) -> SceneProps:
        return SceneProps(n_targets=self.config.n_targets, target_radius=self.config.target_radius)

    def target_pos(self) -> np.ndarray:
        return self.sim.mocap_pos[:, self.sim.target_mocap, :2]

    def covered(self) -> np.ndarray:
        """[W, T] targets covered at the current state."""
        gap = np.linalg.norm(self.sim.agent_pos()[:, :, None] - self.target_pos()[:, None], axis=-1)
        near = (gap < self.config.covering_range).sum(axis=1)  # [W, T]
        return near >= self.config.agents_to_cover

    def reward(self):
        covered = self.covered()
        count = covered.sum(axis=1)
        return {"covering": count.astype(np.float32)}, {
            "targets_covered": count,
            "_covered": covered,
        }

    def update(self, events, rng):
        worlds, targets = np.nonzero(events["_covered"])
        if len(worlds) == 0:
            return
        candidates = uniform_in_arena(
            rng, (len(worlds), RESPAWN_CANDIDATES), self.config.target_radius
        )
        agents = self.sim.agent_pos()[worlds]
        clearance = np.full(self.n_agents, self.config.covering_range)
        new = farthest_candidate(candidates, agents, clearance)
        self.sim.mocap_pos[worlds, self.sim.target_mocap[targets], :2] = new
