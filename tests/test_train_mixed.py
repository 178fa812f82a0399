"""IPPO on a mixed team (issue #33) at tiny sizes: one policy per kind for every comms
variant, a bit-identical resume, evaluate and record --policy on a mixed run, the run
folder's kind -> agents -> network map, and a codec or policy of another team refused."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from test_train import TINY as ONE_KIND

from swarm_mj.cli import main as swarm_mj
from swarm_mj.comms import SetAutoencoder
from swarm_mj.errors import UserError
from training import evaluate as evaluate_cli
from training import train as train_cli
from training.config import TrainConfig
from training.policy import TeamPolicy, load_policy

TEAM = "disc:2,diffdrive:2"
TINY = {  # test_train's tiny sizes, a mixed team at a fraction of the worlds and steps
    **ONE_KIND,
    "robot": TEAM,
    "num_envs": 3,
    "max_steps": 8,
    "rollout_steps": 8,
    "minibatch_size": 32,
    "eval_episodes": 2,
}
ITERATION = TINY["num_envs"] * TINY["rollout_steps"]


def tiny(**overrides) -> TrainConfig:
    return TrainConfig.from_dict({**TINY, "steps": 2 * ITERATION, **overrides})


def codec_for(path, robot: str, fields: dict[str, list[int]]):
    """A tiny calibrated codec whose metadata says it was pre-trained on ``robot``'s
    messages (``fields``, the message layout)."""
    dim = max(stop for _, stop in fields.values())
    codec = SetAutoencoder(dim, latent_dim=8, max_set_size=8, seed=0)
    codec.calibrate(torch.rand(16, 4, dim), torch.ones(16, 4, dtype=torch.bool))
    codec.save(path, metadata={"robot": robot, "obs_fields": fields, "messages": "team"})
    return path


MESSAGE_FIELDS = {"pos": [0, 2], "vel": [2, 4], "slot": [4, 6], "lidar": [6, 18], "kind": [18, 22]}


@pytest.fixture(scope="module")
def team_codec(tmp_path_factory):
    return codec_for(tmp_path_factory.mktemp("codec") / "team.pt", TEAM, MESSAGE_FIELDS)


def _rows(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.mark.parametrize("comms", ["none", "agnostic", "specific"])
def test_a_mixed_team_trains_one_policy_per_kind(tmp_path, team_codec, comms):
    run = tmp_path / comms
    codec = str(team_codec) if comms == "agnostic" else None
    row = train_cli.train(tiny(comms=comms, codec=codec), run, progress=False)
    for group in ("disc", "diffdrive"):
        for key in ("policy_loss", "value_loss", "kl", "kl_coeff", "explained_variance"):
            assert f"{group}/{key}" in row, (group, key)
    assert row["episodes"] == 3 and "reward/covering" in row
    assert ("codec/recon_error" in row) == (comms == "agnostic")
    # the run folder says which network acts for which agents
    ckpt = torch.load(run / "checkpoint.pt", weights_only=True)
    config = json.loads((run / "config.json").read_text())
    for policies in (ckpt["policies"], config["policies"]):
        assert {g: p["agents"] for g, p in policies.items()} == {
            "disc": [0, 1],
            "diffdrive": [2, 3],
        }
        assert policies["disc"]["network"] == "agent['disc']"
        assert policies["diffdrive"]["robot"] == "diffdrive"
    assert list(ckpt["agent"]) == ["disc", "diffdrive"]
    assert config["obs_dim"] == {"disc": 18, "diffdrive": 20}
    assert config["policy_in_dim"] == {"disc": 8 + 18, "diffdrive": 8 + 20}
    assert set(ckpt["kl_coeff"]) == {"disc", "diffdrive"}
    if comms == "specific":  # one encoder over the common message layout, shipped
        shipped = SetAutoencoder.load(run / "codec.pt")
        assert shipped.obs_dim == 22 and shipped.metadata["robot"] == TEAM
        fresh = SetAutoencoder(22, latent_dim=8, max_set_size=8, seed=0).state_dict()
        moved = [k for k, v in ckpt["codec"].items() if not torch.equal(v, fresh[k])]
        assert any(k.startswith("enc_value") for k in moved)  # both kinds' losses train it
        assert shipped.metadata["obs_fields"]["kind"] == [18, 22]


@pytest.mark.parametrize("comms", ["none", "specific"])
def test_a_mixed_run_resumes_bit_for_bit(tmp_path, comms):
    straight, split = tmp_path / "straight", tmp_path / "split"
    cfg = tiny(comms=comms, steps=3 * ITERATION, checkpoint_every=1, comm_dropout=0.2)
    train_cli.train(cfg, straight, progress=False)
    train_cli.train(dataclasses.replace(cfg, steps=2 * ITERATION), split, progress=False)
    argv = ["--out", str(split), "--resume", "--steps", str(3 * ITERATION), "--quiet"]
    assert train_cli.main([*argv, "--no-record"]) == 0
    a = torch.load(straight / "checkpoint.pt", weights_only=True)
    b = torch.load(split / "checkpoint.pt", weights_only=True)
    for group in ("disc", "diffdrive"):
        assert all(torch.equal(v, b["agent"][group][k]) for k, v in a["agent"][group].items())
    assert a["kl_coeff"] == b["kl_coeff"]
    if comms == "specific":
        assert all(
            torch.equal(v, b["codec"][k]) for k, v in a["codec"].items() if v.isfinite().all()
        )
    drop = ("rollout_sps", "update_sps", "sps")
    for name in ("metrics.jsonl", "eval.jsonl"):
        rows_a = [{k: v for k, v in r.items() if k not in drop} for r in _rows(straight / name)]
        rows_b = [{k: v for k, v in r.items() if k not in drop} for r in _rows(split / name)]
        assert rows_a == rows_b


def test_evaluate_and_record_a_mixed_run(tmp_path, capsys, team_codec):
    run = tmp_path / "run"
    train_cli.train(tiny(comms="agnostic", codec=str(team_codec)), run, progress=False)
    cfg, env, team, _ = load_policy(run / "checkpoint.pt")
    assert (
        isinstance(team, TeamPolicy) and env.mixed and list(team.policies) == ["disc", "diffdrive"]
    )
    assert evaluate_cli.main([str(run), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "policy" in out and "random" in out
    result = evaluate_cli.evaluate_checkpoint(run, episodes=2, seed=1)
    assert len(result["returns"]) == len(result["random_returns"]) == 2
    mcap = tmp_path / "policy.mcap"
    record = ["record", "--task", "discovery", "--robot", TEAM, "--episodes", "1"]
    record += ["--max-steps", "8", "--policy", str(run), "--out", str(mcap)]
    assert swarm_mj(record) == 0
    assert swarm_mj(["replay", str(mcap), "--verify"]) == 0


def test_a_policy_or_codec_of_another_team_is_refused(tmp_path, capsys):
    run = tmp_path / "mixed"
    train_cli.train(tiny(steps=ITERATION), run, progress=False)
    # the mixed policy recorded in a one-kind env, and in a team of other counts
    for robot, diff in (("disc", "diffdrive: 2 (policy) vs 0 (env)"), ("disc:1,diffdrive:3", "")):
        out = tmp_path / f"{robot}.mcap"
        argv = ["record", "--task", "discovery", "--robot", robot, "--episodes", "1"]
        assert swarm_mj([*argv, "--max-steps", "8", "--policy", str(run), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "trained for the team 'disc:2,diffdrive:2'" in err and diff in err
    # a one-kind policy in a mixed env
    plain = tmp_path / "plain"
    train_cli.train(tiny(robot="disc", steps=ITERATION), plain, progress=False)
    argv = ["record", "--task", "discovery", "--robot", TEAM, "--episodes", "1"]
    assert swarm_mj([*argv, "--max-steps", "8", "--policy", str(plain), "--out", "x.mcap"]) == 2
    assert "disc: 4 (policy) vs 2 (env)" in capsys.readouterr().err
    with pytest.raises(UserError, match="team 'disc:2,diffdrive:2'.*cannot run 6"):
        evaluate_cli.evaluate_checkpoint(run, episodes=2, n_agents=6)
    # a codec of one kind (its own observations), or of another team's messages
    one_kind = {"pos": [0, 2], "vel": [2, 4], "slot": [4, 6], "lidar": [6, 18]}
    for robot, fields in (("disc", one_kind), ("disc:3,diffdrive:1", MESSAGE_FIELDS)):
        codec = codec_for(tmp_path / f"{robot}.pt", robot, fields)
        with pytest.raises(UserError, match=f"trained on robot '{robot}', this run uses '{TEAM}'"):
            train_cli.train(
                tiny(comms="agnostic", codec=str(codec)), tmp_path / robot, progress=False
            )


def test_the_cli_trains_a_mixed_team(tmp_path):
    run = tmp_path / "run"
    argv = ["--out", str(run), "--robot", TEAM, "--num-envs", "2", "--rollout-steps", "8"]
    argv += ["--max-steps", "8", "--steps", "16", "--eval-every", "1", "--eval-episodes", "2"]
    assert train_cli.main([*argv, "--width", "16", "--threads", "1", "--quiet"]) == 0
    (episodes,) = (run / "episodes").glob("eval-*.mcap")
    assert swarm_mj(["replay", str(episodes), "--verify"]) == 0


def test_a_mixed_run_names_each_kind_file_and_refuses_an_edited_one(tmp_path, capsys):
    from pathlib import Path

    from swarm_mj.robots import robot_sha256

    bot = tmp_path / "bot.xml"  # a user robot beside a built-in one
    bot.write_text((Path(__file__).parents[1] / "assets/robots/disc.xml").read_text())
    team, run = f"{bot}:2,diffdrive:2", tmp_path / "run"
    train_cli.train(tiny(robot=team, steps=ITERATION), run, progress=False)
    config = json.loads((run / "config.json").read_text())
    shas = {"bot": robot_sha256(bot), "diffdrive": robot_sha256("diffdrive")}
    assert config["robot"]["kinds"] == {
        "bot": {"robot": str(bot), "sha256": shas["bot"]},
        "diffdrive": {"robot": "diffdrive", "sha256": shas["diffdrive"]},
    }
    assert config["robot"]["sha256"]  # the team's, of both kinds' records
    for group, sha in shas.items():  # the env's record (recordings) and the policy map
        assert config["env"]["team"][group]["sha256"] == sha
        assert config["policies"][group]["sha256"] == sha
    bot.write_text(bot.read_text().replace("<mujoco", "<!-- edited -->\n<mujoco", 1))
    for argv in (
        ["train", "--out", str(run), "--resume", "--steps", str(2 * ITERATION), "--quiet"],
        ["evaluate", str(run), "--episodes", "2"],
    ):
        try:
            code = swarm_mj(argv)
        except SystemExit as exc:  # train exits with the code, evaluate returns it
            code = exc.code
        err = capsys.readouterr().err
        assert code == 2
        assert f"robot file {bot} (the team's 'bot')" in err and "changed since" in err, err
