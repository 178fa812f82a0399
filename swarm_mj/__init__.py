"""swarm-mj: a MuJoCo physical swarm testbed for multi-agent RL."""

__version__ = "0.1.0"

from swarm_mj.env import SwarmEnv, make_env  # noqa: E402
from swarm_mj.pettingzoo import parallel_env  # noqa: E402

__all__ = ["SwarmEnv", "make_env", "parallel_env", "__version__"]
