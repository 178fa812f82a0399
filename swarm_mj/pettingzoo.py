"""A PettingZoo ``ParallelEnv`` view of one world of the batched env."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from swarm_mj.env import SwarmEnv, make_env
from swarm_mj.errors import UserError

try:
    from pettingzoo import ParallelEnv
except ImportError as err:  # optional: the batched env needs no PettingZoo
    raise ImportError(
        "swarm_mj.parallel_env needs PettingZoo, an optional dependency: "
        "pip install 'pettingzoo>=1.25' (or the package's dev extra)"
    ) from err


class AgentActionError(UserError):
    """An action dict with unknown or missing agents, or given after the episode ended."""


class SwarmParallelEnv(ParallelEnv):
    """One world, agents ``agent_0 .. agent_{N-1}``; rewards are the shared global reward.

    When the episode ends, ``agents`` empties (PettingZoo's convention) and the next call
    must be ``reset``; the batched env's own autoreset is hidden. In a mixed team each agent
    has its own kind's spaces (PettingZoo's per-agent spaces: a disc 18 numbers, a
    diffdrive 20, nothing padded); ``groups`` maps each kind to its agents' names.
    """

    metadata = {"name": "swarm_mj", "render_modes": []}

    def __init__(self, task: str = "discovery", **kwargs: Any):
        kwargs.pop("num_envs", None)
        self.env: SwarmEnv = make_env(task, num_envs=1, **kwargs)
        self.possible_agents = [f"agent_{k}" for k in range(self.env.n_agents)]
        self.agents: list[str] = []
        self.render_mode = None
        # the same space objects on every call, as the API requires
        kind = {int(k): g for g, idx in self.env.groups.items() for k in idx}
        obs_spaces, act_spaces = self.env.group_observation_spaces, self.env.group_action_spaces
        self._obs_spaces = {a: obs_spaces[kind[k]] for k, a in enumerate(self.possible_agents)}
        self._act_spaces = {a: act_spaces[kind[k]] for k, a in enumerate(self.possible_agents)}
        self.groups = {
            g: [self.possible_agents[k] for k in idx] for g, idx in self.env.groups.items()
        }
        """Group (robot kind) -> its agents' names."""

    def observation_space(self, agent: str):
        return self._obs_spaces[agent]

    def action_space(self, agent: str):
        return self._act_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, _ = self.env.reset(seed=seed)
        self.agents = list(self.possible_agents)
        return self._split(_first_world(obs)), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise AgentActionError("no live agents: call reset() to start an episode")
        unknown = sorted(set(actions) - set(self.agents), key=str)
        if unknown:
            raise AgentActionError(
                f"actions for agents that do not exist: {unknown}; the agents are "
                f"{self.agents[0]} .. {self.agents[-1]}"
            )
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise AgentActionError(f"no action for {missing}; give one action per live agent")
        for agent in self.possible_agents:
            self._check_action(agent, actions[agent])
        batch: np.ndarray | dict[str, np.ndarray]
        if self.env.mixed:
            batch = self._group_batch(actions)
        elif self.env.config.discrete_actions:
            batch = np.array([[int(actions[a]) for a in self.possible_agents]])
        else:
            batch = np.stack([np.asarray(actions[a], np.float32) for a in self.possible_agents])
            batch = batch[None]
        obs, rewards, terminated, truncated, info = self.env.step(batch)
        done = bool(terminated[0] or truncated[0])
        if done:
            obs = info["final_obs"]
        terms = {k: float(v[0]) for k, v in info["reward_terms"].items()}
        out_obs = self._split(_first_world(obs))
        out_rew = {a: float(rewards[0, k]) for k, a in enumerate(self.possible_agents)}
        out_term = {a: bool(terminated[0]) for a in self.possible_agents}
        out_trunc = {a: bool(truncated[0]) for a in self.possible_agents}
        out_info = {a: {"reward_terms": terms} for a in self.possible_agents}
        if done:
            self.agents = []
        return out_obs, out_rew, out_term, out_trunc, out_info

    def _check_action(self, agent: str, action: Any) -> None:
        """Refuse an action its agent's space cannot take, naming the agent, what was given
        and the valid shape (the batch would otherwise fail with numpy's words)."""
        space = self._act_spaces[agent]
        try:
            value = np.asarray(action)
        except Exception:  # a ragged list, an object numpy cannot hold
            value = None
        if isinstance(space, gym.spaces.Discrete):
            integer = value is not None and value.shape == () and value.dtype.kind in "iu"
            if value is None or not integer or not 0 <= int(value) < space.n:
                raise AgentActionError(
                    f"action of {agent} is {action!r}; its space takes one integer in "
                    f"[0, {space.n - 1}]"
                )
            return
        assert isinstance(space, gym.spaces.Box)  # the env's action spaces: Discrete or Box
        if value is None or value.shape != space.shape or value.dtype.kind not in "iuf":
            given = "not an array" if value is None else f"shape {value.shape} ({value.dtype})"
            raise AgentActionError(
                f"action of {agent} has {given}; its space takes a float array of shape "
                f"{space.shape}, in [{space.low.min():g}, {space.high.max():g}]"
            )

    def _split(self, obs: np.ndarray | dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if isinstance(obs, dict):  # a mixed team: one array per group
            return {
                a: obs[g][j].copy() for g, names in self.groups.items() for j, a in enumerate(names)
            }
        return {a: obs[k].copy() for k, a in enumerate(self.possible_agents)}

    def _group_batch(self, actions: dict[str, Any]) -> dict[str, np.ndarray]:
        """A mixed team's per-agent actions -> the batched env's group -> [1, n, ...]."""
        discrete = self.env.config.discrete_actions
        out = {}
        for group, names in self.groups.items():
            if discrete:
                out[group] = np.array([[int(actions[a]) for a in names]])
            else:
                out[group] = np.stack([np.asarray(actions[a], np.float32) for a in names])[None]
        return out

    def close(self) -> None:
        self.env.close()


def parallel_env(task: str = "discovery", **kwargs: Any) -> SwarmParallelEnv:
    """A PettingZoo ParallelEnv of one world of ``task`` (kwargs as in ``make_env``)."""
    return SwarmParallelEnv(task, **kwargs)


def _first_world(obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray | dict[str, np.ndarray]:
    """World 0 of a batched observation, or of each group's (a mixed team)."""
    if isinstance(obs, dict):
        return {g: o[0] for g, o in obs.items()}
    return obs[0]
