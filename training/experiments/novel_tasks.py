"""Experiment 1, novel tasks: task-agnostic vs task-specific vs no communication.

On Discovery the task-specific encoder is the one learnt end to end by the PPO loss on
Flocking; on Pursuit it is the one learnt on Discovery (the paper's pairs). The agnostic
codec is pre-trained without reward on uniform samples of the target task's observation
bounds (the paper's VMAS choice). Every policy trains for ``budget.steps`` env steps, and
so does each source run that learns a task-specific encoder. Claim: agnostic > specific and
agnostic > none on both tasks.
"""

from __future__ import annotations

from training.experiments.common import Budget, Job, pretrain_job, train_job

NAME = "novel-tasks"
TITLE = "Novel tasks: agnostic vs specific vs no comms"
SOURCE_TASK = {"discovery": "flocking", "pursuit": "discovery"}
"""Target task -> the task whose end-to-end encoder serves as its task-specific strategy."""
COMMS = ("agnostic", "specific", "none")


def agnostic_codec(budget: Budget, task: str, seed: int) -> Job:
    return pretrain_job(budget, task, "uniform", seed)


def source_run(budget: Budget, task: str, seed: int) -> Job:
    """A run on ``task`` that learns its encoder end to end (saved as RUN/codec.pt)."""
    return train_job(budget, task, seed, comms="specific")


def run(budget: Budget, task: str, comms: str, seed: int) -> Job:
    if comms == "agnostic":
        return train_job(budget, task, seed, "agnostic", agnostic_codec(budget, task, seed))
    if comms == "specific":
        source = source_run(budget, SOURCE_TASK[task], seed)
        return train_job(budget, task, seed, "specific", source)
    return train_job(budget, task, seed, "none")


def jobs(budget: Budget, seeds: tuple[int, ...]) -> list[Job]:
    out = []
    for seed in seeds:
        for task in SOURCE_TASK:
            out.append(agnostic_codec(budget, task, seed))
        for source in dict.fromkeys(SOURCE_TASK.values()):
            out.append(source_run(budget, source, seed))
        for task in SOURCE_TASK:
            out += [run(budget, task, comms, seed) for comms in COMMS]
    return out


def conditions(budget: Budget, seeds: tuple[int, ...]) -> dict[str, dict[str, list[str]]]:
    """Task -> curve label -> run names over seeds; ``specific (own task)`` is the end-to-end
    encoder trained on the target task itself, a reference the paper does not show."""
    out: dict[str, dict[str, list[str]]] = {}
    for task, source in SOURCE_TASK.items():
        curves = {
            f"{comms}" + (f" (from {source})" if comms == "specific" else ""): [
                run(budget, task, comms, s).name for s in seeds
            ]
            for comms in COMMS
        }
        if task in SOURCE_TASK.values():
            curves["specific (own task, reference)"] = [
                source_run(budget, task, s).name for s in seeds
            ]
        out[task] = curves
    return out
