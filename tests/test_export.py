"""Exported policies (``swarm-mj export``, ``swarm_mj.deploy``): the same actions as the torch
policy on recorded observations, on every task, robot and comms variant; a mismatched
policy refused with one error naming what differs; deploy runs without torch."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

import swarm_mj  # noqa: E402
from swarm_mj import deploy  # noqa: E402
from swarm_mj.comms import SetAutoencoder  # noqa: E402
from swarm_mj.errors import UserError  # noqa: E402
from training.config import TrainConfig  # noqa: E402
from training.export import export_policy, policy_metadata  # noqa: E402
from training.policy import build_policy  # noqa: E402

TOL = 1e-5
SMALL = {"width": 32, "depth": 2, "latent_dim": 16, "max_set_size": 8, "n_agents": 4}


def make_env(cfg: TrainConfig, num_envs: int = 3, seed: int = 0):
    return swarm_mj.make_env(
        cfg.task,
        num_envs=num_envs,
        n_agents=cfg.n_agents,
        robot=cfg.robot,
        seed=seed,
        discrete_actions=cfg.discrete_actions,
        max_steps=cfg.max_steps,
    )


def recorded(env, steps: int = 12, seed: int = 0):
    """Observations and positions of a random-action rollout, every third step."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    frames = []
    for t in range(steps):
        if t % 3 == 0:
            frames.append((obs.copy(), env.agent_positions().copy()))
        if env.config.discrete_actions:
            actions = rng.integers(0, env.action_space.n, size=(env.num_envs, env.n_agents))
        else:
            low, high = env.action_space.low, env.action_space.high
            size = (env.num_envs, env.n_agents, env.act_dim)
            actions = rng.uniform(low, high, size=size).astype(np.float32)
        obs, *_ = env.step(actions)
    return frames


def codec_file(tmp_path, env, seed: int = 1):
    """A frozen codec with non-trivial observation and latent normalisation."""
    codec = SetAutoencoder(env.obs_dim, latent_dim=16, max_set_size=8, seed=seed)
    g = torch.Generator().manual_seed(seed)
    samples = torch.randn(256, env.obs_dim, generator=g) * 0.5
    codec.fit_normalisation(samples)
    x = torch.randn(64, env.n_agents, env.obs_dim, generator=g)
    codec.fit_latent_normalisation(x, torch.ones(64, env.n_agents, dtype=torch.bool))
    meta = {"robot": env.config.robot, "obs_fields": env.obs_fields}
    return codec.save(tmp_path / f"codec-{env.config.task}-{env.config.robot}.pt", meta)


def policy_for(tmp_path, **overrides):
    """A policy with scrambled weights (so the actions are far from zero), its config, env."""
    values = {**SMALL, **overrides}
    env_keys = ("task", "robot", "n_agents", "discrete_actions")
    probe = make_env(TrainConfig.from_dict({k: v for k, v in values.items() if k in env_keys}))
    if values.get("comms") == "agnostic" or values.pop("frozen", False):
        values["codec"] = str(codec_file(tmp_path, probe))
    cfg = TrainConfig.from_dict(values)
    env = make_env(cfg)
    policy = build_policy(cfg, env, seed=3)
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in policy.agent.actor.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.6)
        if policy.comms.trained:
            for p in policy.comms.codec.parameters():
                p.add_(torch.randn(p.shape, generator=g) * 0.1)
    return cfg, env, policy


def exported(tmp_path, cfg, env, policy, fmt="onnx"):
    meta = policy_metadata(cfg, env, policy)
    path = export_policy(policy, meta, tmp_path / f"policy.{fmt}", fmt)
    return path


def torch_actions(policy, obs, positions):
    generator = torch.Generator().manual_seed(0)
    return policy.step(obs, positions, generator, deterministic=True)["env_actions"]


def assert_same_actions(policy, onnx_policy, frames, discrete):
    for obs, positions in frames:
        want = torch_actions(policy, obs, positions)
        got = onnx_policy.act(obs, positions)
        assert got.shape == want.shape
        if discrete:
            assert got.dtype == np.int64 and np.array_equal(got, want)
        else:
            assert np.abs(got - want).max() <= TOL
            assert np.abs(want).max() > 0.05  # the comparison is not of near-zero actions


