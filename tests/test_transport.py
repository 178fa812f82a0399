"""Transport: the physics claim (one robot cannot move the payload, three can), no
penetration beyond soft contacts' depth, no way through a wall, and the task's rules."""

import numpy as np
import pytest

import swarm_mj
from swarm_mj.robots import builtin_robots, load_robot
from swarm_mj.tasks.transport import (
    FLOOR_FRICTION,
    GRAVITY,
    STRENGTH,
    Transport,
    push_force,
    push_test,
)

ROBOTS = builtin_robots()
SCENE = "foxglove.SceneUpdate"
SOFT_CONTACT_DEPTH = 0.01
"""How deep MuJoCo's soft contacts let two geoms overlap here: its contact time constant is
at least 2 physics steps (0.04 s), so a resting load sinks a fraction of a millimetre and an
impact at the robots' top speed a few millimetres; a payload through a robot, the floor or a
wall would overlap by its size (centimetres)."""


@pytest.mark.parametrize("robot", ROBOTS)
def test_one_robot_cannot_move_the_payload_three_side_by_side_can(robot):
    one, three = push_test(robot, 1), push_test(robot, 3)
    assert three.moved >= 0.10
    assert one.moved <= 0.05 * three.moved
    assert one.moved < 0.04  # the creep the task's docstring states (at most 30 mm), with a margin


@pytest.mark.parametrize("robot", ROBOTS)
def test_two_robots_together_move_it(robot):
    assert push_test(robot, 2).moved >= 0.10


@pytest.mark.parametrize("robot", ROBOTS)
def test_no_penetration_beyond_soft_contact_depth(robot):
    for result in (push_test(robot, 1), push_test(robot, 3), push_test(robot, 3, start_x=0.6)):
        assert max(result.penetration.values()) < SOFT_CONTACT_DEPTH, result.penetration


@pytest.mark.parametrize("robot", ROBOTS)
def test_the_payload_cannot_be_pushed_through_a_wall(robot):
    result = push_test(robot, 3, seconds=8.0, start_x=0.6)  # reaches the wall within 2 s
    assert -SOFT_CONTACT_DEPTH < result.gap_to_wall < 0.005  # pressed against it, not through


def test_the_payload_mass_makes_the_friction_limit_strength_times_one_push():
    for robot, force in (("disc", 1.0), ("square", 2.0)):
        assert push_force(load_robot(robot)) == force
    diffdrive = push_force(load_robot("diffdrive"))  # weight 1 kg x 9.81 x wheel friction 1.2
    assert diffdrive == pytest.approx(1.2 * 1.0 * GRAVITY)
    env = swarm_mj.make_env("transport", robot="diffdrive")
    limit = env.task.payload_mass * FLOOR_FRICTION * GRAVITY
    assert limit == pytest.approx(STRENGTH * diffdrive)
    # the floor contact is the pair's friction, not the larger of the two geoms' (1)
    model = env.scene.model
    assert model.npair == 1 and model.pair_friction[0, 0] == FLOOR_FRICTION


def test_the_other_tasks_keep_the_default_solver():
    import mujoco

    plain = swarm_mj.make_env("discovery").scene.model.opt
    assert plain.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and plain.noslip_iterations == 0
    assert plain.gravity[2] == 0.0  # floating discs: no gravity
    ours = swarm_mj.make_env("transport").scene.model.opt
    assert ours.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and ours.noslip_iterations == 10
    assert ours.impratio == 10.0 and ours.gravity[2] == -GRAVITY


def test_observation_names_payload_and_goal_relative_to_the_robot_and_lidar_sees_it():
    env = swarm_mj.make_env("transport", num_envs=3, seed=2)
    obs, _ = env.reset()
    f, pos = env.obs_fields, env.agent_positions()
    assert list(f) == ["pos", "vel", "slot", "lidar", "goal"]
    np.testing.assert_allclose(obs[..., f["slot"]], env.task.payload_xy()[:, None] - pos, 1e-6)
    np.testing.assert_allclose(obs[..., f["goal"]], env.task.goal_xy()[:, None] - pos, 1e-6)
    # a robot 0.1 m west of the payload's west face sees it along +x (ray 0)
    sim = env.sim
    sim.qpos[0, env.task._payload_qpos] = [0.0, 0.0, 0.0]
    sim.qpos[0, sim.agent_qpos[0]] = [-0.16 - 0.1, 0.0]
    for k in range(1, env.n_agents):
        sim.qpos[0, sim.agent_qpos[k]] = [-0.8, -0.8 + 0.2 * k]
    env.sim.batch.forward()
    lidar = env._observe()[0, 0, f["lidar"]]
    assert lidar[0] == pytest.approx(0.1, abs=1e-4)


