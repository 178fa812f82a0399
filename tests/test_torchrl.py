"""The TorchRL env: VMAS-wrapper key layout, specs, autoreset by mask, seeding."""

import importlib.util
import subprocess
import sys

import numpy as np
import pytest
from helpers import random_actions

pytest.importorskip("torchrl")
import torch  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import swarm_mj  # noqa: E402
from swarm_mj.robots import builtin_robots  # noqa: E402
from swarm_mj.tasks import TASKS  # noqa: E402
from swarm_mj.torchrl import SwarmTorchRLEnv  # noqa: E402

TASK_NAMES = sorted(TASKS)


@pytest.mark.parametrize("robot", builtin_robots())
@pytest.mark.parametrize("task", TASK_NAMES)
def test_check_env_specs_every_task_and_robot(task, robot):
    env = SwarmTorchRLEnv(task, num_envs=3, n_agents=2, robot=robot, seed=0, max_steps=2)
    # max_steps=2 inside a rollout of 3: the autoreset path is checked too
    check_env_specs(env, break_when_any_done="both", seed=1)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_check_env_specs_discrete(task):
    env = SwarmTorchRLEnv(task, num_envs=2, n_agents=3, seed=0, discrete_actions=True)
    check_env_specs(env, seed=0)
    assert env.full_action_spec["agents", "action"].shape == (2, 3)
    assert env.full_action_spec["agents", "action"].dtype == torch.int64


def test_vmas_key_layout():
    env = SwarmTorchRLEnv("flocking", num_envs=4, n_agents=3, seed=0)
    d = env.swarm.obs_dim
    td = env.rollout(2)
    assert td.batch_size == (4, 2)
    assert td["agents", "observation"].shape == (4, 2, 3, d)
    assert td["agents", "action"].shape == (4, 2, 3, 2)
    assert td["next", "agents", "reward"].shape == (4, 2, 3, 1)
    for key in ("done", "terminated", "truncated"):
        assert td["next", key].shape == (4, 2, 1) and td["next", key].dtype == torch.bool
    assert set(env.done_keys) == {"done", "terminated", "truncated"}
    assert env.reset_keys == ["_reset"]
    assert env.group_map == {"agents": ["agent_0", "agent_1", "agent_2"]}
    # every named reward term per agent under info, summing to the shared reward
    info = td["next", "agents", "info"]
    assert set(info.keys()) == set(env.term_names) and env.term_names
    total = sum(info[t] for t in env.term_names)
    torch.testing.assert_close(total, td["next", "agents", "reward"])


@pytest.mark.parametrize("task", TASK_NAMES)
def test_trajectory_is_the_batched_env_with_final_obs_and_one_reset(task):
    """Through step_and_maybe_reset, the data are exactly SwarmEnv's: at an episode's end
    ("next") the final observation, then the new episode's first, with no second reset
    (the generator advances exactly as in SwarmEnv)."""
    n_steps, kwargs = 9, dict(num_envs=3, n_agents=3, seed=4, max_steps=4)
    ref = swarm_mj.make_env(task, **kwargs)
    env = SwarmTorchRLEnv(task, **kwargs)
    rng = np.random.default_rng(0)
    obs_ref, _ = ref.reset()
    td = env.reset()
    ends = 0
    for _ in range(n_steps):
        np.testing.assert_array_equal(td["agents", "observation"].numpy(), obs_ref)
        action = random_actions(ref, rng)
        td["agents", "action"] = torch.as_tensor(action)
        step_td, td = env.step_and_maybe_reset(td)
        obs_ref, rew, term, trunc, info = ref.step(action)
        done = term | trunc
        last = np.where(done[:, None, None], info["final_obs"], obs_ref)
        np.testing.assert_array_equal(step_td["next", "agents", "observation"].numpy(), last)
        np.testing.assert_array_equal(step_td["next", "agents", "reward"].numpy()[..., 0], rew)
        np.testing.assert_array_equal(step_td["next", "terminated"].numpy()[:, 0], term)
        np.testing.assert_array_equal(step_td["next", "truncated"].numpy()[:, 0], trunc)
        ends += int(done.any())
    assert ends >= 2
    np.testing.assert_array_equal(td["agents", "observation"].numpy(), obs_ref)


