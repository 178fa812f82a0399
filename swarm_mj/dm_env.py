"""A ``dm_env.Environment`` view of one world of the batched env (the API dm_control and
Acme build on).

==============  ================================================================
Observation     float32 ``[n_agents, obs_dim]``, bounded as ``observation_space``
Action          float32 ``[n_agents, act_dim]`` in the robot's control bounds, or
                int64 ``[n_agents]`` in ``0..4`` with ``discrete_actions=True``
Reward          float32 scalar: the global reward every agent shares
Discount        0 when a task terminates the episode, else 1 (a time limit truncates)
==============  ================================================================

The batched env starts a new episode inside the step that ends one; this view shows the
last observation of the ended episode in the ``LAST`` time step, and the next ``step``
returns that new episode's ``FIRST`` (ignoring its action, as dm_env asks) instead of
resetting a second time. ``reset()`` always starts over.

Needs ``dm-env``: ``pip install -e '.[dm-env]'``.
"""

from __future__ import annotations

from typing import Any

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
        obs_space, act_space = self.swarm.single_observation_space, self.swarm.single_action_space
        self._observation_spec = specs.BoundedArray(
            obs_space.shape, np.float32, obs_space.low, obs_space.high, name="observation"
        )
        if self.swarm.config.discrete_actions:
            n = int(self.swarm.action_space.n)
            self._action_spec = specs.BoundedArray(
                (self.swarm.n_agents,), np.int64, 0, n - 1, name="action"
            )
        else:
            self._action_spec = specs.BoundedArray(
                act_space.shape, np.float32, act_space.low, act_space.high, name="action"
            )
        self._reward_spec = specs.Array((), np.float32, name="reward")
        self._discount_spec = specs.BoundedArray((), np.float32, 0.0, 1.0, name="discount")
        self._first: np.ndarray | None = None  # the next FIRST observation, once an episode ended
        self._started = False

    def reset(self) -> dm_env.TimeStep:
        obs, _ = self.swarm.reset()
        self._started, self._first = True, None
        return dm_env.restart(obs[0].copy())

    def step(self, action) -> dm_env.TimeStep:
        if not self._started:
            return self.reset()
        if self._first is not None:  # the previous step was LAST: the new episode is here
            first, self._first = self._first, None
            return dm_env.restart(first)
        obs, rewards, terminated, truncated, info = self.swarm.step(np.asarray(action)[None])
        reward = np.float32(rewards[0, 0])
        if terminated[0]:
            self._first = obs[0].copy()
            final = info["final_obs"][0].copy()
            return dm_env.TimeStep(dm_env.StepType.LAST, reward, np.float32(0.0), final)
        if truncated[0]:
            self._first = obs[0].copy()
            return dm_env.truncation(reward, info["final_obs"][0].copy(), np.float32(1.0))
        return dm_env.transition(reward, obs[0].copy(), np.float32(1.0))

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


def dm_env_view(task: str = "discovery", **kwargs: Any) -> SwarmDmEnv:
    """A ``dm_env.Environment`` of one world of ``task`` (kwargs as in ``make_env``)."""
    return SwarmDmEnv(task, **kwargs)
