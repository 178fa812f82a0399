"""The batched env: ``reset`` / ``step`` over ``[num_envs, n_agents, ...]`` arrays.

Observation of every agent, every task (the layout the paper shares across tasks)::

    [pos (2), vel (2), task slot (2), lidar (n_rays)]     float32, world frame

Rewards are global: the sum of the task's named terms, shared by every agent (a
Dec-MDP). Worlds that end reset inside the same ``step`` call (Gymnasium's
``AutoresetMode.SAME_STEP``): the returned observation of such a world is the first of
its new episode, and the last observation of the ended episode is in
``info["final_obs"]``, valid where ``info["_final_obs"]`` is True.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import hashlib
import json
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

import swarm_mj
from swarm_mj.config import Range, at_least, build_config, check_fields, config_dict, positive
from swarm_mj.errors import ConfigError, UnknownKeyError, UserError
from swarm_mj.robots import load_robot
from swarm_mj.scene import ARENA_HALF, WALL_HALF_THICKNESS, build_scene
from swarm_mj.sim import BatchSim, SimViews, lidar_directions
from swarm_mj.tasks import get_task
from swarm_mj.team import Team, TeamError, canonical_team, is_team, load_team, team_spec

Observation = np.ndarray | dict[str, np.ndarray]
"""Every world's observation: ``[num_envs, n_agents, obs_dim]``; of a mixed team, a dict
group -> ``[num_envs, n_in_group, obs_dim]``."""
ActionSpace = gym.spaces.Box | gym.spaces.Discrete
"""One agent's action space: forces, or the discrete choices."""
Bounds = tuple[np.ndarray, np.ndarray]
"""(low, high) of every observation component."""

OUTSIDE_ARENA = ARENA_HALF + 2 * WALL_HALF_THICKNESS
"""A robot centre beyond the walls' outer faces has passed through a wall: its world
diverged."""


class ActionError(UserError):
    """Actions of the wrong shape, type or range, or not finite."""


class ResetNeededError(UserError, RuntimeError):
    """``step`` before the first ``reset``."""


def check_seed(seed: Any) -> int:
    """``seed`` as an int, or a ``ConfigError`` naming it unless it is an integer >= 0."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ConfigError(
            f"seed = {seed!r} ({type(seed).__name__}) is invalid: must be None or an integer >= 0"
        )
    return int(seed)


class StateMismatchError(UserError):
    """``set_state`` given a snapshot of an env whose config gives the state another meaning."""


DISCRETE_FORCES = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=np.float64)
"""The 5 discrete actions, as the authors used: no-op, -x, +x, -y, +y (full force)."""


@dataclass(frozen=True)
class EnvConfig:
    """Settings shared by every task; task constants live in the task's own config."""

    task: str = "discovery"
    """Registered task name."""
    num_envs: int = 1
    """Worlds simulated at once."""
    n_agents: int = 4
    """Robots per world (any number from 1; the observation size does not depend on it)."""
    robot: str = "disc"
    """Built-in robot name or path to an MJCF robot file; or a mixed team, NAME:COUNT
    entries in agent order (``disc:2,diffdrive:2``), counting n_agents robots."""
    seed: int | None = None
    """Seed of the env's random generator; None draws one from the OS."""
    max_steps: int = 200
    """Control steps per episode (time limit: truncation)."""
    control_dt: float = 0.1
    """Seconds per control step."""
    physics_dt: float = 0.02
    """MuJoCo timestep; control_dt / physics_dt substeps per control step."""
    discrete_actions: bool = False
    """Five discrete actions per agent instead of a continuous force in [-1, 1]^2."""
    lidar_rays: int = 12
    """Rays per robot, evenly spread, the first along +x (world frame)."""
    lidar_range: float = 0.35
    """Reading when a ray hits nothing within range."""
    nthread: int | None = None
    """Physics threads; None uses every core (capped at num_envs)."""
    backend: str = "c"
    """Physics engine: ``c`` (MuJoCo's C engine, ``mujoco.batch``) or ``warp`` (MuJoCo Warp,
    float32; the ``warp`` extra; docs/warp.md)."""
    device: str = "cpu"
    """Warp device of the ``warp`` backend (``cpu``, ``cuda``, ``cuda:1``); ``c`` runs on
    the CPU only."""

    field_ranges: ClassVar[dict[str, Range]] = {
        "num_envs": at_least(1),
        "n_agents": at_least(1),
        "seed": at_least(0),
        "max_steps": at_least(1),
        "control_dt": positive,
        "physics_dt": positive,
        "lidar_rays": at_least(1),
        "lidar_range": positive,
        "nthread": at_least(1),
    }
    """Valid interval of each numeric field, checked (with the types) when the config is
    built."""

    def __post_init__(self):
        check_fields(self, self.field_ranges)
        _normalise_team(self)
        _check_backend(self)
        ratio = self.control_dt / self.physics_dt
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(
                f"EnvConfig.control_dt = {self.control_dt!r} is invalid: must be a whole "
                f"multiple (1, 2, ...) of physics_dt = {self.physics_dt!r}"
            )

    @property
    def substeps(self) -> int:
        return round(self.control_dt / self.physics_dt)


