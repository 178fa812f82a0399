"""The trainer, its experiments and benchmarks (``python -m training.MODULE``)."""

from swarm_mj.errors import command_imports  # imports swarm_mj: mujoco, gymnasium

# torch's second or so of imports, under the same guard as swarm_mj's: ``python -m training.X``
# stopped by a Ctrl-C while it starts is one line and exit 130, not a traceback
with command_imports():
    import torch  # noqa: F401
