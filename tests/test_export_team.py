"""Exporting a mixed team's run (issue #33): one ONNX graph with the team's codec and one
network per kind (inputs ``GROUP/obs``, outputs ``GROUP/action``), the same actions as the
torch ``TeamPolicy`` within 1e-5 for every comms variant, ``evaluate policy.onnx`` equal to
``evaluate RUN``, and ``swarm_mj.deploy`` running it without torch."""

from __future__ import annotations

import json
import re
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
from training.config import TrainConfig  # noqa: E402
from training.export import export_policy, team_metadata  # noqa: E402
from training.policy import build_team  # noqa: E402

TOL = 1e-5
TEAM = "disc:2,diffdrive:2"
SMALL = {"width": 32, "depth": 2, "latent_dim": 16, "max_set_size": 8, "robot": TEAM}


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


def team_codec(tmp_path, env, seed: int = 1):
    """A frozen codec of the team's messages with non-trivial normalisation."""
    dim = env.message_fields["kind"].stop
    codec = SetAutoencoder(dim, latent_dim=16, max_set_size=8, seed=seed)
    g = torch.Generator().manual_seed(seed)
    codec.fit_normalisation(torch.randn(256, dim, generator=g) * 0.5)
    x = torch.randn(64, env.n_agents, dim, generator=g)
    codec.fit_latent_normalisation(x, torch.ones(64, env.n_agents, dtype=torch.bool))
    meta = {"robot": env.config.robot, "obs_fields": env.message_fields, "messages": "team"}
    return codec.save(tmp_path / "codec-team.pt", meta)


def team_for(tmp_path, **overrides):
    """A mixed team's policies with scrambled weights, their config and env."""
    values = {**SMALL, **overrides}
    probe = make_env(TrainConfig.from_dict({"robot": values["robot"]}))
    if values.get("comms") == "agnostic":
        values["codec"] = str(team_codec(tmp_path, probe))
    cfg = TrainConfig.from_dict(values)
    env = make_env(cfg)
    team = build_team(cfg, env, seed=3)
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for policy in team.policies.values():
            for p in policy.agent.actor.parameters():
                p.copy_(torch.randn(p.shape, generator=g) * 0.6)
        if team.comms.trained:
            for p in team.comms.codec.parameters():
                p.add_(torch.randn(p.shape, generator=g) * 0.1)
    return cfg, env, team