def test_goal_starts_at_the_goal_distance_inside_the_bound():
    env = swarm_mj.make_env("transport", num_envs=64, seed=3)
    env.reset()
    gap = np.linalg.norm(env.task.goal_xy() - env.task.payload_xy(), axis=-1)
    np.testing.assert_allclose(gap, env.task.config.goal_distance, atol=1e-9)
    assert (np.abs(env.task.goal_xy()) <= 0.7 + 1e-12).all()


def test_progress_and_success_terms_and_termination():
    env = swarm_mj.make_env("transport", num_envs=1, seed=4)
    env.reset()
    task, sim = env.task, env.sim
    still = np.zeros((1, env.n_agents, env.act_dim), np.float32)
    _, rew, term, _, info = env.step(still)
    assert set(info["reward_terms"]) == {"progress", "success", "approach", "push"}
    assert abs(rew[0, 0]) < 1e-3 and not term[0]
    # the goal moved onto the payload: the payload is in the goal, a success ends the episode
    before = np.linalg.norm(task.payload_xy() - task.goal_xy(), axis=-1)[0]
    sim.mocap_pos[0, task._goal_mocap, :2] = task.payload_xy()[0]
    _, rew, term, _, info = env.step(still)
    assert term[0] and info["events"]["successes"][0] == 1
    assert info["reward_terms"]["success"][0] == 1.0
    assert info["reward_terms"]["progress"][0] == pytest.approx(before, abs=1e-3)


def test_former_versions_rules_lack_their_later_terms():
    terms = {
        1: {"progress", "success"},
        2: {"progress", "success", "approach"},
        3: {"progress", "success", "approach", "push"},
    }
    for version, expected in terms.items():
        rules = Transport.former_versions[version]
        env = swarm_mj.make_env("transport", num_envs=1, seed=4, **rules)
        env.reset()
        _, _, _, _, info = env.step(np.zeros((1, env.n_agents, env.act_dim), np.float32))
        assert set(info["reward_terms"]) == expected
    assert Transport.version == "transport-v4" and Transport.former_versions == {
        1: {"approach_weight": 0.0, "push_weight": 0.0, "strength": 1.7},
        2: {"push_weight": 0.0, "strength": 1.7},
        3: {"strength": 1.7},
    }


def _place_payload(env, centre, goal):
    task, sim = env.task, env.sim
    sim.qpos[0, task._payload_qpos] = [*centre, 0.0]
    sim.mocap_pos[0, task._goal_mocap, :2] = goal


def test_push_gap_is_the_distance_to_the_face_away_from_the_goal():
    env = swarm_mj.make_env("transport", num_envs=1, n_agents=4, seed=8)
    env.reset()
    task, sim = env.task, env.sim
    h, r = task.config.payload_half_size, env.robot.radius
    _place_payload(env, (0.0, 0.0), (0.6, 0.0))  # the goal east: the push face is west
    places = [(-h - r, 0.0), (-h - r, h), (-h - r - 0.3, 0.0), (-h - r, h + 0.2)]
    for k, xy in enumerate(places):
        sim.qpos[0, sim.agent_qpos[k]] = xy
    np.testing.assert_allclose(task.push_gaps()[0], [0.0, 0.0, 0.3, 0.2], atol=1e-12)
    # a robot on the goal side is the payload's length and its own diameter away
    sim.qpos[0, sim.agent_qpos[0]] = (h + r, 0.0)
    assert task.push_gaps()[0, 0] == pytest.approx(2 * (h + r))


def test_approach_rewards_closing_on_the_push_face_and_telescopes():
    env = swarm_mj.make_env("transport", num_envs=1, n_agents=2, seed=9)
    env.reset()
    task, sim = env.task, env.sim
    gap0 = task.push_gaps()[0].copy()
    assert task._prev_gap[0] == pytest.approx(gap0)  # the reset took the distances
    total = 0.0
    for _ in range(20):
        # each robot drives at its own point of the push face
        h, centre = task.config.payload_half_size, task.payload_xy()[0]
        ahead = task.goal_xy()[0] - centre
        ahead /= np.linalg.norm(ahead)
        target = centre - (h + env.robot.radius + 0.1) * ahead
        force = target - sim.agent_pos()[0]
        force /= np.abs(force).max(axis=-1, keepdims=True)
        _, _, _, _, info = env.step(force[None].astype(np.float32))
        total += float(info["reward_terms"]["approach"][0])
    closed = gap0 - task.push_gaps()[0]
    assert closed.sum() > 0.1
    weight = task.config.approach_weight
    assert weight == 0.25
    assert total == pytest.approx(weight * closed.sum(), abs=1e-5)


