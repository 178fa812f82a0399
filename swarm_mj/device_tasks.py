"""Tasks' terms on the device, in torch: what ``swarm_mj.device_env.DeviceEnv`` steps.

Each class here is a task's rules (its file in ``swarm_mj/tasks`` is the spec) written over
torch tensors of the whole batch, with fixed shapes: a respawn or a reset computes every
world's candidate and keeps it where the mask says, so a GPU step never waits on a
data-dependent size. ``tests/test_device_env.py`` holds each one to its numpy task: the same
state gives the same rewards, events and observations.

The placement (``grid_spawn``) is ``swarm_mj.spawn.grid_spawn``'s rule on torch draws.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch

from swarm_mj.scene import ARENA_HALF
from swarm_mj.spawn import MARGIN, check_fits
from swarm_mj.tasks.base import Task
from swarm_mj.tasks.discovery import RESPAWN_CANDIDATES, Discovery, DiscoveryConfig
from swarm_mj.tasks.flocking import Flocking, FlockingConfig
from swarm_mj.tasks.pursuit import RESPAWN_CANDIDATES as PURSUIT_CANDIDATES
from swarm_mj.tasks.pursuit import Pursuit, PursuitConfig
from swarm_mj.tasks.transport import (
    GOAL_BOUND,
    GOAL_CANDIDATES,
    TOUCH_TOLERANCE,
    Transport,
    TransportConfig,
)

Generator = torch.Generator


class DeviceState:
    """The sim's state as torch tensors on its device (views of the Warp arrays, no copies)
    and its named views, as ``SimViews`` gives them in numpy."""

    def __init__(self, sim: Any, device: torch.device):
        self.sim, self.device = sim, device
        views = sim._device_views()
        self.qpos, self.qvel, self.ctrl = views["qpos"], views["qvel"], views["ctrl"]
        self.mocap_pos = views["mocap_pos"]
        self.agent_qpos = self.index(sim.agent_qpos)
        self.agent_dof = self.index(sim.agent_dof)
        self.agent_yaw_qpos = self.index(sim.agent_yaw_qpos)
        self.target_mocap = self.index(sim.target_mocap)
        self.obstacle_mocap = self.index(sim.obstacle_mocap)
        props = sim.scene.props
        if props.evader:
            self.evader_qpos = self.index(sim.evader_qpos)
            self.evader_dof = self.index(sim.evader_dof)
            self.evader_ctrl = self.index(sim.evader_ctrl[:2])
            self.evader_yaw_qpos = int(sim.evader_yaw_qpos)
        if props.flock_target:
            self.flock_target_mocap = int(sim.flock_target_mocap)

    def index(self, ids: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(ids, dtype=np.int64), device=self.device)

    def agent_pos(self) -> torch.Tensor:
        """[W, N, 2] robot positions (a fresh tensor)."""
        return self.qpos[:, self.agent_qpos]

    def agent_vel(self) -> torch.Tensor:
        return self.qvel[:, self.agent_dof]

    def agent_yaw(self) -> torch.Tensor:
        return self.qpos[:, self.agent_yaw_qpos]

    def target_xy(self) -> torch.Tensor:
        return self.mocap_pos[:, self.target_mocap, :2]

    def obstacle_xy(self) -> torch.Tensor:
        return self.mocap_pos[:, self.obstacle_mocap, :2]

    def evader_pos(self) -> torch.Tensor:
        """[W, 2] the evader's centre."""
        return self.qpos[:, self.evader_qpos]


