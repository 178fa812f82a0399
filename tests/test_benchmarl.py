"""The BenchMARL tasks: config handling, specs, and BenchMARL's own Experiment (slow)."""

import pytest

pytest.importorskip("benchmarl")
from benchmarl.environments import TaskClass  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from swarm_mj.benchmarl import SwarmMjTask, SwarmMjTaskConfig  # noqa: E402
from swarm_mj.errors import UnknownKeyError, UserError  # noqa: E402
from swarm_mj.tasks import TASKS  # noqa: E402


def test_one_member_per_registered_task():
    assert sorted(t.name.lower() for t in SwarmMjTask) == sorted(TASKS)
    assert SwarmMjTask.env_name() == "swarm_mj"


def test_get_task_takes_make_env_keywords_over_defaults():
    task = SwarmMjTask.DISCOVERY.get_task(config={"n_agents": 3, "n_targets": 2, "lidar_rays": 8})
    assert isinstance(task, TaskClass)
    assert task.config == {"n_agents": 3, "max_steps": 200, "robot": "disc", "n_targets": 2,
                           "lidar_rays": 8}  # fmt: skip
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    assert env.batch_size == (2,) and env.n_agents == 3 and env.swarm.obs_dim == 6 + 8
    assert env.swarm.task.config.n_targets == 2
    check_env_specs(env)


def test_defaults_without_any_yaml_file(tmp_path):
    default = SwarmMjTask.FLOCKING.get_task()
    assert default.config == {"n_agents": 4, "max_steps": 200, "robot": "disc"}
    assert SwarmMjTask.FLOCKING.get_from_yaml().config == default.config
    path = tmp_path / "flocking.yaml"
    path.write_text("n_agents: 2\nmax_steps: 50\n")
    assert SwarmMjTask.FLOCKING.get_from_yaml(str(path)).config["n_agents"] == 2
    assert SwarmMjTaskConfig().max_steps == 200


def test_bad_config_keys_are_refused():
    with pytest.raises(UnknownKeyError, match="n_target"):
        SwarmMjTask.DISCOVERY.get_task(config={"n_target": 3})
    with pytest.raises(UserError, match="BenchMARL sets"):
        SwarmMjTask.PURSUIT.get_task(config={"seed": 3})


@pytest.mark.parametrize("member", list(SwarmMjTask))
def test_task_class_specs(member):
    task = member.get_task(config={"n_agents": 2, "max_steps": 20})
    env = task.get_env_fun(num_envs=2, continuous_actions=False, seed=1, device="cpu")()
    assert task.supports_discrete_actions() and task.supports_continuous_actions()
    assert task.max_steps(env) == 20
    assert task.group_map(env) == {"agents": ["agent_0", "agent_1"]}
    obs = task.observation_spec(env)
    assert set(obs["agents"].keys()) == {"observation"}
    assert obs["agents", "observation"].shape == (2, env.swarm.obs_dim)
    assert set(task.info_spec(env)["agents", "info"].keys()) == set(env.term_names)
    assert task.action_spec(env)["agents", "action"].shape == (2,)  # categorical per agent
    assert task.state_spec(env) is None and task.action_mask_spec(env) is None


def test_a_non_holonomic_robot_offers_continuous_actions_only():
    task = SwarmMjTask.DISCOVERY.get_task(config={"robot": "diffdrive"})
    assert not task.supports_discrete_actions()


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["ippo", "mappo"])
def test_benchmarl_experiment_runs_two_iterations(algorithm, tmp_path):
    from benchmarl.algorithms import IppoConfig, MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig

    algo = {"ippo": IppoConfig, "mappo": MappoConfig}[algorithm].get_from_yaml()
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_iters, cfg.max_n_frames = 2, None
    cfg.on_policy_collected_frames_per_batch = 40
    cfg.on_policy_n_envs_per_worker = 2
    cfg.on_policy_n_minibatch_iters = 1
    cfg.on_policy_minibatch_size = 20
    cfg.evaluation_interval, cfg.evaluation_episodes = 40, 2
    cfg.loggers, cfg.create_json, cfg.render, cfg.checkpoint_at_end = [], False, False, False
    cfg.save_folder = str(tmp_path)
    task = SwarmMjTask.DISCOVERY.get_task(config={"n_agents": 2, "max_steps": 10})
    experiment = Experiment(
        task=task,
        algorithm_config=algo,
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=0,
        config=cfg,
    )
    experiment.run()
    assert experiment.n_iters_performed == 2
    assert experiment.total_frames == 80
    assert experiment.folder_name.parent == tmp_path
