"""Mixed robot teams (issue #33): groups in the batched env and in every view, each kind its
own spaces without padding, determinism and exact replay, and one-kind teams unchanged bit
for bit against the code before teams existed."""

import hashlib
import json
import unittest
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import swarm_mj
from swarm_mj.env import ActionError, StateMismatchError
from swarm_mj.robots import robot_sha256
from swarm_mj.team import TeamError

MIXED = {"disc": 2, "diffdrive": 2}
USER_BOT = """<mujoco model="my_bot">
  <custom><numeric name="radius" data="0.07"/></custom>
  <worldbody>
    <body name="base">
      <joint name="x" type="slide" axis="1 0 0" damping="5"/>
      <joint name="y" type="slide" axis="0 1 0" damping="5"/>
      <joint name="yaw" type="hinge" axis="0 0 1" damping="0.01"/>
      <geom name="hull" type="sphere" size="0.07" mass="2"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x" gear="2" ctrlrange="-1 1" ctrllimited="true"/>
    <motor name="fy" joint="y" gear="2" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"""
"""The robot README's worked example: a heavier, larger disc (radius 0.07, 2 kg)."""


def group_actions(env, rng):
    """Uniform random actions of a mixed env: group -> [num_envs, n_in_group, ...]."""
    out = {}
    for group, space in env.group_action_spaces.items():
        n = len(env.groups[group])
        if isinstance(space, gym.spaces.Discrete):
            out[group] = rng.integers(0, space.n, size=(env.num_envs, n))
        else:
            shape = (env.num_envs, n, *space.shape)
            out[group] = rng.uniform(space.low, space.high, size=shape).astype(np.float32)
    return out