class SwarmEnv:
    """A batch of ``num_envs`` worlds of one task, each with ``n_agents`` robots."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}
    observation_space: gym.spaces.Box | gym.spaces.Dict
    """One agent's observation; of a mixed team, a Dict of group -> its kind's."""
    action_space: ActionSpace | gym.spaces.Dict
    """One agent's action; of a mixed team, a Dict of group -> its kind's."""

    def __init__(self, config: EnvConfig, task_config: dict[str, Any] | None = None):
        self.config = config
        task_cls = get_task(config.task)
        self.team: Team = self._load_team(config)
        """The robot of every agent and the groups of its kinds (``env.groups``)."""
        self.robot = self.team.kinds[0]
        """The robot of a one-kind team; of a mixed team, its first kind (the evader's)."""
        for kind in self.team.kinds:
            if config.discrete_actions and not (kind.holonomic and kind.act_dim == 2):
                raise ConfigError(
                    f"discrete_actions needs a holonomic robot with two force actuators; "
                    f"{kind.name} has {kind.actuators}: use continuous actions"
                )
        self.task = task_cls(
            build_config(task_cls.Config, task_config or {}, f"{config.task} task config"),
            config.n_agents,
            self.team.radii if self.mixed else self.robot.radius,
        )
        self.task.robots = tuple(self.team.members)  # every agent's; props may depend on them
        props = self.task.props()
        self.task.check_placement(props)  # before the compile, which takes seconds at 1000
        members = self.team.members if self.mixed else None
        self.scene = build_scene(self.robot, config.n_agents, props, config.physics_dt, members)
        self.sim = _make_sim(self.scene, config)
        self.task.bind(self.sim)
        for kind in self.team.kinds:
            speed = self.kind_top_speed(kind.name)
            if np.isfinite(speed) and speed > self.speed_limit / 2:
                raise ConfigError(
                    f"robot {kind.name} reaches {speed:.3g} m/s, more than half of "
                    f"what physics_dt = {config.physics_dt} keeps inside the walls "
                    f"({self.speed_limit:.3g} m/s): lower physics_dt (and control_dt with it)"
                )
        self._rays = lidar_directions(config.lidar_rays)
        self._lidar_mask = self.task.lidar_mask
        if self.mixed:
            self._init_groups()

        else:
            self.obs_fields = self._obs_layout(self.robot)[0]
            self.obs_dim = self._obs_layout(self.robot)[1]
            self.act_dim = 1 if config.discrete_actions else self.robot.act_dim
            box = gym.spaces.Box(*self._space_bounds(), dtype=np.float32)
            act = self._kind_action_space(self.robot)
            self.observation_space, self.action_space = box, act
            self._group_obs_spaces: dict[str, gym.spaces.Box] = {self.robot.name: box}
            self._group_act_spaces: dict[str, ActionSpace] = {self.robot.name: act}
        self._rng = np.random.default_rng(config.seed)
        self._step = np.zeros(config.num_envs, dtype=np.int64)
        self._return = np.zeros(config.num_envs, dtype=np.float64)
        self._needs_reset = True

    # --- spaces and layout ----------------------------------------------------------------
    @property
    def num_envs(self) -> int:
        return self.config.num_envs

    @property
    def n_agents(self) -> int:
        return self.config.n_agents

    @functools.cached_property
    def single_observation_space(self) -> gym.spaces.Box | gym.spaces.Dict:
        """One world's observation, ``[n_agents, obs_dim]`` (``observation_space`` is one
        agent's, as documented); of a mixed team, a Dict of group -> ``[n_in_group, obs_dim]``."""
        if self.mixed:
            return self._group_batch_spaces(self.group_observation_spaces)
        space = self._group_obs_spaces[self.robot.name]
        n = self.n_agents
        return gym.spaces.Box(
            np.broadcast_to(space.low, (n, *space.shape)),
            np.broadcast_to(space.high, (n, *space.shape)),
            dtype=space.dtype,
        )

    @functools.cached_property
    def single_action_space(self) -> gym.spaces.Space:
        """One world's action: ``[n_agents, act_dim]`` forces, or ``n_agents`` discrete
        choices (``action_space`` is one agent's, as documented); of a mixed team, a Dict of
        group -> that group's."""
        if self.mixed:
            return self._group_batch_spaces(self.group_action_spaces)
        space, n = self._group_act_spaces[self.robot.name], self.n_agents
        if isinstance(space, gym.spaces.Discrete):
            return gym.spaces.MultiDiscrete(np.full(n, space.n))
        return gym.spaces.Box(
            np.broadcast_to(space.low, (n, *space.shape)),
            np.broadcast_to(space.high, (n, *space.shape)),
            dtype=space.dtype,
        )

    spec = None
    """Gymnasium's ``EnvSpec`` when made by ``gymnasium.make_vec``, else None."""

    @property
    def unwrapped(self) -> SwarmEnv:
        """The env itself (Gymnasium's API: ``make_vec`` sets ``unwrapped.spec``)."""
        return self

    @property
    def top_speed(self) -> float:
        """Speed per axis at full command: the robot file's declared top speed, or else the
        largest actuator force (gear times control bound) over the slide damping (exact for
        force actuators on the slides). Of a mixed team, its fastest kind's."""
        if self.mixed:
            return max(self.kind_top_speed(k.name) for k in self.team.kinds)
        if self.robot.top_speed is not None:
            return self.robot.top_speed
        model = self.scene.model
        damping = model.dof_damping[self.sim.agent_dof[0, 0]]
        bound = np.maximum(np.abs(self.robot.ctrl_low), np.abs(self.robot.ctrl_high))
        force = np.max(np.abs(model.actuator_gear[self.sim.agent_ctrl_of[0], 0]) * bound)
        return float(force / damping) if damping > 0 else float("inf")

    @property
    def speed_limit(self) -> float:
        """Speed per axis beyond which a world counts as diverged: a body that fast crosses a
        whole wall in one physics step, so contacts no longer hold it in the arena."""
        return 2 * WALL_HALF_THICKNESS / self.config.physics_dt

    def _space_bounds(
        self, fields: dict[str, slice] | None = None, dim: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        f = self.obs_fields if fields is None else fields
        dim = self.obs_dim if dim is None else dim
        low = np.empty(dim, np.float32)
        high = np.empty(dim, np.float32)
        low[f["pos"]], high[f["pos"]] = -ARENA_HALF, ARENA_HALF
        # contacts can briefly push a robot past its terminal speed: no hard bound
        low[f["vel"]], high[f["vel"]] = -np.inf, np.inf
        low[f["slot"]], high[f["slot"]] = -self.task.slot_bound, self.task.slot_bound
        low[f["lidar"]], high[f["lidar"]] = 0.0, self.config.lidar_range
        for name, bound in self.task.extra_bounds.items():
            low[f[name]], high[f[name]] = -bound, bound
        if "heading" in f:
            low[f["heading"]], high[f["heading"]] = -1.0, 1.0
        return low, high

    @property
    def obs_bounds(self) -> Bounds | dict[str, Bounds]:
        """Real bounds of every observation component, for uniform reward-free sampling.

        Like the observation space, but velocities are bounded by the top speed. Of a mixed
        team, a dict group -> that group's bounds (each kind's own top speed).
        """
        if self.mixed:
            return self._group_obs_bounds()
        low, high = self._space_bounds()
        v = self.obs_fields["vel"]
        low[v], high[v] = -self.top_speed, self.top_speed
        return low, high

    def config_dict(self) -> dict[str, Any]:
        """The resolved env and task config, for run folders and recordings."""
        return {
            "env": config_dict(self.config),
            "task": config_dict(self.task.config),
            "task_version": self.task.version,
            "robot_radius": self.robot.radius,
            "swarm_mj": swarm_mj.__version__,
            **({"team": self.team_dict()} if self.mixed else {}),
        }

    # --- the API --------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> tuple[Observation, dict[str, Any]]:
        """Reset every world; ``seed`` (None or an integer >= 0) reseeds the env's generator."""
        if seed is not None:
            self._rng = np.random.default_rng(check_seed(seed))
        everything = np.arange(self.num_envs)
        self._reset_worlds(everything)
        self._needs_reset = False
        return self._observe(), {}

    def reset_worlds(self, ids: np.ndarray) -> Observation:
        """Start a new episode in the worlds ``ids`` only (the others run on); returns the
        observation of every world. For APIs that reset worlds by mask (TorchRL's
        ``"_reset"``); ``step`` already starts ended worlds over by itself."""
        if self._needs_reset:
            raise ResetNeededError("call reset() before reset_worlds()")
        self._reset_worlds(np.asarray(ids, dtype=np.int64).reshape(-1))
        return self._observe()

    def step(self, actions: np.ndarray | dict[str, np.ndarray]):
        """One control step of every world; see the module docstring for autoreset.
        ``actions``: ``[num_envs, n_agents, act_dim]`` (``[num_envs, n_agents]`` discrete);
        of a mixed team, a dict group -> ``[num_envs, n_in_group, ...]``."""
        if self._needs_reset:
            raise ResetNeededError("call reset() before step()")
        sim = self.sim
        if self.mixed:
            columns, values = self._group_forces(actions)
            sim.ctrl[:, columns] = values
        else:
            forces = self._forces(actions)
            assert sim.agent_ctrl is not None  # one robot kind: the same actuators each
            sim.ctrl[:, sim.agent_ctrl.reshape(-1)] = forces.reshape(self.num_envs, -1)
        self.task.control(self._step, self._rng)
        diverged = sim.step(self.config.substeps) | self._impossible()

        terms, events = self.task.reward()
        # a diverged world earns nothing this step (its state may be non-finite)
        terms = {k: np.where(diverged, 0.0, v).astype(np.float32) for k, v in terms.items()}
        reward = sum(terms.values()) if terms else np.zeros(self.num_envs, np.float32)
        reward = np.where(diverged, 0.0, reward).astype(np.float32)
        self.task.update(events, self._rng)
        self._step += 1
        self._return += reward
        terminated = self.task.terminated() & ~diverged
        truncated = (self._step >= self.config.max_steps) | diverged
        done = terminated | truncated

        obs = self._observe()
        info: dict[str, Any] = {
            "reward_terms": terms,
            "events": {k: v for k, v in events.items() if not k.startswith("_")},
            "diverged": diverged,
            "_final_obs": done,
            # a diverged world's last state may be non-finite: report zeros for it
            "final_obs": self._final_obs(obs, done & ~diverged),
            "episode_return": np.where(done, self._return, 0.0).astype(np.float32),
            "episode_length": np.where(done, self._step, 0),
        }
        if done.any():
            ids = np.nonzero(done)[0]
            self._reset_worlds(ids)
            fresh = self._observe()
            if isinstance(obs, dict) and isinstance(fresh, dict):  # a mixed team
                for group in obs:
                    obs[group][ids] = fresh[group][ids]
            elif isinstance(obs, np.ndarray) and isinstance(fresh, np.ndarray):
                obs[ids] = fresh[ids]
        rewards = np.repeat(reward[:, None], self.n_agents, axis=1)
        return obs, rewards, terminated, truncated, info

    def get_state(self) -> dict[str, Any]:
        """Everything that decides the future given the actions: physics rows of every
        world, the random generator, episode counters and the task's memory."""
        return {
            "physics": self.sim.physics.copy(),
            "rng": self._rng.bit_generator.state,
            "step": self._step.copy(),
            "return": self._return.copy(),
            "warnings_seen": self.sim._warnings_seen.copy(),
            "task": self.task.get_state(),
            "meaning": dict(self._meaning),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a ``get_state`` snapshot of an env of the same config (the seed and the
        thread count aside). A snapshot of an env whose robot, task or settings give the
        state another meaning is refused, naming what differs; snapshots from before the
        ``meaning`` entry are taken as they are."""
        self._check_state_layout(state)
        if "meaning" in state:
            self._check_meaning(state["meaning"])
        physics = self.sim.physics
        if state["physics"].shape != physics.shape:
            raise StateMismatchError(
                f"state has physics rows {state['physics'].shape}, this env "
                f"{physics.shape}: make the env with the recorded config"
            )
        self.sim.set_physics(state["physics"])
        self._rng = np.random.default_rng()
        self._rng.bit_generator.state = state["rng"]
        self._step[...] = state["step"]
        self._return[...] = state["return"]
        self.sim._warnings_seen[...] = state["warnings_seen"]
        self.task.set_state(state["task"])
        self._needs_reset = False

    def _check_state_layout(self, state: Any) -> None:
        """Refuse a snapshot that is not one of ``get_state``'s, naming the key, the value
        and what is valid: a lower-precision physics copy would replay inexactly."""
        keys = ("physics", "rng", "step", "return", "warnings_seen", "task")
        if not isinstance(state, dict):
            raise StateMismatchError(
                f"set_state takes the dict of get_state(), not {type(state).__name__}"
            )
        missing = [k for k in keys if k not in state]
        if missing:
            raise StateMismatchError(
                f"set_state: the state has no {', '.join(map(repr, missing))}; a get_state() "
                f"snapshot holds {', '.join(map(repr, keys))} (and 'meaning')"
            )
        arrays = {"physics": self.sim.physics, "step": self._step, "return": self._return}
        arrays["warnings_seen"] = self.sim._warnings_seen
        for key, mine in arrays.items():
            value = state[key]
            if not isinstance(value, np.ndarray) or value.dtype != mine.dtype:
                kind = value.dtype if isinstance(value, np.ndarray) else type(value).__name__
                raise StateMismatchError(
                    f"set_state: state[{key!r}] is {kind}; it must be a {mine.dtype} array "
                    "as get_state() gives it (another precision would not replay exactly)"
                )
            if key != "physics" and value.shape != mine.shape:
                raise StateMismatchError(
                    f"set_state: state[{key!r}] has shape {value.shape}, this env "
                    f"{mine.shape}: make the env with the recorded config"
                )

    def agent_positions(self) -> np.ndarray:
        """[num_envs, n_agents, 2] robot positions (for communication neighbourhoods)."""
        return self.sim.agent_pos()

    def close(self) -> None:
        """Nothing to release: the batch frees itself; kept for API familiarity."""

    # --- teams and groups -----------------------------------------------------------------
    @property
    def mixed(self) -> bool:
        """The team has more than one robot kind: observations and actions are dicts of
        group -> ``[num_envs, n_in_group, ...]``."""
        return self.team.mixed

    @property
    def groups(self) -> dict[str, np.ndarray]:
        """Group name (a robot kind's model name) -> its agent indices; one group for a
        one-kind team."""
        return self.team.groups

    @functools.cached_property
    def obs_dims(self) -> dict[str, int]:
        """Observation size of each group's agents."""
        if self.mixed:
            return dict(self._group_obs_dims)
        return {self.robot.name: self.obs_dim}

    @functools.cached_property
    def act_dims(self) -> dict[str, int]:
        """Action size of each group's agents (1 for discrete actions)."""
        if self.mixed:
            return dict(self._group_act_dims)
        return {self.robot.name: self.act_dim}

    @functools.cached_property
    def group_observation_spaces(self) -> dict[str, gym.spaces.Box]:
        """One agent's observation space, by group."""
        return dict(self._group_obs_spaces)

    @functools.cached_property
    def group_action_spaces(self) -> dict[str, ActionSpace]:
        """One agent's action space, by group."""
        return dict(self._group_act_spaces)

    @functools.cached_property
    def group_obs_fields(self) -> dict[str, dict[str, slice]]:
        """The observation layout of each group (``heading`` only for kinds that ask)."""
        if self.mixed:
            return dict(self._group_fields)
        return {self.robot.name: self.obs_fields}

    def kind_top_speed(self, group: str) -> float:
        """``top_speed`` of one kind: declared, or its largest force over its damping."""
        kind = self.team.kind(group)
        if kind.top_speed is not None:
            return kind.top_speed
        first = int(self.groups[group][0])
        model, sim = self.scene.model, self.sim
        damping = model.dof_damping[sim.agent_dof[first, 0]]
        bound = np.maximum(np.abs(kind.ctrl_low), np.abs(kind.ctrl_high))
        force = np.max(np.abs(model.actuator_gear[sim.agent_ctrl_of[first], 0]) * bound)
        return float(force / damping) if damping > 0 else float("inf")

    def team_dict(self) -> dict[str, Any]:
        """Each group's agents, robot file (and its sha256), radius and sizes, for run folders
        and recordings."""
        return {
            group: {
                "agents": [int(k) for k in agents],
                "robot": self.team.kind(group).name,
                "file": str(self.team.kind(group).path),
                "sha256": self.team.kind(group).sha256,
                "radius": self.team.kind(group).radius,
                "obs_dim": self.obs_dims[group],
                "act_dim": self.act_dims[group],
            }
            for group, agents in self.groups.items()
        }

    def split_groups(self, per_agent: np.ndarray) -> dict[str, np.ndarray]:
        """``[..., n_agents, ...]`` (agents on axis 1) -> group -> ``[..., n_in_group, ...]``."""
        return {g: np.asarray(per_agent)[:, idx] for g, idx in self.groups.items()}

    # --- what a robot sends its teammates: one element layout for every kind -------------
    KIND_FEATURES = ("holonomic", "observe_heading", "radius", "top_speed")
    """What tells the kinds apart in a message, after the shared fields."""
    KIND_UNITS = np.array([10.0, 10.0, 100.0, 10.0], np.float32)
    """Units of the kind features: flags as 0 or 10, the radius in cm, the top speed in
    dm/s. A codec that saw one kind sees each feature constant and keeps its raw unit (std
    1), so a new kind must differ by many units to stand out of its reconstruction error."""

    @functools.cached_property
    def message_fields(self) -> dict[str, slice]:
        """The layout of a message (``messages``): the fields every kind shares, then the
        sender's kind features. A kind's own extras (the heading) stay in its own
        observation."""
        shared = {k: v for k, v in self._obs_layout(self.robot)[0].items() if k != "heading"}
        start = shared["lidar"].stop
        return {**shared, "kind": slice(start, start + len(self.KIND_FEATURES))}

    @functools.cached_property
    def kind_features(self) -> np.ndarray:
        """[n_agents, 4] float32: each agent's kind as numbers (``KIND_FEATURES`` in
        ``KIND_UNITS``): 10 for a holonomic drive, 10 if it observes its heading, its radius
        (cm) and its top speed (dm/s)."""
        rows = {}
        for group in self.groups:
            kind = self.team.kind(group)
            rows[group] = [
                float(kind.holonomic),
                float(kind.observe_heading),
                kind.radius,
                self.kind_top_speed(group),
            ]
        out = np.empty((self.n_agents, len(self.KIND_FEATURES)), np.float32)
        for group, idx in self.groups.items():
            out[idx] = np.asarray(rows[group], np.float32) * self.KIND_UNITS
        return out

    def messages(self, obs: Any) -> Any:
        """``[num_envs, n_agents, message_dim]`` float32: every robot's message, in agent
        order, from ``obs`` (a mixed team's group dict, or one kind's array): its shared
        fields and its kind features, the same layout for every kind. Of torch tensors (a
        ``DeviceEnv``'s), a tensor on their device."""
        f = self.message_fields
        width = f["kind"].stop
        groups = obs if isinstance(obs, dict) else {self.robot.name: obs}
        first = next(iter(groups.values()))
        shape = (first.shape[0], self.n_agents, width)
        if not isinstance(first, np.ndarray) and hasattr(first, "new_empty"):  # torch
            out, kind = first.new_empty(shape), first.new_tensor(self.kind_features)
        else:
            out, kind = np.empty(shape, np.float32), self.kind_features
        for group, idx in self.groups.items():
            out[:, idx, : f["lidar"].stop] = groups[group][..., : f["lidar"].stop]
        out[..., f["kind"]] = kind
        return out

    @property
    def message_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of every message component, for uniform reward-free sampling: the shared
        fields' (speeds within the fastest kind's), each kind feature within the team's."""
        f = self.message_fields
        shared = self._obs_layout(self.robot)[0]
        shared.pop("heading", None)
        low, high = self._space_bounds(shared, f["lidar"].stop)
        speed = self.top_speed
        low[f["vel"]], high[f["vel"]] = -speed, speed
        kinds = self.kind_features
        return (
            np.concatenate([low, kinds.min(axis=0)]).astype(np.float32),
            np.concatenate([high, kinds.max(axis=0)]).astype(np.float32),
        )

    def __getattr__(self, name: str) -> Any:
        # only reached for attributes not set: a mixed team has no one obs_dim / act_dim
        if name in ("obs_dim", "act_dim") and "team" in self.__dict__ and self.team.mixed:
            raise TeamError(
                f"env.{name}: the mixed team ({self.team.describe()}) has one size per group; "
                f"use env.{name}s[group] (env.groups names the groups)"
            )
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @staticmethod
    def _load_team(config: EnvConfig) -> Team:
        if is_team(config.robot):
            return load_team(config.robot, config.n_agents)
        return Team((load_robot(config.robot),) * config.n_agents)

    def _obs_layout(self, kind) -> tuple[dict[str, slice], int]:
        """The observation fields and size of ``kind``: the shared layout, plus the heading
        for robots that ask for it."""
        rays = self.config.lidar_rays
        fields = {
            "pos": slice(0, 2),
            "vel": slice(2, 4),
            "slot": slice(4, 6),
            "lidar": slice(6, 6 + rays),
        }
        dim = 6 + rays
        for name, size in self.task.extra_fields.items():  # the task's own fields
            fields[name] = slice(dim, dim + size)
            dim += size
        if kind.observe_heading:  # proprioception the robot's drive needs
            fields["heading"] = slice(dim, dim + 2)
            dim += 2
        return fields, dim

    def _kind_action_space(self, kind) -> ActionSpace:
        if self.config.discrete_actions:
            return gym.spaces.Discrete(len(DISCRETE_FORCES))
        return gym.spaces.Box(
            kind.ctrl_low.astype(np.float32), kind.ctrl_high.astype(np.float32), dtype=np.float32
        )

    def _init_groups(self) -> None:
        """Per-group layouts and spaces of a mixed team (a one-kind team keeps the plain
        attributes ``obs_dim``, ``act_dim``, ``obs_fields`` and Box spaces)."""
        self._group_fields, self._group_obs_dims, self._group_act_dims = {}, {}, {}
        obs_spaces: dict[str, gym.spaces.Box] = {}
        act_spaces: dict[str, ActionSpace] = {}
        for group in self.groups:
            kind = self.team.kind(group)
            fields, dim = self._obs_layout(kind)
            self._group_fields[group], self._group_obs_dims[group] = fields, dim
            self._group_act_dims[group] = 1 if self.config.discrete_actions else kind.act_dim
            obs_spaces[group] = gym.spaces.Box(*self._space_bounds(fields, dim), dtype=np.float32)
            act_spaces[group] = self._kind_action_space(kind)
        self.obs_fields = {k: v for k, v in fields.items() if k != "heading"}
        """The layout every kind shares (a kind's own: ``group_obs_fields``)."""
        # an OrderedDict keeps the team's group order (Gymnasium sorts a plain dict's keys)
        self._group_obs_spaces, self._group_act_spaces = obs_spaces, act_spaces
        self.observation_space = gym.spaces.Dict(collections.OrderedDict(obs_spaces))
        self.action_space = gym.spaces.Dict(collections.OrderedDict(act_spaces))
        self._ctrl_columns = {
            g: np.stack([self.sim.agent_ctrl_of[k] for k in idx]) for g, idx in self.groups.items()
        }
        self._heading_yaw = any(self.team.kind(g).observe_heading for g in self.groups)

    def _group_batch_spaces(self, spaces: Mapping[str, ActionSpace]) -> gym.spaces.Dict:
        """Group -> its agents' spaces stacked: ``[n_in_group, ...]`` (Box or MultiDiscrete)."""
        out: dict[str, gym.spaces.Space] = {}
        for group, space in spaces.items():
            n = len(self.groups[group])
            if isinstance(space, gym.spaces.Discrete):
                out[group] = gym.spaces.MultiDiscrete(np.full(n, space.n))
            else:
                out[group] = gym.spaces.Box(
                    np.broadcast_to(space.low, (n, *space.shape)),
                    np.broadcast_to(space.high, (n, *space.shape)),
                    dtype=space.dtype,
                )
        return gym.spaces.Dict(collections.OrderedDict(out))

    def _group_obs_bounds(self) -> dict[str, Bounds]:
        out = {}
        for group, fields in self._group_fields.items():
            low, high = self._space_bounds(fields, self._group_obs_dims[group])
            speed = self.kind_top_speed(group)
            low[fields["vel"]], high[fields["vel"]] = -speed, speed
            out[group] = (low, high)
        return out

    def _robot_digest(self) -> np.ndarray:
        """sha256 of the robot file, or of every agent's robot file in order (a team)."""
        if not self.mixed:
            return _digest(self.robot.xml)
        files = [hashlib.sha256(r.xml.encode()).hexdigest() for r in self.team.members]
        return _digest(json.dumps(files))

    def _group_forces(self, actions: Any) -> tuple[np.ndarray, np.ndarray]:
        """A mixed team's action dict -> (ctrl columns, [num_envs, columns] values)."""
        groups = self.groups
        if not isinstance(actions, dict) or set(actions) != set(groups):
            given = sorted(actions) if isinstance(actions, dict) else type(actions).__name__
            raise ActionError(
                f"a mixed team's actions are a dict of group -> [num_envs, n_in_group, "
                f"act_dim] with the groups {list(groups)}, got {given}"
            )
        columns, values = [], []
        for group, idx in groups.items():
            kind, n = self.team.kind(group), len(idx)
            a = np.asarray(actions[group])
            if self.config.discrete_actions:
                if a.shape[-1:] == (1,) and a.ndim == 3:
                    a = a[..., 0]
                if a.shape != (self.num_envs, n) or not np.issubdtype(a.dtype, np.integer):
                    raise ActionError(
                        f"discrete actions[{group!r}] must be integers shaped "
                        f"{(self.num_envs, n)} (num_envs, agents of {group}), got {a.dtype} "
                        f"{a.shape}"
                    )
                if a.min() < 0 or a.max() >= len(DISCRETE_FORCES):
                    raise ActionError(
                        f"discrete actions[{group!r}] must be in 0..{len(DISCRETE_FORCES) - 1}"
                    )
                forces = DISCRETE_FORCES[a]
            else:
                want = (self.num_envs, n, kind.act_dim)
                if a.shape != want:
                    raise ActionError(
                        f"actions[{group!r}] must be shaped {want} (num_envs, agents of "
                        f"{group}, act_dim), got {a.shape}"
                    )
                a = a.astype(np.float64)
                if not np.isfinite(a).all():
                    bad = np.unique(np.nonzero(~np.isfinite(a))[0])
                    raise ActionError(
                        f"actions[{group!r}] contain NaN or inf (worlds {bad[:5].tolist()}); "
                        "check the policy's outputs"
                    )
                forces = np.clip(a, kind.ctrl_low, kind.ctrl_high)
            columns.append(self._ctrl_columns[group].reshape(-1))
            values.append(forces.reshape(self.num_envs, -1))
        return np.concatenate(columns), np.concatenate(values, axis=1)

    def _final_obs(self, obs: Any, shown: np.ndarray) -> Any:
        """The observation of worlds ``shown``, zeros elsewhere (per group for a team)."""
        if self.mixed:
            return {g: self._final_obs_array(o, shown) for g, o in obs.items()}
        return self._final_obs_array(obs, shown)

    @staticmethod
    def _final_obs_array(obs: np.ndarray, shown: np.ndarray) -> np.ndarray:
        return np.where(shown[:, None, None], obs, 0.0).astype(np.float32)

    def _observe_groups(self) -> dict[str, np.ndarray]:
        """A mixed team's observation: each group's ``[num_envs, n_in_group, obs_dim]``, the
        shared fields cast once for every robot."""
        sim, f = self.sim, self.obs_fields
        pos = sim.agent_pos()
        dim = max(s.stop for s in f.values())  # the lidar's end, or the task's extra fields'
        shared = np.empty((self.num_envs, self.n_agents, dim), dtype=np.float32)
        shared[..., f["pos"]] = pos
        shared[..., f["vel"]] = sim.agent_vel()
        shared[..., f["slot"]] = self.task.slot()
        shared[..., f["lidar"]] = sim.lidar(
            pos, self._rays, self._lidar_mask, self.config.lidar_range
        )
        for name, value in self.task.extra_obs().items():
            shared[..., f[name]] = value
        yaw = sim.agent_yaw() if self._heading_yaw else None
        out = {}
        for group, idx in self.groups.items():
            obs = np.empty((self.num_envs, len(idx), self._group_obs_dims[group]), np.float32)
            obs[..., : shared.shape[-1]] = shared[:, idx]
            fields = self._group_fields[group]
            if "heading" in fields:
                assert yaw is not None  # a kind that observes its heading sets _heading_yaw
                y = yaw[:, idx]
                obs[..., fields["heading"]] = np.stack([np.cos(y), np.sin(y)], axis=-1)
            out[group] = obs
        return out

    # --- internals ------------------------------------------------------------------------
    @functools.cached_property
    def _meaning(self) -> dict[str, Any]:
        """What a snapshot's meaning depends on, as numbers (so that recordings keep them
        exactly): the settings, and digests of the robot file and the task config."""
        c = self.config
        task = json.dumps(
            {"task": self.task.version, "config": config_dict(self.task.config)}, sort_keys=True
        )
        return {
            "n_agents": c.n_agents,
            "max_steps": c.max_steps,
            "control_dt": c.control_dt,
            "physics_dt": c.physics_dt,
            "discrete_actions": int(c.discrete_actions),
            "lidar_rays": c.lidar_rays,
            "lidar_range": c.lidar_range,
            "robot_sha256": self._robot_digest(),
            "task_sha256": _digest(task),
        }

    def _check_meaning(self, theirs: dict[str, Any]) -> None:
        ours, differ = self._meaning, []
        for key in sorted(ours.keys() | theirs.keys()):
            a, b = np.asarray(theirs.get(key)), np.asarray(ours.get(key))
            if a.shape == b.shape and a.dtype != object and b.dtype != object and (a == b).all():
                continue
            if key == "robot_sha256" and self.mixed:
                differ.append(f"robot team (this env: {self.team.describe()})")
            elif key == "robot_sha256":
                differ.append(f"robot file or team (this env: {self.robot.path})")
            elif key == "task_sha256":
                differ.append(f"task or task config (this env: {self.task.version})")
            else:
                differ.append(f"{key} (state: {theirs.get(key)!r}, this env: {ours.get(key)!r})")
        if differ:
            raise StateMismatchError(
                f"the state comes from an env with another {'; another '.join(differ)}: make "
                "the env with the config the state was recorded with"
            )

    def _impossible(self) -> np.ndarray:
        """[W] worlds whose robots (or evader) are outside the walls or faster than
        ``speed_limit``: physics that the arena cannot hold, counted as diverged."""
        qpos, dof = self._mobile
        outside = (np.abs(self.sim.qpos[:, qpos]) > OUTSIDE_ARENA).any(axis=1)
        return outside | (np.abs(self.sim.qvel[:, dof]) > self.speed_limit).any(axis=1)

    @functools.cached_property
    def _mobile(self) -> tuple[np.ndarray, np.ndarray]:
        """qpos and dof addresses of the x, y slides of every robot and the evader."""
        sim, evader = self.sim, self.scene.props.evader
        qpos = [sim.agent_qpos.ravel()] + ([sim.evader_qpos] if evader else [])
        dof = [sim.agent_dof.ravel()] + ([sim.evader_dof] if evader else [])
        return np.concatenate(qpos), np.concatenate(dof)

    def _forces(self, actions: Any) -> np.ndarray:
        """A one-kind team's actions, checked, -> forces [num_envs, n_agents, ctrl]."""
        actions = np.asarray(actions)
        want: tuple[int, ...]
        if self.config.discrete_actions:
            want = (self.num_envs, self.n_agents)
            if actions.shape[-1:] == (1,) and actions.ndim == 3:
                actions = actions[..., 0]
            if actions.shape != want or not np.issubdtype(actions.dtype, np.integer):
                raise ActionError(
                    f"discrete actions must be integers shaped {want} (num_envs, n_agents), "
                    f"got {actions.dtype} {actions.shape}"
                )
            if actions.min() < 0 or actions.max() >= len(DISCRETE_FORCES):
                raise ActionError(f"discrete actions must be in 0..{len(DISCRETE_FORCES) - 1}")
            return DISCRETE_FORCES[actions]
        want = (self.num_envs, self.n_agents, self.act_dim)
        if actions.shape != want:
            raise ActionError(
                f"actions must be shaped {want} (num_envs, n_agents, act_dim), got {actions.shape}"
            )
        actions = actions.astype(np.float64)
        if not np.isfinite(actions).all():
            bad = np.unique(np.nonzero(~np.isfinite(actions))[0])
            raise ActionError(
                f"actions contain NaN or inf (worlds {bad[:5].tolist()}); "
                "check the policy's outputs"
            )
        return np.clip(actions, self.robot.ctrl_low, self.robot.ctrl_high)

    def _reset_worlds(self, ids: np.ndarray) -> None:
        self.sim.reset(ids)
        self.task.reset(ids, self._rng)
        self._step[ids] = 0
        self._return[ids] = 0.0

    def _observe(self) -> Observation:
        if self.mixed:
            return self._observe_groups()
        sim = self.sim
        pos = sim.agent_pos()
        obs = np.empty((self.num_envs, self.n_agents, self.obs_dim), dtype=np.float32)
        f = self.obs_fields
        obs[..., f["pos"]] = pos
        obs[..., f["vel"]] = sim.agent_vel()
        obs[..., f["slot"]] = self.task.slot()
        obs[..., f["lidar"]] = sim.lidar(pos, self._rays, self._lidar_mask, self.config.lidar_range)
        for name, value in self.task.extra_obs().items():
            obs[..., f[name]] = value
        if "heading" in f:
            yaw = sim.agent_yaw()
            obs[..., f["heading"]] = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)
        return obs


ENV_KEYS = {f.name for f in dataclasses.fields(EnvConfig)} - {
    "task",
    "num_envs",
    "n_agents",
    "robot",
    "seed",
}


def make_env(
    task: str,
    *,
    num_envs: int = 1,
    n_agents: int | None = None,
    robot: str | None = None,
    seed: int | None = None,
    robots: Any = None,
    **task_config: Any,
) -> SwarmEnv:
    """A batched env of ``task``. Keyword arguments are EnvConfig fields (``max_steps``,
    ``discrete_actions``, ...) or the task's own config fields (``n_targets``, ...).

    ``robot`` is one robot (built-in name or MJCF path) for every agent (``n_agents``, 4 by
    default), or a team string; ``robots`` builds a mixed team: a dict name or path ->
    count (agent order, ``{"disc": 2, "diffdrive": 2}``) or a list, one per agent. A team
    gives ``n_agents`` itself (``swarm_mj.team`` documents the forms)."""
    get_task(task)  # the unknown-task error comes first
    robot, n_agents = _team_arguments(robot, robots, n_agents)
    env_keys = {k: task_config.pop(k) for k in list(task_config) if k in ENV_KEYS}
    task_cls = get_task(task)
    valid_task = {f.name for f in dataclasses.fields(task_cls.Config)}
    unknown = sorted(set(task_config) - valid_task)
    if unknown:
        raise UnknownKeyError(
            f"unknown config key(s) {', '.join(map(repr, unknown))} for task {task!r}; env "
            f"keys: {', '.join(sorted(ENV_KEYS))}; {task} keys: {', '.join(sorted(valid_task))}"
        )
    config = EnvConfig(
        task=task, num_envs=num_envs, n_agents=n_agents, robot=str(robot), seed=seed, **env_keys
    )
    return SwarmEnv(config, task_config)


def _team_arguments(robot: Any, robots: Any, n_agents: int | None) -> tuple[str, int]:
    """``make_env``'s robot string and agent count from ``robot``, ``robots``, ``n_agents``."""
    if robots is not None and robot is not None:
        raise TeamError(
            f"make_env got robot={robot!r} and robots={robots!r}: give one (robot= for one "
            "kind, robots= for a team)"
        )
    spec = team_spec(robots) if robots is not None else str(robot or "disc")
    if not is_team(spec) and robots is None:
        return spec, 4 if n_agents is None else n_agents
    spec, count = canonical_team(spec)
    if n_agents is not None and n_agents != count:
        raise TeamError(
            f"the team {spec!r} has {count} robots but n_agents = {n_agents}: drop n_agents "
            "(a team counts its agents) or change the counts"
        )
    return spec, count


def _normalise_team(config: EnvConfig) -> None:
    """A team string in ``config.robot`` in its canonical form (a one-kind team as the plain
    robot name), its robot count checked against ``n_agents``."""
    if not isinstance(config.robot, str) or not is_team(config.robot):
        return
    spec, count = canonical_team(config.robot)
    if count != config.n_agents:
        raise TeamError(
            f"EnvConfig.robot = {config.robot!r} counts {count} robots but n_agents = "
            f"{config.n_agents}: make them agree"
        )
    object.__setattr__(config, "robot", spec)


BACKENDS = ("c", "warp")


def _check_backend(config: EnvConfig) -> None:
    if config.backend not in BACKENDS:
        raise ConfigError(
            f"EnvConfig.backend = {config.backend!r} is invalid: must be one of {BACKENDS}"
        )
    if config.backend == "c" and config.device != "cpu":
        raise ConfigError(
            f"EnvConfig.device = {config.device!r} needs backend='warp': the C backend "
            "runs on the CPU only"
        )


def _make_sim(scene: Any, config: EnvConfig) -> SimViews:
    """The physics of ``config.backend``: MuJoCo's C engine, or MuJoCo Warp on a device."""
    if config.backend == "warp":
        from swarm_mj.warp_sim import WarpSim  # only with the warp extra

        return WarpSim(scene, config.num_envs, config.device)
    return BatchSim(scene, config.num_envs, config.nthread)


def _digest(text: str) -> np.ndarray:
    """sha256 of ``text`` as 32 bytes, an array so that state comparisons treat it as data."""
    return np.frombuffer(hashlib.sha256(text.encode()).digest(), dtype=np.uint8).copy()
