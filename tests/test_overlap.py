"""The overlapped loop (``overlap=True``): the update of iteration k in a second thread while
the rollout of k+1 acts with the policy one update behind. Deterministic for a seed, a
resume continues it bit for bit, and the sequential loop is untouched."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from swarm_mj.errors import UserError
from tests.test_train import ITERATION, _params, _rows, tiny
from training import train as train_cli

TIMES = ("rollout_sps", "update_sps", "sps")


def _equal(a, b) -> bool:
    """Bitwise equality of (nested dicts of) tensors: a mixed team keeps one state per kind."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    return torch.equal(a, b)


def _metrics(run) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMES} for r in _rows(run / "metrics.jsonl")]


def test_an_overlapped_run_is_deterministic_and_acts_one_update_behind(tmp_path):
    cfg = tiny(overlap=True, steps=4 * ITERATION)
    train_cli.train(cfg, tmp_path / "a", progress=False)
    train_cli.train(cfg, tmp_path / "b", progress=False)
    assert _equal(_params(tmp_path / "a"), _params(tmp_path / "b"))
    assert _metrics(tmp_path / "a") == _metrics(tmp_path / "b")
    sequential = tmp_path / "sequential"
    train_cli.train(dataclasses.replace(cfg, overlap=False), sequential, progress=False)
    overlapped, plain = _metrics(tmp_path / "a"), _metrics(sequential)
    # the first two rollouts act with the initial policy either way (in the sequential loop
    # the second acts after one update): the first iteration is the same, the second not
    assert overlapped[0] == plain[0]
    assert overlapped[1]["episode_return"] != plain[1]["episode_return"] or (
        overlapped[1]["policy_loss"] != plain[1]["policy_loss"]
    )


@pytest.mark.parametrize(
    ("comms", "robot"), [("none", "disc"), ("specific", "disc"), ("none", "disc:1,diffdrive:2")]
)
def test_an_overlapped_run_resumes_bit_for_bit(tmp_path, comms, robot):
    straight, split = tmp_path / "straight", tmp_path / "split"
    cfg = tiny(comms=comms, robot=robot, n_agents=3, overlap=True, steps=5 * ITERATION)
    cfg = dataclasses.replace(cfg, checkpoint_every=2)
    train_cli.train(cfg, straight, progress=False)
    train_cli.train(dataclasses.replace(cfg, steps=2 * ITERATION), split, progress=False)
    argv = ["--out", str(split), "--resume", "--steps", str(5 * ITERATION), "--quiet"]
    assert train_cli.main(argv) == 0
    assert _equal(_params(straight), _params(split))
    assert _metrics(straight) == _metrics(split)
    assert _rows(straight / "eval.jsonl") == _rows(split / "eval.jsonl")
    ckpt_a = torch.load(straight / "checkpoint.pt", weights_only=True)
    ckpt_b = torch.load(split / "checkpoint.pt", weights_only=True)
    assert torch.equal(ckpt_a["torch_rng"], ckpt_b["torch_rng"])
    assert _equal(ckpt_a["behaviour"]["agent"], ckpt_b["behaviour"]["agent"])


def test_a_sequential_checkpoint_is_not_resumed_overlapped(tmp_path):
    run = tmp_path / "run"
    train_cli.train(tiny(steps=ITERATION), run, progress=False)
    ckpt = torch.load(run / "checkpoint.pt", weights_only=True)
    ckpt["config"].pop("overlap")  # as written before the field existed
    torch.save(ckpt, run / "checkpoint.pt")
    with pytest.raises(UserError, match="without it"):
        train_cli.train(tiny(overlap=True, steps=2 * ITERATION), run, resume=True, progress=False)
