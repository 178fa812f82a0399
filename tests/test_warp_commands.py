"""``--backend`` and ``--device`` on the commands that build envs (issue #36): bench, run,
record, train, evaluate, bench_train. The flags are wired and checked everywhere; with the ``warp``
extra, each command runs on Warp's CPU device (a few worlds and steps; the kernels come from
``swarm_mj.warp_sim.kernel_cache_dir()`` after a machine's first run)."""

from __future__ import annotations

import importlib.util
import json

import pytest
from helpers import gpu_mirrors

from swarm_mj import bench
from swarm_mj.cli import build_parser
from swarm_mj.cli import main as cli
from swarm_mj.errors import ConfigError
from swarm_mj.sim import BatchSim
from training import bench_train
from training import evaluate as evaluate_cli
from training import time_to_return as ttr
from training import train as train_cli
from training.config import DECISIVE, TrainConfig
from training.envs import default_make_env, on_engine

HAVE_WARP = all(importlib.util.find_spec(m) for m in ("warp", "mujoco_warp"))
needs_warp = pytest.mark.skipif(
    not HAVE_WARP, reason="the warp extra is not installed (pip install -e '.[warp]')"
)
TINY_RUN = [
    "--num-envs", "2", "--max-steps", "10", "--rollout-steps", "10", "--width", "8",
    "--minibatch-size", "20", "--eval-every", "2", "--eval-episodes", "2",
    "--checkpoint-every", "1", "--threads", "1", "--quiet", "--no-tensorboard", "--no-record",
]  # fmt: skip
"""A two-world, ten-step run: 20 env steps an iteration."""


# --- everywhere: defaults, wiring and the errors ------------------------------------------
def test_the_c_engine_on_the_cpu_stays_the_default_everywhere():
    cfg = TrainConfig()
    assert (cfg.backend, cfg.device) == ("c", "cpu")
    assert (DECISIVE["backend"], DECISIVE["device"]) == ("c", "cpu")
    assert TrainConfig.from_dict({}, preset="paper").backend == "c"
    env = default_make_env(TrainConfig(num_envs=2), 2, 0)
    assert env.config.backend == "c" and type(env.sim) is BatchSim
    args = build_parser().parse_args(["bench"])
    assert (args.backend, args.device) == ("c", "cpu")
    assert evaluate_cli.build_parser().parse_args(["RUN"]).backend is None  # the run's own


def test_the_mixed_team_check_leaves_the_engine_out_of_its_jobs():
    """Its jobs write the default preset out field by field; the engine fields stay out, so
    the jobs stored before these fields existed keep their spec."""
    from training.experiments import common, mixed_team

    budget = common.resolve_budget("default")
    for job in mixed_team.jobs(budget, budget.seeds):
        assert not {"backend", "device"} & set(job.config), job.name


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"backend": "jax"}, "backend must be one of c, warp, got 'jax'"),
        ({"backend": "warp", "device": "gpu"}, "device must be cpu, cuda or cuda:N"),
        ({"device": "cuda"}, "--device cuda needs --backend warp"),
    ],
)
def test_a_bad_backend_or_device_is_one_config_error(values, message):
    with pytest.raises(ConfigError, match=message):
        TrainConfig.from_dict(values)


def test_each_command_refuses_a_device_without_the_warp_backend(tmp_path, capsys):
    assert cli(["bench", "--device", "cuda"]) == 2
    assert "--device cuda needs --backend warp" in capsys.readouterr().err
    assert cli(["run", "--device", "cuda"]) == 2
    assert "device = 'cuda' needs backend='warp'" in capsys.readouterr().err
    assert cli(["record", "--device", "cuda", "--out", str(tmp_path / "x.mcap")]) == 2
    assert "device = 'cuda' needs backend='warp'" in capsys.readouterr().err
    assert not (tmp_path / "x.mcap").exists()
    with pytest.raises(SystemExit) as exit_:
        train_cli.main(["--out", str(tmp_path / "run"), "--device", "cuda"])
    assert exit_.value.code == 2
    assert "--device cuda needs --backend warp" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_cli.main(["--out", str(tmp_path / "run"), "--backend", "jax"])
    assert "invalid choice: 'jax'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="needs --backend warp"):
        bench_train.main(["--device", "cuda"])
    out = ["--out", str(tmp_path / "speed"), "--configs", "smoke"]
    assert (
        bench_train.main(["--time-to-return", "--backend", "warp", "--until", "budget", *out]) == 2
    )
    assert "--until budget runs on the C backend only" in capsys.readouterr().out
    assert not (tmp_path / "speed").exists()  # refused before any job
    with pytest.raises(ConfigError, match="needs --backend warp"):
        bench_train.main(["--time-to-return", "--device", "cuda", *out])


def test_bench_hands_its_engine_flags_to_the_measurement(monkeypatch):
    seen = {}
    monkeypatch.setattr(bench, "run", lambda *args, **kw: seen.update(kw))
    assert cli(["bench", "--backend", "warp", "--device", "cuda:1", "--no-memory"]) == 0
    assert (seen["backend"], seen["device"]) == ("warp", "cuda:1")


def test_evaluate_on_another_engine_rebuilds_the_runs_env_there(monkeypatch):
    built = []
    monkeypatch.setattr(
        "training.envs.default_make_env", lambda cfg, *a: built.append(cfg) or "env"
    )
    cfg = TrainConfig(backend="warp", device="cuda")
    assert on_engine("c")(cfg, 2, 0) == "env"
    assert (built[-1].backend, built[-1].device) == ("c", "cpu")
    on_engine(None, "cpu")(cfg, 2, 0)
    assert (built[-1].backend, built[-1].device) == ("warp", "cpu")


