"""Physics: contacts hold, the lidar measures, full force gives the stated top speed."""

import numpy as np
import pytest
from helpers import place_agents, zero_actions

import swarm_mj
from swarm_mj.scene import ARENA_HALF

# Soft contacts: under full force with several robots piling up, MuJoCo's contacts at a
# 0.02 s timestep give way by up to about 2 cm (measured). The bounds below allow 3 cm:
# far from "passing through", which would mean overlap of a whole radius or more.
PENETRATION = 0.03


@pytest.mark.parametrize("task", ["flocking", "pursuit", "discovery"])
def test_robots_stay_apart_and_inside_under_full_random_forces(task):
    n = 8
    env = swarm_mj.make_env(task, num_envs=16, n_agents=n, seed=1, max_steps=10_000)
    env.reset()
    r = env.robot.radius
    rng = np.random.default_rng(0)
    min_gap, max_coord, min_obstacle_gap = np.inf, 0.0, np.inf
    for t in range(2500):
        if t % 20 == 0:  # full force, held for 2 s, so robots pile into walls and each other
            actions = np.sign(rng.uniform(-1, 1, (16, n, 2))).astype(np.float32)
        env.step(actions)
        pos = env.agent_positions()
        gap = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1) + np.eye(n) * 9
        min_gap = min(min_gap, gap.min())
        max_coord = max(max_coord, np.abs(pos).max())
        if env.scene.props.n_obstacles:
            obstacles = env.sim.mocap_pos[:, env.sim.obstacle_mocap, :2]
            d = np.linalg.norm(pos[:, :, None] - obstacles[:, None], axis=-1)
            min_obstacle_gap = min(min_obstacle_gap, d.min() - env.scene.props.obstacle_radius)
    assert min_gap > 2 * r - PENETRATION
    assert max_coord < ARENA_HALF - r + PENETRATION
    if env.scene.props.n_obstacles:
        assert min_obstacle_gap > r - PENETRATION


def test_full_force_gives_terminal_speed():
    env = swarm_mj.make_env("discovery", num_envs=1, n_agents=1, seed=0, max_steps=100)
    env.reset()
    place_agents(env, [[-0.9, -0.9]])
    for _ in range(30):  # 3 s: the time constant m / damping is 0.4 s
        obs, *_ = env.step(np.ones((1, 1, 2), np.float32))
    np.testing.assert_allclose(obs[0, 0, 2:4], [0.4, 0.4], atol=0.002)
    assert env.top_speed == pytest.approx(0.4)


def _lidar_env(**kw):
    env = swarm_mj.make_env("discovery", num_envs=1, n_agents=2, seed=0, **kw)
    env.reset()
    return env


def test_lidar_reads_wall_distance():
    env = _lidar_env(lidar_sees=("walls",))
    place_agents(env, [[0.8, 0.0], [-0.5, -0.5]])
    obs, *_ = env.step(zero_actions(env))
    lidar = obs[0, 0, env.obs_fields["lidar"]]
    assert lidar[0] == pytest.approx(0.2, abs=1e-3)  # ray 0 points along +x to x = 1
    assert lidar[6] == pytest.approx(0.35)  # -x: nothing within range


def test_lidar_reads_target_distance_and_ignores_robots():
    env = _lidar_env(n_targets=1)
    env.sim.mocap_pos[0, env.sim.target_mocap[0], :2] = [0.3, 0.0]
    # robot 1 sits between robot 0 and the target along +y: it must not be seen
    place_agents(env, [[0.0, 0.0], [0.0, 0.12]])
    obs, *_ = env.step(zero_actions(env))
    lidar = obs[0, 0, env.obs_fields["lidar"]]
    assert lidar[0] == pytest.approx(0.3 - 0.05, abs=1e-3)
    assert lidar[3] == pytest.approx(0.35)  # +y: only a teammate there
    # a target at a ray's diagonal: ray 1 is at 30 degrees
    angle = np.pi / 6
    env.sim.mocap_pos[0, env.sim.target_mocap[0], :2] = 0.25 * np.array(
        [np.cos(angle), np.sin(angle)]
    )
    obs, *_ = env.step(zero_actions(env))
    assert obs[0, 0, 7] == pytest.approx(0.2, abs=1e-3)


def test_lidar_out_of_range_reads_range():
    env = _lidar_env(n_targets=1)
    env.sim.mocap_pos[0, env.sim.target_mocap[0], :2] = [0.5, 0.0]
    place_agents(env, [[0.0, 0.0], [-0.5, -0.5]])
    obs, *_ = env.step(zero_actions(env))
    assert obs[0, 0, 6] == pytest.approx(0.35)
