"""The trainer, its experiments and benchmarks (``python -m training.MODULE``)."""

from swarm_mj.errors import end_a_starting_command_on_ctrl_c

# ``python -m training.X`` imports torch before swarm_mj: a Ctrl-C then is one line and 130
end_a_starting_command_on_ctrl_c()
