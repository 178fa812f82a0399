"""How long jobs will take: the suite's compute estimate (``--plan``) and the time box of
``--hours`` (start only the jobs that will end in time).

Speeds come from the finished runs of the same folder (task, agents, width); a kind not run
yet gets the defaults below, scaled by how fast this machine ran the kinds that did run. A
pre-training job costs the mean of the finished ones.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from training.experiments.common import Job, is_done, lacking_outputs, read_done

DEFAULT_SPS = {64: 5250.0, 256: 2200.0, 512: 770.0}
"""Env-steps/s of one 1-thread fp32 job at width 64 (the trainer's default preset), 256 (the
suite's) and 512, 4 agents, measured on an AMD EPYC (2 cores) with a second job beside it
(width 64: the median of the two ``t1-w64-mb6400-lr4e-3`` screens in
``results/speed/amd-f25-m17/``, minibatch 6,400); used until a folder has its own runs."""
AGENT_FACTOR = {3: 1.1, 4: 1.0, 5: 0.8, 10: 0.45}
"""Speed relative to 4 agents (section 7's ratios; 3 agents assumed a little faster)."""
DEFAULT_CODEC_S = 400.0
OTHER_JOB_S = 30.0
"""An evaluation or a random-policy reference."""


def _key(config: dict) -> tuple:
    return (config["task"], config["n_agents"], config.get("width", 256))


def _default_sps(key: tuple) -> float:
    agents, width = key[1], key[2]
    return DEFAULT_SPS.get(width, DEFAULT_SPS[256]) * AGENT_FACTOR.get(agents, 4 / agents)


def _run_speed(marker: dict) -> float | None:
    """Env-steps/s of a finished run over its wall time (evaluations included); a resumed
    run's wall time covers only its last part, so its training speed stands in."""
    result = marker["result"]
    if not result.get("resumed") and result.get("env_steps") and marker.get("wall_s"):
        return result["env_steps"] / marker["wall_s"]
    return result.get("sps")


class Speeds:
    """The finished jobs of ``root`` among ``jobs``, as speeds per kind of run."""

    def __init__(self, root: Path, jobs: list[Job]):
        self.root = Path(root)
        markers = [m for m in (read_done(self.root, j.name) for j in jobs) if m is not None]
        self.runs: dict[tuple, list[float]] = {}
        for m in markers:
            speed = _run_speed(m) if m["job"]["kind"] == "train" else None
            if speed:
                self.runs.setdefault(_key(m["job"]["config"]), []).append(speed)
        walls = [m["wall_s"] for m in markers if m["job"]["kind"] == "pretrain"]
        self.codec_s = float(np.mean(walls)) if walls else DEFAULT_CODEC_S

    def sps(self, job: Job) -> float:
        key = _key(job.config)
        if key in self.runs:
            return float(np.mean(self.runs[key]))
        ratios = [np.mean(speeds) / _default_sps(k) for k, speeds in self.runs.items()]
        return _default_sps(key) * (float(np.mean(ratios)) if ratios else 1.0)

    def steps_left(self, job: Job) -> int:
        """Env steps ``job`` still has to train: an extension resumes from its checkpoint,
        but one whose checkpoint is not on this machine (a new checkout) starts again."""
        from training.checkpoint import CHECKPOINT

        marker = read_done(self.root, job.name)
        resumable = marker is not None and (self.root / job.name / CHECKPOINT).is_file()
        return job.config["steps"] - (marker["job"]["config"]["steps"] if resumable else 0)

    def seconds(self, job: Job) -> float:
        """Expected wall seconds of an unfinished ``job`` on one core."""
        if job.kind == "train":
            return self.steps_left(job) / self.sps(job)
        if job.kind == "pretrain":
            return self.codec_s
        return OTHER_JOB_S


def estimate(root: Path, jobs: list[Job], workers: int) -> dict[str, float]:
    """Core-hours and wall hours of the unfinished ``jobs`` with ``workers`` parallel jobs,
    and of the finished ones recomputed first (``recompute``: their outputs are not here)."""
    speeds = Speeds(root, jobs)
    todo = [job for job in jobs if not is_done(root, job)]
    lacking = lacking_outputs(root, jobs, todo)
    todo += lacking
    seconds = sum(speeds.seconds(job) for job in todo)
    steps = sum(speeds.steps_left(job) for job in todo if job.kind == "train")
    return {
        "steps": steps,
        "core_h": seconds / 3600,
        "wall_h": seconds / 3600 / max(workers, 1),
        "recompute": len(lacking),
    }


def time_box(root: Path, jobs: list[Job], deadline: float) -> Callable[[Job], bool]:
    """``--hours``: a test of whether a job started now is expected to end by ``deadline``
    (a ``time.time()``), so that a session's last jobs are not cut off half-trained (a new
    machine would start them again from step 0)."""
    speeds = Speeds(root, jobs)
    return lambda job: time.time() + speeds.seconds(job) <= deadline
