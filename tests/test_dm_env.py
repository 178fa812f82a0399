"""The dm_env view passes dm_env's own EnvironmentTestMixin, on every task."""

import subprocess
import sys
import unittest

import numpy as np
import pytest

dm_env = pytest.importorskip("dm_env")
test_utils = pytest.importorskip("dm_env.test_utils")

import swarm_mj  # noqa: E402
from swarm_mj.errors import UserError  # noqa: E402
from swarm_mj.tasks import TASKS  # noqa: E402

MAX_STEPS = 5


class _ViewContract(test_utils.EnvironmentTestMixin):
    task = "discovery"
    kwargs: dict = {}

    def make_object_under_test(self):
        return swarm_mj.dm_env_view(
            self.task, n_agents=3, seed=0, max_steps=MAX_STEPS, **self.kwargs
        )

    def make_action_sequence(self):
        # random actions, long enough to cross two episode ends (LAST, then FIRST)
        rng = np.random.default_rng(0)
        spec = self.environment.action_spec()
        for _ in range(2 * MAX_STEPS + 3):
            if np.issubdtype(spec.dtype, np.integer):
                yield rng.integers(spec.minimum, spec.maximum + 1, spec.shape)
            else:
                yield rng.uniform(spec.minimum, spec.maximum, spec.shape).astype(spec.dtype)


# one unittest class per task (and one with discrete actions), as the mixin expects
for _name in sorted(TASKS):
    _cls = type(f"Test{_name.title()}DmEnv", (_ViewContract, unittest.TestCase), {"task": _name})
    globals()[_cls.__name__] = _cls
del _cls, _name  # else pytest collects the last class twice
TestDiscreteDmEnv = type(
    "TestDiscreteDmEnv",
    (_ViewContract, unittest.TestCase),
    {"task": "pursuit", "kwargs": {"discrete_actions": True}},
)


def test_episode_is_the_batched_env_with_final_obs_and_truncation():
    view = swarm_mj.dm_env_view("flocking", n_agents=2, seed=3, max_steps=3)
    ref = swarm_mj.make_env("flocking", n_agents=2, seed=3, max_steps=3)
    obs_ref, _ = ref.reset()
    first = view.reset()
    np.testing.assert_array_equal(first.observation, obs_ref[0])
    actions = np.random.default_rng(0).uniform(-1, 1, (3, 2, 2)).astype(np.float32)
    for t, action in enumerate(actions):
        step = view.step(action)
        obs_ref, rew, _, trunc, info = ref.step(action[None])
        assert step.reward == rew[0, 0] and step.reward.dtype == np.float32
        assert step.discount == 1.0
        if t < 2:
            assert step.mid()
            np.testing.assert_array_equal(step.observation, obs_ref[0])
    assert step.last() and trunc[0]
    np.testing.assert_array_equal(step.observation, info["final_obs"][0])
    # the new episode the batched env already started, not a second reset
    after = view.step(actions[0])
    assert after.first()
    np.testing.assert_array_equal(after.observation, obs_ref[0])


def test_termination_has_zero_discount(monkeypatch):
    view = swarm_mj.dm_env_view("pursuit", n_agents=2, seed=0)
    view.reset()
    monkeypatch.setattr(view.swarm.task, "terminated", lambda: np.ones(1, dtype=bool))
    step = view.step(np.zeros((2, 2), np.float32))
    assert step.last() and step.discount == 0.0 and step.discount.dtype == np.float32


def test_one_world_only():
    with pytest.raises(UserError, match="one world"):
        swarm_mj.dm_env_view("discovery", num_envs=4)


def test_without_dm_env_a_user_error_names_the_extra():
    code = (
        "import sys; sys.modules['dm_env'] = None\n"
        "import swarm_mj\n"
        "from swarm_mj.errors import UserError\n"
        "try:\n"
        "    swarm_mj.dm_env_view('discovery')\n"
        "except UserError as e:\n"
        "    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "pip install -e '.[dm-env]'" in out.stdout
