"""The README's main job runs end to end (tiny sizes) and leaves complete MCAP episodes."""

from swarm_mj.cli import main as cli
from training.quickstart import main as quickstart


def test_quickstart_tiny_writes_verifiable_episodes(tmp_path, capsys):
    code = quickstart(
        [
            "--steps",
            "160",
            "--pretrain-iters",
            "20",
            "--episodes",
            "2",
            "--num-envs",
            "4",
            "--max-steps",
            "20",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 0
    (root,) = tmp_path.iterdir()
    assert (root / "codec.pt").is_file() and (root / "summary.json").is_file()
    episodes = sorted((root / "episodes").glob("*.mcap"))
    assert [p.name for p in episodes] == ["final-eval.mcap", "training-eval.mcap"]
    out = capsys.readouterr().out
    assert "policy return" in out and "random return" in out
    for path in episodes:
        assert cli(["replay", str(path), "--verify"]) == 0  # complete files, exact replays
