"""Small helpers the env tests share."""

import numpy as np


def random_actions(env, rng):
    """Uniform random actions of the env's action space, batched."""
    if env.config.discrete_actions:
        return rng.integers(0, env.action_space.n, size=(env.num_envs, env.n_agents))
    low, high = env.action_space.low, env.action_space.high
    return rng.uniform(low, high, size=(env.num_envs, env.n_agents, env.act_dim)).astype(np.float32)


def place_agents(env, positions, world=0):
    """Put world ``world``'s robots at ``positions`` [N, 2], at rest."""
    sim = env.sim
    sim.qpos[world, sim.agent_qpos.reshape(-1)] = np.asarray(positions, float).reshape(-1)
    sim.qvel[world, sim.agent_dof.reshape(-1)] = 0.0


def zero_actions(env):
    return np.zeros((env.num_envs, env.n_agents, env.act_dim), np.float32)


def gpu_mirrors(monkeypatch):
    """Hold every Warp env made from now on to a GPU's host-mirror rules on the CPU device:
    its host arrays are copied to and from the device at each host step, and a host read
    while device-resident steps have left them behind is refused (``WarpSim._push``), as
    on a GPU, where nothing shares memory. On the CPU device the copies are of the same
    memory, so every result stays the same; only a missing ``pull_host`` shows."""
    from swarm_mj import warp_sim

    made = warp_sim.WarpSim.__init__

    def init(self, *args, **kwargs):
        made(self, *args, **kwargs)
        self.on_host = False

    monkeypatch.setattr(warp_sim.WarpSim, "__init__", init)
