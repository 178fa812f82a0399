"""Contract tests over every task (design.md convention 8)."""

from pathlib import Path

import numpy as np
import pytest
from helpers import place_agents, random_actions

import swarm_mj
from swarm_mj.robots import builtin_robots
from swarm_mj.tasks import TASKS

TASK_NAMES = sorted(TASKS)
ROBOTS = builtin_robots()
EXTRA_OBS = {"diffdrive": 2}  # robots that append proprioception (heading)


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("task", TASK_NAMES)
def test_shapes_dtypes_spaces_and_finite(task, robot):
    env = swarm_mj.make_env(task, num_envs=3, seed=0, max_steps=20, robot=robot)
    obs, info = env.reset()
    d = 18 + EXTRA_OBS.get(robot, 0) + sum(TASKS[task].extra_fields.values())
    assert obs.shape == (3, 4, d) and obs.dtype == np.float32
    assert env.obs_dim == d and env.act_dim == 2
    rng = np.random.default_rng(0)
    for _ in range(45):  # crosses two episode ends
        obs, rew, term, trunc, info = env.step(random_actions(env, rng))
        assert not info["diverged"].any()
        assert obs.shape == (3, 4, d) and obs.dtype == np.float32
        assert rew.shape == (3, 4) and rew.dtype == np.float32
        assert term.shape == (3,) and trunc.shape == (3,) and term.dtype == bool
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        for agent_obs in obs.reshape(-1, d):
            assert env.observation_space.contains(agent_obs)
        # the global reward is shared by every agent and is the sum of the named terms
        assert (rew == rew[:, :1]).all()
        total = sum(info["reward_terms"].values())
        np.testing.assert_allclose(rew[:, 0], total, rtol=1e-6, atol=1e-6)
        assert info["final_obs"].shape == obs.shape


@pytest.mark.parametrize("task", TASK_NAMES)
def test_observation_layout_fields(task):
    env = swarm_mj.make_env(task, num_envs=2, seed=1)
    obs, _ = env.reset()
    f = env.obs_fields
    np.testing.assert_array_equal(obs[..., f["pos"]], env.agent_positions().astype(np.float32))
    assert (obs[..., f["vel"]] == 0).all()  # at rest after reset
    lidar = obs[..., f["lidar"]]
    assert ((lidar >= 0) & (lidar <= env.config.lidar_range)).all()


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("task", TASK_NAMES)
@pytest.mark.parametrize("num_envs", [1, 64])
def test_same_seed_same_trajectory_bit_for_bit(task, num_envs, robot):
    def rollout():
        env = swarm_mj.make_env(task, num_envs=num_envs, seed=7, max_steps=30, robot=robot)
        obs, _ = env.reset()
        rng = np.random.default_rng(3)
        out = [obs]
        for _ in range(70):
            obs, rew, term, trunc, info = env.step(random_actions(env, rng))
            out += [obs, rew, info["final_obs"]]
        return out

    a, b = rollout(), rollout()
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_different_seeds_differ():
    a = swarm_mj.make_env("discovery", seed=1).reset()[0]
    b = swarm_mj.make_env("discovery", seed=2).reset()[0]
    assert not np.array_equal(a, b)


def test_reset_seed_reproduces():
    env = swarm_mj.make_env("pursuit", num_envs=4, seed=0)
    first = env.reset(seed=11)[0]
    env.step(np.zeros((4, 4, 2), np.float32))
    assert np.array_equal(env.reset(seed=11)[0], first)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_observation_buffers_not_reused(task):
    env = swarm_mj.make_env(task, num_envs=2, seed=0)
    obs0, _ = env.reset()
    kept = obs0.copy()
    obs1, rew1, *_, info1 = env.step(np.ones((2, 4, 2), np.float32))
    kept1 = (obs1.copy(), info1["final_obs"].copy())
    env.step(-np.ones((2, 4, 2), np.float32))
    assert np.array_equal(obs0, kept)
    assert np.array_equal(obs1, kept1[0]) and np.array_equal(info1["final_obs"], kept1[1])
    assert not np.shares_memory(obs0, obs1)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_autoreset_same_step(task):
    env = swarm_mj.make_env(task, num_envs=2, seed=0, max_steps=5)
    env.reset()
    rng = np.random.default_rng(0)
    for t in range(1, 6):
        obs, rew, term, trunc, info = env.step(random_actions(env, rng))
        assert trunc.all() == (t == 5)
    assert env.metadata["autoreset_mode"].name == "SAME_STEP"
    assert info["_final_obs"].all()
    assert (info["episode_length"] == 5).all()
    # the returned obs starts the new episode (at rest); final_obs ended the old one
    assert (obs[..., env.obs_fields["vel"]] == 0).all()
    assert not np.array_equal(obs, info["final_obs"])
    obs2, *_ = env.step(np.zeros((2, 4, 2), np.float32))
    assert (env._step == 1).all()


@pytest.mark.parametrize("n_agents", [1, 2, 5, 10, 32])
def test_any_agent_count_same_obs_dim(n_agents):
    for task in TASK_NAMES:
        if task == "transport" and n_agents > 15:  # its payload's spawn cell: 16 cells in all
            with pytest.raises(swarm_mj.env.ConfigError, match="cannot place"):
                swarm_mj.make_env(task, num_envs=2, n_agents=n_agents, seed=0)
            continue
        env = swarm_mj.make_env(task, num_envs=2, n_agents=n_agents, seed=0)
        obs, _ = env.reset()
        assert obs.shape == (2, n_agents, 18 + sum(TASKS[task].extra_fields.values()))
        obs, *_ = env.step(np.zeros((2, n_agents, 2), np.float32))
        assert np.isfinite(obs).all()


