"""``--hours``: jobs that would not end in the time box are left, with what needs them, for
a later start; and the estimate it rests on."""

from __future__ import annotations

import json
import time

import pytest

from training.experiments import common, estimate
from training.experiments.__main__ import main
from training.experiments.common import Job, run_jobs, write_json_atomic
from training.experiments.estimate import Speeds, time_box

CODEC = Job("codecs/discovery-uniform-s0", "pretrain", 0, {})
RUN_CONFIG = {"task": "discovery", "n_agents": 4, "steps": 120}
DEPENDENT = Job("runs/a-s0", "train", 0, RUN_CONFIG, deps=(CODEC.name,))
OTHER = Job("runs/b-s1", "train", 1, RUN_CONFIG)


def _marker(job: Job) -> dict:
    return {"job": job.spec(), "wall_s": 1.0, "result": {}}


def _refuse_codecs(job: Job) -> bool:
    return job.kind != "pretrain"


def test_sequential_jobs_outside_the_box_are_left_with_their_dependents(tmp_path, monkeypatch):
    ran = []

    def execute(job, root, threads):
        ran.append(job)
        return _marker(job)

    monkeypatch.setattr(common, "execute", execute)
    outcome = run_jobs([CODEC, DEPENDENT, OTHER], tmp_path, threads=1, fits=_refuse_codecs)
    assert ran == [OTHER]
    assert outcome.done == [OTHER.name]
    assert outcome.deferred == [CODEC.name, DEPENDENT.name]
    assert outcome.ok  # left for later is neither failed nor blocked


def test_the_pool_passes_over_a_job_outside_the_box_and_runs_the_next(tmp_path):
    submitted = []

    def submit(job):
        submitted.append(job.name)
        return job.name

    def wait_one(handles):
        name = next(iter(handles))
        return name, _marker(next(j for j in (CODEC, DEPENDENT, OTHER) if j.name == name)), None

    outcome = common.Outcome()
    jobs = [CODEC, DEPENDENT, OTHER]
    common._schedule(jobs, tmp_path, outcome, 2, submit, wait_one, True, _refuse_codecs)
    assert submitted == [OTHER.name]
    assert outcome.deferred == [CODEC.name, DEPENDENT.name]
    starts = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert [e["job"] for e in starts if e["event"] == "start"] == [OTHER.name]


def _finished_run(root, job: Job, steps: int, wall_s: float) -> None:
    done = {**job.spec(), "config": {**job.config, "steps": steps}}
    result = {"env_steps": steps, "resumed": False, "sps": 1e9}
    write_json_atomic(root / job.name / "DONE", {"job": done, "wall_s": wall_s, "result": result})


def test_an_extension_whose_checkpoint_is_gone_costs_the_whole_run(tmp_path):
    """A new checkout has the committed results of a shorter run but not its checkpoint:
    the trainer starts it again from step 0, and the estimate says so."""
    _finished_run(tmp_path, OTHER, steps=80, wall_s=1.0)
    assert Speeds(tmp_path, [OTHER]).steps_left(OTHER) == 120
    (tmp_path / OTHER.name / "checkpoint.pt").write_bytes(b"")
    assert Speeds(tmp_path, [OTHER]).steps_left(OTHER) == 40


def test_the_speed_of_finished_runs_is_their_steps_over_wall_time(tmp_path):
    """Evaluations included: a run's own training speed (``sps``) would be too high."""
    _finished_run(tmp_path, OTHER, steps=80, wall_s=2.0)
    longer = Job("runs/c-s2", "train", 2, {**RUN_CONFIG, "steps": 400})
    speeds = Speeds(tmp_path, [OTHER, longer])
    assert speeds.sps(longer) == 40.0 and speeds.seconds(longer) == 10.0
    fits = time_box(tmp_path, [OTHER, longer], deadline=time.time() + 5)
    assert not fits(longer)
    assert time_box(tmp_path, [OTHER, longer], deadline=time.time() + 60)(longer)