def digest_of(arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        if isinstance(a, dict):
            for g in a:
                h.update(np.ascontiguousarray(a[g]).tobytes())
        else:
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


# --- one-kind teams: unchanged bit for bit ----------------------------------------------------
# Computed with the committed code of bc85509, before mixed teams (the same function below).
HOMOGENEOUS = [
    ("discovery", "disc", {}, "a342f3cef6a038b3b69417568def1c18bc50bb5c22c601d59745ccf371e6c491"),
    ("flocking", "square", {}, "24b816eef03b86cd488b85f74398228ec51ddf80323ddecd332b2498a438b76e"),
    (
        "pursuit",
        "diffdrive",
        {},
        "57e69db649c5f550172a8d13f4e1941c498aba8975c1dbb347aca37a06673c42",
    ),
    (
        "discovery",
        "diffdrive",
        {"discrete_actions": False},
        "76917415fd38f1436eb9f6f3a076c62f8e80e502a2b6716acb45232dbbc09a87",
    ),
    (
        "pursuit",
        "disc",
        {"discrete_actions": True},
        "5cd3908fe0714f5032ad3f70f83e0eeefd7a11bc3a42596069f7defed213fdf7",
    ),
]


def homogeneous_digest(**make) -> str:
    env = swarm_mj.make_env(num_envs=3, seed=7, max_steps=15, **make)
    rng = np.random.default_rng(3)
    h = hashlib.sha256()
    obs, _ = env.reset()
    h.update(obs.tobytes())
    for _ in range(40):
        if env.config.discrete_actions:
            a = rng.integers(0, 5, size=(3, 3))
        else:
            a = rng.uniform(-1, 1, size=(3, 3, env.act_dim)).astype(np.float32)
        obs, rew, term, trunc, info = env.step(a)
        for x in (obs, rew, term, trunc, info["final_obs"]):
            h.update(np.ascontiguousarray(x).tobytes())
    h.update(env.get_state()["physics"].tobytes())
    return h.hexdigest()


@pytest.mark.parametrize(("task", "robot", "kw", "want"), HOMOGENEOUS)
def test_homogeneous_trajectories_unchanged_bit_for_bit(task, robot, kw, want):
    assert homogeneous_digest(task=task, robot=robot, n_agents=3, **kw) == want
    # a one-kind team given as a team is the same env
    assert homogeneous_digest(task=task, robots={robot: 3}, **kw) == want


def test_one_kind_team_keeps_the_plain_api():
    env = swarm_mj.make_env("discovery", robots=["disc"] * 3)
    assert env.config.robot == "disc" and env.n_agents == 3 and not env.mixed
    assert env.observation_space.shape == (18,) and env.obs_dim == 18
    assert env.groups["disc"].tolist() == [0, 1, 2]
    assert env.obs_dims == {"disc": 18} and env.group_observation_spaces["disc"] is (
        env.observation_space
    )
    obs, _ = env.reset(seed=0)
    assert isinstance(obs, np.ndarray) and obs.shape == (1, 3, 18)


# --- forms and groups -------------------------------------------------------------------------
def test_team_forms_give_one_env():
    a = swarm_mj.make_env("discovery", robots=MIXED)
    b = swarm_mj.make_env("discovery", robots=["disc", "disc", "diffdrive", "diffdrive"])
    c = swarm_mj.make_env("discovery", robot="disc:2,diffdrive:2")
    assert a.config == b.config == c.config
    assert a.config.robot == "disc:2,diffdrive:2" and a.n_agents == 4 and a.mixed
    assert {g: i.tolist() for g, i in a.groups.items()} == {"disc": [0, 1], "diffdrive": [2, 3]}
    interleaved = swarm_mj.make_env("discovery", robots=["diffdrive", "disc", "diffdrive"])
    assert {g: i.tolist() for g, i in interleaved.groups.items()} == {
        "diffdrive": [0, 2],
        "disc": [1],
    }
    assert interleaved.robot.name == "diffdrive"  # the first kind (the evader's)


def test_per_group_spaces_without_padding():
    env = swarm_mj.make_env("pursuit", num_envs=3, robots={"disc": 1, "diffdrive": 2}, seed=0)
    assert env.obs_dims == {"disc": 18, "diffdrive": 20} and env.act_dims == {
        "disc": 2,
        "diffdrive": 2,
    }
    assert list(env.observation_space.spaces) == ["disc", "diffdrive"]  # the team's order
    assert env.single_observation_space["diffdrive"].shape == (2, 20)
    assert env.single_observation_space["disc"].shape == (1, 18)
    assert "heading" in env.group_obs_fields["diffdrive"]
    assert "heading" not in env.group_obs_fields["disc"]
    obs, _ = env.reset()
    rng = np.random.default_rng(0)
    for _ in range(12):
        assert {g: o.shape for g, o in obs.items()} == {"disc": (3, 1, 18), "diffdrive": (3, 2, 20)}
        for g, o in obs.items():
            assert o.dtype == np.float32 and np.isfinite(o).all()
            assert all(env.single_observation_space[g].contains(world) for world in o)
        # the shared fields are every robot's own, in agent order
        pos = env.agent_positions().astype(np.float32)
        for g, idx in env.groups.items():
            np.testing.assert_array_equal(obs[g][..., env.obs_fields["pos"]], pos[:, idx])
        yaw = env.sim.agent_yaw()[:, env.groups["diffdrive"]]
        heading = obs["diffdrive"][..., env.group_obs_fields["diffdrive"]["heading"]]
        np.testing.assert_allclose(heading[..., 0], np.cos(yaw), rtol=1e-6, atol=1e-6)
        obs, rew, term, trunc, info = env.step(group_actions(env, rng))
        assert rew.shape == (3, 3) and (rew == rew[:, :1]).all()
        assert set(info["final_obs"]) == {"disc", "diffdrive"}
    bounds = env.obs_bounds
    assert bounds["disc"][0].shape == (18,) and bounds["diffdrive"][1].shape == (20,)
    with pytest.raises(TeamError, match=r"obs_dims\[group\]"):
        _ = env.obs_dim


def test_user_robot_mixed_with_a_builtin(tmp_path):
    bot = tmp_path / "my_bot.xml"
    bot.write_text(USER_BOT)
    env = swarm_mj.make_env("discovery", robots={str(bot): 2, "diffdrive": 1}, num_envs=2, seed=0)
    assert list(env.groups) == ["my_bot", "diffdrive"]
    assert env.task.agent_radii.tolist() == [0.07, 0.07, 0.06]
    assert env.kind_top_speed("my_bot") == pytest.approx(0.4)
    obs, _ = env.reset()
    assert obs["my_bot"].shape == (2, 2, 18) and obs["diffdrive"].shape == (2, 1, 20)
    env.step(group_actions(env, np.random.default_rng(0)))


def test_spawns_and_collisions_use_each_robots_radius():
    env = swarm_mj.make_env("flocking", num_envs=64, robots={"square": 3, "disc": 3}, seed=2)
    env.reset()
    pos, r = env.agent_positions(), env.task.agent_radii
    gap = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
    need = r[:, None] + r[None, :]
    off = ~np.eye(6, dtype=bool)
    assert (gap[:, off] > need[off]).all()  # no spawn overlaps, by each pair's radii
    # two robots exactly at the sum of their radii (square 0.0566 + disc 0.05) touch
    sim = env.sim
    placed = np.array(
        [[0.0, 0.0], [0.5, 0.5], [-0.5, 0.5], [0.106, 0.0], [0.5, -0.5], [-0.5, -0.5]]
    )
    sim.qpos[0, sim.agent_qpos.reshape(-1)] = placed.reshape(-1)
    touching = env.task.agent_collisions(env.agent_positions())[0]
    assert touching.tolist() == [1, 0, 0, 1, 0, 0]


def test_mixed_team_same_seed_same_trajectory_and_exact_replay():
    def rollout(env, steps, rng):
        out = []
        for _ in range(steps):
            obs, rew, term, trunc, info = env.step(group_actions(env, rng))
            out += [obs, rew, term, trunc, info["final_obs"]]
        return digest_of(out)

    make = dict(num_envs=4, robots={"diffdrive": 2, "square": 1, "disc": 1}, seed=5, max_steps=9)
    a, b = swarm_mj.make_env("pursuit", **make), swarm_mj.make_env("pursuit", **make)
    a.reset(), b.reset()
    assert rollout(a, 20, np.random.default_rng(1)) == rollout(b, 20, np.random.default_rng(1))
    state = a.get_state()
    want = rollout(a, 15, np.random.default_rng(2))
    c = swarm_mj.make_env("pursuit", **{**make, "seed": 99})
    c.set_state(state)
    assert rollout(c, 15, np.random.default_rng(2)) == want


def test_a_state_of_another_team_is_refused():
    mixed = swarm_mj.make_env("discovery", robots=MIXED)
    swapped = swarm_mj.make_env("discovery", robots={"diffdrive": 2, "disc": 2})
    plain = swarm_mj.make_env("discovery", robot="diffdrive")
    for source, target in [(mixed, swapped), (plain, mixed), (mixed, plain)]:
        source.reset(seed=0)
        with pytest.raises(StateMismatchError, match="another robot (team|file)"):
            target.set_state(source.get_state())


def test_team_errors_are_one_clear_message(tmp_path):
    with pytest.raises(TeamError, match="give one"):
        swarm_mj.make_env("discovery", robot="disc", robots=MIXED)
    with pytest.raises(TeamError, match="n_agents = 3"):
        swarm_mj.make_env("discovery", robots=MIXED, n_agents=3)
    with pytest.raises(TeamError, match="integer >= 1"):
        swarm_mj.make_env("discovery", robots={"disc": 0, "diffdrive": 2})
    with pytest.raises(TeamError, match="NAME_OR_PATH:COUNT"):
        swarm_mj.make_env("discovery", robot="disc:two,diffdrive")
    twin = tmp_path / "other" / "disc.xml"
    twin.parent.mkdir()
    twin.write_text(USER_BOT)
    with pytest.raises(TeamError, match="one model name 'disc'"):
        swarm_mj.make_env("discovery", robots={"disc": 1, str(twin): 1})
    env = swarm_mj.make_env("discovery", num_envs=2, robots=MIXED)
    env.reset(seed=0)
    with pytest.raises(ActionError, match="dict of group"):
        env.step(np.zeros((2, 4, 2), np.float32))
    with pytest.raises(ActionError, match=r"actions\['diffdrive'\] must be shaped \(2, 2, 2\)"):
        env.step({"disc": np.zeros((2, 2, 2)), "diffdrive": np.zeros((2, 3, 2))})


def test_discrete_actions_need_every_kind_holonomic():
    env = swarm_mj.make_env("discovery", robots={"disc": 2, "square": 1}, discrete_actions=True)
    assert env.group_action_spaces["square"] == gym.spaces.Discrete(5)
    env.reset(seed=0)
    env.step({"disc": np.array([[1, 2]]), "square": np.array([[4]])})
    with pytest.raises(swarm_mj.errors.ConfigError, match="diffdrive"):
        swarm_mj.make_env("discovery", robots=MIXED, discrete_actions=True)


# --- every view's own checker ------------------------------------------------------------------
def test_pettingzoo_per_agent_spaces_and_parallel_api_test():
    from pettingzoo.test import parallel_api_test

    env = swarm_mj.parallel_env("pursuit", robots=MIXED, seed=0, max_steps=20)
    assert env.groups == {"disc": ["agent_0", "agent_1"], "diffdrive": ["agent_2", "agent_3"]}
    assert env.observation_space("agent_1").shape == (18,)
    assert env.observation_space("agent_2").shape == (20,)
    parallel_api_test(env, num_cycles=50)


def test_torchrl_one_group_per_kind_and_check_env_specs():
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    from swarm_mj.torchrl import SwarmTorchRLEnv

    env = SwarmTorchRLEnv("flocking", num_envs=2, robots=MIXED, seed=0, max_steps=6)
    assert env.group_map == {"disc": ["agent_0", "agent_1"], "diffdrive": ["agent_2", "agent_3"]}
    spec = env.full_observation_spec_unbatched
    assert spec["disc", "observation"].shape == (2, 18)
    assert spec["diffdrive", "observation"].shape == (2, 20)
    check_env_specs(env)
    td = env.rollout(14, break_when_any_done=False)
    assert td["next", "diffdrive", "observation"].shape == (2, 14, 2, 20)


def test_benchmarl_group_map_is_one_group_per_kind():
    pytest.importorskip("benchmarl")
    from swarm_mj.benchmarl import SwarmMjTask

    task = SwarmMjTask.DISCOVERY.get_task(config={"robots": MIXED, "max_steps": 5})
    assert task.config["robot"] == "disc:2,diffdrive:2" and task.config["n_agents"] == 4
    assert not task.supports_discrete_actions()
    env = task.get_env_fun(2, True, 0, "cpu")()
    assert task.group_map(env) == {
        "disc": ["agent_0", "agent_1"],
        "diffdrive": ["agent_2", "agent_3"],
    }
    assert task.observation_spec(env)["diffdrive", "observation"].shape == (2, 20)
    assert task.action_spec(env)["disc", "action"].shape == (2, 2)


def test_gymnasium_registered_vector_env():
    envs = gym.make_vec("swarm_mj/Discovery-v1", num_envs=3, robots=MIXED, seed=0)
    assert envs.mixed and envs.single_observation_space["diffdrive"].shape == (2, 20)
    obs, _ = envs.reset()
    rng = np.random.default_rng(0)
    for _ in range(3):
        assert all(
            envs.single_observation_space.contains({g: o[w] for g, o in obs.items()})
            for w in range(3)
        )
        action = group_actions(envs, rng)
        assert envs.single_action_space.contains({g: a[0] for g, a in action.items()})
        obs = envs.step(action)[0]


try:
    from dm_env import test_utils as _dm_test_utils
except ImportError:  # the optional extra
    _dm_test_utils = None

if _dm_test_utils is not None:

    class TestMixedDmEnv(_dm_test_utils.EnvironmentTestMixin, unittest.TestCase):
        """dm_env's own checker on per-group (nested) specs."""

        def make_object_under_test(self):
            return swarm_mj.dm_env_view("pursuit", robots=MIXED, seed=0, max_steps=4)

        def make_action_sequence(self):
            rng = np.random.default_rng(0)
            spec = self.environment.action_spec()
            for _ in range(11):
                yield {
                    g: rng.uniform(s.minimum, s.maximum, s.shape).astype(s.dtype)
                    for g, s in spec.items()
                }

        def test_specs_are_per_group(self):
            env = self.make_object_under_test()
            assert env.observation_spec()["disc"].shape == (2, 18)
            assert env.observation_spec()["diffdrive"].shape == (2, 20)
            assert env.action_spec()["diffdrive"].shape == (2, 2)


# --- recordings ---------------------------------------------------------------------------------
def test_a_mixed_recording_names_kinds_and_files_draws_each_kind_and_replays_exactly(tmp_path):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader

    from swarm_mj.record import read_recording
    from swarm_mj.record.replay import verify
    from swarm_mj.record.writer import random_policy, record_episodes

    path = tmp_path / "mixed.mcap"
    env = swarm_mj.make_env(
        "pursuit", num_envs=2, robots={"square": 1, "disc": 1, "diffdrive": 2}, seed=0, max_steps=6
    )
    record_episodes(env, random_policy(env, 0), 2, path, seed=0)
    rec = read_recording(path)
    agents = json.loads(rec.metadata["agents"])
    assert [(a["kind"], a["file"]) for a in agents] == [
        ("square", "square.xml"),
        ("disc", "disc.xml"),
        ("diffdrive", "diffdrive.xml"),
        ("diffdrive", "diffdrive.xml"),
    ]
    team = json.loads(rec.metadata["team"])
    assert team["diffdrive"]["agents"] == [2, 3]
    for kind in ("square", "disc", "diffdrive"):  # each kind's file named with its sha256
        assert team[kind]["sha256"] == robot_sha256(kind)
        assert Path(team[kind]["file"]).name == f"{kind}.xml"
    assert set(rec.robot_files) == {"square.xml", "disc.xml", "diffdrive.xml"}
    assert rec.steps[0]["obs"]["diffdrive"].shape == (2, 2, 20)
    report = verify(rec)
    assert report.exact and report.steps == 12 and report.deviations["obs"] == 0
    with open(path, "rb") as f:
        for schema, _channel, message in make_reader(f).iter_messages(topics=["/foxglove/scene"]):
            pool = descriptor_pool.DescriptorPool()
            for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                pool.Add(file)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            scene = cls.FromString(message.data)
            break
    robots = {e.id: e for e in scene.entities}["world_0/agents"]
    assert len(robots.cubes) == 1 and robots.cubes[0].size.x == pytest.approx(0.08)  # square
    sizes = sorted(round(c.size.x, 4) for c in robots.cylinders)
    assert sizes == [0.1, 0.12, 0.12]  # the disc's and the diffdrives' own footprints
    pos = rec.resets[0]["pose"]["agent_pos"][0]
    assert robots.cubes[0].pose.position.x == pytest.approx(pos[0, 0])  # agent 0: the square


def test_a_recording_replays_with_a_changed_team_member_from_its_attachment(tmp_path):
    from swarm_mj.record import read_recording
    from swarm_mj.record.replay import verify
    from swarm_mj.record.writer import random_policy, record_episodes

    bot = tmp_path / "bots" / "my_bot.xml"
    bot.parent.mkdir()
    bot.write_text(USER_BOT)
    env = swarm_mj.make_env(
        "discovery", num_envs=1, robots={str(bot): 2, "disc": 1}, seed=1, max_steps=5
    )
    path = tmp_path / "user.mcap"
    record_episodes(env, random_policy(env, 1), 1, path, seed=1)
    bot.unlink()  # the user's file is gone: the attached copy replays the team
    report = verify(read_recording(path))
    assert report.exact and any("my_bot" in note for note in report.notes)


# --- bench ------------------------------------------------------------------------------------
def test_team_summary_is_cost_per_agent_step_against_each_kind():
    from swarm_mj.bench import Row, team_summary

    team = Row("discovery", "disc:2,diffdrive:2", 256, 4, 1000.0)
    alone = {
        "disc": Row("discovery", "disc", 256, 4, 2000.0),
        "diffdrive": Row("discovery", "diffdrive", 256, 4, 500.0),
    }
    text = team_summary(team, alone, {"disc": 2, "diffdrive": 2})
    # cost 1/4000; alone 1/8000 and 1/2000; weighted mean (1/8000 + 1/2000) / 2 = 1/3200
    assert "x2.00 of disc alone" in text and "x0.50 of diffdrive alone" in text
    assert "x0.80 of the kinds' weighted mean" in text


def test_bench_cli_measures_mixed_team_rows(tmp_path):
    from swarm_mj.cli import main

    path = tmp_path / "bench.json"
    argv = ["bench", "--tasks", "pursuit", "--num-envs", "2", "--agents", "2", "--seconds", "0.02"]
    argv += ["--json", str(path), "--no-memory", "--robots", "", "--teams", "disc:1,square:2"]
    assert main(argv) == 0
    (row,) = json.loads(path.read_text())["mixed_teams"]
    assert row["robot"] == "disc:1,square:2" and row["n_agents"] == 3 and row["steps_per_s"] > 0
    assert set(row["alone"]) == {"disc", "square"} and "weighted mean" in row["summary"]


# --- communication across kinds --------------------------------------------------------------
def test_messages_are_one_element_layout_for_every_kind():
    env = swarm_mj.make_env("flocking", num_envs=2, robots={"diffdrive": 1, "disc": 2}, seed=0)
    obs, _ = env.reset()
    msg = env.messages(obs)
    f = env.message_fields
    assert msg.shape == (2, 3, 22) and list(f) == ["pos", "vel", "slot", "lidar", "kind"]
    np.testing.assert_array_equal(msg[:, 0, :18], obs["diffdrive"][:, 0, :18])  # no heading
    np.testing.assert_array_equal(msg[:, 1:, :18], obs["disc"][..., :18])
    kinds = msg[0, :, f["kind"]]
    assert kinds[0].tolist() == pytest.approx([0, 10, 6, 4]) and kinds[1].tolist() == (
        pytest.approx([10, 0, 5, 4])
    )
    low, high = env.message_bounds
    assert ((msg >= low) & (msg <= high)).all()


def test_codec_pretrains_on_mixed_rollouts_and_a_mixed_run_trains_on_it(tmp_path):
    from swarm_mj.comms import SetAutoencoder
    from training.config import TrainConfig
    from training.pretrain import PretrainConfig, pretrain
    from training.train import train

    config = PretrainConfig(
        task="discovery",
        robot="disc:2,diffdrive:2",
        data="rollout",
        iters=5,
        rollout_envs=4,
        rollout_steps=5,
        heldout_sets=16,
        out=str(tmp_path / "codec.pt"),
    )
    model, metrics = pretrain(config, progress=False)
    codec = SetAutoencoder.load(tmp_path / "codec.pt")
    assert codec.obs_dim == 22 and codec.metadata["messages"] == "team"
    assert set(codec.metadata["kinds"]) == {"disc", "diffdrive"}
    assert "kind" in metrics["heldout"]["r2"]
    # the frozen team codec reads the mixed run's messages (tests/test_train_mixed.py: more)
    cfg = dict(robot="disc:2,diffdrive:2", comms="agnostic", codec=str(tmp_path / "codec.pt"))
    cfg.update(num_envs=2, rollout_steps=5, max_steps=5, steps=10, width=16, eval_every=0)
    row = train(TrainConfig.from_dict(cfg), tmp_path / "run", progress=False)
    assert row["codec/recon_error"] > 0 and "diffdrive/policy_loss" in row


def test_the_cross_kind_ood_command_runs_small(tmp_path):
    from training.experiments import team_ood

    out = tmp_path / "ood.json"
    argv = ["--iters", "20", "--rollout-steps", "10", "--heldout-sets", "32", "--steps", "5"]
    assert team_ood.main([*argv, "--worlds", "2", "--out", str(out), "--no-progress"]) == 0
    result = json.loads(out.read_text())
    assert set(result["flag_rate"]) == {"in_distribution", "with_joiner"}
    assert result["team_with_joiner"] == "disc:3,diffdrive" and result["threshold"] > 0


@pytest.mark.slow
def test_benchmarl_trains_a_mixed_team_one_policy_per_kind(tmp_path):
    pytest.importorskip("benchmarl")
    from benchmarl.algorithms import IppoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig

    from swarm_mj.benchmarl import SwarmMjTask

    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_iters, cfg.max_n_frames = 2, None
    cfg.on_policy_collected_frames_per_batch = 40
    cfg.on_policy_n_envs_per_worker = 2
    cfg.on_policy_n_minibatch_iters = 1
    cfg.on_policy_minibatch_size = 20
    cfg.evaluation_interval, cfg.evaluation_episodes = 40, 2
    cfg.loggers, cfg.create_json, cfg.render, cfg.checkpoint_at_end = [], False, False, False
    cfg.save_folder = str(tmp_path)
    task = SwarmMjTask.DISCOVERY.get_task(
        config={"robots": {"disc": 1, "diffdrive": 2}, "max_steps": 10}
    )
    experiment = Experiment(
        task=task,
        algorithm_config=IppoConfig.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=cfg,
    )
    experiment.run()
    assert experiment.n_iters_performed == 2
    assert experiment.group_map == {"disc": ["agent_0"], "diffdrive": ["agent_1", "agent_2"]}