def grid_spawn(
    generator: Generator, n_worlds: int, radii: np.ndarray, device: torch.device
) -> torch.Tensor:
    """[n_worlds, len(radii), 2] positions by ``swarm_mj.spawn.grid_spawn``'s rule: distinct
    grid cells (an argsort of uniform keys), each entity jittered inside its own."""
    radii_np = np.asarray(radii, dtype=np.float64)
    n = len(radii_np)
    per_axis = check_fits(radii_np, ARENA_HALF)
    cell = 2 * ARENA_HALF / per_axis
    keys = torch.rand((n_worlds, per_axis * per_axis), generator=generator, device=device)
    cells = keys.argsort(dim=1)[:, :n]
    row, col = cells // per_axis, cells % per_axis
    centre = torch.stack([col, row], dim=-1).double() * cell - ARENA_HALF + cell / 2
    slack = torch.as_tensor(cell / 2 - radii_np - MARGIN / 2, device=device)
    unit = torch.rand((n_worlds, n, 2), generator=generator, device=device, dtype=torch.float64)
    return centre + (2 * unit - 1) * slack[None, :, None]


def uniform_in_arena(
    generator: Generator, shape: tuple[int, ...], radius: float, device: torch.device
) -> torch.Tensor:
    """``swarm_mj.spawn.uniform_in_arena`` on torch draws: [*shape, 2]."""
    bound = ARENA_HALF - radius - MARGIN
    unit = torch.rand((*shape, 2), generator=generator, device=device, dtype=torch.float64)
    return (2 * unit - 1) * bound


def farthest_candidate(
    candidates: torch.Tensor, others: torch.Tensor, clearance: torch.Tensor
) -> torch.Tensor:
    """``swarm_mj.spawn.farthest_candidate`` over leading batch dims: candidates
    [..., K, 2], others [..., J, 2], clearance [J] -> [..., 2]."""
    gap = (candidates[..., :, None, :] - others[..., None, :, :]).norm(dim=-1)
    margin = (gap - clearance).amin(dim=-1)  # [..., K]
    best = margin.argmax(dim=-1, keepdim=True)
    return candidates.gather(-2, best[..., None].expand(*best.shape, 2)).squeeze(-2)


def keep_where(mask: torch.Tensor, new: torch.Tensor, old: torch.Tensor) -> torch.Tensor:
    """``new`` in the worlds of the [W] ``mask``, ``old`` elsewhere, cast to ``old``'s dtype."""
    shape = (-1,) + (1,) * (old.ndim - 1)
    return new.to(old.dtype).where(mask.reshape(shape), old)


class DeviceTask:
    """A task's hooks (``swarm_mj.tasks.base``) over torch tensors: every world at once."""

    task_cls: ClassVar[type[Task]]
    config: Any  # the task's config (each subclass names its class)

    def __init__(self, task: Task, state: DeviceState):
        self.task, self.config, self.state = task, task.config, state
        self.device = state.device
        self.n_worlds = state.qpos.shape[0]
        self.n_agents = task.n_agents

    def reset(self, mask: torch.Tensor, generator: Generator) -> None:
        self.place(mask, generator)

    def control(self, t: torch.Tensor, generator: Generator) -> None:
        """Scripted props, as the task's ``control``."""

    def reward(self) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        raise NotImplementedError

    def update(self, events: dict[str, torch.Tensor], generator: Generator) -> None:
        """Respawns and shaping memory."""

    def slot(self) -> torch.Tensor:
        return torch.zeros((self.n_worlds, self.n_agents, 2), device=self.device)

    def extra_obs(self) -> dict[str, torch.Tensor]:
        return {}

    def terminated(self) -> torch.Tensor:
        return torch.zeros(self.n_worlds, dtype=torch.bool, device=self.device)

    def get_state(self) -> dict[str, np.ndarray]:
        """The task's memory (its ``state_attrs``) as numpy arrays, for ``Task.set_state``."""
        return {name: getattr(self, name).cpu().numpy() for name in self.task.state_attrs}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore ``get_state``'s arrays (or the numpy task's), in this memory's own dtypes."""
        for name in self.task.state_attrs:
            dtype = getattr(self, name).dtype
            setattr(
                self, name, torch.as_tensor(np.array(state[name]), dtype=dtype, device=self.device)
            )

    def place(self, mask: torch.Tensor, generator: Generator) -> dict[str, torch.Tensor]:
        """``Task.place`` in the worlds of ``mask``: agents, obstacles and targets without
        overlap, a random heading, zero velocity. Returns every world's draw, by kind."""
        s, task = self.state, self.task
        kinds = [(k, n, r) for k, n, r in task._spawn_kinds() if n]
        radii = np.concatenate([np.full(n, r) for _, n, r in kinds])
        pos = grid_spawn(generator, self.n_worlds, radii, self.device)
        placed, start = {}, 0
        for kind, n, _ in kinds:
            placed[kind] = pos[:, start : start + n]
            start += n
        w = self.n_worlds
        cols = s.agent_qpos.reshape(-1)
        s.qpos[:, cols] = keep_where(mask, placed["agents"].reshape(w, -1), s.qpos[:, cols])
        dof = s.agent_dof.reshape(-1)
        s.qvel[:, dof] = keep_where(mask, torch.zeros_like(s.qvel[:, dof]), s.qvel[:, dof])
        yaw = 2 * torch.rand((w, self.n_agents), generator=generator, device=self.device) - 1
        yaw_cols = s.agent_yaw_qpos
        s.qpos[:, yaw_cols] = keep_where(mask, yaw * np.pi, s.qpos[:, yaw_cols])
        for kind, ids in (("obstacles", s.obstacle_mocap), ("targets", s.target_mocap)):
            if kind in placed:
                old = s.mocap_pos[:, ids, :2]
                s.mocap_pos[:, ids, :2] = keep_where(mask, placed[kind], old)
        if "evader" in placed:
            cols = s.evader_qpos
            s.qpos[:, cols] = keep_where(mask, placed["evader"][:, 0], s.qpos[:, cols])
        return placed


