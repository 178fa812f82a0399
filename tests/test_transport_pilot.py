"""Transport's references and pilot command: the scripted pusher succeeds where random
forces do not, the committed references rebuild their table, the pilot runs at smoke size."""

import json

import numpy as np
import pytest

from training.experiments import CHECKS, transport_pilot, transport_scripted
from training.experiments.__main__ import main


def test_the_scripted_pusher_succeeds_far_more_often_than_random():
    push, random = transport_scripted.successes("push"), transport_scripted.successes("random")
    assert push.shape == random.shape == (transport_scripted.EPISODES,)
    assert push.mean() >= random.mean() + 0.3
    committed = json.loads(transport_scripted.REFERENCES.read_text())["successes"]
    np.testing.assert_array_equal(push, committed["push"])  # the committed results are these
    np.testing.assert_array_equal(random, committed["random"])
    # v2 and v3 added only reward terms: their references are v1's episodes'; v4 changed the
    # physics (a lighter payload), and the pusher succeeds more often under it
    v1 = json.loads(transport_scripted.references_path(1).read_text())["successes"]
    for version in (2, 3):
        former = json.loads(transport_scripted.references_path(version).read_text())
        assert former["task"] == f"transport-v{version}" and former["successes"] == v1
    assert np.mean(committed["push"]) > np.mean(v1["push"])


def test_the_pilot_refuses_another_versions_folder(tmp_path):
    from training.experiments.common import BUDGETS, ExperimentError

    budget = BUDGETS["default"]
    transport_pilot.check(tmp_path / "transport-v4" / "default", budget)
    for former in ("transport-v1", "transport-v2", "transport-v3"):
        with pytest.raises(ExperimentError, match=former):
            transport_pilot.check(tmp_path / former / "default", budget)


def test_the_references_table_is_rebuilt_from_the_committed_file():
    lines = transport_scripted.table()
    terms = " approach | progress | push | success |"
    assert lines[2] == "| policy | success rate [95% interval] |" + terms
    assert any(line.startswith("| push | 0.73 ") for line in lines)
    v3 = transport_scripted.table(transport_scripted.references_path(3))
    assert any(line.startswith("| push | 0.60 ") for line in v3)
    v2 = transport_scripted.table(transport_scripted.references_path(2))
    assert v2[2] == "| policy | success rate [95% interval] |"  # its file holds no term means


def test_the_pilot_runs_at_smoke_size_and_tables_its_verdict(tmp_path, capsys):
    assert CHECKS["transport-pilot"] is transport_pilot
    out = ["transport-pilot", "--budget", "smoke", "--out", str(tmp_path)]
    assert main(out) == 0
    assert main([*out, "--table"]) == 0
    text = capsys.readouterr().out
    assert "| 0 | 0.00 | 0.00 |" in text and "margin +0.25" in text


def test_the_pass_rule_needs_the_margin_and_an_interval_above_zero():
    random = np.zeros(100)
    assert transport_pilot.verdict(np.r_[np.ones(30), np.zeros(70)], random)[0]
    assert not transport_pilot.verdict(np.r_[np.ones(20), np.zeros(80)], random)[0]
