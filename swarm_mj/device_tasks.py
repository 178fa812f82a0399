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

    def place(self, mask: torch.Tensor, generator: Generator) -> dict[str, torch.Tensor]:
        """``Task.place`` in the worlds of ``mask``: agents, obstacles and targets without
        overlap, a random heading, zero velocity. Returns every world's draw, by kind."""
        s, task = self.state, self.task
        kinds = [(k, n, r) for k, n, r in task._spawn_kinds() if n]
        if any(kind == "evader" for kind, _, _ in kinds):
            raise NotImplementedError("the evader's placement is not on the device yet")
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


DEVICE_TASKS: dict[str, type[DeviceTask]] = {cls.task_cls.name: cls for cls in (DiscoveryOnDevice,)}
"""Task name -> its device-resident terms; ``DeviceEnv`` refuses the others, naming these."""