VARIANTS = {
    "none": {"comms": "none"},
    "agnostic": {"comms": "agnostic"},
    "specific-trained": {"comms": "specific"},
    "specific-frozen": {"comms": "specific", "frozen": True},
    "agnostic-range": {"comms": "agnostic", "comm_range": 0.6},
    "agnostic-ids": {"comms": "agnostic", "agent_id": True},
    "agnostic-discrete": {"comms": "agnostic", "discrete_actions": True, "comm_range": 0.8},
}
SLOW_VARIANTS = {
    "specific-range": {"comms": "specific", "comm_range": 0.5},
    "none-discrete": {"comms": "none", "discrete_actions": True},
    "agnostic-raw-latent": {"comms": "agnostic", "standardise_latent": False},
}


@pytest.mark.parametrize(
    "variant",
    [*VARIANTS, *(pytest.param(name, marks=pytest.mark.slow) for name in SLOW_VARIANTS)],
)
def test_onnx_equals_torch_per_comms_variant(tmp_path, variant):
    cfg, env, policy = policy_for(tmp_path, **{**VARIANTS, **SLOW_VARIANTS}[variant])
    onnx_policy = deploy.load(exported(tmp_path, cfg, env, policy), env)
    assert_same_actions(policy, onnx_policy, recorded(env), cfg.discrete_actions)


TASK_ROBOTS = [
    (task, robot)
    for task in ("discovery", "flocking", "pursuit", "transport")
    for robot in ("disc", "square", "diffdrive")
]


@pytest.mark.slow
@pytest.mark.parametrize("comms", ["none", "agnostic", "specific"])
@pytest.mark.parametrize("task,robot", TASK_ROBOTS)
def test_onnx_equals_torch_every_task_and_robot(tmp_path, task, robot, comms):
    cfg, env, policy = policy_for(tmp_path, task=task, robot=robot, comms=comms)
    onnx_policy = deploy.load(exported(tmp_path, cfg, env, policy), env)
    assert_same_actions(policy, onnx_policy, recorded(env), cfg.discrete_actions)


@pytest.mark.parametrize("task,robot", [("flocking", "diffdrive"), ("pursuit", "square")])
def test_onnx_equals_torch_other_tasks_and_robots(tmp_path, task, robot):
    """The fast suite's sample of the task x robot matrix (the whole of it is slow)."""
    cfg, env, policy = policy_for(tmp_path, task=task, robot=robot, comms="agnostic")
    onnx_policy = deploy.load(exported(tmp_path, cfg, env, policy), env)
    assert_same_actions(policy, onnx_policy, recorded(env), cfg.discrete_actions)


def test_dropout_sets_equal_torch_on_the_same_masks(tmp_path):
    """Message loss: the sets come from numpy's generator, so torch encodes the same masks."""
    cfg, env, policy = policy_for(tmp_path, comms="agnostic", comm_range=0.7, comm_dropout=0.3)
    onnx_policy = deploy.load(exported(tmp_path, cfg, env, policy), env)
    rng = np.random.default_rng(0)
    for obs, positions in recorded(env):
        sets, mask, set_of = deploy.neighbour_sets(obs, positions, 0.7, 0.3, rng)
        assert not mask.all()
        with torch.no_grad():
            z = policy.comms.encode(torch.from_numpy(sets), torch.from_numpy(mask))
            x = policy.inputs(z, torch.from_numpy(obs.reshape(-1, obs.shape[-1])))
            want = policy.head.to_env(policy.head.mode(policy.agent.dist_params(x)))
        got = onnx_policy.run(
            {
                "obs": obs.reshape(-1, obs.shape[-1]),
                "sets": sets,
                "set_mask": mask,
                "set_of": set_of,
            }
        )
        assert np.abs(got - want).max() <= TOL


