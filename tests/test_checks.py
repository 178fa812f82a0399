"""The checks beside the paper's experiments: the precision check and the Pursuit pilot."""

from __future__ import annotations

import numpy as np
import pytest

from training.experiments import CHECKS, EXPERIMENTS
from training.experiments.__main__ import main
from training.experiments.pursuit_pilot import verdict


@pytest.mark.parametrize(
    "policy, random, passes",
    [
        (np.full(100, 2.0) + np.linspace(-0.5, 0.5, 100), np.full(100, 0.3), True),
        (np.full(100, 0.7), np.full(100, 0.3), False),  # not random + 0.5
        (np.full(100, 2.0), np.full(100, 1.2), False),  # not 2x random
        (np.r_[np.full(50, 10.0), np.zeros(50)], np.r_[np.zeros(50), np.full(50, 8.0)], False),
    ],
)
def test_the_pilot_rule_is_the_preregistered_one(policy, random, passes):
    ok, figures = verdict(policy, random)
    assert ok is passes
    assert figures["policy"] == pytest.approx(policy.mean())
    assert figures["low"] <= figures["diff"] <= figures["high"]


def test_checks_are_not_part_of_all():
    assert not set(CHECKS) & set(EXPERIMENTS)


@pytest.mark.parametrize("name", sorted(CHECKS))
def test_a_check_runs_resumes_and_prints_its_table(name, tmp_path, capsys):
    argv = [name, "--budget", "smoke", "--out", str(tmp_path), "--seeds", "0", "--threads", "1"]
    assert main([*argv, "--quiet"]) == 0
    assert main([*argv, "--quiet"]) == 0  # everything finished: skipped
    assert "0 run" in capsys.readouterr().err
    assert main([*argv, "--table"]) == 0
    table = capsys.readouterr().out
    assert "| 0 |" in table or "| none |" in table
    assert "not finished" not in table


def test_two_local_workers_give_the_sequential_results(tmp_path):
    import json

    # the same threads per job (1): the thread count is part of what makes a run
    argv = ["precision", "--budget", "smoke", "--seeds", "0", "--quiet", "--threads", "1"]
    assert main([*argv, "--out", str(tmp_path / "seq")]) == 0
    assert main([*argv, "--out", str(tmp_path / "pool"), "--jobs", "2"]) == 0
    runs = sorted(
        p.relative_to(tmp_path / "seq") for p in (tmp_path / "seq").rglob("metrics.jsonl")
    )
    assert len(runs) == 4
    for run in runs:
        a, b = (
            [{k: v for k, v in json.loads(line).items() if not k.endswith("sps")}
             for line in (tmp_path / side / run).read_text().splitlines()]
            for side in ("seq", "pool")
        )  # fmt: skip
        assert a == b
