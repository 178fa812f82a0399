"""Training logs its evaluation episodes to MCAP through the record writer."""

from mcap.reader import make_reader

from swarm_mj.cli import main


def test_train_writes_verifiable_eval_episodes(tmp_path):
    run = tmp_path / "run"
    args = [
        "train",
        "--num-envs",
        "4",
        "--rollout-steps",
        "20",
        "--max-steps",
        "20",
        "--steps",
        "160",
        "--eval-every",
        "1",
        "--eval-episodes",
        "2",
        "--out",
        str(run),
        "--quiet",
    ]
    assert main(args) == 0
    (path,) = (run / "episodes").glob("eval-*.mcap")
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic for c in summary.channels.values()}
    assert {"/swarm/step", "/foxglove/scene"} <= topics
    assert main(["replay", str(path), "--verify"]) == 0
    assert main(args[:-1] + ["--steps", "240", "--resume", "--quiet"]) == 0  # a new file
    assert len(list((run / "episodes").glob("eval-*.mcap"))) == 2
    assert main(["train", "--no-record", *args[1:-2], str(tmp_path / "r2"), "--quiet"]) == 0
    assert not (tmp_path / "r2" / "episodes").exists()


def test_record_a_trained_checkpoint(tmp_path):
    run = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--num-envs",
                "2",
                "--rollout-steps",
                "10",
                "--max-steps",
                "10",
                "--steps",
                "20",
                "--out",
                str(run),
                "--quiet",
                "--no-record",
            ]
        )
        == 0
    )
    path = tmp_path / "policy.mcap"
    assert (
        main(
            [
                "record",
                "--task",
                "discovery",
                "--episodes",
                "1",
                "--policy",
                str(run),
                "--max-steps",
                "10",
                "--out",
                str(path),
            ]
        )
        == 0
    )
    assert main(["replay", str(path), "--verify"]) == 0