def test_discrete_actions():
    env = swarm_mj.make_env("discovery", num_envs=2, seed=0, discrete_actions=True)
    env.reset()
    assert env.action_space.n == 5
    for w in range(2):
        place_agents(env, [[-0.8, -0.6], [-0.8, -0.2], [-0.8, 0.2], [-0.8, 0.6]], world=w)
    for _ in range(15):
        obs, *_ = env.step(np.full((2, 4), 2))  # +x
    assert (obs[..., 2] > 0.35).all() and (np.abs(obs[..., 3]) < 1e-6).all()
    with pytest.raises(ValueError, match="discrete actions"):
        env.step(np.zeros((2, 4, 2), np.float32))
    with pytest.raises(ValueError, match="0..4"):
        env.step(np.full((2, 4), 5))


@pytest.mark.parametrize("robot", ROBOTS)
def test_pettingzoo_parallel_api(robot):
    from pettingzoo.test import parallel_api_test

    for task in TASK_NAMES:
        env = swarm_mj.parallel_env(task, max_steps=30, seed=0, robot=robot)
        parallel_api_test(env, num_cycles=60)
    parallel_api_test(swarm_mj.parallel_env("discovery", discrete_actions=True), num_cycles=20)


def test_pettingzoo_episode_ends_and_empties_agents():
    env = swarm_mj.parallel_env("flocking", max_steps=3, seed=0)
    obs, infos = env.reset(seed=0)
    assert set(obs) == set(env.possible_agents) == {f"agent_{k}" for k in range(4)}
    for _ in range(3):
        obs, rew, term, trunc, info = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert all(trunc.values()) and env.agents == []
    assert len(set(rew.values())) == 1  # shared reward


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("task", TASK_NAMES)
def test_every_mujoco_element_is_named(task, robot):
    model = swarm_mj.make_env(task, n_agents=3, robot=robot).scene.model
    for kind, count in (
        ("body", model.nbody),
        ("geom", model.ngeom),
        ("site", model.nsite),
        ("actuator", model.nu),
        ("joint", model.njnt),
    ):
        for i in range(1 if kind == "body" else 0, count):
            assert getattr(model, kind)(i).name, f"{kind} {i} unnamed"
    assert model.body("agent_2/base").id > 0
    actuator = swarm_mj.make_env(task, robot=robot).robot.actuators[0]
    assert model.actuator(f"agent_0/{actuator}").id >= 0


def test_registry_matches_task_files():
    folder = Path(swarm_mj.__file__).parent / "tasks"
    shared = {"__init__", "base", "obstacles"}  # modules that hold no task
    files = {p.stem for p in folder.glob("*.py")} - shared
    modules = {cls.__module__.rsplit(".", 1)[1] for cls in TASKS.values()}
    assert files == modules == set(TASKS)
    assert all(cls.version.startswith(name + "-v") for name, cls in TASKS.items())


def test_bad_input_errors():
    with pytest.raises(ValueError, match="unknown task 'nope'.*discovery"):
        swarm_mj.make_env("nope")
    with pytest.raises(TypeError, match="unknown config key.*'n_target'"):
        swarm_mj.make_env("discovery", n_target=3)
    env = swarm_mj.make_env("discovery", num_envs=2, n_agents=3, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((2, 3, 2), np.float32))
    env.reset()
    with pytest.raises(ValueError, match=r"shaped \(2, 3, 2\)"):
        env.step(np.zeros((2, 4, 2), np.float32))
    bad = np.zeros((2, 3, 2), np.float32)
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(bad)


def test_task_config_overrides_apply():
    env = swarm_mj.make_env("discovery", n_targets=3, covering_range=0.3, max_steps=17)
    assert env.scene.model.nmocap == 3
    assert env.task.config.covering_range == 0.3 and env.config.max_steps == 17
    assert env.config_dict()["task"]["n_targets"] == 3


def test_diverged_world_is_reset_and_reported():
    env = swarm_mj.make_env("discovery", num_envs=4, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(3):
        env.step(random_actions(env, rng))
    env.sim.qvel[2, 0] = np.nan
    obs, rew, term, trunc, info = env.step(random_actions(env, rng))
    assert info["diverged"].tolist() == [False, False, True, False]
    assert trunc.tolist() == [False, False, True, False]
    assert np.isfinite(obs).all() and (info["final_obs"][2] == 0).all()
    assert all(np.isfinite(v).all() for v in info["reward_terms"].values())
    assert (env._step == [4, 4, 0, 4]).all()  # only the diverged world restarted


@pytest.mark.parametrize("task", TASK_NAMES)
def test_get_state_set_state_replays_exactly(task):
    env = swarm_mj.make_env(task, num_envs=3, seed=0, max_steps=15)
    env.reset()
    rng = np.random.default_rng(0)
    actions = [random_actions(env, rng) for _ in range(40)]
    for a in actions[:10]:
        env.step(a)
    state = env.get_state()
    first = [env.step(a) for a in actions[10:]]
    other = swarm_mj.make_env(task, num_envs=3, seed=99, max_steps=15)
    other.reset()
    other.set_state(state)
    again = [other.step(a) for a in actions[10:]]
    for x, y in zip(first, again, strict=True):
        assert np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1])
        assert np.array_equal(x[4]["final_obs"], y[4]["final_obs"])
