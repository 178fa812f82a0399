"""The experiment pipeline at smoke size: every experiment produces its runs, files and
figures; a second invocation skips finished runs; an interrupted run resumes. These check
the plumbing, not the science (smoke runs learn nothing)."""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import swarm_mj
from swarm_mj.record import read_recording
from training import train as train_module
from training.experiments import (
    EXPERIMENTS,
    common,
    limited_links,
    ood_agents,
    ood_detection,
)
from training.experiments.__main__ import main
from training.experiments.common import (
    BUDGETS,
    ExperimentError,
    FinalEvaluationSink,
    Job,
    NoisyObservations,
    ordered,
    unique,
)

SMOKE = BUDGETS["smoke"]
SEEDS = "0,1"


def _run(out: Path, command: str, seeds: str = SEEDS) -> int:
    return main([command, "--budget", "smoke", "--out", str(out), "--seeds", seeds, "--quiet"])


def _rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def suite(tmp_path_factory) -> Path:
    """Each experiment's own command, one after another into one results folder."""
    out = tmp_path_factory.mktemp("experiments")
    for name in EXPERIMENTS:
        assert _run(out, name) == 0, name
    return out


def test_every_job_leaves_its_files(suite):
    root = suite / "smoke"
    manifest = json.loads((root / "manifest.json").read_text())
    assert list(manifest["experiments"]) == list(EXPERIMENTS)
    names = {n for entry in manifest["experiments"].values() for n in entry["jobs"]}
    kinds = {"codecs": 0, "runs": 0, "evals": 0}
    for name in names:
        folder = root / name
        done = json.loads((folder / "DONE").read_text())
        assert done["job"]["name"] == name and done["wall_s"] >= 0
        kind = name.split("/")[0]
        kinds[kind] += 1
        if kind == "codecs":
            assert (folder / "codec.pt").is_file() and (folder / "codec.json").is_file()
        elif kind == "runs":
            for file in (
                "config.json",
                "metrics.jsonl",
                "eval.jsonl",
                "checkpoint.pt",
                "policy.pt",
            ):
                assert (folder / file).is_file(), (name, file)
            assert [r["iteration"] for r in _rows(folder / "metrics.jsonl")] == [1, 2]
            episodes = [e for e in read_recording(folder / "eval.mcap").episodes if e.complete]
            assert len(episodes) == SMOKE.eval_episodes
            assert {e.iteration for e in episodes} == {2}  # only the final evaluation
        else:
            assert json.loads((folder / "eval.json").read_text())["n"] == SMOKE.eval_episodes
            assert (folder / "eval.mcap").stat().st_size > 0
    assert all(kinds.values())
    # shared runs are trained once: no-comms Discovery serves experiments 1, 2 and 4
    assert "runs/discovery-n4-none-s0" in manifest["experiments"]["ood-agents"]["jobs"]
    assert "runs/discovery-n4-none-s0" in manifest["experiments"]["limited-links"]["jobs"]


def test_specific_runs_load_the_source_task_encoder(suite):
    root = suite / "smoke"
    config = json.loads((root / "runs/pursuit-n4-specific-discovery-s0/config.json").read_text())
    assert config["codec"]["path"].endswith("runs/discovery-n4-specific-trained-s0/codec.pt")
    noisy = json.loads((root / "runs/discovery-n3-agnostic-rollout123-noise1-s0/DONE").read_text())
    assert noisy["job"]["noise_agents"] == 1
    rows = _rows(root / "runs/discovery-n3-agnostic-rollout123-noise1-s0/metrics.jsonl")
    assert all(r["codec/ood_rate"] == 1.0 for r in rows)  # a N(0,1) element is always flagged


