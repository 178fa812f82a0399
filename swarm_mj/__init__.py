"""swarm-mj: a MuJoCo physical swarm testbed for multi-agent RL."""

import os

__version__ = "0.1.0"

# mujoco fixes its GL backend at import: on a machine without a display, render headless
# through EGL unless the user chose otherwise.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

from swarm_mj.env import SwarmEnv, make_env  # noqa: E402
from swarm_mj.pettingzoo import parallel_env  # noqa: E402

__all__ = ["SwarmEnv", "make_env", "parallel_env", "__version__"]
