"""Swapped robot models end to end: a short training run and a recording on diffdrive."""

import pytest

from swarm_mj.cli import main
from swarm_mj.comms import SetAutoencoder


def test_train_a_few_iterations_on_diffdrive(tmp_path):
    run = tmp_path / "run"
    code = main(
        [
            "train",
            "--task",
            "discovery",
            "--robot",
            "diffdrive",
            "--num-envs",
            "4",
            "--rollout-steps",
            "20",
            "--max-steps",
            "20",
            "--steps",
            "240",
            "--out",
            str(run),
            "--quiet",
            "--eval-episodes",
            "2",
        ]
    )
    assert code == 0
    assert (run / "checkpoint.pt").is_file() and (run / "metrics.jsonl").read_text().count(
        "\n"
    ) == 3
    assert '"robot": "diffdrive"' in (run / "config.json").read_text()


def test_record_and_verify_diffdrive(tmp_path, capsys):
    path = tmp_path / "dd.mcap"
    assert (
        main(
            [
                "record",
                "--task",
                "pursuit",
                "--robot",
                "diffdrive",
                "--episodes",
                "1",
                "--max-steps",
                "15",
                "--seed",
                "0",
                "--out",
                str(path),
            ]
        )
        == 0
    )
    assert main(["replay", str(path), "--verify"]) == 0
    assert "every deviation is 0" in capsys.readouterr().out


def test_codec_of_another_robot_is_refused(tmp_path, capsys):
    codec = SetAutoencoder(obs_dim=20, latent_dim=8, max_set_size=8)
    codec.save(tmp_path / "dd.pt")
    with pytest.raises(SystemExit) as exit_info:
        main(
            [
                "train",
                "--task",
                "discovery",
                "--comms",
                "agnostic",
                "--codec",
                str(tmp_path / "dd.pt"),
                "--num-envs",
                "2",
                "--rollout-steps",
                "5",
                "--max-steps",
                "5",
                "--steps",
                "10",
                "--out",
                str(tmp_path / "r"),
                "--quiet",
            ]
        )
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "20-dim" in err and "18" in err and "Traceback" not in err