def test_report_writes_figures_and_tables(suite, tmp_path):
    figures = tmp_path / "figures"
    assert (
        main(["report", "--budget", "smoke", "--out", str(suite), "--figures", str(figures)]) == 0
    )
    pngs = sorted(p.name for p in figures.glob("*.png"))
    assert pngs == ["limited_links.png", "novel_tasks.png", "ood_agents.png", "ood_detection.png"]
    for png in figures.glob("*.png"):
        data = png.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) < 100_000
    text = (suite / "smoke" / "report" / "results.md").read_text()
    for module in EXPERIMENTS.values():
        assert f"## {module.TITLE}" in text
    for case in ood_detection.CASES:
        assert f"| {case} |" in text
    assert "not run" not in text and "not logged" not in text
    assert "| element MSE | set-size cross-entropy |" in text
    assert "(n=2)" in text


def test_second_invocation_skips_finished_runs(suite, monkeypatch, capsys):
    def refuse(*args, **kwargs):
        raise AssertionError("a finished job ran again")

    monkeypatch.setattr(common, "execute", refuse)
    assert _run(suite, "all") == 0
    summary = capsys.readouterr().err
    assert " 0 run, " in summary and "0 failed" in summary


def test_interrupted_run_resumes_from_its_checkpoint(tmp_path, monkeypatch):
    """A run killed after its first checkpoint resumes there; the rest are not redone."""
    real_update, calls = train_module.ppo_update, []

    def crash_second_update(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("simulated crash")
        return real_update(*args, **kwargs)

    monkeypatch.setattr(train_module, "ppo_update", crash_second_update)
    assert _run(tmp_path, "ood-detection", seeds="0") == 1
    monkeypatch.setattr(train_module, "ppo_update", real_update)
    root = tmp_path / "smoke"
    crashed = ood_detection.run(SMOKE, "3 agents (in distribution)", 0).name
    assert not (root / crashed / "DONE").exists()
    assert (root / crashed / "checkpoint.pt").is_file()
    assert _run(tmp_path, "ood-detection", seeds="0") == 0
    done = json.loads((root / crashed / "DONE").read_text())
    assert done["result"]["resumed"] is True
    assert [r["iteration"] for r in _rows(root / crashed / "metrics.jsonl")] == [1, 2]
    starts = [e["job"] for e in _rows(root / "events.jsonl") if e["event"] == "start"]
    assert starts.count(crashed) == 2 and len(starts) == len(set(starts)) + 1


def test_a_finished_job_of_another_config_is_refused(tmp_path):
    job = ood_detection.run(SMOKE, "4 agents", 0)
    common.write_json_atomic(tmp_path / job.name / "DONE", {"job": {**job.spec(), "seed": 9}})
    with pytest.raises(ExperimentError, match="another configuration"):
        common.is_done(tmp_path, job)


def test_jobs_run_seed_major_after_their_dependencies():
    jobs = unique(j for m in EXPERIMENTS.values() for j in m.jobs(SMOKE, (0, 1)))
    order = ordered(jobs)
    position = {job.name: i for i, job in enumerate(order)}
    assert len(order) == len(jobs) == len(position)
    for job in order:
        assert all(position[d] < position[job.name] for d in job.deps)
    seeds = [job.seed for job in order]
    assert seeds == sorted(seeds)
    with pytest.raises(ExperimentError, match="not scheduled"):
        ordered([j for j in jobs if not j.name.startswith("codecs/")])


def test_limited_links_grid():
    evals = limited_links.evaluations(SMOKE, 0)
    dropouts = sorted(k[3] for k in evals if k[0] == "dropout")
    assert dropouts == [0.0, 0.0, 0.2, 0.2, 0.5, 0.5]
    assert {e.config["comm_range"] for k, e in evals.items() if k[0] == "range"} == {0.5, 0.35}
    names = {j.name for j in limited_links.jobs(SMOKE, (0,))}
    assert "runs/discovery-n4-agnostic-uniform-range0.35-s0" in names
    assert "runs/discovery-n4-agnostic-uniform-dropout0.5-s0" in names


def test_noisy_observations_replace_only_the_noisy_agents():
    plain = swarm_mj.make_env("discovery", num_envs=2, n_agents=3, seed=0, max_steps=5)
    noisy = NoisyObservations(
        swarm_mj.make_env("discovery", num_envs=2, n_agents=3, seed=0, max_steps=5), 1
    )
    obs_p, _ = plain.reset(seed=3)
    obs_n, _ = noisy.reset(seed=3)
    np.testing.assert_array_equal(obs_p[:, 1:], obs_n[:, 1:])
    assert not np.allclose(obs_p[:, 0], obs_n[:, 0])
    again, _ = noisy.reset(seed=3)
    np.testing.assert_array_equal(again, obs_n)  # re-seeded with the reset: resumable
    actions = np.zeros((2, 3, 2), np.float32)
    for _ in range(5):
        obs_p, *_, info_p = plain.step(actions)
        obs_n, *_, info_n = noisy.step(actions)
    np.testing.assert_array_equal(info_p["final_obs"][:, 1:], info_n["final_obs"][:, 1:])
    assert not np.allclose(info_p["final_obs"][:, 0], info_n["final_obs"][:, 0])
    assert noisy.obs_fields == plain.obs_fields  # everything else is the wrapped env's


def test_final_evaluation_sink_forwards_only_the_last_evaluation():
    class Recorder(common.EpisodeSink):
        def __init__(self):
            self.calls = []

        def on_reset(self, env, obs, info, *, label, iteration, seed):
            self.calls.append(("reset", iteration))

        def on_step(self, *args, **kwargs):
            self.calls.append(("step",))

    inner = Recorder()
    sink = FinalEvaluationSink(inner, final_iteration=3)
    for iteration in (1, 2, 3):
        sink.on_reset(None, None, {}, label="policy", iteration=iteration, seed=0)
        sink.on_step(None, 0)
    assert inner.calls == [("reset", 3), ("step",)]


def test_bad_seeds_exit_with_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["all", "--seeds", "a,b"])
    assert exc.value.code == 2