def test_neighbour_sets_match_build_sets():
    from swarm_mj.comms import build_sets

    rng = np.random.default_rng(1)
    obs = rng.normal(size=(2, 5, 3)).astype(np.float32)
    pos = rng.uniform(-1, 1, size=(2, 5, 2)).astype(np.float32)
    sets, mask, set_of = deploy.neighbour_sets(obs, pos, comm_range=0.9)
    x, m = build_sets(obs, pos, comm_range=0.9)
    assert np.array_equal(sets, x.numpy()) and np.array_equal(mask, m.numpy())
    assert np.array_equal(set_of, np.arange(10))
    full, full_mask, full_of = deploy.neighbour_sets(obs, pos)
    assert full.shape == (2, 5, 3) and full_mask.all()
    assert np.array_equal(full_of, [0] * 5 + [1] * 5)


def test_act_one_robot_equals_its_row_of_the_batch(tmp_path):
    cfg, env, policy = policy_for(tmp_path, comms="agnostic", comm_range=0.6, agent_id=True)
    onnx_policy = deploy.load(exported(tmp_path, cfg, env, policy), env)
    obs, positions = recorded(env)[-1]
    batch = onnx_policy.act(obs, positions)
    sets, mask, _ = deploy.neighbour_sets(obs, positions, 0.6)
    b, i = 1, 2
    row = b * env.n_agents + i
    received = [sets[row, j] for j in range(env.n_agents) if mask[row, j] and j != i]
    one = onnx_policy.act_one(obs[b, i], received, agent_index=i)
    assert np.abs(one - batch[b, i]).max() <= TOL
    with pytest.raises(deploy.ExportedPolicyError, match="agent_index"):
        onnx_policy.act_one(obs[b, i], received)


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_torchscript_equals_torch(tmp_path):
    cfg, env, policy = policy_for(tmp_path, comms="agnostic", comm_range=0.6)
    path = exported(tmp_path, cfg, env, policy, "torchscript")
    files = {"swarm_mj.json": ""}
    module = torch.jit.load(str(path), _extra_files=files)
    assert json.loads(files["swarm_mj.json"])["format"] == deploy.FORMAT
    for obs, positions in recorded(env):
        sets, mask, set_of = deploy.neighbour_sets(obs, positions, 0.6)
        flat = torch.from_numpy(obs.reshape(-1, obs.shape[-1]))
        got = module(
            flat, torch.from_numpy(sets), torch.from_numpy(mask), torch.from_numpy(set_of)
        ).numpy()
        want = torch_actions(policy, obs, positions).reshape(got.shape)
        assert np.abs(got - want).max() <= TOL