def test_partial_reset_of_a_running_world():
    env = SwarmTorchRLEnv("discovery", num_envs=2, n_agents=2, seed=0, max_steps=3)
    td = env.reset()
    td = env.rand_step(td)["next"]
    before = td["agents", "observation"].clone()
    td["_reset"] = torch.tensor([[True], [False]])
    td = env.reset(td)
    after = td["agents", "observation"]
    assert not torch.equal(after[0], before[0])  # world 0 started over
    torch.testing.assert_close(after[1], before[1])  # world 1 ran on
    dones = []
    for _ in range(2):
        td = env.rand_step(td)["next"]
        dones.append(td["done"][:, 0].tolist())
    # world 1 ends at its third step; world 0, restarted, runs on
    assert dones == [[False, False], [False, True]]


def test_seeding():
    def first_obs(env, seed):
        env.set_seed(seed)
        return env.reset()["agents", "observation"]

    env = SwarmTorchRLEnv("pursuit", num_envs=2, n_agents=3, seed=0)
    a, b, c = first_obs(env, 7), first_obs(env, 7), first_obs(env, 8)
    torch.testing.assert_close(a, b)
    assert not torch.equal(a, c)
    # the constructor's seed gives the batched env's own first episode
    ref, _ = swarm_mj.make_env("pursuit", num_envs=2, n_agents=3, seed=5).reset()
    env = SwarmTorchRLEnv("pursuit", num_envs=2, n_agents=3, seed=5)
    np.testing.assert_array_equal(env.reset()["agents", "observation"].numpy(), ref)


def test_without_torchrl_a_user_error_names_the_extra():
    code = (
        "import sys; sys.modules['torchrl'] = None\n"
        "from swarm_mj.errors import UserError\n"
        "try:\n"
        "    import swarm_mj.torchrl\n"
        "except UserError as e:\n"
        "    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "pip install -e '.[torchrl]'" in out.stdout


HAVE_WARP = all(
    importlib.util.find_spec(m) for m in ("warp", "mujoco_warp")
)  # the device-resident view below


WARP_CASES = [(task, None) for task in TASK_NAMES] + [
    ("discovery", {"disc": 2, "diffdrive": 1}),
    ("transport", {"disc": 2, "diffdrive": 1}),
]
"""Every task on one kind, and mixed teams (one group per kind)."""


@pytest.mark.skipif(not HAVE_WARP, reason="the warp extra is not installed")
@pytest.mark.parametrize(("task", "robots"), WARP_CASES)
def test_on_warp_the_view_steps_the_device_env(task, robots):
    """``backend="warp"``: the tensordicts come from ``DeviceEnv`` (every tensor on the Warp
    device, here its CPU device): specs hold, and the data are the DeviceEnv's own, the final
    observation at an episode's end, then the new episode's first."""
    from swarm_mj.device_env import DeviceEnv

    team = {"robots": robots} if robots else {"n_agents": 3}
    kwargs = dict(num_envs=3, seed=4, max_steps=4, backend="warp", **team)
    env = SwarmTorchRLEnv(task, **kwargs)
    assert isinstance(env.device_env, DeviceEnv)
    check_env_specs(env, break_when_any_done="both", seed=1)
    ref = DeviceEnv(swarm_mj.make_env(task, device="cpu", **kwargs))
    keys = list(env.group_map)
    groups = dict(zip(keys, ref.groups.values(), strict=True))  # view key -> agents
    env.set_seed(2)
    td = env.reset()
    obs_ref, _ = ref.reset(seed=2)

    def by_key(obs):  # the reference's observation under the view's group keys
        return dict(zip(keys, obs.values(), strict=True)) if robots else {keys[0]: obs}

    g = torch.Generator().manual_seed(0)
    ends = 0
    for _ in range(9):
        for key, want in by_key(obs_ref).items():
            assert torch.equal(td[key, "observation"], want)
        action = {k: torch.rand((3, len(idx), 2), generator=g) * 2 - 1 for k, idx in groups.items()}
        for key, a in action.items():
            td[key, "action"] = a
        step_td, td = env.step_and_maybe_reset(td)
        obs_ref, rew, term, trunc, info = ref.step(
            dict(zip(ref.groups, action.values(), strict=True)) if robots else action[keys[0]]
        )
        done = term | trunc
        final = by_key(info["final_obs"])
        for key, now in by_key(obs_ref).items():
            last = final[key].where(done[:, None, None], now)
            assert torch.equal(step_td["next", key, "observation"], last)
            agents = torch.as_tensor(groups[key])
            assert torch.equal(step_td["next", key, "reward"][..., 0], rew[:, agents])
        assert torch.equal(step_td["next", "truncated"][:, 0], trunc)
        ends += int(done.any())
    assert ends >= 2
