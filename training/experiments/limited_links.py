"""Experiment 4, beyond the paper: limited links.

The paper assumed every robot hears every other. Here the agnostic codec of experiment 1
(Discovery, uniform pre-training) serves policies whose links are limited in two ways:

- range: a robot hears only robots within ``comm_range`` (full, 0.5, 0.35 m; the arena is
  2 m wide and the lidar reaches 0.35 m). Each range trains its own policy; the policy
  trained with full links is also deployed at the shorter ranges.
- dropout: each message from another robot is lost with probability 0, 0.2 or 0.5 at every
  step, evaluated on the policy trained without dropout and on one trained with
  ``TRAIN_DROPOUT``.

The no-comms Discovery run of experiment 1 is the floor: a link that never arrives.
"""

from __future__ import annotations

from training.experiments import novel_tasks
from training.experiments.common import Budget, Job, evaluate_job, train_job

NAME = "limited-links"
TITLE = "Limited links: communication range and message dropout"
RANGES = (None, 0.5, 0.35)
DROPOUTS = (0.0, 0.2, 0.5)
TRAIN_DROPOUT = 0.5
"""The dropout of the robust policy: the heaviest loss of the grid, so in training it sees
every set size from 1 to 4 often; its evaluation at 0 and 0.2 shows what that costs."""


def trained(budget: Budget, seed: int, comm_range=None, comm_dropout=0.0) -> Job:
    codec = novel_tasks.agnostic_codec(budget, "discovery", seed)
    return train_job(
        budget,
        "discovery",
        seed,
        "agnostic",
        codec,
        comm_range=comm_range,
        comm_dropout=comm_dropout,
    )


def floor(budget: Budget, seed: int) -> Job:
    return novel_tasks.run(budget, "discovery", "none", seed)


def evaluations(budget: Budget, seed: int) -> dict[tuple[str, str, float | None, float], Job]:
    """(table, trained with, range, dropout) -> evaluation job."""
    full = trained(budget, seed)
    robust = trained(budget, seed, comm_dropout=TRAIN_DROPOUT)
    out = {}
    for p in DROPOUTS:
        out["dropout", "trained without dropout", None, p] = evaluate_job(budget, full, None, p)
        out["dropout", f"trained with dropout {TRAIN_DROPOUT:g}", None, p] = evaluate_job(
            budget, robust, None, p
        )
    for r in RANGES[1:]:
        out["range", "trained with full links", r, 0.0] = evaluate_job(budget, full, r, 0.0)
    return out


def jobs(budget: Budget, seeds: tuple[int, ...]) -> list[Job]:
    out = []
    for seed in seeds:
        out.append(novel_tasks.agnostic_codec(budget, "discovery", seed))
        out += [trained(budget, seed, comm_range=r) for r in RANGES]
        out.append(trained(budget, seed, comm_dropout=TRAIN_DROPOUT))
        out.append(floor(budget, seed))
        out += list(evaluations(budget, seed).values())
    return out