# ---------------------------------------------------------------------- refusals
@pytest.fixture(scope="module")
def discovery_policy(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("export")
    cfg, env, policy = policy_for(tmp, comms="agnostic")
    return exported(tmp, cfg, env, policy), cfg


@pytest.mark.parametrize(
    "env_kwargs,named",
    [
        ({"task": "flocking"}, "task 'discovery' (policy) vs 'flocking'"),
        ({"robot": "square"}, "robot 'disc' (policy) vs 'square'"),
        ({"lidar_rays": 8}, "obs layout"),
        ({"discrete_actions": True}, "action box of 2"),
        ({"n_agents": 12}, "sets of up to 8 robots"),
    ],
)
def test_a_mismatched_policy_is_refused_naming_what_differs(discovery_policy, env_kwargs, named):
    path, cfg = discovery_policy
    kwargs = {"task": "discovery", "num_envs": 1, "n_agents": 4, "robot": "disc", **env_kwargs}
    env = swarm_mj.make_env(**kwargs)
    with pytest.raises(deploy.PolicyMismatchError, match="cannot act in this env") as err:
        deploy.load(path, env)
    assert named in str(err.value) and isinstance(err.value, UserError)
    assert str(err.value).count("\n") == 0


def test_a_robot_file_of_the_same_bytes_is_the_same_robot(discovery_policy, tmp_path):
    path, _ = discovery_policy
    copy = tmp_path / "my_disc.xml"
    copy.write_bytes((swarm_mj.robots.resolve_robot_path("disc")).read_bytes())
    deploy.load(path, swarm_mj.make_env("discovery", num_envs=1, robot=str(copy)))


def test_not_a_policy_file_is_one_clear_error(tmp_path):
    bad = tmp_path / "policy.onnx"
    bad.write_bytes(b"not onnx")
    with pytest.raises(deploy.ExportedPolicyError, match="not a readable ONNX policy"):
        deploy.load(bad)
    with pytest.raises(deploy.ExportedPolicyError, match="no exported policy"):
        deploy.load(tmp_path / "missing.onnx")


def test_deploy_runs_without_torch(discovery_policy):
    """A fresh interpreter loads and runs the policy, and torch is never imported."""
    path, _ = discovery_policy
    code = f"""
import sys
import numpy as np
import swarm_mj
from swarm_mj import deploy
env = swarm_mj.make_env("discovery", num_envs=2, n_agents=4, seed=0)
policy = deploy.load({str(path)!r}, env)
obs, _ = env.reset(seed=0)
for _ in range(3):
    obs, *_ = env.step(policy.act(obs, env.agent_positions()))
one = policy.act_one(obs[0, 0], obs[0, 1:])
assert one.shape == (env.act_dim,), one.shape
assert "torch" not in sys.modules, "swarm_mj.deploy imported torch"
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


# ---------------------------------------------------------------------- a trained run
TINY_RUN = dict(
    num_envs=4,
    max_steps=20,
    rollout_steps=20,
    width=16,
    num_epochs=1,
    minibatch_size=80,
    eval_every=0,
    checkpoint_every=1,
    threads=1,
    latent_dim=8,
    max_set_size=8,
    steps=80,
)


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    from training.train import train

    run = tmp_path_factory.mktemp("run") / "specific"
    cfg = TrainConfig.from_dict({**TINY_RUN, "comms": "specific", "comm_range": 0.8})
    train(cfg, run, progress=False)
    return run


@pytest.fixture(scope="module")
def exported_run(trained_run):
    from training.export import export_run

    out = trained_run.parent / "exported.onnx"
    export_run(trained_run, out)
    return out


def _returns_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if "mean return" in line]


def test_export_command_and_evaluate_print_the_same_returns(trained_run, tmp_path, capsys):
    from swarm_mj.cli import main

    out = tmp_path / "policy.onnx"
    assert main(["export", str(trained_run), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "comms specific" in printed and "obs, set_mask" not in printed
    meta = deploy.load(out).metadata
    assert meta["task"] == "discovery" and meta["robot"]["robot"] == "disc"
    assert meta["links"] == {"comm_range": 0.8, "comm_dropout": 0.0}
    assert meta["source"]["iteration"] == 1 and meta["versions"]["swarm_mj"]
    assert main(["evaluate", str(trained_run), "--episodes", "3"]) == 0
    from_torch = _returns_lines(capsys.readouterr().out)
    assert main(["evaluate", str(out), "--episodes", "3"]) == 0
    from_onnx = _returns_lines(capsys.readouterr().out)
    assert len(from_torch) == 2 and from_onnx == from_torch


def test_evaluate_returns_are_equal_episode_by_episode(trained_run, exported_run):
    from training.evaluate import evaluate_checkpoint

    out = exported_run
    torch_result = evaluate_checkpoint(trained_run, episodes=3, comm_range=None)
    onnx_result = evaluate_checkpoint(out, episodes=3, comm_range=None)
    assert onnx_result["links"]["evaluated"]["comm_range"] is None
    assert np.allclose(onnx_result["returns"], torch_result["returns"], atol=1e-6)
    assert onnx_result["random_returns"] == torch_result["random_returns"]


def test_export_refuses_to_overwrite_without_force(trained_run, tmp_path, capsys):
    from swarm_mj.cli import main

    out = tmp_path / "policy.onnx"
    out.write_text("keep me")
    with pytest.raises(SystemExit) as stop:
        main(["export", str(trained_run), "--out", str(out)])
    assert stop.value.code == 2
    assert "--force" in capsys.readouterr().err and out.read_text() == "keep me"
    assert main(["export", str(trained_run), "--out", str(out), "--force"]) == 0
    assert deploy.load(out).metadata["format"] == deploy.FORMAT


def test_record_takes_an_exported_policy(exported_run):
    from swarm_mj.deploy import load_policy

    out = exported_run
    env = swarm_mj.make_env("discovery", num_envs=2, n_agents=4)
    act = load_policy(str(out), env)
    obs, _ = env.reset(seed=0)
    assert act(obs, env.agent_positions()).shape == (2, 4, env.act_dim)