class DiscoveryOnDevice(DeviceTask):
    """``swarm_mj.tasks.discovery``: cover targets with two robots; covered targets respawn
    at the best of 8 uniform candidates, clear of the robots."""

    task_cls = Discovery
    config: DiscoveryConfig

    def covered(self) -> torch.Tensor:
        """[W, T] targets covered at the current state."""
        pos, targets = self.state.agent_pos(), self.state.target_xy()
        gap = (pos[:, :, None] - targets[:, None]).norm(dim=-1)
        near = (gap < self.config.covering_range).sum(dim=1)
        return near >= self.config.agents_to_cover

    def reward(self):
        covered = self.covered()
        count = covered.sum(dim=1)
        return {"covering": count.float()}, {"targets_covered": count, "_covered": covered}

    def update(self, events, generator):
        covered = events["_covered"]  # [W, T]
        w, t = covered.shape
        candidates = uniform_in_arena(
            generator, (w, t, RESPAWN_CANDIDATES), self.config.target_radius, self.device
        )
        agents = self.state.agent_pos()[:, None].expand(w, t, self.n_agents, 2)
        clearance = torch.full((self.n_agents,), self.config.covering_range, device=self.device)
        new = farthest_candidate(candidates, agents.double(), clearance.double())  # [W, T, 2]
        ids = self.state.target_mocap
        old = self.state.mocap_pos[:, ids, :2]
        self.state.mocap_pos[:, ids, :2] = new.to(old.dtype).where(covered[..., None], old)