# --- with the extra: each command on Warp's CPU device ------------------------------------
@needs_warp
def test_bench_rows_on_warp():
    row = bench.measure_row("discovery", 2, 4, "disc", False, 0.0, backend="warp")
    assert row.steps_per_s > 0 and row.physics_steps_per_s > 0
    assert "| discovery | disc | 2 | 4 |" in bench.format_rows([row])


@needs_warp
@pytest.mark.slow
def test_the_bench_command_on_warp_prints_rows_and_names_the_engine(tmp_path, capsys):
    path = tmp_path / "bench.json"
    argv = ["bench", "--backend", "warp", "--tasks", "discovery", "--num-envs", "2"]
    argv += ["--agents", "4", "--robots", "", "--teams", "", "--seconds", "0.01"]
    assert cli([*argv, "--no-memory", "--json", str(path)]) == 0
    out = capsys.readouterr().out
    assert "backend: warp on device cpu" in out and "| discovery | disc | 2 | 4 |" in out
    result = json.loads(path.read_text())
    assert (result["backend"], result["device"]) == ("warp", "cpu")


@needs_warp
def test_a_warp_recording_from_the_command_replays_exactly(tmp_path, capsys):
    from swarm_mj.record import read_recording

    path = tmp_path / "warp.mcap"
    argv = ["record", "--backend", "warp", "--num-envs", "2", "--episodes", "1"]
    assert cli([*argv, "--max-steps", "8", "--out", str(path), "--no-scene"]) == 0
    assert read_recording(path).config["env"]["backend"] == "warp"
    assert cli(["replay", str(path), "--verify"]) == 0
    assert "exact" in capsys.readouterr().out


@needs_warp
def test_a_warp_run_names_its_engine_resumes_on_it_and_evaluates(tmp_path, capsys, monkeypatch):
    """Under a GPU's host-mirror rules (``helpers.gpu_mirrors``): a device-resident run that
    read the host without ``pull_host`` would be refused, as on a GPU."""
    gpu_mirrors(monkeypatch)
    run = tmp_path / "run"
    assert train_cli.main(["--out", str(run), "--backend", "warp", "--steps", "40", *TINY_RUN]) == 0
    saved = json.loads((run / "config.json").read_text())
    assert (saved["train"]["backend"], saved["train"]["device"]) == ("warp", "cpu")
    assert saved["env"]["env"]["backend"] == "warp"
    with pytest.raises(SystemExit):  # a resume keeps the engine the policy learnt in
        train_cli.main(["--out", str(run), "--resume", "--backend", "c"])
    assert "cannot change backend" in capsys.readouterr().err
    assert train_cli.main(["--out", str(run), "--resume", "--steps", "60", "--quiet"]) == 0
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    assert evaluate_cli.main([str(run), "--episodes", "2"]) == 0
    assert "backend warp on cpu" in capsys.readouterr().out
    assert evaluate_cli.main([str(run), "--episodes", "2", "--backend", "c"]) == 0
    assert "backend" not in capsys.readouterr().out.splitlines()[0]  # the C engine's line


@needs_warp
def test_time_to_return_jobs_train_on_the_warp_backend(tmp_path):
    """``bench_train --time-to-return --backend warp``: each job's env on Warp (the policy
    on the CPU), its file named for the engine beside the C jobs', its row labelled."""
    job = ttr.SpeedJob("smoke", "none", 0, "threshold", backend="warp", device="cpu")
    assert job.name == "smoke-none-s0-threshold-warp-cpu"
    assert ttr.SpeedJob("smoke", "none", 0, "threshold").name == "smoke-none-s0-threshold"
    record = ttr.spawn(job)
    assert (record["config"]["backend"], record["config"]["device"]) == ("warp", "cpu")
    assert record["env_steps"] == 80 and record["job"]["backend"] == "warp"
    path = ttr.result_path(tmp_path, ttr.cpu_key(record["machine"]), job)
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(record))
    assert "| smoke | none | threshold, env on warp cpu | 1 |" in ttr.table(tmp_path)


@needs_warp
def test_bench_trains_phase_split_keeps_a_gpus_host_mirror_rules(monkeypatch):
    """bench_train steps the host env after its device-resident iteration: under a GPU's
    rules it must pull the device state first (it did not, and on a GPU the refusal stopped
    the bench after its first table)."""
    gpu_mirrors(monkeypatch)
    cfg = TrainConfig.from_dict(
        {"backend": "warp", "num_envs": 2, "rollout_steps": 5, "width": 8, "minibatch_size": 10}
    )
    s = bench_train.build(cfg)
    assert s.rollout_env is not s.env and not s.env.sim.on_host  # device-resident, GPU rules
    bench_train.best_iteration(s, 1)
    assert set(bench_train.env_split(s, 2)) == {"env step", "physics", "lidar and observations"}
    assert bench_train.policy_split(s, 2)


@pytest.mark.parametrize("gpu_bf16", [True, False])
def test_auto_precision_on_a_gpu_follows_the_gpu_not_the_cpu(monkeypatch, gpu_bf16):
    import torch

    from training import config

    monkeypatch.setattr(config, "bf16_is_fast", lambda: not gpu_bf16)  # the CPU says otherwise
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: gpu_bf16)
    gpu = TrainConfig(backend="warp", device="cuda")
    assert gpu.precision == ("bf16" if gpu_bf16 else "fp32")
    assert TrainConfig(backend="warp").precision == ("fp32" if gpu_bf16 else "bf16")