@pytest.mark.parametrize("robot", ROBOTS)
def test_push_is_the_goalward_share_of_a_full_push_into_the_payload(robot):
    env = swarm_mj.make_env("transport", num_envs=1, n_agents=4, robot=robot, seed=8)
    env.reset()
    task, sim = env.task, env.sim
    h, r = task.config.payload_half_size, env.robot.radius
    _place_payload(env, (0.0, 0.0), (0.6, 0.0))  # the goal east: the push face is west
    # touching the west face, the north face, the east face; the fourth 0.2 m off the west
    places = [(-h - r, 0.0), (0.0, h + r), (h + r, 0.0), (-h - r - 0.2, 0.0)]
    yaws = [0.0, -np.pi / 2, np.pi, 0.0]  # a wheeled robot faces into the payload
    for k, (xy, yaw) in enumerate(zip(places, yaws, strict=True)):
        sim.qpos[0, sim.agent_qpos[k]] = xy
        sim.qpos[0, sim.agent_yaw_qpos[k]] = yaw
    full = np.ones(env.act_dim) if not env.robot.holonomic else None
    for k, direction in enumerate([(1, 0), (0, -1), (-1, 0), (1, 0)]):
        sim.ctrl[0, sim.agent_ctrl_of[k]] = full if full is not None else direction
    # only the robot behind the face away from the goal drives the payload towards it
    np.testing.assert_allclose(task.pushes()[0], [1.0, 0.0, 0.0, 0.0], atol=1e-9)
    # half a push, or a push at 60 degrees to the face's normal, is half as much
    half = 0.5 * (full if full is not None else np.array([1.0, 0.0]))
    sim.ctrl[0, sim.agent_ctrl_of[0]] = half
    assert task.pushes()[0, 0] == pytest.approx(0.5)
    if env.robot.holonomic:
        sim.ctrl[0, sim.agent_ctrl_of[0]] = [0.5, np.sqrt(0.75)]
        assert task.pushes()[0, 0] == pytest.approx(0.5)
    # the payload turned 45 degrees: the face it touches faces south-west, 45 degrees off
    # the goal, so a full push into it counts 0.71; a holonomic push along x, 45 degrees
    # off the face's normal, half that
    sim.qpos[0, task._payload_qpos[2]] = np.pi / 4
    sim.qpos[0, sim.agent_qpos[0]] = -(h + r) * np.array([1.0, 1.0]) / np.sqrt(2)
    sim.qpos[0, sim.agent_yaw_qpos[0]] = np.pi / 4
    sim.ctrl[0, sim.agent_ctrl_of[0]] = full if full is not None else (1, 0)
    expected = np.sqrt(0.5) if full is not None else 0.5
    assert task.pushes()[0, 0] == pytest.approx(expected)
    # 2 cm off the face is not touching
    sim.qpos[0, sim.agent_qpos[0]] -= 0.02 / np.sqrt(2)
    assert task.pushes()[0, 0] == 0.0
    # turned 30 degrees (a turn that a reversed rotation would not map onto itself): at the
    # middle of the face whose normal points 30 degrees below west, a full push into it
    sim.qpos[0, task._payload_qpos[2]] = np.pi / 6
    normal = -np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)])  # outward, the goal east
    sim.qpos[0, sim.agent_qpos[0]] = (h + r) * normal
    sim.qpos[0, sim.agent_yaw_qpos[0]] = np.pi / 6
    sim.ctrl[0, sim.agent_ctrl_of[0]] = full if full is not None else -normal
    assert task.pushes()[0, 0] == pytest.approx(np.cos(np.pi / 6))


def test_push_term_is_its_weight_times_the_teams_pushes():
    env = swarm_mj.make_env("transport", num_envs=1, n_agents=4, seed=8)
    env.reset()
    task, sim = env.task, env.sim
    h, r = task.config.payload_half_size, env.robot.radius
    _place_payload(env, (0.0, 0.0), (0.6, 0.0))
    for k in range(env.n_agents):
        sim.qpos[0, sim.agent_qpos[k]] = (-h - r, (k - 1.5) * 2.05 * r)
    push = np.zeros((1, env.n_agents, env.act_dim), np.float32)
    push[0, :, 0] = 1.0
    total = 0.0
    for _ in range(10):
        _, _, _, _, info = env.step(push)
        term = float(info["reward_terms"]["push"][0])
        assert term == pytest.approx(task.config.push_weight * task.pushes()[0].sum(), rel=1e-6)
        total += term
    assert task.config.push_weight == 0.0015
    assert total > 0.5 * 10 * env.n_agents * task.config.push_weight  # they stay on the face


