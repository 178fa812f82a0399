"""Gymnasium registration: make_vec for every task, per-world single spaces."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from helpers import random_actions

import swarm_mj
from swarm_mj.errors import UserError
from swarm_mj.gym_register import env_id
from swarm_mj.tasks import TASKS

TASK_NAMES = sorted(TASKS)


def test_ids_carry_each_tasks_version():
    assert env_id("discovery") == "swarm_mj/Discovery-v1"
    for task, cls in TASKS.items():
        assert env_id(task).endswith("-v" + cls.version.rsplit("-v", 1)[1])
        assert env_id(task) in gym.registry


@pytest.mark.parametrize("task", TASK_NAMES)
def test_make_vec_gives_the_batched_env(task):
    envs = gym.make_vec(env_id(task), num_envs=3, n_agents=2, seed=0, max_steps=4)
    assert isinstance(envs, swarm_mj.SwarmEnv)
    assert envs.num_envs == 3 and envs.n_agents == 2 and envs.config.task == task
    assert envs.config.max_steps == 4
    assert envs.spec.id == env_id(task) and envs.unwrapped is envs
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    # same seed, same trajectory as make_env
    ref = swarm_mj.make_env(task, num_envs=3, n_agents=2, seed=0, max_steps=4)
    np.testing.assert_array_equal(envs.reset()[0], ref.reset()[0])
    rng = np.random.default_rng(0)
    for _ in range(5):
        action = random_actions(ref, rng)
        np.testing.assert_array_equal(envs.step(action)[0], ref.step(action)[0])


@pytest.mark.parametrize("discrete", [False, True])
def test_single_spaces_are_one_world_and_agent_spaces_unchanged(discrete):
    env = swarm_mj.make_env("pursuit", num_envs=2, n_agents=3, seed=0, discrete_actions=discrete)
    d = env.obs_dim
    # the documented per-agent spaces stay as they are
    assert env.observation_space.shape == (d,)
    if discrete:
        assert env.action_space == gym.spaces.Discrete(5)
        assert env.single_action_space == gym.spaces.MultiDiscrete([5, 5, 5])
    else:
        assert env.action_space.shape == (2,)
        assert env.single_action_space.shape == (3, 2)
        np.testing.assert_array_equal(env.single_action_space.low[1], env.action_space.low)
    assert env.single_observation_space.shape == (3, d)
    np.testing.assert_array_equal(env.single_observation_space.high[2], env.observation_space.high)
    assert env.single_observation_space is env.single_observation_space  # one object
    obs, _ = env.reset()
    rng = np.random.default_rng(1)
    for _ in range(3):
        assert all(env.single_observation_space.contains(world) for world in obs)
        action = random_actions(env, rng)
        assert all(env.single_action_space.contains(world) for world in action)
        obs = env.step(action)[0]


def test_single_env_make_points_to_make_vec():
    with pytest.raises(UserError, match="make_vec"):
        gym.make("swarm_mj/Discovery-v1")


def test_import_registers_the_tasks_without_the_optional_libraries():
    code = (
        "import sys, gymnasium, swarm_mj\n"
        "assert 'swarm_mj/Pursuit-v1' in gymnasium.registry\n"
        "print(sorted({'torchrl', 'tensordict', 'benchmarl', 'dm_env'} & set(sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_former_pursuit_versions_stay_registered_with_their_rules():
    assert env_id("pursuit") == "swarm_mj/Pursuit-v6"
    rules = {
        1: (1.0, 0.6, 0.2, 0.0),
        2: (1.0, 0.6, 0.2, 0.0),
        3: (0.75, 0.6, 0.2, 0.0),
        4: (0.75, 0.4, 0.2, 0.0),
        5: (0.75, 0.4, 0.25, 0.0),
        6: (0.75, 0.4, 0.25, 1.0),
    }
    for version, (flee_force, sense, catch, approach) in rules.items():
        env = gym.make_vec(f"swarm_mj/Pursuit-v{version}", num_envs=1, seed=0)
        assert env.task.config.flee_force == flee_force
        assert env.task.config.evader_sense_radius == sense
        assert env.task.config.catch_radius == catch
        assert env.task.config.approach_weight == approach


def test_transport_former_versions_stay_registered_with_their_rules():
    assert env_id("transport") == "swarm_mj/Transport-v4"
    rules = {
        1: (0.0, 0.0, 1.7),
        2: (0.25, 0.0, 1.7),
        3: (0.25, 0.0015, 1.7),
        4: (0.25, 0.0015, 1.5),
    }
    for version, (approach, push, strength) in rules.items():  # (approach, push, strength)
        env = gym.make_vec(f"swarm_mj/Transport-v{version}", num_envs=1, seed=0)
        assert env.task.config.approach_weight == approach
        assert env.task.config.push_weight == push
        assert env.task.config.strength == strength