class FlockingOnDevice(DeviceTask):
    """``swarm_mj.tasks.flocking``: follow a target on a circle, keep the spacing, do not
    touch; the shaping terms are potential differences, so the task keeps the last ones."""

    task_cls = Flocking
    config: FlockingConfig

    def __init__(self, task: Task, state: DeviceState):
        super().__init__(task, state)
        shape = (self.n_worlds, self.n_agents)
        self._prev_spacing = torch.zeros(shape, device=self.device)
        self._prev_target = torch.zeros(shape, device=self.device)
        self._radii = torch.as_tensor(task.agent_radii, device=self.device)

    def path(self, t: torch.Tensor) -> torch.Tensor:
        """[W, 2] the target at episode step ``t``, as ``Flocking.path`` (in float64)."""
        phase = 2 * np.pi * t.double() / self.config.path_period_steps
        r = self.config.path_radius
        return torch.stack([r * phase.sin(), -r * phase.cos()], dim=-1)

    def target_pos(self) -> torch.Tensor:
        return self.state.mocap_pos[:, self.state.flock_target_mocap, :2]

    def _set_target(self, xy: torch.Tensor, mask: torch.Tensor) -> None:
        m, column = self.state.mocap_pos, self.state.flock_target_mocap
        m[:, column, :2] = keep_where(mask, xy, m[:, column, :2])

    def reset(self, mask, generator):
        self.place(mask, generator)
        self._set_target(self.path(torch.zeros(self.n_worlds, device=self.device)), mask)
        spacing, target = self._potentials()
        self._prev_spacing = keep_where(mask, spacing, self._prev_spacing)
        self._prev_target = keep_where(mask, target, self._prev_target)

    def control(self, t, generator):
        every = torch.ones(self.n_worlds, dtype=torch.bool, device=self.device)
        self._set_target(self.path(t + 1), every)

    def _potentials(self) -> tuple[torch.Tensor, torch.Tensor]:
        """[W, N] spacing potential and distance to the target, at the current state."""
        pos, n = self.state.agent_pos(), self.n_agents
        gap = (pos[:, :, None] - pos[:, None]).norm(dim=-1)
        err = (gap - self.config.desired_spacing) ** 2
        err = err * (1 - torch.eye(n, dtype=err.dtype, device=self.device))
        spacing = err.sum(dim=2) / max(n - 1, 1)
        target = (pos - self.target_pos()[:, None]).norm(dim=-1)
        return spacing, target

    def reward(self):
        spacing, target = self._potentials()
        pos = self.state.agent_pos()
        gap = (pos[:, :, None] - pos[:, None]).norm(dim=-1)
        reach = (self._radii[:, None] + self._radii[None, :]) + 1e-3
        touching = (gap < reach).sum(dim=2) - 1  # minus itself
        terms = {
            # in float64, as numpy multiplies the count (then both round to float32)
            "collision": -self.config.collision_penalty * touching.sum(dim=1).double(),
            "spacing": (self._prev_spacing - spacing).sum(dim=1),
            "target": (self._prev_target - target).sum(dim=1),
        }
        events = {
            "agent_collisions": touching.sum(dim=1) // 2,
            "_spacing": spacing,
            "_target": target,
        }
        return {k: v.float() for k, v in terms.items()}, events

    def update(self, events, generator):
        self._prev_spacing, self._prev_target = events["_spacing"], events["_target"]

    def slot(self):
        return self.state.agent_pos() - self.target_pos()[:, None]