def test_a_mixed_teams_drives_are_each_kinds_own():
    env = swarm_mj.make_env("transport", num_envs=2, robot="disc:2,diffdrive:2", seed=1)
    env.reset()
    full = {
        g: np.ones((2, len(agents), env.group_action_spaces[g].shape[-1]), np.float32)
        for g, agents in env.groups.items()
    }
    _, _, _, _, info = env.step(full)
    drives, yaw = env.task.drives(), env.sim.agent_yaw()
    disc, wheeled = env.groups["disc"], env.groups["diffdrive"]
    np.testing.assert_allclose(drives[:, disc], np.sqrt(0.5), atol=1e-9)  # x and y at full
    heading = np.stack([np.cos(yaw[:, wheeled]), np.sin(yaw[:, wheeled])], -1)
    np.testing.assert_allclose(drives[:, wheeled], heading, atol=1e-9)  # both wheels forward
    assert info["reward_terms"]["push"].shape == (2,)


def test_state_round_trip_replays_exactly():
    env = swarm_mj.make_env("transport", num_envs=2, seed=5, max_steps=30)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(5):
        env.step(rng.uniform(-1, 1, (2, env.n_agents, env.act_dim)).astype(np.float32))
    state = env.get_state()
    actions = rng.uniform(-1, 1, (10, 2, env.n_agents, env.act_dim)).astype(np.float32)
    first = [env.step(a)[0] for a in actions]
    env.set_state(state)
    second = [env.step(a)[0] for a in actions]
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)


def test_recorded_scene_draws_payload_and_goal_and_replay_verifies_exactly(tmp_path):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader

    from swarm_mj.record import read_recording, record_episodes
    from swarm_mj.record.replay import verify

    path = tmp_path / "transport.mcap"
    env = swarm_mj.make_env("transport", num_envs=2, seed=6, max_steps=12, robot="diffdrive")
    rng = np.random.default_rng(1)
    act = lambda obs, pos: rng.uniform(-1, 1, (2, env.n_agents, env.act_dim))  # noqa: E731
    record_episodes(env, act, 2, path, 6)
    rec = read_recording(path)
    pose = rec.steps[3]["pose"]
    assert {"payload_pos", "payload_yaw", "goal"} <= set(pose)
    with open(path, "rb") as f:
        messages = list(make_reader(f).iter_messages(topics=["/foxglove/scene"]))
    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(messages[0][0].data).file:
        pool.Add(file)
    scene_update = message_factory.GetMessageClass(pool.FindMessageTypeByName(SCENE))
    scenes = [scene_update.FromString(m.data) for _, _, m in messages]
    entities = {e.id: e for e in scenes[4].entities}  # drawn before step 4: after step 3
    box = entities["world_1/payload"].cubes[0]
    assert box.size.x == pytest.approx(0.32)
    assert (box.pose.position.x, box.pose.position.y) == tuple(pose["payload_pos"][1])
    goal = entities["world_1/goal"].cylinders[0]
    assert (goal.pose.position.x, goal.pose.position.y) == tuple(pose["goal"][1])
    report = verify(rec)
    assert report.exact, {k: v for k, v in report.deviations.items() if v}
    assert "pose/payload_pos" in report.deviations


def test_the_bench_measures_transport_against_vmas_transport():
    pytest.importorskip("vmas")
    from swarm_mj import bench

    assert bench.VMAS_PEERS["transport"] == "transport"
    row = bench.measure_row("transport", 2, 4, "disc", True, min_seconds=0.0)
    assert row.task == "transport" and row.vmas_steps_per_s > 0 and row.steps_per_s > 0


def test_the_bench_skips_agent_counts_transport_cannot_place():
    from swarm_mj import bench

    lines: list[str] = []
    result = bench.run(
        ["transport"], [2], [2, 16], "disc", [], False, 0.0, None, False, lines.append
    )
    assert [r["n_agents"] for r in result["scaling"]] == [2]
    assert result["skipped"] == [line for line in lines if "skipped" in line]
    assert "transport n_agents 16 skipped: cannot place 17 entities" in result["skipped"][0]
