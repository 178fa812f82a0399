"""The built-in tasks' trajectories, pinned bit for bit.

Each hash covers 40 control steps of 3 worlds (random actions, episode resets included):
observations, rewards, terminations, truncations, named reward terms and the whole physics
state. The pins were computed on commit bc85509, before Transport and task plugins came in,
so a change to shared code (the scene, the solver options, the env's observation) that
moves an existing task by one bit fails here. MuJoCo's results are bit-identical on one
build and machine, not across builds: the pins hold for the mujoco version below, and the
test skips on another one (recompute the pins there with ``trajectory_hash``).

Transport's v1 rules (``approach_weight`` 0, the overrides of ``Transport.former_versions``)
are pinned from commit 580fe88, the last before ``transport-v2``: v2's shaping term must
leave them alone. v2's rules (``push_weight`` 0) are pinned from commit 1d466af, the last
before ``transport-v3``, for v3's ``push`` term; v3's rules (``strength`` 1.7) from commit
680c191, the last before ``transport-v4``, for v4's lighter payload.
"""

from __future__ import annotations

import hashlib

import mujoco
import numpy as np
import pytest

from swarm_mj import make_env

PINNED_MUJOCO = "4.2.0"
PINS = {
    ("discovery", "disc"): "8ab779dd91138e67",
    ("discovery", "square"): "5ab6b2a99d76060a",
    ("discovery", "diffdrive"): "8c5623486ad1021b",
    ("flocking", "disc"): "182efdb37b53d92f",
    ("flocking", "square"): "68a86b268d56c34d",
    ("flocking", "diffdrive"): "143eb03b42adac92",
    ("pursuit", "disc"): "5fe6e9d00a7604fb",
    ("pursuit", "square"): "976bcfb265e485fe",
    ("pursuit", "diffdrive"): "a9b83cd2b5f2fbee",
}
TRANSPORT_FORMER_PINS = {
    (1, "disc"): "f7fb4d72fe7d9119",
    (1, "square"): "1dea834a021a8061",
    (1, "diffdrive"): "deb106791ed00533",
    (2, "disc"): "1c10aa2be3ddffac",
    (2, "square"): "89d994f712c544dc",
    (2, "diffdrive"): "c4ffc4c2bd1e8ada",
    (3, "disc"): "6e8896a5bf1ba31e",
    (3, "square"): "38bd45b416aba797",
    (3, "diffdrive"): "e8423d5ee9e31fce",
}
"""(version, robot): the hash under Transport's former version's rules."""


def trajectory_hash(task: str, robot: str, **overrides) -> str:
    """The first 16 hex digits of the sha256 of a homogeneous team's trajectory
    (``overrides``: task config fields)."""
    env = make_env(
        task, num_envs=3, n_agents=4, robot=robot, seed=7, max_steps=25, nthread=1, **overrides
    )
    rng = np.random.default_rng(1)
    digest = hashlib.sha256()
    obs, _ = env.reset()
    digest.update(obs.tobytes())
    for _ in range(40):
        actions = rng.uniform(-1, 1, (3, 4, env.act_dim)).astype(np.float32)
        obs, rewards, terminated, truncated, info = env.step(actions)
        for array in (obs, rewards, terminated, truncated, env.sim.batch.state):
            digest.update(np.ascontiguousarray(array).tobytes())
        for name in sorted(info["reward_terms"]):
            digest.update(name.encode())
            digest.update(info["reward_terms"][name].tobytes())
    return digest.hexdigest()[:16]


@pytest.mark.skipif(
    mujoco.__version__ != PINNED_MUJOCO, reason=f"pins computed with mujoco {PINNED_MUJOCO}"
)
@pytest.mark.parametrize(("task", "robot"), sorted(PINS))
def test_builtin_task_trajectory_unchanged(task, robot):
    assert trajectory_hash(task, robot) == PINS[task, robot]


@pytest.mark.skipif(
    mujoco.__version__ != PINNED_MUJOCO, reason=f"pins computed with mujoco {PINNED_MUJOCO}"
)
@pytest.mark.parametrize(("version", "robot"), sorted(TRANSPORT_FORMER_PINS))
def test_transport_former_rules_trajectory_unchanged(version, robot):
    from swarm_mj.tasks.transport import Transport

    rules = Transport.former_versions[version]
    assert trajectory_hash("transport", robot, **rules) == TRANSPORT_FORMER_PINS[version, robot]
