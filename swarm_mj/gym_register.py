"""Gymnasium registration: every task as a vector env, ``swarm_mj/<Task>-v<N>``.

``import swarm_mj`` registers them; then::

    envs = gymnasium.make_vec("swarm_mj/Discovery-v1", num_envs=16, n_agents=4, seed=0)

gives the batched ``SwarmEnv`` itself (``make_env`` keywords pass through). The version is
the task's own (``discovery-v1`` in its docstring's version history). Only ``make_vec``
works (``gymnasium.make`` says so): one world holds several agents, which no single-agent
``gymnasium.Env`` can be; for one world use ``swarm_mj.parallel_env`` (PettingZoo).
A ``SwarmEnv`` keeps its per-agent ``observation_space`` / ``action_space`` and adds
per-world ``single_observation_space`` / ``single_action_space`` (``[n_agents, ...]``); its
arrays are ``[num_envs, n_agents, ...]``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from swarm_mj.env import SwarmEnv, make_env
from swarm_mj.errors import UserError
from swarm_mj.tasks import TASKS

NAMESPACE = "swarm_mj"


def env_id(task: str) -> str:
    """The Gymnasium id of ``task``: ``swarm_mj/Discovery-v1`` for ``discovery``."""
    cls = TASKS[task]
    return f"{NAMESPACE}/{cls.__name__}-v{cls.version.rsplit('-v', 1)[1]}"


def make_vec_env(num_envs: int = 1, *, task: str, **kwargs: Any) -> SwarmEnv:
    """Gymnasium's ``vector_entry_point``: ``make_env(task, num_envs=..., **kwargs)``."""
    return make_env(task, num_envs=num_envs, **kwargs)


def no_single_env(task: str, **kwargs: Any):
    """Gymnasium's ``entry_point``: refuse ``gymnasium.make`` with the two ways that work."""
    raise UserError(
        f"{env_id(task)} is a batch of multi-agent worlds, which no single-agent "
        f"gymnasium.Env can be: use gymnasium.make_vec({env_id(task)!r}, num_envs=...) or, "
        f"for one world, swarm_mj.parallel_env({task!r}) (PettingZoo)"
    )


def register_envs() -> None:
    """Register every task (idempotent), and its former versions under their own ids with
    the config overrides that give their rules (``swarm_mj/Pursuit-v1``: flee force 1)."""
    for task in sorted(TASKS):
        ids: dict[str, dict[str, Any]] = {env_id(task): {}}
        stem = env_id(task).rsplit("-v", 1)[0]
        ids.update({f"{stem}-v{n}": rules for n, rules in TASKS[task].former_versions.items()})
        for gym_id, rules in ids.items():
            if gym_id not in gym.registry:
                gym.register(
                    gym_id,
                    entry_point=f"{__name__}:no_single_env",
                    vector_entry_point=f"{__name__}:make_vec_env",
                    kwargs={"task": task, **rules},
                )
