"""Time to result: the suite's preset stays the settings it registered, a run can stop at a
wall-clock rule, and ``bench_train --time-to-return`` measures and tabulates from files."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from training import time_to_return as ttr
from training import train as train_cli
from training.config import PRESETS, TrainConfig
from training.experiments import common

DEFAULTS_0AC2D38 = dict(
    threads=2,
    num_envs=64,
    rollout_steps=200,
    max_steps=200,
    steps=2_000_000,
    latent_dim=72,
    max_set_size=32,
    codec_metrics_every=10,
    standardise_latent=True,
    width=256,
    depth=2,
    agent_id=False,
    init_log_std=0.0,
    lr=1e-3,
    adam_eps=1e-5,
    gamma=0.99,
    gae_lambda=0.9,
    clip=0.2,
    kl_coeff=0.01,
    kl_target=0.01,
    vf_coeff=1.0,
    ent_coeff=0.0,
    num_epochs=4,
    minibatch_size=1600,
    max_grad_norm=0.5,
    norm_adv=True,
    checkpoint_every=10,
    eval_every=10,
    eval_episodes=20,
    eval_seed=12345,
)
"""The trainer's defaults at commit 0ac2d38, the settings the decisive suite ran with."""


def test_the_decisive_preset_is_the_suites_settings():
    cfg = TrainConfig.from_dict({}, preset="decisive")
    assert {k: getattr(cfg, k) for k in DEFAULTS_0AC2D38} == DEFAULTS_0AC2D38
    assert cfg.precision == TrainConfig(precision="auto").precision  # auto, as it was
    assert train_cli.build_parser().parse_args(["--out", "x", "--preset", "decisive"]).preset


def test_the_default_is_the_configuration_whose_stored_rows_chose_it():
    # the README's time-to-return and quality rows are d-ent0.01's jobs: the default must
    # train exactly what they trained, and the default budgets must write it out
    job = ttr.SpeedJob("d-ent0.01", "none", 0, "threshold")
    chosen = ttr.train_config(job).to_dict()
    default = ttr.train_config(ttr.SpeedJob("default", "none", 0, "threshold")).to_dict()
    assert chosen == default
    assert TrainConfig().ent_coeff == 0.01 and TrainConfig().lr == 2e-3
    for name in ("default", "default-equivalent"):
        train = common.BUDGETS[name].train
        assert {k: train[k] for k in ("lr", "ent_coeff", "width")} == {
            "lr": 2e-3,
            "ent_coeff": 0.01,
            "width": 64,
        }


def test_experiments_build_runs_from_the_decisive_preset_not_the_default(tmp_path, monkeypatch):
    # a change of the trainer's defaults must not reach a run of the suite
    monkeypatch.setitem(PRESETS, "default", {"lr": 0.123, "clip": 0.3})
    budget = common.resolve_budget("smoke")
    job = common.train_job(budget, "discovery", 0)
    common.execute(job, tmp_path, threads=1)
    saved = json.loads((tmp_path / job.name / "config.json").read_text())["train"]
    assert (saved["lr"], saved["clip"]) == (1e-3, 0.2)
    assert saved["width"] == budget.train["width"]  # the budget's overrides still apply


def test_stop_after_ends_the_run_with_its_final_evaluation_and_checkpoint(tmp_path):
    cfg = TrainConfig.from_dict(
        dict(num_envs=2, max_steps=10, rollout_steps=10, width=8, minibatch_size=20, threads=1)
        | dict(steps=5 * 20, eval_every=100, eval_episodes=2, checkpoint_every=0)
    )
    seen = []
    last = train_cli.train(
        cfg, tmp_path, progress=False, stop_after=lambda row: seen.append(row) or len(seen) == 2
    )
    assert last["iteration"] == 2 and [r["iteration"] for r in seen] == [1, 2]
    rows = (tmp_path / "metrics.jsonl").read_text().splitlines()
    evals = [json.loads(line) for line in (tmp_path / "eval.jsonl").read_text().splitlines()]
    assert len(rows) == 2 and [e["iteration"] for e in evals] == [2]
    assert train_cli.load_checkpoint(tmp_path / "checkpoint.pt")["iteration"] == 2


def test_a_job_runs_in_its_own_process_and_the_table_comes_from_the_files(tmp_path):
    record = ttr.spawn(ttr.SpeedJob("smoke", "none", 0, "threshold"))
    assert record["reached"] is None  # 80 steps learn nothing
    assert record["env_steps"] == 80 and record["final_eval"]["n"] == ttr.EVAL_EPISODES
    assert record["config"]["width"] == 16 and record["startup_s"] > 0
    # its seconds count from the spawn: the start-up (imports) comes before the first row
    assert record["timeline"][0][2] > record["startup_s"] > 0
    cpu = ttr.cpu_key(record["machine"])

    def fake(config, seed, seconds):
        out = json.loads(json.dumps(record))
        out["job"] = ttr.SpeedJob(config, "none", seed, "threshold").to_dict()
        out["reached"] = {"seconds": seconds, "steps": 1000 * seconds, "iteration": 3}
        return out

    for seed, (ref, new) in enumerate([(100, 30), (120, 20), (80, 40)]):
        for config, seconds in ((ttr.REFERENCE, ref), ("w64-mb12800", new)):
            job = ttr.SpeedJob(config, "none", seed, "threshold")
            path = ttr.result_path(tmp_path, cpu, job)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(fake(config, seed, seconds)))
    screen = fake("zz-screen", 0, 5)  # a screen of 2 jobs at once, sorted last
    screen["parallel_jobs"] = 2
    path = ttr.result_path(tmp_path, cpu, ttr.SpeedJob("zz-screen", "none", 0, "threshold"), 2)
    path.write_text(json.dumps(screen))
    rows = {line.split("|")[1].strip(): line for line in ttr.table(tmp_path).splitlines()[3:]}
    assert "| threshold, 2 at once |" in rows["zz-screen"] and "| n/c |" in rows["zz-screen"]
    assert "| 30, 20, 40 | 30 |" in rows["w64-mb12800"]  # per seed, then the median
    assert "| 0.30 |" in rows["w64-mb12800"]  # median 30 s over the reference's 100 s
    assert "| 100, 120, 80 | 100 |" in rows[ttr.REFERENCE]