def frames(env, steps: int = 9, seed: int = 0):
    """(obs, positions) of a random-action rollout, every third step."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    for t in range(steps):
        if t % 3 == 0:
            out.append(({g: o.copy() for g, o in obs.items()}, env.agent_positions().copy()))
        actions = {}
        for group, space in env.group_action_spaces.items():
            shape = (env.num_envs, len(env.groups[group]))
            if env.config.discrete_actions:
                actions[group] = rng.integers(0, space.n, size=shape)
            else:
                size = (*shape, *space.shape)
                actions[group] = rng.uniform(space.low, space.high, size=size).astype(np.float32)
        obs, *_ = env.step(actions)
    return out


VARIANTS = {
    "none": {"comms": "none"},
    "agnostic": {"comms": "agnostic"},
    "specific": {"comms": "specific"},
    "agnostic-range": {"comms": "agnostic", "comm_range": 0.6},
    "specific-ids": {"comms": "specific", "agent_id": True},
    # discrete actions need holonomic kinds: disc and square
    "agnostic-discrete": {
        "comms": "agnostic",
        "discrete_actions": True,
        "robot": "disc:2,square:2",
    },
}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_onnx_equals_the_torch_team_per_comms_variant(tmp_path, variant):
    cfg, env, team = team_for(tmp_path, **VARIANTS[variant])
    path = export_policy(team, team_metadata(cfg, env, team), tmp_path / "team.onnx")
    policy = deploy.load(path, env)
    assert isinstance(policy, deploy.ExportedTeamPolicy)
    assert policy.outputs == [f"{group}/action" for group in env.groups]
    discrete = cfg.discrete_actions
    for obs, positions in frames(env):
        generator = torch.Generator().manual_seed(0)
        want = team.step(obs, positions, generator, deterministic=True)["env_actions"]
        got = policy.act(obs, positions)
        assert list(got) == list(want)
        for group in want:
            assert got[group].shape == want[group].shape
            if discrete:
                assert got[group].dtype == np.int64
                assert np.array_equal(got[group], want[group])
            else:
                assert np.abs(got[group] - want[group]).max() <= TOL
                assert np.abs(want[group]).max() > 0.05  # not near-zero actions


def test_one_robot_acts_as_its_row_of_the_batch(tmp_path):
    cfg, env, team = team_for(tmp_path, comms="agnostic")
    policy = deploy.load(export_policy(team, team_metadata(cfg, env, team), tmp_path / "t.onnx"))
    obs, positions = frames(env)[1]
    batch = policy.act(obs, positions)
    messages = policy.messages(obs)
    assert np.array_equal(messages, env.messages(obs))
    for group, agents in env.groups.items():
        for index, agent in enumerate(agents):
            others = np.delete(messages[0], agent, axis=0)
            one = policy.act_one(group, obs[group][0, index], others, index)
            assert np.abs(one - batch[group][0, index]).max() <= TOL


def test_a_team_policy_in_another_env_is_refused(tmp_path):
    cfg, env, team = team_for(tmp_path, comms="none")
    path = export_policy(team, team_metadata(cfg, env, team), tmp_path / "team.onnx")
    for robot, named in (
        ("disc", "team disc x2, diffdrive x2 (policy) vs disc x4 (env)"),
        ("disc:3,diffdrive:1", "vs disc x3, diffdrive x1 (env)"),
    ):
        other = swarm_mj.make_env("discovery", num_envs=1, n_agents=4, robot=robot)
        with pytest.raises(deploy.PolicyMismatchError, match=re.escape(named)):
            deploy.load(path, other)


# ---------------------------------------------------------------------- a trained run
TINY_RUN = dict(
    robot=TEAM,
    num_envs=3,
    max_steps=16,
    rollout_steps=16,
    width=16,
    num_epochs=1,
    minibatch_size=64,
    eval_every=0,
    checkpoint_every=1,
    threads=1,
    latent_dim=8,
    max_set_size=8,
    steps=48,
)


@pytest.fixture(scope="module")
def mixed_run(tmp_path_factory):
    from training.train import train

    run = tmp_path_factory.mktemp("mixed") / "specific"
    cfg = TrainConfig.from_dict({**TINY_RUN, "comms": "specific", "comm_range": 0.8})
    train(cfg, run, progress=False)
    return run


def _returns_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if "mean return" in line]


def test_export_and_evaluate_a_mixed_run_as_its_torch_policy(mixed_run, tmp_path, capsys):
    from swarm_mj.cli import main
    from training.evaluate import evaluate_checkpoint

    out = tmp_path / "policy.onnx"
    assert main(["export", str(mixed_run), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"team {TEAM}" in printed and "disc/action, diffdrive/action" in printed
    meta = deploy.load(out).metadata
    assert meta["mixed"] and list(meta["groups"]) == ["disc", "diffdrive"]
    run_config = json.loads((mixed_run / "config.json").read_text())
    assert meta["robot"] == run_config["robot"]  # each kind's file and sha256
    assert meta["groups"]["diffdrive"]["agents"] == [2, 3]
    assert (
        meta["groups"]["diffdrive"]["robot"]["sha256"]
        == run_config["robot"]["kinds"]["diffdrive"]["sha256"]
    )
    assert main(["evaluate", str(mixed_run), "--episodes", "3"]) == 0
    from_torch = _returns_lines(capsys.readouterr().out)
    assert main(["evaluate", str(out), "--episodes", "3"]) == 0
    from_onnx = _returns_lines(capsys.readouterr().out)
    assert len(from_torch) == 2 and from_onnx == from_torch
    torch_result = evaluate_checkpoint(mixed_run, episodes=3)
    onnx_result = evaluate_checkpoint(out, episodes=3)
    assert np.allclose(onnx_result["returns"], torch_result["returns"], atol=1e-6)
    assert onnx_result["random_returns"] == torch_result["random_returns"]
    # record --policy takes it, in an env of the team
    mcap = tmp_path / "team.mcap"
    record = ["record", "--task", "discovery", "--robot", TEAM, "--episodes", "1"]
    assert main([*record, "--max-steps", "8", "--policy", str(out), "--out", str(mcap)]) == 0


def test_deploy_runs_a_mixed_team_without_torch(mixed_run, tmp_path):
    from training.export import export_run

    path = tmp_path / "team.onnx"
    export_run(mixed_run, path)
    code = f"""
import sys
import numpy as np
import swarm_mj
from swarm_mj import deploy
env = swarm_mj.make_env("discovery", num_envs=2, robots={{"disc": 2, "diffdrive": 2}}, seed=0)
policy = deploy.load({str(path)!r}, env)
obs, _ = env.reset(seed=0)
for _ in range(3):
    obs, *_ = env.step(policy.act(obs, env.agent_positions()))
one = policy.act_one("diffdrive", obs["diffdrive"][0, 1], env.messages(obs)[0, :3], 1)
assert one.shape == (env.act_dims["diffdrive"],), one.shape
assert "torch" not in sys.modules, "swarm_mj.deploy imported torch"
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
