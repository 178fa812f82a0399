"""The device-resident env: ``reset`` / ``step`` on torch tensors that never leave the device.

``DeviceEnv(make_env(task, backend="warp", device="cuda", ...))`` steps the env's worlds with
the physics, the lidar, the observations, the rewards, the resets and the autoreset all on
the Warp device, read and written through torch tensors that share the Warp arrays' memory
(``wp.to_torch``): a GPU rollout never goes through numpy, and a policy on the same device
reads the observation where it lies. On Warp's CPU device it is the same code on CPU
tensors, which is how the tests run it.

The contract is ``SwarmEnv``'s (the same observation layout, reward terms, events, same-step
autoreset with ``final_obs``, divergence handling), with two differences:

- Random draws (placements, respawns) come from a ``torch.Generator`` on the device, seeded
  from the env's seed: the same seed gives the same trajectory bit for bit on one device,
  but not the numbers of the numpy path (``env.step``), which draws from numpy.
- The state lives on the device. On a GPU the host arrays (``env.sim.qpos`` ...) lag behind
  until ``pull_host()``; call it before ``env.get_state()`` or a recording. Do not interleave
  ``env.step`` and ``DeviceEnv.step`` on one env.

Which tasks run here is ``swarm_mj.device_tasks.DEVICE_TASKS``; any team, a mixed one's
observations and actions dicts by group, as ``SwarmEnv``'s.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch

from swarm_mj.device_tasks import DEVICE_TASKS, DeviceState
from swarm_mj.env import (
    DISCRETE_FORCES,
    OUTSIDE_ARENA,
    ActionError,
    ResetNeededError,
    SwarmEnv,
    check_seed,
    make_env,
)
from swarm_mj.errors import UserError

if TYPE_CHECKING:
    from swarm_mj.warp_sim import WarpSim


DeviceObservation = torch.Tensor | dict[str, torch.Tensor]
"""Every world's observation on the device: [W, N, obs_dim]; of a mixed team, a dict group
-> [W, n_in_group, obs_dim] (``swarm_mj.env.Observation``'s shapes)."""


class DeviceEnvError(UserError):
    """An env the device-resident path cannot step: the C backend, a task without device
    terms."""


class DeviceEnv:
    """The worlds of a Warp-backend ``SwarmEnv``, stepped on its device through torch."""

    def __init__(self, env: SwarmEnv):
        config = env.config
        if config.backend != "warp":
            raise DeviceEnvError(
                f"DeviceEnv needs backend='warp' (this env: backend={config.backend!r}): make "
                "the env with backend='warp', device='cuda' (or 'cpu' for Warp's CPU device)"
            )
        if config.task not in DEVICE_TASKS:
            raise DeviceEnvError(
                f"task {config.task!r} has no device-resident terms yet (tasks with them: "
                f"{sorted(DEVICE_TASKS)}): use env.step, which runs every task on the Warp "
                "backend through host arrays"
            )
        self.env = env
        self.sim = cast("WarpSim", env.sim)
        self.device = self._torch_device(str(self.sim.device))
        self.state = DeviceState(env.sim, self.device)
        self.task = DEVICE_TASKS[config.task](env.task, self.state)
        w = env.num_envs
        self._groups = {group: self._group(group, idx) for group, idx in env.groups.items()}
        """Each group's agents, actuator columns and control bounds (a one-kind team: one)."""
        self._discrete = torch.as_tensor(DISCRETE_FORCES, device=self.device)
        qpos, dof = env._mobile
        self._mobile_qpos, self._mobile_dof = self.state.index(qpos), self.state.index(dof)
        self._generator = torch.Generator(device=self.device)
        self._generator.manual_seed(_seed(config.seed))
        self._step = torch.zeros(w, dtype=torch.int64, device=self.device)
        self._return = torch.zeros(w, dtype=torch.float64, device=self.device)
        self._needs_reset = True

    @classmethod
    def make(cls, task: str, *, device: str = "cpu", **kwargs: Any) -> DeviceEnv:
        """``DeviceEnv(make_env(task, backend="warp", device=device, **kwargs))``."""
        return cls(make_env(task, backend="warp", device=device, **kwargs))

    @staticmethod
    def _torch_device(warp_device: str) -> torch.device:
        return torch.device("cpu" if warp_device == "cpu" else warp_device)

    def _group(self, group: str, agents: np.ndarray) -> dict[str, Any]:
        env, index = self.env, self.state.index
        kind = env.team.kind(group)
        columns = np.stack([env.sim.agent_ctrl_of[k] for k in agents])  # [n, act_dim]
        n = len(agents)
        return {
            "agents": index(agents),
            "columns": index(columns.reshape(-1)),
            "act_dim": kind.act_dim,
            "low": torch.as_tensor(np.tile(kind.ctrl_low, n), device=self.device),
            "high": torch.as_tensor(np.tile(kind.ctrl_high, n), device=self.device),
            "fields": env.group_obs_fields[group],
            "obs_dim": env.obs_dims[group],
        }

    # --- what SwarmEnv says about itself ------------------------------------------------
    @property
    def num_envs(self) -> int:
        return self.env.num_envs

    @property
    def n_agents(self) -> int:
        return self.env.n_agents

    @property
    def obs_dim(self) -> int:
        """One agent's observation size (a one-kind team; a mixed team's: ``obs_dims``)."""
        return self.env.obs_dim

    @property
    def act_dim(self) -> int:
        return self.env.act_dim

    @property
    def mixed(self) -> bool:
        """More than one robot kind: observations and actions are dicts by group."""
        return self.env.mixed

    @property
    def groups(self) -> dict[str, np.ndarray]:
        return self.env.groups

    @property
    def message_fields(self) -> dict[str, slice]:
        return self.env.message_fields

    def messages(self, obs: DeviceObservation) -> torch.Tensor:
        """Every robot's message from a (mixed team's) observation, on the device
        (``SwarmEnv.messages``)."""
        return self.env.messages(obs)

    @property
    def obs_fields(self) -> dict[str, slice]:
        return self.env.obs_fields

    @property
    def config(self) -> Any:
        """The env's ``EnvConfig``."""
        return self.env.config

    # --- the API ------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> tuple[DeviceObservation, dict[str, Any]]:
        """Reset every world; ``seed`` reseeds the env's device generator."""
        if seed is not None:
            self._generator.manual_seed(check_seed(seed))
        self._reset_worlds(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        self._needs_reset = False
        return self._observe(), {}

    def reset_worlds(self, worlds: torch.Tensor | np.ndarray) -> DeviceObservation:
        """Start a new episode in ``worlds`` only (a [W] bool mask or world indices); returns
        the observation of every world (``SwarmEnv.reset_worlds``, for TorchRL's
        ``"_reset"``)."""
        if self._needs_reset:
            raise ResetNeededError("call reset() before reset_worlds()")
        worlds = torch.as_tensor(worlds, device=self.device)
        mask = (
            worlds.bool()
            if worlds.dtype == torch.bool
            else torch.zeros(self.num_envs, dtype=torch.bool, device=self.device).index_fill_(
                0, worlds.long().reshape(-1), True
            )
        )
        self._reset_worlds(mask.reshape(self.num_envs))
        return self._observe()

    def step(self, actions: Any):
        """One control step of every world (``actions`` a tensor on the device, or an array,
        copied there; a mixed team's a dict by group); the tensors of ``SwarmEnv.step``, on
        the device: ``obs`` [W, N, obs_dim] float32 (a mixed team's: a dict by group),
        ``rewards`` [W, N] float32, ``terminated`` and ``truncated`` [W] bool, and ``info``
        with ``reward_terms``, ``events``, ``diverged``, ``final_obs`` / ``_final_obs``,
        ``episode_return`` and ``episode_length``."""
        if self._needs_reset:
            raise ResetNeededError("call reset() before step()")
        cfg = self.env.config
        self._write_actions(actions)
        self.task.control(self._step, self._generator)
        diverged = self.sim.step_on_device(cfg.substeps) | self._impossible()

        terms, events = self.task.reward()
        zero = torch.zeros((), device=self.device)
        terms = {k: v.float().where(~diverged, zero) for k, v in terms.items()}
        reward = sum(terms.values()) if terms else torch.zeros(self.num_envs, device=self.device)
        assert isinstance(reward, torch.Tensor)
        reward = reward.where(~diverged, zero)
        self.task.update(events, self._generator)
        self._step += 1
        self._return += reward
        terminated = self.task.terminated() & ~diverged
        truncated = (self._step >= cfg.max_steps) | diverged
        done = terminated | truncated

        obs = self._observe()
        shown = (done & ~diverged)[:, None, None]
        info: dict[str, Any] = {
            "reward_terms": terms,
            "events": {k: v for k, v in events.items() if not k.startswith("_")},
            "diverged": diverged,
            "_final_obs": done,
            "final_obs": _map(obs, lambda o: o.where(shown, zero)),
            "episode_return": self._return.where(done, 0.0).float(),
            "episode_length": self._step.where(done, 0),
        }
        if bool(done.any()):  # one synchronisation a step; resets are rare
            self._reset_worlds(done)
            obs = merge_observations(self._observe(), obs, done)
        rewards = reward[:, None].expand(self.num_envs, self.n_agents).clone()
        return obs, rewards, terminated, truncated, info

    def agent_positions(self) -> torch.Tensor:
        """[W, N, 2] robot positions on the device (for communication neighbourhoods)."""
        return self.state.agent_pos()

    def pull_host(self) -> None:
        """Bring the wrapped env up to the device: its host arrays (a copy on a GPU; the same
        memory on the CPU device), its task's memory and its episode counters. Call it before
        ``env.get_state()``, a recording or a switch back to ``env.step``; on a GPU they are
        refused until then."""
        self.sim.pull_host()
        self.env.task.set_state(self.task.get_state())
        self.env._step[...] = self._step.cpu().numpy()
        self.env._return[...] = self._return.cpu().numpy()
        self.env._needs_reset = self._needs_reset

    # --- internals ----------------------------------------------------------------------
    def _write_actions(self, actions: Any) -> None:
        """Each group's actions, checked, into its actuators' controls (a one-kind team's
        actions are one tensor, a mixed team's a dict group -> tensor, as ``SwarmEnv``'s)."""
        if self.mixed:
            if not isinstance(actions, dict) or set(actions) != set(self._groups):
                given = sorted(actions) if isinstance(actions, dict) else type(actions).__name__
                raise ActionError(
                    f"a mixed team's actions are a dict of group -> [num_envs, n_in_group, "
                    f"act_dim] with the groups {list(self._groups)}, got {given}"
                )
            named = {group: (actions[group], f"actions[{group!r}]") for group in self._groups}
        else:
            named = {next(iter(self._groups)): (actions, "actions")}
        for group, (given, name) in named.items():
            spec = self._groups[group]
            self.state.ctrl[:, spec["columns"]] = self._forces(given, spec, name)

    def _forces(self, actions: Any, spec: dict[str, Any], name: str) -> torch.Tensor:
        """One group's actions, checked, -> [W, n * act_dim] forces."""
        w, n = self.num_envs, len(spec["agents"])
        if isinstance(actions, np.ndarray):
            actions = torch.as_tensor(actions, device=self.device)  # no copy on the CPU
        if not isinstance(actions, torch.Tensor):
            raise ActionError(
                f"DeviceEnv.step takes {name} as a torch tensor on {self.device} or a numpy "
                f"array, got {type(actions).__name__}"
            )
        if actions.device != self.device:
            raise ActionError(
                f"{name} are on {actions.device}, the env on {self.device}: "
                f"{name}.to({str(self.device)!r})"
            )
        if self.env.config.discrete_actions:
            if actions.shape[-1:] == (1,) and actions.ndim == 3:
                actions = actions[..., 0]
            if actions.shape != (w, n) or actions.is_floating_point():
                raise ActionError(
                    f"discrete {name} must be integers shaped {(w, n)} (num_envs, agents), "
                    f"got {actions.dtype} {tuple(actions.shape)}"
                )
            if bool(((actions < 0) | (actions >= len(DISCRETE_FORCES))).any()):
                raise ActionError(f"discrete {name} must be in 0..{len(DISCRETE_FORCES) - 1}")
            return self._discrete[actions].reshape(w, -1).to(self.state.ctrl.dtype)
        want = (w, n, spec["act_dim"])
        if tuple(actions.shape) != want:
            raise ActionError(
                f"{name} must be shaped {want} (num_envs, agents, act_dim), got "
                f"{tuple(actions.shape)}"
            )
        forces = actions.reshape(w, -1).double()
        if not bool(forces.isfinite().all()):
            bad = torch.nonzero(~forces.isfinite().all(dim=1))[:5, 0].tolist()
            raise ActionError(
                f"{name} contain NaN or inf (worlds {bad}); check the policy's outputs"
            )
        return forces.clamp(spec["low"], spec["high"]).to(self.state.ctrl.dtype)

    def _impossible(self) -> torch.Tensor:
        """[W] worlds outside the walls or faster than the env's ``speed_limit``."""
        qpos = self.state.qpos[:, self._mobile_qpos]
        qvel = self.state.qvel[:, self._mobile_dof]
        outside = (qpos.abs() > OUTSIDE_ARENA).any(dim=1)
        return outside | (qvel.abs() > self.env.speed_limit).any(dim=1)

    def _reset_worlds(self, mask: torch.Tensor) -> None:
        self.sim.reset_on_device(mask)
        self.task.reset(mask, self._generator)
        self._step.masked_fill_(mask, 0)
        self._return.masked_fill_(mask, 0.0)

    def _observe(self) -> DeviceObservation:
        """Every agent's observation: [W, N, obs_dim]; of a mixed team, a dict group ->
        [W, n_in_group, its obs_dim] (each kind's own fields, the heading for a kind that
        observes it)."""
        env, state = self.env, self.state
        f = env.obs_fields  # the shared layout
        pos = state.agent_pos()
        dim = max(s.stop for s in f.values())
        shared = torch.empty(
            (self.num_envs, self.n_agents, dim), dtype=torch.float32, device=self.device
        )
        shared[..., f["pos"]] = pos
        shared[..., f["vel"]] = state.agent_vel()
        shared[..., f["slot"]] = self.task.slot()
        shared[..., f["lidar"]] = self.sim.lidar_on_device(
            pos, env._rays, env._lidar_mask, env.config.lidar_range
        )
        for name, value in self.task.extra_obs().items():
            shared[..., f[name]] = value
        if not self.mixed and "heading" not in f:
            return shared  # one kind without a heading: the shared layout is all of it
        out = {}
        for group, spec in self._groups.items():
            fields, agents = spec["fields"], spec["agents"]
            obs = torch.empty(
                (self.num_envs, len(agents), spec["obs_dim"]),
                dtype=torch.float32,
                device=self.device,
            )
            obs[..., :dim] = shared[:, agents]
            if "heading" in fields:
                yaw = state.agent_yaw()[:, agents]
                obs[..., fields["heading"]] = torch.stack([yaw.cos(), yaw.sin()], dim=-1)
            out[group] = obs
        return out if self.mixed else out[next(iter(out))]


def device_env_of(env: Any) -> DeviceEnv | None:
    """The ``DeviceEnv`` of ``env`` where it can have one (a Warp-backend ``SwarmEnv`` whose
    task has device terms), else None: the one rule the trainer's rollout, the TorchRL view
    and the Warp bench pick the device-resident path by."""
    if not isinstance(env, SwarmEnv) or env.config.backend != "warp":
        return None
    return DeviceEnv(env) if env.config.task in DEVICE_TASKS else None


def _map(obs: Any, fn: Any) -> Any:
    """``fn`` of an observation tensor, or of each group's (a mixed team's dict)."""
    return {group: fn(o) for group, o in obs.items()} if isinstance(obs, dict) else fn(obs)


def merge_observations(fresh: Any, old: Any, mask: torch.Tensor) -> Any:
    """``fresh`` observations in the worlds of the [W] ``mask``, ``old`` elsewhere."""
    rows = mask[:, None, None]
    if isinstance(old, dict):
        return {group: fresh[group].where(rows, o) for group, o in old.items()}
    return fresh.where(rows, old)


def _seed(seed: int | None) -> int:
    """The env's seed, or one drawn from the OS (as numpy does for ``seed=None``)."""
    if seed is not None:
        return seed
    return int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1)