def test_job_spec_round_trips():
    job = ood_detection.run(SMOKE, "3 agents, 1 observes noise", 1)
    assert Job.from_spec(job.spec()) == job


@pytest.mark.slow
def test_ray_runs_the_same_jobs(tmp_path):
    pytest.importorskip("ray")
    import ray

    try:
        code = main(
            ["ood-detection", "--budget", "smoke", "--out", str(tmp_path), "--seeds", "0", "--ray"]
        )
    finally:
        ray.shutdown()
    assert code == 0
    root = tmp_path / "smoke"
    for job in ood_detection.jobs(SMOKE, (0,)):
        assert (root / job.name / "DONE").is_file()
    assert _run(tmp_path, "ood-detection", seeds="0") == 0  # and sequential skips them


def _running(pid: int) -> bool:
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_workers_of_a_killed_command_stop(tmp_path):
    """A command killed from outside (SIGKILL: no handler of its own runs) takes its pool's
    workers with it instead of leaving them on the jobs already handed to them."""
    import signal
    import subprocess
    import time

    script = tmp_path / "command.py"
    pid_file = tmp_path / "worker.pid"
    script.write_text(
        "import concurrent.futures, multiprocessing, os, time\n"
        "from training.experiments.common import die_with_parent\n"
        f"def work():\n    open({str(pid_file)!r}, 'w').write(str(os.getpid()))\n"
        "    time.sleep(60)\n"
        "if __name__ == '__main__':\n"
        "    pool = concurrent.futures.ProcessPoolExecutor(1, multiprocessing.get_context("
        "'spawn'), initializer=die_with_parent, initargs=(os.getpid(),))\n"
        "    pool.submit(work).result()\n"
    )
    command = subprocess.Popen([sys.executable, str(script)], cwd=Path(__file__).parent.parent)
    try:
        deadline = time.monotonic() + 60
        while not pid_file.exists() or not pid_file.read_text():
            assert time.monotonic() < deadline and command.poll() is None
            time.sleep(0.1)
        worker = int(pid_file.read_text())
        command.send_signal(signal.SIGKILL)
        command.wait()
        deadline = time.monotonic() + 10
        while _running(worker) and time.monotonic() < deadline:
            time.sleep(0.1)
        alive = _running(worker)
        if alive:
            os.kill(worker, signal.SIGKILL)
        assert not alive, "the worker outlived its command"
    finally:
        command.kill()


