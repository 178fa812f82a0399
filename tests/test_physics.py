"""Physics: contacts hold, the lidar measures, full force gives the stated top speed."""

import numpy as np
import pytest
from helpers import place_agents, zero_actions

import swarm_mj
from swarm_mj.robots import builtin_robots, load_robot
from swarm_mj.scene import ARENA_HALF

# Soft contacts: under full force with several robots piling up, MuJoCo's contacts at a
# 0.02 s timestep give way by up to about 2 cm (measured). The bounds below allow 3 cm:
# far from "passing through", which would mean overlap of a whole radius or more.
PENETRATION = 0.03
# Half the narrowest width of a robot: the closest two robots (or a robot and a wall) can
# touch. The square's faces are 0.04 from its centre, though its corners reach 0.0566.
INNER_RADIUS = {"square": 0.04}


@pytest.mark.parametrize("robot", builtin_robots())
@pytest.mark.parametrize("task", ["flocking", "pursuit", "discovery"])
def test_robots_stay_apart_and_inside_under_full_random_forces(task, robot):
    n = 8
    env = swarm_mj.make_env(task, num_envs=16, n_agents=n, seed=1, max_steps=10_000, robot=robot)
    env.reset()
    r = INNER_RADIUS.get(robot, env.robot.radius)
    rng = np.random.default_rng(0)
    min_gap, max_coord, min_obstacle_gap = np.inf, 0.0, np.inf
    for t in range(2000):
        if t % 20 == 0:  # full force, held for 2 s, so robots pile into walls and each other
            actions = np.sign(rng.uniform(-1, 1, (16, n, 2))).astype(np.float32)
        _, _, _, _, info = env.step(actions)
        assert not info["diverged"].any()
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


HOLONOMIC = [r for r in builtin_robots() if load_robot(r).holonomic]


@pytest.mark.parametrize("robot", HOLONOMIC)
def test_full_force_gives_terminal_speed(robot):
    env = swarm_mj.make_env("discovery", num_envs=1, n_agents=1, seed=0, robot=robot)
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


def _body_frame_velocity(env):
    """[W, N] forward and lateral speed of each robot in its own frame."""
    vel, yaw = env.sim.agent_vel(), env.sim.agent_yaw()
    forward = vel[..., 0] * np.cos(yaw) + vel[..., 1] * np.sin(yaw)
    lateral = -vel[..., 0] * np.sin(yaw) + vel[..., 1] * np.cos(yaw)
    return forward, lateral


# The diffdrive's wheels roll with friction: under full wheel commands its lateral speed
# in its own frame stays below LATERAL_BOUND, 10% of its top speed. Measured: 1e-16 m/s
# driving straight, 0.013 m/s spinning on the spot at 7.5 rad/s (soft-contact creep moves
# the centre of rotation by under 2 mm), 0.028 m/s at the switch from a spin to straight.
LATERAL_BOUND = 0.04


def test_diffdrive_cannot_move_sideways():
    env = swarm_mj.make_env("discovery", robot="diffdrive", num_envs=8, n_agents=1, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    worst, fastest = 0.0, 0.0
    for t in range(120):
        if t % 15 == 0:  # full commands: straight, spins and arcs, in every world
            actions = np.sign(rng.uniform(-1, 1, (8, 1, 2))).astype(np.float32)
        env.step(actions)
        forward, lateral = _body_frame_velocity(env)
        # robots near a wall are left out: a wall contact may push them sideways
        clear = (np.abs(env.agent_positions()) < 1.0 - 2.5 * env.robot.radius).all(axis=-1)
        worst = max(worst, np.abs(np.where(clear, lateral, 0.0)).max())
        fastest = max(fastest, np.abs(forward).max())
    assert worst < LATERAL_BOUND
    assert fastest > 0.3  # it does drive


def test_diffdrive_turns_by_wheel_speed_difference():
    env = swarm_mj.make_env("discovery", robot="diffdrive", num_envs=1, n_agents=1, seed=0)
    env.reset()
    place_agents(env, [[0.0, 0.0]])
    yaw = env.scene.model.joint("agent_0/yaw").qposadr[0]
    env.sim.qpos[0, yaw] = 0.0
    for _ in range(10):
        env.step(np.array([[[1.0, 1.0]]], np.float32))
    assert abs(env.sim.qvel[0, env.scene.model.joint("agent_0/yaw").dofadr[0]]) < 1e-6
    forward, _ = _body_frame_velocity(env)
    assert forward[0, 0] > 0.3
    for command, sign in (([0.2, 1.0], 1), ([1.0, 0.2], -1)):  # right faster: turn left
        env.reset()
        place_agents(env, [[0.0, 0.0]])
        env.sim.qpos[0, yaw] = 0.0
        for _ in range(10):
            env.step(np.array([[command]], np.float32))
        assert sign * env.sim.agent_yaw()[0, 0] > 0.3
