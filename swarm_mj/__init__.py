"""swarm-mj: a MuJoCo physical swarm testbed for multi-agent RL."""

import os

__version__ = "0.1.0"

# mujoco fixes its GL backend at import: on a machine without a display, render headless
# through EGL unless the user chose otherwise.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

from swarm_mj.errors import command_imports  # noqa: E402

# the seconds of imports below (mujoco, gymnasium): a Ctrl-C in them is never lost (Python
# drops one that lands in an import's callback) and stops a starting command with one line
with command_imports():
    from swarm_mj.env import SwarmEnv, make_env
    from swarm_mj.gym_register import register_envs

    register_envs()  # gymnasium.make_vec("swarm_mj/Discovery-v1", num_envs=...)


def __getattr__(name: str):
    """``swarm_mj.parallel_env`` on first use: pettingzoo is an optional dependency, so a
    plain ``pip install .`` still gives ``import swarm_mj`` and ``make_env``."""
    if name == "parallel_env":
        from swarm_mj.pettingzoo import parallel_env

        return parallel_env
    if name == "dm_env_view":  # dm-env is optional too
        from swarm_mj.dm_env import dm_env_view

        return dm_env_view
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["SwarmEnv", "make_env", "parallel_env", "dm_env_view", "__version__"]
