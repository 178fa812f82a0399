"""The bench's arithmetic and that it runs; no test asserts a time."""

import json

import pytest

from swarm_mj import bench
from swarm_mj.cli import main


def test_steps_per_second_arithmetic():
    assert bench.steps_per_second(32, 100, 2.0) == 1600.0
    with pytest.raises(ValueError):
        bench.steps_per_second(1, 1, 0.0)


def test_row_ratios():
    row = bench.Row(
        "discovery",
        "disc",
        32,
        4,
        steps_per_s=3000.0,
        physics_steps_per_s=4000.0,
        vmas_steps_per_s=300.0,
    )
    assert row.ceiling_fraction == 0.75 and row.vmas_ratio == 10.0
    assert bench.Row("pursuit", "disc", 1, 4, 10.0).vmas_ratio is None
    d = row.to_dict()
    assert d["vmas_ratio"] == 10.0 and d["ceiling_fraction"] == 0.75


def test_scaling_summary_is_cost_per_agent_step():
    rows = [
        bench.Row("d", "disc", 64, 4, 8000.0),
        bench.Row("d", "disc", 64, 8, 4000.0),
        bench.Row("d", "disc", 64, 16, 1000.0),
    ]
    text = bench.scaling_summary(rows)
    assert "x1.00" in text.splitlines()[1]  # twice the agents at half the rate: linear
    assert "x2.00" in text.splitlines()[2]  # four times the agents at an eighth: quadratic


def test_format_rows_marks_missing_peer():
    table = bench.format_rows([bench.Row("pursuit", "disc", 1, 4, 1234.0, 2000.0)])
    assert "| 1,234 | - | - | 2,000 | 0.62 |" in table


def test_bench_cli_runs_tiny_and_writes_json(tmp_path, capsys):
    path = tmp_path / "bench.json"
    code = main(
        [
            "bench",
            "--tasks",
            "discovery,pursuit",
            "--num-envs",
            "2",
            "--agents",
            "2,3",
            "--seconds",
            "0.05",
            "--json",
            str(path),
            "--no-memory",
            "--robots",
            "disc,diffdrive",
        ]
    )
    assert code == 0
    result = json.loads(path.read_text())
    assert [r["task"] for r in result["throughput"]] == ["discovery", "pursuit"]
    assert [r["n_agents"] for r in result["scaling"]] == [2, 3, 2, 3]
    assert [r["robot"] for r in result["per_robot"]] == ["disc", "diffdrive"] * 2
    assert all(r["steps_per_s"] > 0 and 0 < r["ceiling_fraction"] for r in result["throughput"])
    assert "machine:" in capsys.readouterr().out


def test_vs_vmas_without_vmas_says_how_to_install(monkeypatch, capsys):
    monkeypatch.setattr(bench, "vmas_available", lambda: False)
    assert main(["bench", "--vs-vmas", "--num-envs", "1", "--agents", "2"]) == 2
    assert "pip install -e '.[bench]'" in capsys.readouterr().err


def test_peak_memory_probe_runs():
    assert 10 < bench.peak_memory_mib("discovery", 2, 2, steps=2) < 4096


def test_measure_interleaves_rounds_and_keeps_each_best(monkeypatch):
    clock, calls = [0.0], []
    monkeypatch.setattr(bench.time, "perf_counter", lambda: clock[0])

    def stepper(name, seconds_per_round):
        def step():
            done = sum(c == name for c in calls) - 3  # after the 3 warm-up calls
            clock[0] += seconds_per_round[max(done, 0) // 4]
            calls.append(name)

        return step

    sps = bench.measure(
        {
            "a": (10, stepper("a", [0.01, 0.005, 0.01])),  # a burst of speed in round 2
            "b": (1, stepper("b", [0.02, 0.02, 0.001])),
        },
        min_seconds=0.0,
        min_steps=4,
        rounds=3,
    )
    assert sps == pytest.approx({"a": 10 / 0.005, "b": 1 / 0.001})
    assert calls == ["a"] * 3 + ["b"] * 3 + (["a"] * 4 + ["b"] * 4) * 3


def test_rounds_span_a_whole_default_episode():
    import swarm_mj

    assert swarm_mj.make_env("discovery").config.max_steps == bench.EPISODE_STEPS
