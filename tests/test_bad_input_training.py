"""Bad inputs and faults of the learning commands, through the front door (``swarm-mj``).

Each case asserts the exit status (2), that the one-line message names the problem, that no
traceback is printed, and that nothing already written changed (hashes before and after).
Faults: a second writer of a run folder, and a kill in the middle of a checkpoint write.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from swarm_mj import cli
from swarm_mj.comms import SetAutoencoder
from swarm_mj.outputs import hold

TINY = [
    "--num-envs", "2", "--max-steps", "10", "--rollout-steps", "10", "--width", "8",
    "--num-epochs", "1", "--minibatch-size", "20", "--eval-every", "1", "--eval-episodes",
    "2", "--checkpoint-every", "1", "--threads", "1", "--latent-dim", "8",
    "--max-set-size", "8", "--quiet", "--no-record",
]  # fmt: skip
PRETRAIN_TINY = [
    "--set-sizes", "1,2", "--latent", "8", "--iters", "3", "--batch", "8", "--rollout-envs",
    "4", "--rollout-steps", "5", "--heldout-sets", "16", "--no-progress",
]  # fmt: skip


def tree_hashes(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root`` (lock files excepted: they are the lock)."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not p.name.endswith(".lock") and p.name != ".lock"
    }


def run_cli(argv: list[str], capsys) -> tuple[int, str]:
    try:
        code = cli.main(argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """A finished tiny run, a codec of the disc robot, a codec of the square robot, a file."""
    root = tmp_path_factory.mktemp("bad-input")
    assert cli.main(["train", "--out", str(root / "run"), "--steps", "40", *TINY]) in (0, None)
    for robot in ("disc", "square"):
        codec = SetAutoencoder(18, latent_dim=8, max_set_size=8, seed=0)
        codec.metadata = {"robot": robot}
        codec.save(root / f"codec-{robot}.pt")
    (root / "garbage.pt").write_bytes(b"not a checkpoint at all")
    (root / "a-file").write_text("precious\n")
    return root


def _bad_config(root: Path) -> list[str]:
    (root / "run-broken").mkdir(exist_ok=True)
    for name in ("checkpoint.pt", "metrics.jsonl"):
        (root / "run-broken" / name).write_bytes((root / "run" / name).read_bytes())
    (root / "run-broken" / "config.json").write_text("{ torn")
    return []


CASES = [
    # (name, argv with {root}, message, setup)
    ("train into a file", ["train", "--out", "{root}/a-file", *TINY], "is a file", None),
    (
        "train into a folder below a file",
        ["train", "--out", "{root}/a-file/run", *TINY],
        "is a file, not a folder",
        None,
    ),
    ("train over a run", ["train", "--out", "{root}/run", *TINY], "already holds a run", None),
    (
        "resume with a torn config.json",
        ["train", "--out", "{root}/run-broken", "--resume", *TINY],
        "not a readable run config",
        _bad_config,
    ),
    (
        "evaluate with a torn config.json",
        ["evaluate", "{root}/run-broken", "--episodes", "2"],
        "not a readable run config",
        _bad_config,
    ),
    (
        "a garbage codec",
        [
            "train",
            "--out",
            "{root}/r2",
            "--comms",
            "agnostic",
            "--codec",
            "{root}/garbage.pt",
            *TINY,
        ],
        "garbage.pt",
        None,
    ),
    (
        "a codec of another robot",
        [
            "train",
            "--out",
            "{root}/r3",
            "--comms",
            "agnostic",
            "--codec",
            "{root}/codec-square.pt",
            "--robot",
            "disc",
            *TINY,
        ],
        "trained on robot 'square'",
        None,
    ),  # fmt: skip
    ("a negative seed", ["train", "--out", "{root}/r4", "--seed", "-1", *TINY], "seed", None),
    (
        "pretrain over an existing file",
        ["pretrain", "--out", "{root}/a-file", *PRETRAIN_TINY],
        "--force",
        None,
    ),
    (
        "pretrain below a file",
        ["pretrain", "--out", "{root}/a-file/x.pt", *PRETRAIN_TINY],
        "is a file",
        None,
    ),
    ("pretrain with a negative seed", ["pretrain", "--seed", "-1", *PRETRAIN_TINY], "seed", None),
    ("evaluate with no agents", ["evaluate", "{root}/run", "--n-agents", "0"], "n-agents", None),
    ("evaluate zero episodes", ["evaluate", "{root}/run", "--episodes", "0"], "episodes", None),
    ("run negative episodes", ["run", "--episodes", "-1"], "episodes", None),
    (
        "bench json below a file",
        ["bench", "--json", "{root}/a-file/b.json", "--num-envs", "1"],
        "is a file",
        None,
    ),
]


@pytest.mark.parametrize("name, argv, message, setup", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_clear_error_and_changes_nothing(
    workspace, capsys, name, argv, message, setup
):
    if setup is not None:
        setup(workspace)
    before = tree_hashes(workspace)
    code, err = run_cli([a.replace("{root}", str(workspace)) for a in argv], capsys)
    assert code == 2, err
    assert message in err, err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) <= 3, err  # one message (argparse may add usage)
    assert tree_hashes(workspace) == before


def test_a_second_writer_of_a_run_folder_is_refused(workspace, capsys):
    run = workspace / "held"
    before = tree_hashes(workspace)
    with hold(run, what="run folder", folder=True):
        code, err = run_cli(["train", "--out", str(run), *TINY], capsys)
    assert code == 2
    assert f"in use by process {os.getpid()}" in err
    assert tree_hashes(workspace) == before


def test_an_edited_robot_file_is_refused_on_resume_and_evaluate(tmp_path, capsys):
    robot = tmp_path / "bot.xml"
    robot.write_text((Path(__file__).parents[1] / "assets/robots/disc.xml").read_text())
    run = tmp_path / "run"
    argv = ["train", "--out", str(run), "--robot", str(robot), "--steps", "20", *TINY]
    assert cli.main(argv) == 0
    assert (run / "checkpoint.pt").is_file()
    robot.write_text(robot.read_text().replace("<mujoco", "<!-- edited -->\n<mujoco", 1))
    before = tree_hashes(run)
    for argv in (
        ["train", "--out", str(run), "--resume", "--steps", "40", *TINY],
        ["evaluate", str(run), "--episodes", "2"],
    ):
        code, err = run_cli(argv, capsys)
        assert code == 2 and "changed since this run started" in err, err
    assert tree_hashes(run) == before


KILLER = textwrap.dedent(
    """
    import os, signal, sys, torch
    from training import checkpoint
    real_save, calls = torch.save, []

    def dying_save(payload, path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:  # the second checkpoint: half a file, then the kill
            f = path if hasattr(path, "write") else open(path, "wb")
            f.write(b"PK\\x03\\x04 torn")
            f.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        return real_save(payload, path, *args, **kwargs)

    torch.save = dying_save
    from swarm_mj import cli
    sys.exit(cli.main(sys.argv[1:]))
    """
)


def test_a_kill_during_a_checkpoint_write_loses_nothing(tmp_path):
    """The checkpoint is written beside the real one and renamed: a kill in the middle of
    the write leaves the previous checkpoint, and --resume then ends bit for bit where an
    uninterrupted run ends."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    argv = ["train", "--steps", "60", *TINY]
    proc = subprocess.run(
        [sys.executable, "-c", KILLER, *argv, "--out", str(killed)], env=env, capture_output=True
    )
    assert proc.returncode == -9, proc.stderr.decode()[-2000:]
    ckpt = torch.load(killed / "checkpoint.pt", weights_only=True)
    assert ckpt["iteration"] == 1  # the first, whole; the torn one is only the .tmp
    assert cli.main(["train", "--out", str(killed), "--resume", *argv[1:]]) in (0, None)
    assert cli.main([*argv, "--out", str(whole)]) in (0, None)
    a = torch.load(killed / "checkpoint.pt", weights_only=True)["agent"]
    b = torch.load(whole / "checkpoint.pt", weights_only=True)["agent"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    rows = [json.loads(x) for x in (killed / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3]
