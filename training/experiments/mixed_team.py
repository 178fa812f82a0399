"""The learning check of mixed teams (issue #33): 2 disc + 2 diffdrive robots on Discovery.

The mixed team trains with one policy per kind, beside a 4-disc and a 4-diffdrive team on
the same budget: 3 seeds x 2M env steps, with no comms and with a frozen agnostic codec
(rollout-pretrained without reward on that team's own messages or observations, one per
seed and team); the final evaluation is 100 fixed episodes (the same seeds for every run),
read against the uniform-random policy of each team on those episodes. The mixed team
passes if it learns well above its random policy under both comms variants.

Every run takes the trainer's default preset (``swarm-mj train``'s), written out field by
field when the jobs are built, so that finished results of older defaults are not mixed
with new ones (their jobs differ); the budget sets only its evaluation cadence.

``python -m training.experiments mixed-team --budget default --out results`` runs it
(resumable; ``--threads 1 --seeds 0,1`` and ``--threads 1 --seeds 2`` side by side use both
cores), and the same command with ``--table`` prints the table.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from training.config import FIELDS_ADDED, TrainConfig
from training.experiments.common import (
    Budget,
    Job,
    final_returns,
    pretrain_job,
    random_job,
    read_done,
    train_job,
)

NAME = "mixed-team"
TITLE = "Learning check: a mixed team (2 disc + 2 diffdrive) on Discovery"
TASK = "discovery"
TEAMS = ("disc:2,diffdrive:2", "disc", "diffdrive")
"""The mixed team first, then each kind alone (4 robots)."""
COMMS = ("none", "agnostic")
IDENTITY = ("task", "robot", "n_agents", "comms", "codec", "seed", "steps", "threads")
"""TrainConfig fields a job sets itself, not taken from the default preset."""
ENGINE = ("backend", "device")
"""TrainConfig fields of the physics engine (issue #36), not written out: the jobs run on the
default, the C engine on the CPU, as they did before these fields existed, so their stored
results keep their spec."""


def label(team: str) -> str:
    """``disc:2,diffdrive:2`` -> ``disc2-diffdrive2`` (a folder name)."""
    return team.replace(":", "").replace(",", "-")


def default_preset(budget: Budget) -> dict[str, Any]:
    """The trainer's default settings, every field written out, but those a job sets and
    those the budget sets (its evaluation cadence, or the smoke budget's sizes). Writing
    them out (the budget's ``preset: default`` alone would not) is what refuses a results
    folder of an older default instead of mixing it with the new one."""
    defaults = {}
    for f in dataclasses.fields(TrainConfig):
        if f.name in (*IDENTITY, *ENGINE) or f.name in budget.train:
            continue
        if f.name in FIELDS_ADDED and f.default == FIELDS_ADDED[f.name]:
            continue  # newer than the first runs: written out once the default differs
        defaults[f.name] = f.default
    return defaults


def _on_team(job: Job, name: str, team: str, config: dict[str, Any]) -> Job:
    return dataclasses.replace(job, name=name, config={**job.config, **config, "robot": team})


def codec(budget: Budget, team: str, seed: int) -> Job:
    job = pretrain_job(budget, TASK, "rollout", seed)
    return _on_team(job, f"codecs/{TASK}-rollout-{label(team)}-s{seed}", team, {})


def run(budget: Budget, team: str, comms: str, seed: int) -> Job:
    source = codec(budget, team, seed) if comms == "agnostic" else None
    job = train_job(budget, TASK, seed, comms, source)
    name = f"runs/{TASK}-{label(team)}-{comms}-s{seed}"
    return _on_team(job, name, team, default_preset(budget))


def random(budget: Budget, team: str) -> Job:
    job = random_job(budget, TASK)
    return _on_team(job, f"evals/random-{TASK}-{label(team)}", team, default_preset(budget))


SEED_MAJOR = False
"""Team-major order: the mixed team (the check itself) before the kinds alone, and within a
team the first seed of both comms, then the no-comms seeds (no codec to wait for), then the
other codecs and agnostic runs; the order changes no result, only what a time box ends with."""


def jobs(budget: Budget, seeds: tuple[int, ...]) -> list[Job]:
    out = []
    for team in TEAMS:
        first, *rest = seeds
        out += [random(budget, team), codec(budget, team, first)]
        out += [run(budget, team, "none", first), run(budget, team, "agnostic", first)]
        out += [run(budget, team, "none", seed) for seed in rest]
        for seed in rest:
            out += [codec(budget, team, seed), run(budget, team, "agnostic", seed)]
    return out


def table(root: Path, budget: Budget) -> list[str]:
    """Markdown rows: final evaluation (mean over seeds, 95% t interval) per team and comms,
    beside that team's random policy on the same episodes."""
    from training.evaluate import mean_interval

    lines = [
        "| team | comms | seeds | final eval return | 95% interval | per seed | random | "
        "train return |",
        "|---|---|---:|---:|---|---|---:|---:|",
    ]
    for team in TEAMS:
        floor = read_done(root, random(budget, team).name)
        floor_text = f"{floor['result']['mean']:.2f}" if floor else "-"
        for comms in COMMS:
            done = [
                seed
                for seed in budget.seeds
                if read_done(root, run(budget, team, comms, seed).name)
            ]
            runs = [run(budget, team, comms, seed) for seed in done]
            evals, trains = final_returns(root, runs)
            if not evals:
                lines.append(f"| {team} | {comms} | 0 | - | - | - | {floor_text} | - |")
                continue
            mean, low, high = mean_interval(evals)
            interval = f"[{low:.2f}, {high:.2f}]" if len(evals) > 1 else "- (one seed)"
            seeds = ", ".join(
                f"s{seed} {value:.2f}" for seed, value in zip(done, evals, strict=True)
            )
            lines.append(
                f"| {team} | {comms} | {len(evals)} | {mean:.2f} | {interval} | {seeds} | "
                f"{floor_text} | {sum(trains) / len(trains):.2f} |"
            )
    return lines
