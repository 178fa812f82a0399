"""Pursuit-Evasion (``pursuit-v6``): find a fleeing evader and catch it together.

No VMAS scenario exists; the paper derives the task from Flocking by treating the target
as a robber. Every rule of this version:

=================  ============================================================
Props              5 static obstacles, radius 0.1 (``tasks/obstacles.py``, as in
                   Flocking); one evader:
                   a robot built from the same robot file as the pursuers, so it
                   has the same mass, damping and contacts
Evader control     it senses pursuers within 0.4. When it senses any, it flees
                   along the sum of (e - p) / |e - p|^2 over them; otherwise it
                   wanders, its heading a random walk (std 0.5 rad per step) at
                   half force. Walls within 0.25 push it back (inverse distance).
                   Fleeing, its force is scaled so its larger component is 0.75
                   (``flee_force``), so its top speed is 0.75 of the pursuers'
                   in that direction (v1, v2: the pursuers' top speed)
Observation slot   evader position minus own position when the evader is within
                   the visibility radius 0.5 of the robot, else zeros
Lidar sees         obstacles and the evader
Catch rule         caught when at least 2 pursuers have their centre within 0.25
                   of the evader's centre (v1-v4: 0.2)
Reward (global)    ``catch``: +1 per catch
                   ``approach``: over the pursuers that see the evader (within
                   the visibility radius) before and after the step, previous
                   minus current centre distance to it (v1-v5: none);
                   distances are taken after a respawn, which earns nothing
Respawn            a caught evader moves, in the same step, to the best of 32
                   uniform candidates: the one with the largest clearance from
                   every pursuer and obstacle, at rest
Termination        none; episodes end at the time limit
Policy network     width 512 for the policy and the value MLP in every Pursuit run of
                   ``training.experiments`` (the paper's Pursuit network;
                   ``training.experiments.common.TASK_TRAIN``); other tasks keep 256
=================  ============================================================

Version history (the ladder of docs/preregistration.md, section 4; each version is piloted
with no comms, seeds 0 and 1, 2M env steps, results in ``results/pilot/<version>/``):

- v1, the first. Its pilot failed: over the 100 evaluation episodes the no-comms policies
  caught +0.15 [0.08, 0.22] and +0.29 [0.19, 0.39] evaders per episode more than the
  random policy (0.00), short of the +0.5 the pass rule asks.
- v2, ladder step 1: the paper's 512-wide policy and value networks, as the paper trains
  Pursuit, because the 256-wide ones learnt next to nothing. The env's rules are unchanged,
  but the version is bumped as the pre-registration asks, so v1 snapshots are refused.
  Its pilot failed too: the no-comms policies caught +0.11 [0.05, 0.17] and +0.30
  [0.21, 0.39] evaders per episode more than the random policy (0.00). Its agnostic runs
  were not run: the no-comms runs alone decide the pilot.
- v3, ladder step 2: a slower evader. Its fleeing force is scaled to 0.75 (it was 1), so
  its top speed is 0.75 of the pursuers', because with equal speed even the 512-wide
  policies rarely brought two pursuers within the catch radius. The wander force (0.5)
  and everything else are unchanged.
  Its pilot failed: seed 1 passed (+0.74 [0.60, 0.88] catches per episode over the
  random policy's 0.00) but seed 0 did not (+0.04 [0.00, 0.08]); both must pass.
- v4, ladder step 3: a less evasive evader. It senses pursuers within 0.4 (it was 0.6),
  so it starts to flee later and pursuers get closer before it runs. Everything else is
  v3's.
  Its pilot failed: the no-comms policies caught +0.22 [0.13, 0.31] and +0.11
  [0.04, 0.18] evaders per episode more than the random policy (0.00).
- v5, ladder step 4, the last the pre-registration allows: a catch radius of 0.25 (it was
  0.2), so two pursuers need not come as close to the evader at once. Everything else is
  v4's. Its pilot failed: seed 1 passed (+0.78 [0.63, 0.93] catches per episode over the
  random policy's 0.01) but seed 0 did not (+0.25 [0.16, 0.34]). The ladder is exhausted:
  Pursuit is "not learnable at this budget" (section 4), so the decisive suite runs no
  Pursuit condition and claim 1c is not decided. A further change needed an amendment of
  the pre-registration first (v6).
- v6, ladder step 5 (the pre-registration's amendment of 2026-12-18, made after the v1-v5
  pilots): the ``approach`` shaping term, weight 1, beside the +1 per catch. Scripted
  pursuers that drive at the evader whenever they see it catch 1.80 per episode under v5's
  rules (``python -m training.experiments.pursuit_scripted``), so the rules allow catches
  from what a pursuer observes; the learnt policies got little signal from a reward that
  stays zero until two pursuers are close at once. The paper derives Pursuit from Flocking
  "after modifying the reward", and Flocking is shaped towards its target. From v6 the
  return includes the shaping, so the pilot and the suite measure catches (the episode sum
  of the ``catch`` term) instead of the return. Everything else is v5's.
  Its pilot passed: the no-comms policies caught 2.28 and 2.59 evaders per episode, +2.27
  [2.05, 2.49] and +2.58 [2.38, 2.78] over the random policy's 0.01, more than the scripted
  chase. Its agnostic runs (recorded, never read by the rule) have not run yet.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from swarm_mj.config import Range, at_least, between, non_negative, positive
from swarm_mj.scene import ARENA_HALF, SceneProps
from swarm_mj.spawn import MARGIN, farthest_candidate, uniform_in_arena
from swarm_mj.tasks.base import register_task
from swarm_mj.tasks.obstacles import ObstacleConfig, ObstacleTask

VISIBILITY_RADIUS = 0.5
CATCH_RADIUS = 0.25
CATCHERS = 2
EVADER_SENSE_RADIUS = 0.4
WANDER_NOISE = 0.5
WANDER_FORCE = 0.5
FLEE_FORCE = 0.75
WALL_MARGIN = 0.25
APPROACH_WEIGHT = 1.0
RESPAWN_CANDIDATES = 32


@dataclass(frozen=True)
class PursuitConfig(ObstacleConfig):
    """Pursuit-Evasion's constants; every field can be overridden in ``make_env``."""

    lidar_sees: tuple[str, ...] = ("obstacles", "evader")
    """What the lidar rays hit."""
    visibility_radius: float = VISIBILITY_RADIUS
    """A pursuer sees the evader (in its slot) within this centre distance."""
    catch_radius: float = CATCH_RADIUS
    """Centre distance within which a pursuer counts towards a catch."""
    catchers: int = CATCHERS
    """Pursuers needed within the catch radius at once."""
    evader_sense_radius: float = EVADER_SENSE_RADIUS
    """The evader flees the pursuers within this distance."""
    wander_noise: float = WANDER_NOISE
    """Std of the wandering heading's random walk, radians per step."""
    wander_force: float = WANDER_FORCE
    """Force of the wandering evader, as a fraction of full force."""
    flee_force: float = FLEE_FORCE
    """Largest force component of the fleeing evader, as a fraction of full force (v1, v2:
    1, the pursuers' top speed)."""
    wall_margin: float = WALL_MARGIN
    """Distance from a wall within which the evader is pushed back."""
    approach_weight: float = APPROACH_WEIGHT
    """Weight of the ``approach`` shaping term (v1-v5: 0, no such term)."""

    field_ranges: ClassVar[dict[str, Range]] = {
        "visibility_radius": positive,
        "catch_radius": positive,
        "catchers": at_least(1),
        "evader_sense_radius": non_negative,
        "wander_noise": non_negative,
        "wander_force": between(0.0, 1.0),
        "flee_force": between(0.0, 1.0),
        "wall_margin": Range(0.0, ARENA_HALF, low_inclusive=False),
        "approach_weight": non_negative,
    }


