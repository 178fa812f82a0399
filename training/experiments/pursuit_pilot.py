"""The Pursuit feasibility pilot, as pre-registered (docs/preregistration.md, section 4).

Pursuit with no comms and with a frozen agnostic codec (uniform samples within Pursuit's
observation bounds, sets 1-4, 15000 x 256 pre-training steps), seeds 0 and 1, 2M env steps.
Only the no-comms runs are read by the rule: seed s passes when, over the 100 final
evaluation episodes (``eval_seed`` 12345), its mean catches c and the uniform-random
policy's mean r on the same episodes (a job of the pilot, ``evals/random-pursuit-n4``)
satisfy c >= r + 0.5, c >= 2 r, and the 95% t interval
of the mean of the per-episode differences (policy - random) lies above 0. The pilot passes
when both seeds pass; otherwise the ladder of section 4 changes the task (a new task
version) and the pilot runs again.

``python -m training.experiments pursuit-pilot --budget pilot --out
results/pilot/pursuit-v6`` runs it (resumable; the folder names the task version the
pre-registration asks for, a new version gets a new folder); with ``--table`` it prints
each seed's figures and the verdict.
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
    pretrain_job,
    random_job,
    read_done,
    train_job,
)

NAME = "pursuit-pilot"
TITLE = "Pursuit feasibility pilot"
TASK = "pursuit"
SET_SIZES = (1, 2, 3, 4)


def codec(budget: Budget, seed: int) -> Job:
    return pretrain_job(budget, TASK, "uniform", seed, SET_SIZES)


def run(budget: Budget, comms: str, seed: int) -> Job:
    return train_job(budget, TASK, seed, comms, codec(budget, seed) if comms != "none" else None)


LADDER_LAST = "pursuit-v6"
"""The last task version section 4's ladder allows (step 5 of the amendment of 2026-12-18,
the approach shaping): if this version's pilot fails, Pursuit is "not learnable at this
budget", and 1c-s and 1c-n are not decided (p = 1). A further change needs an amendment
first."""


def episode_catches(evaluation: dict) -> np.ndarray:
    """Catches in each episode of a stored evaluation: the episode sums of the ``catch``
    term. Evaluations stored before ``pursuit-v6`` have no term sums, and their return was
    the catches (the shaping came with v6)."""
    if "term_returns" in evaluation:
        return np.asarray(evaluation["term_returns"]["catch"])
    return np.asarray(evaluation["returns"])


SEED_MAJOR = False
"""Run the jobs in list order: the no-comms runs of every seed first, as they alone decide
the pilot; the codecs and agnostic runs (recorded, never read by the rule) after them."""


def check(root: Path, budget: Budget) -> None:
    """The pilot's folder names the task version its runs compute (``results/pilot/
    pursuit-vN``): refuse to run one version's pilot into another's folder."""
    from swarm_mj.tasks.pursuit import Pursuit

    if budget.name == "pilot" and root.parent.name != Pursuit.version:
        raise ExperimentError(
            f"this code is {Pursuit.version}, but --out names {root.parent.name}: run the "
            f"pilot with --out results/pilot/{Pursuit.version}"
        )


def jobs(budget: Budget, seeds: tuple[int, ...]) -> list[Job]:
    out = [random_reference(budget), *(run(budget, "none", seed) for seed in seeds)]
    for seed in seeds:
        out += [codec(budget, seed), run(budget, "agnostic", seed)]
    return out


def random_reference(budget: Budget) -> Job:
    """The uniform-random policy on the runs' final evaluation episodes (same env config,
    world count and ``eval_seed``), a job of its own so that its returns are stored with
    the pilot and a later task version cannot change them."""
    return random_job(budget, TASK)


def random_catches(root: Path, budget: Budget) -> np.ndarray:
    """The random reference's catches per episode, computed now (with this code) if not
    stored yet, which only this code's own task version may do."""
    from swarm_mj.tasks.pursuit import Pursuit

    job = random_reference(budget)
    if read_done(root, job.name) is None:
        if budget.name == "pilot" and root.parent.name != Pursuit.version:
            raise ExperimentError(
                f"{root} holds no random reference, and this code is {Pursuit.version}, "
                f"not {root.parent.name}: its random policy cannot be rerun here"
            )
        execute(job, root, threads=1)
    return episode_catches(json.loads((root / job.name / "eval.json").read_text()))


random_returns = random_catches  # its former name: before pursuit-v6 the return was the catches


def verdict(policy: np.ndarray, random: np.ndarray) -> tuple[bool, dict[str, float]]:
    """Section 4's pass rule for one seed."""
    figures = pilot_table.paired_figures(policy, random)
    c, r = figures["policy"], figures["random"]
    return bool(c >= r + 0.5 and c >= 2 * r and figures["low"] > 0), figures


def seed_verdicts(root: Path, budget: Budget) -> dict[int, tuple[bool, dict] | None]:
    """Seed -> (passes, figures) of its no-comms run; None while the run is not finished."""
    return pilot_table.seed_verdicts(
        {seed: root / run(budget, "none", seed).name for seed in budget.seeds},
        episode_catches,
        lambda: random_catches(root, budget),
        verdict,
    )


def passed(root: Path, budget: Budget) -> bool | None:
    """The pilot's verdict: both seeds pass; None while a seed is not finished."""
    verdicts = seed_verdicts(root, budget)
    if any(v is None for v in verdicts.values()):
        return None
    return all(ok for ok, _ in verdicts.values())


def ladder(pilots: Path, budget: Budget) -> dict[str, dict | None]:
    """Every piloted task version under ``pilots`` (``results/pilot``), in version order ->
    its seeds' verdicts, from stored results only (None: no random reference stored)."""

    def number(folder: Path) -> int:
        return int(folder.name.rsplit("-v", 1)[1])

    folders = [f for f in pilots.glob("pursuit-v*") if (f / "pilot").is_dir()]
    out: dict[str, dict | None] = {}
    for folder in sorted(folders, key=number):
        root = folder / "pilot"
        stored = read_done(root, random_reference(budget).name) is not None
        out[folder.name] = seed_verdicts(root, budget) if stored else None
    return out


def table(root: Path, budget: Budget) -> list[str]:
    verdicts = seed_verdicts(root, budget)
    lines, passes = pilot_table.table_rows(verdicts, "no-comms catches", "not finished")
    if None in passes:
        lines.append("\nPilot: not finished.")
    else:
        lines.append(f"\nPilot: {'passes' if all(passes) else 'fails'} (both seeds must pass).")
    return lines