class PursuitOnDevice(DeviceTask):
    """``swarm_mj.tasks.pursuit``: the scripted evader (flee or wander, walls push back),
    the catch rule and the approach shaping; a caught evader respawns at the best of 32
    candidates, clear of every pursuer and obstacle."""

    task_cls = Pursuit
    config: PursuitConfig

    def __init__(self, task: Task, state: DeviceState):
        super().__init__(task, state)
        self._heading = torch.zeros(self.n_worlds, dtype=torch.float64, device=self.device)
        self._prev_gap = torch.zeros((self.n_worlds, self.n_agents), device=self.device)
        c, r = self.config, task.robot_radius
        clearance = np.concatenate(
            [task.agent_radii + r + MARGIN, np.full(c.n_obstacles, r + c.obstacle_radius + MARGIN)]
        )
        self._clearance = torch.as_tensor(clearance, device=self.device)
        self._holonomic = state.sim.scene.robot.holonomic

    def _gaps(self) -> torch.Tensor:
        """[W, N] centre distance from each pursuer to the evader."""
        return (self.state.agent_pos() - self.state.evader_pos()[:, None]).norm(dim=-1)

    def _evader_at_rest(self, mask: torch.Tensor) -> None:
        s = self.state
        vel = s.qvel[:, s.evader_dof]
        s.qvel[:, s.evader_dof] = keep_where(mask, torch.zeros_like(vel), vel)

    def reset(self, mask, generator):
        self.place(mask, generator)
        self._evader_at_rest(mask)
        unit = torch.rand(
            self.n_worlds, generator=generator, device=self.device, dtype=torch.float64
        )
        self._heading = keep_where(mask, (2 * unit - 1) * np.pi, self._heading)
        self._prev_gap = keep_where(mask, self._gaps(), self._prev_gap)

    def control(self, t, generator):
        c, s = self.config, self.state
        # the dtypes of the numpy task's: float32 state, a float64 heading
        evader = s.evader_pos()
        away = evader[:, None] - s.agent_pos()  # [W, N, 2]
        dist = away.norm(dim=-1, keepdim=True)
        sensed = dist < c.evader_sense_radius
        flee = (away / dist.clamp_min(1e-6) ** 2).where(sensed, 0.0).sum(dim=1)
        fleeing = sensed.any(dim=2).any(dim=1)
        noise = torch.randn(
            self.n_worlds, generator=generator, device=self.device, dtype=torch.float64
        )
        self._heading = self._heading + c.wander_noise * noise
        wander = c.wander_force * torch.stack([self._heading.cos(), self._heading.sin()], -1)
        # walls push back within the margin, harder closer in
        to_wall = ARENA_HALF - evader.abs()
        push = -evader.sign() * (1.0 / to_wall.clamp_min(1e-3) - 1.0 / c.wall_margin)
        push = push.where(to_wall < c.wall_margin, 0.0)
        flee_dir = flee / flee.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        force = (flee_dir + 0.1 * push).where(fleeing[:, None], wander + 0.1 * push)
        # fleeing: the flee force along the chosen direction (its larger component)
        scale = (c.flee_force / force.abs().amax(dim=1).clamp_min(1e-9)).where(fleeing, 1.0)
        force = (force * scale[:, None]).clamp(-1.0, 1.0)
        if not self._holonomic:
            force = _differential(force, s.qpos[:, s.evader_yaw_qpos])
        s.ctrl[:, s.evader_ctrl] = force.to(s.ctrl.dtype)

    def reward(self):
        c, gap = self.config, self._gaps()
        caught = (gap < c.catch_radius).sum(dim=1) >= c.catchers
        terms = {"catch": caught.float()}
        if c.approach_weight > 0:
            # only pursuers that saw the evader on both sides of the step
            seen = (self._prev_gap <= c.visibility_radius) & (gap <= c.visibility_radius)
            closer = (self._prev_gap - gap).where(seen, 0.0).sum(dim=1)
            terms["approach"] = (c.approach_weight * closer).float()
        return terms, {"catches": caught.long(), "_gap": gap}

    def update(self, events, generator):
        s, caught = self.state, events["catches"].bool()
        self._prev_gap = events["_gap"]
        candidates = uniform_in_arena(
            generator, (self.n_worlds, PURSUIT_CANDIDATES), self.task.robot_radius, self.device
        )
        others = torch.cat([s.agent_pos(), s.obstacle_xy()], dim=1).double()
        new = farthest_candidate(candidates, others, self._clearance)
        s.qpos[:, s.evader_qpos] = keep_where(caught, new, s.qpos[:, s.evader_qpos])
        self._evader_at_rest(caught)
        self._prev_gap = keep_where(caught, self._gaps(), self._prev_gap)

    def slot(self):
        rel = self.state.evader_pos()[:, None] - self.state.agent_pos()
        visible = rel.norm(dim=-1, keepdim=True) <= self.config.visibility_radius
        return rel.where(visible, 0.0)


