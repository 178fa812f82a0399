"""The Transport learnability pilot: does today's IPPO learn Transport with no comms?

Pursuit's pilot design (``pursuit_pilot``): no comms, seeds 0 and 1, the ``default`` budget
(2M env steps with the trainer's default preset, the time-to-result default), the 100 final
evaluation episodes (``eval_seed`` 12345, 4 disc robots).
The margin, fixed on 2026-12-20 before any pilot run: seed s passes when its success rate
p (the share of evaluation episodes whose ``success`` term fired) and the uniform-random
policy's rate q on the same episodes (a job of the pilot, ``evals/random-transport-n4``)
satisfy p >= q + 0.25 (``MARGIN``) and the 95% t interval of the mean per-episode
difference (policy - random) lies above 0. The pilot passes when both seeds pass. The
scripted pusher (``transport_scripted``, 0.60 on these episodes under v1-v3, 0.73 under v4)
is a second reference,
not part of the rule.

Each task version is piloted once, in its own folder, under this same rule:
``transport-v1`` (failed: 0.00 and 0.04 against random's 0.00), ``transport-v2`` (the
``approach`` shaping term; failed: 0.00 and 0.00), ``transport-v3`` (the ``push`` term;
failed: 0.00 and 0.00 at 2M and at 7.4M env steps) and ``transport-v4`` (a lighter
payload, ``strength`` 1.5; failed at 2M: 0.24 and 0.00; passed at 7.4M: 0.96 and 0.96), the
rule, unchanged from v1's, written down for each before any
of its runs (v1-v3 on 2026-12-20, v4 on 2026-12-21).
The measure is successes, never the return, so no shaping term counts towards it.
``--budget default-equivalent`` (7.4M env steps, the default's equivalent of the suite's 2M
steps; pre-registered for v3 after its 2M pilot failed) asks the same question at a
larger budget, in its own folder beside the version's ``default`` one. The
code runs only its own version's pilot: ``check`` refuses a folder named for another
version, and a former version's table is rebuilt from its stored results alone.

``python -m training.experiments transport-pilot --budget default --seeds 0,1 --out
results/pilot/transport-v4 --jobs 2 --commit`` runs it (resumable; the former versions'
were the same with ``--out results/pilot/transport-v1`` to ``transport-v3``); ``--table`` prints
each seed's figures and the verdict from the stored results alone.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from training.experiments import pilot_table
from training.experiments.common import (
    Budget,
    ExperimentError,
    Job,
    execute,
    random_job,
    read_done,
    train_job,
)

NAME = "transport-pilot"
TITLE = "Transport learnability pilot"
TASK = "transport"
PILOT_BUDGETS = ("pilot", "default", "default-equivalent")
"""The budgets a version's pilot runs under (each in its own folder of the version's)."""
MARGIN = 0.25
"""Success rate over the random policy's that a seed must reach (fixed before running)."""
SEED_MAJOR = False
"""Run the jobs in list order: the random reference, then each seed's run."""


def run(budget: Budget, seed: int) -> Job:
    return train_job(budget, TASK, seed, "none")


def random_reference(budget: Budget) -> Job:
    """The uniform-random policy on the runs' final evaluation episodes."""
    return random_job(budget, TASK)


def jobs(budget: Budget, seeds: tuple[int, ...]) -> list[Job]:
    return [random_reference(budget), *(run(budget, seed) for seed in seeds)]


def check(root: Path, budget: Budget) -> None:
    """The pilot's folder names the task version its runs compute."""
    from swarm_mj.tasks.transport import Transport

    if budget.name in PILOT_BUDGETS and root.parent.name != Transport.version:
        raise ExperimentError(
            f"this code is {Transport.version}, but --out names {root.parent.name}: run the "
            f"pilot with --out results/pilot/{Transport.version}"
        )


def episode_successes(evaluation: dict) -> np.ndarray:
    """1 for each evaluation episode that ended in a success, else 0."""
    return (np.asarray(evaluation["term_returns"]["success"]) > 0).astype(float)


def random_successes(root: Path, budget: Budget) -> np.ndarray:
    job = random_reference(budget)
    if read_done(root, job.name) is None:
        execute(job, root, threads=1)
    return episode_successes(json.loads((root / job.name / "eval.json").read_text()))


def verdict(policy: np.ndarray, random: np.ndarray) -> tuple[bool, dict[str, float]]:
    """The pass rule for one seed."""
    figures = pilot_table.paired_figures(policy, random)
    return bool(figures["policy"] >= figures["random"] + MARGIN and figures["low"] > 0), figures


def seed_verdicts(root: Path, budget: Budget) -> dict[int, tuple[bool, dict] | None]:
    """Seed -> (passes, figures) of its run; None while the run is not finished."""
    return pilot_table.seed_verdicts(
        {seed: root / run(budget, seed).name for seed in budget.seeds},
        episode_successes,
        lambda: random_successes(root, budget),
        verdict,
    )


def table(root: Path, budget: Budget) -> list[str]:
    verdicts = seed_verdicts(root, budget)
    lines, passes = pilot_table.table_rows(verdicts, "no-comms success rate", "not yet measured")
    verdict_line = "not finished" if None in passes else ("passes" if all(passes) else "fails")
    lines.append(f"\nPilot: {verdict_line} (both seeds must pass; margin +{MARGIN:.2f}).")
    return lines
