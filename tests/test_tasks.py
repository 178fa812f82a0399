"""Reward rules of each task, on hand-placed states."""

import numpy as np
import pytest
from helpers import place_agents, zero_actions

import swarm_mj
from swarm_mj.tasks.pursuit import Pursuit


def _park_targets(env, far=(-0.9, 0.9)):
    """Move every target to a corner where no robot is."""
    env.sim.mocap_pos[:, env.sim.target_mocap, :2] = far


def test_discovery_two_agents_cover_pay_and_respawn():
    env = swarm_mj.make_env("discovery", num_envs=2, n_agents=4, seed=0)
    env.reset()
    _park_targets(env)
    t0 = env.sim.target_mocap[0]
    env.sim.mocap_pos[:, t0, :2] = [0.0, 0.0]
    # world 0: two robots within 0.25 of target 0; world 1: only one
    place_agents(env, [[0.15, 0.0], [-0.15, 0.0], [0.6, 0.6], [0.6, -0.6]], world=0)
    place_agents(env, [[0.15, 0.0], [-0.5, 0.0], [0.6, 0.6], [0.6, -0.6]], world=1)
    obs, rew, term, trunc, info = env.step(zero_actions(env))
    assert rew[:, 0].tolist() == [1.0, 0.0]
    assert info["reward_terms"]["covering"].tolist() == [1.0, 0.0]
    assert info["events"]["targets_covered"].tolist() == [1, 0]
    moved = env.sim.mocap_pos[0, t0, :2]
    assert np.linalg.norm(moved) > 0.1  # respawned elsewhere ...
    # ... outside every robot's covering range, so it is not covered again at once
    assert (np.linalg.norm(env.agent_positions()[0] - moved, axis=1) > 0.25).all()
    assert (env.sim.mocap_pos[1, t0, :2] == 0).all()  # world 1 keeps its target
    _, rew, *_ = env.step(zero_actions(env))
    assert rew[0, 0] == 0.0


def test_discovery_reward_counts_each_covered_target():
    env = swarm_mj.make_env("discovery", num_envs=1, n_agents=4, seed=0)
    env.reset()
    _park_targets(env)
    env.sim.mocap_pos[0, env.sim.target_mocap[:2], :2] = [[0.5, 0.5], [-0.5, -0.5]]
    place_agents(env, [[0.55, 0.5], [0.45, 0.5], [-0.55, -0.5], [-0.45, -0.5]])
    _, rew, *_ = env.step(zero_actions(env))
    assert rew[0].tolist() == [2.0] * 4


def _place_evader(env, pos, world=0):
    env.sim.qpos[world, env.sim.evader_qpos] = pos
    env.sim.qvel[world, env.sim.evader_dof] = 0.0


def test_pursuit_catch_pays_and_respawns():
    env = swarm_mj.make_env("pursuit", num_envs=2, n_agents=3, seed=0, n_obstacles=0)
    env.reset()
    for w in range(2):
        _place_evader(env, [0.0, 0.0], world=w)
    place_agents(env, [[0.15, 0.0], [-0.15, 0.0], [0.8, 0.8]], world=0)
    place_agents(env, [[0.15, 0.0], [-0.6, 0.0], [0.8, 0.8]], world=1)
    obs, rew, term, trunc, info = env.step(zero_actions(env))
    assert info["reward_terms"]["catch"].tolist() == [1.0, 0.0]
    assert info["events"]["catches"].tolist() == [1, 0]
    evader = env.sim.evader_pos()[0]
    assert np.linalg.norm(env.agent_positions()[0] - evader, axis=1).min() > 0.3
    assert (env.sim.evader_vel()[0] == 0).all()
    # the shaping memory holds the distances to the respawned evader: its jump earns nothing
    np.testing.assert_array_equal(env.task._prev_gap, env.task._gaps())