class TransportOnDevice(DeviceTask):
    """``swarm_mj.tasks.transport``: push the payload to the goal; progress, success and the
    approach and push shaping; a success ends the episode."""

    task_cls = Transport
    config: TransportConfig

    def __init__(self, task: Task, state: DeviceState):
        super().__init__(task, state)
        assert isinstance(task, Transport)
        self._prev_dist = torch.zeros(self.n_worlds, device=self.device)
        # float64, as push_gaps gives it (the robots' radii are): a reset keeps the dtype
        self._prev_gap = torch.zeros(
            (self.n_worlds, self.n_agents), dtype=torch.float64, device=self.device
        )
        self._payload_qpos = state.index(task._payload_qpos)
        self._payload_dof = state.index(task._payload_dof)
        self._goal_mocap = task._goal_mocap
        self._radii = torch.as_tensor(task.agent_radii, device=self.device)
        kinds: dict[int, list[int]] = {}  # the agents of each robot kind (a mixed team's)
        for k, robot in enumerate(task.robots):
            kinds.setdefault(id(robot), []).append(k)
        self._drives = [
            (
                state.index(np.array(agents)),
                state.index(np.stack([state.sim.agent_ctrl_of[k] for k in agents])),
                torch.as_tensor(task._drive[agents[0]], device=self.device),
            )
            for agents in kinds.values()
        ]
        """Per robot kind: its agents, their actuators [n, act_dim] and its drive map."""

    def payload_xy(self) -> torch.Tensor:
        return self.state.qpos[:, self._payload_qpos[:2]]

    def payload_yaw(self) -> torch.Tensor:
        return self.state.qpos[:, self._payload_qpos[2]]

    def goal_xy(self) -> torch.Tensor:
        return self.state.mocap_pos[:, self._goal_mocap, :2]

    def _distance(self) -> torch.Tensor:
        return (self.payload_xy() - self.goal_xy()).norm(dim=-1)

    def _ahead(self, centre: torch.Tensor) -> torch.Tensor:
        """[W, 2] the unit vector from the payload's centre to the goal."""
        ahead = self.goal_xy() - centre
        return ahead / ahead.norm(dim=-1, keepdim=True).clamp_min(1e-9)

    def push_gaps(self) -> torch.Tensor:
        """``Transport.push_gaps``: [W, N] distance to the payload's push face."""
        h, centre = self.config.payload_half_size, self.payload_xy()
        ahead = self._ahead(centre)
        across = torch.stack([-ahead[:, 1], ahead[:, 0]], -1)
        rel = self.state.agent_pos() - centre[:, None]
        along = (rel * ahead[:, None]).sum(-1) + h + self._radii
        side = ((rel * across[:, None]).sum(-1).abs() - h).clamp_min(0.0)
        return torch.hypot(along, side)

    def drives(self) -> torch.Tensor:
        """``Transport.drives``: [W, N, 2] each robot's commanded drive, length at most 1."""
        s = self.state
        out = torch.empty(
            (self.n_worlds, self.n_agents, 2), dtype=torch.float64, device=self.device
        )
        for agents, ctrl, matrix in self._drives:
            forward = s.ctrl[:, ctrl].double() @ matrix  # [W, n, 2], or [W, n, 1] along the heading
            if forward.shape[-1] == 1:  # a wheeled robot
                yaw = s.agent_yaw()[:, agents]
                forward = forward * torch.stack([yaw.cos(), yaw.sin()], -1)
            out[:, agents] = forward
        return out / out.norm(dim=-1, keepdim=True).clamp_min(1.0)

    def pushes(self) -> torch.Tensor:
        """``Transport.pushes``: [W, N] each robot's goal-ward push on the payload."""
        h, centre, yaw = self.config.payload_half_size, self.payload_xy(), self.payload_yaw()
        cos, sin = yaw.cos()[:, None], yaw.sin()[:, None]
        rel = self.state.agent_pos() - centre[:, None]
        x, y = rel[..., 0], rel[..., 1]
        local = torch.stack([cos * x + sin * y, -sin * x + cos * y], -1)
        out = local - local.clamp(-h, h)  # from the footprint's nearest point, box frame
        gap = out.norm(dim=-1)
        n = out / gap.clamp_min(1e-9)[..., None]
        normal = torch.stack(
            [cos * n[..., 0] - sin * n[..., 1], sin * n[..., 0] + cos * n[..., 1]], -1
        )
        ahead = self._ahead(centre)
        touching = (gap > 0) & (gap <= self._radii + TOUCH_TOLERANCE)
        into = (-(self.drives() * normal).sum(-1)).clamp(0.0, 1.0)
        goalward = (-(normal * ahead[:, None]).sum(-1)).clamp_min(0.0)
        return touching * into * goalward

    def reset(self, mask, generator):
        s = self.state
        start = self.place(mask, generator)["payload"][:, 0]  # [W, 2]
        xy = self._payload_qpos[:2]
        s.qpos[:, xy] = keep_where(mask, start, s.qpos[:, xy])
        unit = torch.rand(
            self.n_worlds, generator=generator, device=self.device, dtype=torch.float64
        )
        yaw = self._payload_qpos[2]
        s.qpos[:, yaw] = keep_where(mask, (2 * unit - 1) * np.pi, s.qpos[:, yaw])
        dof = self._payload_dof
        s.qvel[:, dof] = keep_where(mask, torch.zeros_like(s.qvel[:, dof]), s.qvel[:, dof])
        first = (
            2
            * np.pi
            * torch.rand(
                self.n_worlds, generator=generator, device=self.device, dtype=torch.float64
            )
        )
        spread = torch.arange(GOAL_CANDIDATES, device=self.device) * (2 * np.pi / GOAL_CANDIDATES)
        angles = first[:, None] + spread
        step = self.config.goal_distance * torch.stack([angles.cos(), angles.sin()], -1)
        candidates = start[:, None] + step  # [W, K, 2]
        inside = (candidates.abs() <= GOAL_BOUND).all(dim=-1)
        pick = inside.to(torch.uint8).argmax(dim=1)  # the first inside
        goal = candidates[torch.arange(self.n_worlds, device=self.device), pick]
        m = s.mocap_pos
        m[:, self._goal_mocap, :2] = keep_where(
            mask, goal.clamp(-GOAL_BOUND, GOAL_BOUND), m[:, self._goal_mocap, :2]
        )
        self._prev_dist = keep_where(mask, self._distance(), self._prev_dist)
        self._prev_gap = keep_where(mask, self.push_gaps(), self._prev_gap)

    def reward(self):
        c, dist = self.config, self._distance()
        success = dist <= c.goal_radius
        terms = {
            "progress": (c.progress_weight * (self._prev_dist - dist)).float(),
            "success": (c.success_reward * success).float(),
        }
        events = {"successes": success.long(), "_dist": dist}
        if c.approach_weight > 0:
            gap = self.push_gaps()
            terms["approach"] = (c.approach_weight * (self._prev_gap - gap).sum(dim=1)).float()
            events["_gap"] = gap
        if c.push_weight > 0:
            terms["push"] = (c.push_weight * self.pushes().sum(dim=1)).float()
        return terms, events

    def update(self, events, generator):
        self._prev_dist = events["_dist"]
        if "_gap" in events:
            self._prev_gap = events["_gap"]

    def terminated(self):
        return self._distance() <= self.config.goal_radius

    def slot(self):
        return self.payload_xy()[:, None] - self.state.agent_pos()

    def extra_obs(self):
        return {"goal": self.goal_xy()[:, None] - self.state.agent_pos()}


def _differential(direction: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """``swarm_mj.tasks.pursuit._differential``: wheel commands [W, 2] along ``direction``."""
    speed = direction.norm(dim=-1).clamp_max(1.0)
    error = torch.atan2(direction[:, 1], direction[:, 0]) - yaw
    error = torch.atan2(error.sin(), error.cos())
    forward = speed * error.cos().clamp_min(0.0)
    turn = (2.0 * error / np.pi).clamp(-1.0, 1.0)
    return torch.stack([forward - turn, forward + turn], dim=-1).clamp(-1.0, 1.0)


DEVICE_TASKS: dict[str, type[DeviceTask]] = {
    cls.task_cls.name: cls
    for cls in (DiscoveryOnDevice, FlockingOnDevice, PursuitOnDevice, TransportOnDevice)
}
"""Task name -> its device-resident terms; ``DeviceEnv`` refuses the others, naming these."""