@register_task
class Pursuit(ObstacleTask):
    name = "pursuit"
    version = "pursuit-v6"
    # the rules of earlier versions (v2 changed only the training network)
    former_versions = {
        1: {"flee_force": 1.0, "evader_sense_radius": 0.6, "catch_radius": 0.2},
        2: {"flee_force": 1.0, "evader_sense_radius": 0.6, "catch_radius": 0.2},
        3: {"evader_sense_radius": 0.6, "catch_radius": 0.2},
        4: {"catch_radius": 0.2},
        5: {},
    }
    former_versions = {v: {**rules, "approach_weight": 0.0} for v, rules in former_versions.items()}
    state_attrs = ("_heading", "_prev_gap")
    Config = PursuitConfig
    config: PursuitConfig

    @property
    def slot_bound(self) -> float:
        return self.config.visibility_radius

    def props(self) -> SceneProps:
        return self.obstacle_props(evader=True)

    def bind(self, sim):
        super().bind(sim)
        self._heading = np.zeros(sim.num_worlds)
        self._prev_gap = np.zeros((sim.num_worlds, self.n_agents))

    def reset(self, ids, rng):
        self.place(ids, rng)
        self.sim.qvel[ids[:, None], self.sim.evader_dof] = 0.0
        self._heading[ids] = rng.uniform(-np.pi, np.pi, size=len(ids))
        self._prev_gap[ids] = self._gaps()[ids]

    def _gaps(self) -> np.ndarray:
        """[W, N] centre distance from each pursuer to the evader."""
        return np.linalg.norm(self.sim.agent_pos() - self.sim.evader_pos()[:, None], axis=-1)

    def control(self, t, rng):
        c, sim = self.config, self.sim
        evader = sim.evader_pos()  # [W, 2]
        away = evader[:, None] - sim.agent_pos()  # [W, N, 2]
        dist = np.linalg.norm(away, axis=-1, keepdims=True)
        sensed = dist < c.evader_sense_radius
        flee = np.where(sensed, away / np.maximum(dist, 1e-6) ** 2, 0.0).sum(axis=1)
        fleeing = sensed.any(axis=(1, 2))
        self._heading = self._heading + rng.normal(0.0, c.wander_noise, size=len(evader))
        wander = c.wander_force * np.stack([np.cos(self._heading), np.sin(self._heading)], -1)
        # walls push back within the margin, harder closer in
        to_wall = ARENA_HALF - np.abs(evader)
        push = np.where(
            to_wall < c.wall_margin,
            -np.sign(evader) * (1.0 / np.maximum(to_wall, 1e-3) - 1.0 / c.wall_margin),
            0.0,
        )
        flee_dir = flee / np.maximum(np.linalg.norm(flee, axis=-1, keepdims=True), 1e-9)
        force = np.where(fleeing[:, None], flee_dir + 0.1 * push, wander + 0.1 * push)
        # fleeing: the flee force along the chosen direction (its larger component)
        scale = np.where(fleeing, c.flee_force / np.maximum(np.abs(force).max(axis=1), 1e-9), 1.0)
        force = np.clip(force * scale[:, None], -1.0, 1.0)
        if not sim.scene.robot.holonomic:
            force = _differential(force, sim.qpos[:, sim.evader_yaw_qpos])
        sim.ctrl[:, sim.evader_ctrl[:2]] = force

    def reward(self):
        c, gap = self.config, self._gaps()
        caught = (gap < c.catch_radius).sum(axis=1) >= c.catchers
        terms = {"catch": caught.astype(np.float32)}
        if c.approach_weight > 0:
            # only pursuers that saw the evader on both sides of the step: coming into
            # view (or a respawn) earns nothing
            seen = (self._prev_gap <= c.visibility_radius) & (gap <= c.visibility_radius)
            closer = np.where(seen, self._prev_gap - gap, 0.0).sum(axis=1)
            terms["approach"] = (c.approach_weight * closer).astype(np.float32)
        return terms, {"catches": caught.astype(np.int64), "_gap": gap}

    def update(self, events, rng):
        self._prev_gap = events["_gap"]
        worlds = np.nonzero(events["catches"])[0]
        if len(worlds) == 0:
            return
        sim, c, r = self.sim, self.config, self.robot_radius
        candidates = uniform_in_arena(rng, (len(worlds), RESPAWN_CANDIDATES), r)
        others = np.concatenate([sim.agent_pos()[worlds], sim.obstacle_xy()[worlds]], axis=1)
        clearance = np.concatenate(
            [
                self.agent_radii + r + MARGIN,  # each pursuer's radius and the evader's
                np.full(c.n_obstacles, r + c.obstacle_radius + MARGIN),
            ]
        )
        new = farthest_candidate(candidates, others, clearance)
        sim.qpos[worlds[:, None], sim.evader_qpos] = new
        sim.qvel[worlds[:, None], sim.evader_dof] = 0.0
        self._prev_gap[worlds] = self._gaps()[worlds]

    def slot(self):
        rel = self.sim.evader_pos()[:, None] - self.sim.agent_pos()
        visible = np.linalg.norm(rel, axis=-1, keepdims=True) <= self.config.visibility_radius
        return np.where(visible, rel, 0.0)


def _differential(direction: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Wheel commands [W, 2] (left, right) that steer a differential drive along
    ``direction`` [W, 2]: turn towards it, and drive forward as it comes ahead."""
    speed = np.minimum(np.linalg.norm(direction, axis=-1), 1.0)
    error = np.arctan2(direction[:, 1], direction[:, 0]) - yaw
    error = np.arctan2(np.sin(error), np.cos(error))
    forward = speed * np.maximum(np.cos(error), 0.0)
    turn = np.clip(2.0 * error / np.pi, -1.0, 1.0)
    return np.clip(np.stack([forward - turn, forward + turn], axis=-1), -1.0, 1.0)