# ------------------------------------------------- a new checkout: DONE without its files
@pytest.fixture(scope="module")
def detection(tmp_path_factory) -> Path:
    """ood-detection for one seed: a codec and the agnostic runs that load it."""
    out = tmp_path_factory.mktemp("detection")
    assert _run(out, "ood-detection", seeds="0") == 0
    return out


def _as_new_checkout(detection: Path, tmp_path: Path) -> tuple[Path, str, str]:
    """A copy of ``detection`` as git would bring it to another machine, with one run left
    to train: the codec's DONE and codec.json but not its codec.pt."""
    shutil.copytree(detection, tmp_path, dirs_exist_ok=True)
    root = tmp_path / "smoke"
    codec = ood_agents.small_sets_codec(SMOKE, 0).name
    run = ood_detection.run(SMOKE, "4 agents", 0).name
    for name in ("codec.pt", "codec.pt.lock"):  # git-ignored
        (root / codec / name).unlink()
    for name in ("DONE", "checkpoint.pt"):
        (root / run / name).unlink()
    return root, codec, run


def test_a_finished_job_whose_files_are_not_here_is_recomputed(detection, tmp_path):
    original = detection / "smoke" / ood_agents.small_sets_codec(SMOKE, 0).name / "codec.pt"
    root, codec, run = _as_new_checkout(detection, tmp_path)
    recorded = {f: (root / codec / f).read_bytes() for f in ("DONE", "codec.json")}
    jobs = ood_detection.jobs(SMOKE, (0,))
    todo = [j for j in jobs if not common.is_done(root, j)]
    assert [j.name for j in common.lacking_outputs(root, jobs, todo)] == [codec]
    before = len(_rows(root / "events.jsonl"))
    assert _run(tmp_path, "ood-detection", seeds="0") == 0
    # the recorded results stay as committed; the codec is the one first trained, bit for bit
    assert {f: (root / codec / f).read_bytes() for f in recorded} == recorded
    first, again = (torch.load(p)["state_dict"] for p in (original, root / codec / "codec.pt"))
    assert first.keys() == again.keys()
    assert all(torch.equal(first[k], again[k]) for k in first)
    assert (root / run / "DONE").is_file()
    events = [(e["event"], e.get("job")) for e in _rows(root / "events.jsonl")[before:]]
    assert ("recomputed", codec) in events and ("done", run) in events
    moved = [e["files"] for e in _rows(root / "events.jsonl") if e["event"] == "recomputed"]
    assert moved == [["codec.pt"]]  # nothing the folder holds is replaced, no lock moves in
    assert events.index(("recomputed", codec)) < events.index(("done", run))
    assert not (root / common.RECOMPUTE / codec).exists()


def test_a_recomputation_that_differs_from_the_record_changes_nothing(detection, tmp_path, capsys):
    root, codec, run = _as_new_checkout(detection, tmp_path)
    done = json.loads((root / codec / "DONE").read_text())
    done["result"]["threshold"] += 1e-3  # as if recorded on a machine that computes otherwise
    common.write_json_atomic(root / codec / "DONE", done)
    recorded = (root / codec / "DONE").read_bytes()
    assert _run(tmp_path, "ood-detection", seeds="0") == 1
    assert "differs from its DONE (threshold: recorded" in capsys.readouterr().err
    assert (root / codec / "DONE").read_bytes() == recorded
    assert not (root / codec / "codec.pt").exists() and not (root / run / "DONE").exists()


