"""A ``dm_env.Environment`` view of one world of the batched env (the API dm_control and
Acme build on).

==============  ================================================================
Observation     float32 ``[n_agents, obs_dim]``, bounded as ``observation_space``
Action          float32 ``[n_agents, act_dim]`` in the robot's control bounds, or
                int64 ``[n_agents]`` in ``0..4`` with ``discrete_actions=True``
Reward          float32 scalar: the global reward every agent shares
Discount        0 when a task terminates the episode, else 1 (a time limit truncates)
==============  ================================================================

A mixed team (``robots={"disc": 2, "diffdrive": 2}``) has per-group specs: the observation
and the action are dicts of group -> ``[n_in_group, ...]`` arrays, each kind its own size
(dm_env's nested specs).

The batched env starts a new episode inside the step that ends one; this view shows the
last observation of the ended episode in the ``LAST`` time step, and the next ``step``
returns that new episode's ``FIRST`` (ignoring its action, as dm_env asks) instead of
resetting a second time. ``reset()`` always starts over.

Needs ``dm-env``: ``pip install -e '.[dm-env]'``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from swarm_mj.errors import UserError

try:
    import dm_env
    from dm_env import specs
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise UserError(
        "swarm_mj.dm_env_view needs dm-env, which is missing: pip install -e '.[dm-env]'"
    ) from err

from swarm_mj.env import SwarmEnv, make_env


class SwarmDmEnv(dm_env.Environment):
    """One world of ``task``; keyword arguments as in ``swarm_mj.make_env`` (not
    ``num_envs``). ``env.swarm`` is the underlying one-world ``SwarmEnv``."""

    def __init__(self, task: str = "discovery", **kwargs: Any):
        if kwargs.pop("num_envs", 1) != 1:
            raise UserError("a dm_env view is one world: drop num_envs (use make_env for more)")
        self.swarm: SwarmEnv = make_env(task, num_envs=1, **kwargs)
        if self.swarm.mixed:
            self._observation_spec, self._action_spec = self._group_specs()
        else:
            self._observation_spec, self._action_spec = self._specs(
                self.swarm.single_observation_space,
                self.swarm.single_action_space,
                self.swarm.n_agents,
                "",
            )
        self._reward_spec = specs.Array((), np.float32, name="reward")
        self._discount_spec = specs.BoundedArray((), np.float32, 0.0, 1.0, name="discount")
        self._first: np.ndarray | None = None  # the next FIRST observation, once an episode ended
        self._started = False

    def _specs(self, obs_space, act_space, n: int, suffix: str):
        observation = specs.BoundedArray(
            obs_space.shape, np.float32, obs_space.low, obs_space.high, name="observation" + suffix
        )
        if self.swarm.config.discrete_actions:
            size = len(act_space.nvec) if hasattr(act_space, "nvec") else n
            count = int(np.max(act_space.nvec))
            action = specs.BoundedArray((size,), np.int64, 0, count - 1, name="action" + suffix)
        else:
            action = specs.BoundedArray(
                act_space.shape, np.float32, act_space.low, act_space.high, name="action" + suffix
            )
        return observation, action

    def _group_specs(self) -> tuple[dict, dict]:
        """A mixed team's specs: group -> that group's observation and action spec."""
        obs_space, act_space = self.swarm.single_observation_space, self.swarm.single_action_space
        assert isinstance(obs_space, gym.spaces.Dict) and isinstance(act_space, gym.spaces.Dict)
        obs_spaces, act_spaces = obs_space.spaces, act_space.spaces
        observation, action = {}, {}
        for group, idx in self.swarm.groups.items():
            observation[group], action[group] = self._specs(
                obs_spaces[group], act_spaces[group], len(idx), f"/{group}"
            )
        return observation, action

    def reset(self) -> dm_env.TimeStep:
        obs, _ = self.swarm.reset()
        self._started, self._first = True, None
        return dm_env.restart(_world(obs))

    def step(self, action) -> dm_env.TimeStep:
        if not self._started:
            return self.reset()
        if self._first is not None:  # the previous step was LAST: the new episode is here
            first, self._first = self._first, None
            return dm_env.restart(first)
        batch: np.ndarray | dict[str, np.ndarray]
        if self.swarm.mixed:
            batch = {g: np.asarray(action[g])[None] for g in self.swarm.groups}
        else:
            batch = np.asarray(action)[None]
        obs, rewards, terminated, truncated, info = self.swarm.step(batch)
        reward = np.float32(rewards[0, 0])
        if terminated[0]:
            self._first = _world(obs)
            final = _world(info["final_obs"])
            return dm_env.TimeStep(dm_env.StepType.LAST, reward, np.float32(0.0), final)
        if truncated[0]:
            self._first = _world(obs)
            return dm_env.truncation(reward, _world(info["final_obs"]), np.float32(1.0))
        return dm_env.transition(reward, _world(obs), np.float32(1.0))

    def observation_spec(self) -> specs.BoundedArray:
        return self._observation_spec

    def action_spec(self) -> specs.BoundedArray:
        return self._action_spec

    def reward_spec(self) -> specs.Array:
        return self._reward_spec

    def discount_spec(self) -> specs.BoundedArray:
        return self._discount_spec

    def close(self) -> None:
        self.swarm.close()


def _world(obs):
    """A copy of world 0 of a batched observation, or of each group's (a mixed team)."""
    if isinstance(obs, dict):
        return {g: o[0].copy() for g, o in obs.items()}
    return obs[0].copy()


def dm_env_view(task: str = "discovery", **kwargs: Any) -> SwarmDmEnv:
    """A ``dm_env.Environment`` of one world of ``task`` (kwargs as in ``make_env``)."""
    return SwarmDmEnv(task, **kwargs)