def test_cpu_kinds_get_their_own_folder():
    amd = {"cpu_id": "AuthenticAMD family 25 model 17 stepping 1"}
    intel = {"cpu_id": "GenuineIntel family 6 model 143 stepping 8"}
    assert (ttr.cpu_key(amd), ttr.cpu_key(intel), ttr.cpu_key({})) == (
        "amd-f25-m17",
        "intel-f6-m143",
        "unknown",
    )


def _record(config, comms, seed, until, timeline, final=(5.0, 4.0, 6.0), parallel=1):
    return {
        "job": ttr.SpeedJob(config, comms, seed, until).to_dict(),
        "machine": {"cpu_id": "AuthenticAMD family 25 model 17 stepping 1"},
        "parallel_jobs": parallel,
        "timeline": timeline,
        "env_steps": timeline[-1][1],
        "final_eval": dict(zip(("mean", "ci_low", "ci_high"), final, strict=True), n=100),
    }


def test_the_wall_budget_becomes_the_env_steps_each_configuration_trains_in_it():
    # the reference: first iteration (10,000 steps) ends at 14 s, then 1 s per 1,000 steps,
    # so 2M env steps take 14 + 1,990 s; the candidate runs 10x faster after a 4 s first one
    ref = [[1, 10_000, 14.0, 0.0], [2, 20_000, 24.0, 0.0], [3, 30_000, 34.0, 0.0]]
    new = [[1, 10_000, 4.0, 0.0], [2, 20_000, 5.0, 0.0]]
    results = [
        _record(ttr.REFERENCE, "none", 0, "threshold", ref),
        _record("fast", "none", 0, "threshold", new),
        # a screen's seconds do not count
        _record(
            "fast",
            "none",
            1,
            "threshold",
            [[1, 10_000, 400.0, 0], [2, 20_000, 900.0, 0]],
            parallel=2,
        ),
    ]
    budget, steps = ttr.budget_in_steps(results, "amd-f25-m17", "fast", "none")
    assert budget == 2004.0
    # (2004 - 4) s at 0.1 ms a step is 20,000,000 steps after the first iteration's 10,000,
    # and the iteration that ends past the budget is the last one
    assert steps == 20_010_000
    assert ttr.budget_in_steps(results, "amd-f25-m17", "fast", "agnostic") is None


def test_the_quality_table_compares_each_budget_run_with_the_references_2m_return():
    one = [[1, 10, 1.0, 0.0]]
    results = [_record(ttr.REFERENCE, "none", s, "2M", one, (8.0, 7.0, 9.0)) for s in range(3)]
    results += [_record("good", "none", s, "budget-steps", one, (7.5, 7.0, 8.0)) for s in range(3)]
    results += [_record("bad", "none", s, "budget-steps", one, (6.0, 5.0, 7.0)) for s in range(3)]
    rows = {line.split("|")[1].strip(): line for line in ttr.quality_table(results)[4:]}
    # three seeds' intervals of half-width 1 combine to 1/sqrt(3): the reference's lower
    # bound is 8 - 0.58 = 7.42
    assert "| 8.00 [7.42, 8.58] | - |" in rows[ttr.REFERENCE]
    assert rows["good"].endswith("| kept |") and rows["bad"].endswith("| dropped |")


def test_commit_result_commits_a_file_given_relative_to_the_callers_folder(tmp_path, monkeypatch):
    from training.time_to_return import commit_result

    repo = tmp_path / "repo"
    (repo / "results" / "speed" / "cpu").mkdir(parents=True)
    git = ["git", "-C", str(repo)]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "config", "user.email", "t@example.org"], check=True)
    subprocess.run([*git, "config", "user.name", "t"], check=True)
    (repo / "results" / "speed" / "cpu" / "job.json").write_text("{}\n")
    (repo / "unrelated.txt").write_text("not this\n")
    subprocess.run([*git, "add", "unrelated.txt"], check=True)  # staged, must stay out
    monkeypatch.chdir(repo)
    assert commit_result(Path("results/speed/cpu/job.json"), "results: one job")
    shown = subprocess.run(
        [*git, "show", "--name-only", "--format=%s", "HEAD"], capture_output=True, text=True
    ).stdout.split()
    assert shown[:3] == ["results:", "one", "job"] and shown[3:] == ["results/speed/cpu/job.json"]
    assert not commit_result(Path("results/speed/cpu/missing.json"), "results: none")