def test_evaluations_need_their_runs_policy_and_the_runs_their_codec(tmp_path):
    jobs = limited_links.jobs(SMOKE, (0,))
    evaluation = next(j for j in jobs if j.kind == "evaluate")
    source = next(j for j in jobs if j.name == evaluation.source)
    codec = next(j for j in jobs if j.name == source.codec_from)
    for job in (source, codec):
        common.write_json_atomic(tmp_path / job.name / "DONE", {"job": job.spec()})
    assert common.lacking_outputs(tmp_path, jobs, [evaluation]) == [codec, source]
    (tmp_path / codec.name / "codec.pt").write_bytes(b"")
    assert common.lacking_outputs(tmp_path, jobs, [evaluation]) == [source]
    (tmp_path / source.name / "policy.pt").write_bytes(b"")
    assert common.lacking_outputs(tmp_path, jobs, [evaluation]) == []
    # a run from before runs exported their policy: its checkpoint holds the same one
    (tmp_path / source.name / "policy.pt").rename(tmp_path / source.name / "checkpoint.pt")
    assert common.lacking_outputs(tmp_path, jobs, [evaluation]) == []


def test_an_evaluation_needs_only_its_runs_policy(suite, tmp_path):
    """As in a checkout that git brought: the run's policy.pt, not its checkpoint. The
    evaluation computed from it equals the one made beside the checkpoint, bit for bit."""
    shutil.copytree(suite, tmp_path, dirs_exist_ok=True)
    root = tmp_path / "smoke"
    evaluation = next(j for j in limited_links.jobs(SMOKE, (0,)) if j.kind == "evaluate")
    recorded = json.loads((root / evaluation.name / "eval.json").read_text())
    (root / evaluation.name / "DONE").unlink()
    (root / evaluation.source / "checkpoint.pt").unlink()
    assert _run(tmp_path, "limited-links", seeds="0") == 0
    assert json.loads((root / evaluation.name / "eval.json").read_text()) == recorded
    assert not (root / evaluation.source / "checkpoint.pt").exists()  # nothing recomputed


@pytest.mark.skipif(not Path("/proc/cpuinfo").is_file(), reason="reads /proc/cpuinfo")
def test_a_done_names_the_cpu_beyond_its_model_name():
    """Two CPUs under one model name train differently (amendment 2026-12-20): the family,
    model and stepping that tell them apart are recorded."""
    from training.experiments.common import machine

    text = Path("/proc/cpuinfo").read_text()
    first = dict(
        (key.strip(), value.strip())
        for key, _, value in (line.partition(":") for line in text.split("\n\n")[0].splitlines())
    )
    made = machine()
    assert made["cpu"] == first.get("model name", made["cpu"])
    if "cpu family" in first:
        assert made["cpu_id"].endswith(
            f"family {first['cpu family']} model {first['model']} stepping {first['stepping']}"
        )


def test_an_absolute_out_inside_the_working_folder_is_written_relative(tmp_path, monkeypatch):
    """Jobs name one another's files (a codec's checkpoint, the codec a run reads) by the
    paths --out gives them: an absolute --out inside the working folder is taken relative
    to it, so no file of the results (committed ones included) holds this machine's path."""
    monkeypatch.chdir(tmp_path)
    out = ["--budget", "smoke", "--out", str(tmp_path / "results"), "--seeds", "0", "--quiet"]
    assert main(["mixed-team", *out]) == 0
    # a run's config.json keeps its codec's absolute path too, to find it from elsewhere;
    # it is never committed (.gitignore)
    written = [p for p in (tmp_path / "results").rglob("*") if p.is_file()]
    kept = [p for p in written if not (p.name == "config.json" and p.parent.parent.name == "runs")]
    assert {"codec.json", "codec.pt", "DONE"} <= {p.name for p in kept}
    assert not [p for p in kept if str(tmp_path).encode() in p.read_bytes()]