def test_a_time_box_too_short_for_any_job_runs_none(tmp_path, capsys):
    argv = ["ood-detection", "--budget", "smoke", "--out", str(tmp_path), "--seeds", "0"]
    assert main([*argv, "--hours", "1e-6"]) == 0
    root = tmp_path / "smoke"
    assert not list(root.glob("*/*/DONE"))
    events = [json.loads(line) for line in (root / "events.jsonl").read_text().splitlines()]
    assert events[-1]["event"] == "invocation_end" and events[-1]["deferred"] > 0
    assert "left for a later start" in capsys.readouterr().err


@pytest.mark.parametrize("hours", ["0", "-1"])
def test_a_time_box_must_be_positive(tmp_path, capsys, hours):
    argv = ["decisive", "--budget", "decisive", "--out", str(tmp_path), "--hours", hours]
    assert main(argv) == 2
    assert "--hours must be > 0" in capsys.readouterr().err


def test_a_kind_not_run_yet_is_scaled_by_how_fast_this_machine_ran_the_others(tmp_path):
    """Ten agents at width 512 have no finished run: their default speed is scaled by the
    ratio of the 4-agent runs' measured speed to their own default."""
    _finished_run(tmp_path, OTHER, steps=1100, wall_s=1.0)  # half the 4-agent default
    ten = Job("runs/d-s0", "train", 0, {**RUN_CONFIG, "n_agents": 10, "width": 512})
    speeds = Speeds(tmp_path, [OTHER, ten])
    expected = estimate.DEFAULT_SPS[512] * estimate.AGENT_FACTOR[10] * 1100 / 2200
    assert speeds.sps(ten) == pytest.approx(expected)


class _TwoStageSuite:
    """A suite whose second job is planned only once its first has finished (as stage A
    gates the conditions), beside a job far too long for any box."""

    NAME = "decisive"

    def __init__(self, second_steps: int):
        self.first = Job("runs/first-s0", "train", 0, RUN_CONFIG)
        self.second = Job("runs/second-s0", "train", 0, {**RUN_CONFIG, "steps": second_steps})
        self.long = Job("runs/long-s1", "train", 1, {**RUN_CONFIG, "steps": 10**9})

    def plan(self, root, budget, seeds):
        second = [self.second] if common.is_done(root, self.first) else []
        return [self.first, self.long, *second]

    def describe(self, root, budget, seeds, jobs, workers):
        return []

    def unfinished(self, root, jobs):
        return [job for job in jobs if not common.is_done(root, job)]


def _suite(tmp_path, monkeypatch, suite) -> list[str]:
    from training.experiments import __main__ as cli

    ran = []

    def execute(job, root, threads):
        ran.append(job.name)
        write_json_atomic(root / job.name / "DONE", _marker(job))
        return _marker(job)

    monkeypatch.setattr(common, "execute", execute)
    monkeypatch.setattr(cli, "SUITES", {"decisive": suite})
    argv = ["decisive", "--budget", "decisive", "--out", str(tmp_path), "--hours", "1"]
    assert main([*argv, "--quiet"]) == 0
    return ran


def test_a_time_boxed_suite_still_plans_and_runs_its_next_stage(tmp_path, monkeypatch, capsys):
    """The long job is left, but the stage that the first job's end opens still runs."""
    suite = _TwoStageSuite(second_steps=200)
    assert _suite(tmp_path, monkeypatch, suite) == [suite.first.name, suite.second.name]
    assert "1 job(s) of this plan left for a later start" in capsys.readouterr().err


def test_a_time_boxed_suite_leaves_a_stage_that_would_not_end_in_time(
    tmp_path, monkeypatch, capsys
):
    suite = _TwoStageSuite(second_steps=10**9)  # days at any default speed
    assert _suite(tmp_path, monkeypatch, suite) == [suite.first.name]
    assert "2 job(s) of this plan left for a later start" in capsys.readouterr().err