def test_pursuit_approach_pays_for_closing_on_a_seen_evader_only():
    env = swarm_mj.make_env("pursuit", num_envs=1, n_agents=3, seed=0, n_obstacles=0)
    env.reset()
    _place_evader(env, [0.0, 0.0])
    # seen before and after; coming into view; never seen
    place_agents(env, [[0.45, 0.0], [0.0, 0.501], [-0.9, -0.9]])
    before = env.task._prev_gap = env.task._gaps()
    towards = np.array([[[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]], np.float32)
    _, rew, _, _, info = env.step(towards)
    after = env.task._gaps()[0]
    assert before[0, 0] > after[0] and after[1] <= 0.5 < before[0, 1]  # as the test means
    approach = info["reward_terms"]["approach"][0]
    assert approach == pytest.approx(before[0, 0] - after[0], abs=1e-6)
    assert rew[0, 0] == pytest.approx(approach + info["reward_terms"]["catch"][0], abs=1e-6)


def test_an_evaluations_term_sums_add_up_to_its_returns():
    from swarm_mj.episodes import run_episodes

    env = swarm_mj.make_env("pursuit", num_envs=8, n_agents=4, seed=0, max_steps=50)
    rng = np.random.default_rng(0)
    term_sums = {}
    returns, _ = run_episodes(
        env, lambda obs, pos: rng.uniform(-1, 1, (8, 4, 2)), 3, 50, term_sums=term_sums
    )
    assert sorted(term_sums) == ["approach", "catch"] and term_sums["approach"].any()
    np.testing.assert_allclose(term_sums["catch"] + term_sums["approach"], returns, atol=1e-4)


def test_pursuit_v5_rules_have_no_approach_term():
    v5_rules = Pursuit.former_versions[5]
    env = swarm_mj.make_env("pursuit", num_envs=1, n_agents=2, seed=0, **v5_rules)
    env.reset()
    _, _, _, _, info = env.step(zero_actions(env))
    assert sorted(info["reward_terms"]) == ["catch"]


def test_pursuit_slot_shows_evader_only_within_visibility():
    env = swarm_mj.make_env("pursuit", num_envs=1, n_agents=2, seed=0, n_obstacles=0)
    env.reset()
    _place_evader(env, [0.0, 0.0])
    place_agents(env, [[0.3, 0.0], [0.0, -0.7]])
    slot = env.task.slot()[0]
    np.testing.assert_allclose(slot[0], [-0.3, 0.0])
    assert (slot[1] == 0).all()


@pytest.mark.parametrize("flee_force", [1.0, 0.75])
def test_pursuit_evader_flees_a_pursuer(flee_force):
    env = swarm_mj.make_env(
        "pursuit",
        num_envs=1,
        n_agents=1,
        seed=0,
        n_obstacles=0,
        flee_force=flee_force,
        evader_sense_radius=0.6,  # it keeps sensing the pursuer over the 1 s measured
    )
    env.reset()
    _place_evader(env, [0.0, 0.0])
    place_agents(env, [[-0.3, 0.0]])
    for _ in range(10):
        env.step(zero_actions(env))
    evader = env.sim.evader_pos()[0]
    # the flee force straight away: x(1 s) = f 0.4 (1 - 0.4 (1 - e^-2.5)) = 0.25 f from rest
    # (pursuit-v3's default f = 0.75: its top speed is 0.75 of the pursuers')
    assert evader[0] == pytest.approx(0.25 * flee_force, rel=0.1) and abs(evader[1]) < 0.02


def test_flocking_collision_and_shaping_terms():
    env = swarm_mj.make_env("flocking", num_envs=1, n_agents=2, seed=0, n_obstacles=0)
    env.reset()
    place_agents(env, [[0.0, 0.0], [0.09, 0.0]])  # touching (centres within 0.1)
    spacing0, target0 = env.task._potentials()
    env.task._prev_spacing, env.task._prev_target = spacing0, target0
    push = np.array([[[1.0, 0.0], [-1.0, 0.0]]], np.float32)  # pressed together: in contact
    _, rew, _, _, info = env.step(push)
    terms = info["reward_terms"]
    assert terms["collision"][0] == pytest.approx(-0.2)  # each robot touches one teammate
    spacing1, target1 = env.task._potentials()
    assert terms["spacing"][0] == pytest.approx((spacing0 - spacing1).sum(), abs=1e-6)
    assert terms["target"][0] == pytest.approx((target0 - target1).sum(), abs=1e-6)
    assert rew[0, 0] == pytest.approx(sum(t[0] for t in terms.values()), abs=1e-6)


def test_flocking_slot_is_position_minus_target():
    env = swarm_mj.make_env("flocking", num_envs=2, seed=0)
    obs, _ = env.reset()
    target = env.sim.mocap_pos[:, env.sim.flock_target_mocap, :2]
    np.testing.assert_allclose(obs[..., 4:6], obs[..., 0:2] - target[:, None], atol=1e-6)
    np.testing.assert_allclose(target, [[0.0, -0.6]] * 2)
