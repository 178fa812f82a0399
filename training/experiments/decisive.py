"""The decisive suite of docs/preregistration.md (issue 13): every condition, codec, source
run and reference of sections 2-4, with 5 seeds, planned in stages.

- **Stage A** (section 3): each group's no-comms runs train to 2M env steps (the budget's
  ``steps``), then in 0.5M extensions (``extension``; a resumed run, bit-identical to one
  started with the larger budget) until the plateau rule fires on their seed-mean training
  return, or 6M (``cap``). That gives the group's budget B.
- Then every condition of the group trains for exactly B, its source run too. D3 and the
  Flocking source run use B(D4); the Discovery source run uses B(P).
- Pursuit's group joins once the pilot of the current task version has passed (section
  4); experiment 4 once claim 1b holds (section 8).

This module defines the conditions, their jobs and stage A; ``decisive_plan`` turns them
into what the command runs next, and ``decisive_report`` into the results page.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from training.experiments import analysis
from training.experiments.common import (
    Budget,
    ExperimentError,
    Job,
    evaluate_job,
    pretrain_job,
    random_job,
    read_done,
    train_job,
)

log = logging.getLogger("training.experiments")
NAME = "decisive"

GROUPS = {"D4": ("discovery", 4), "D5": ("discovery", 5), "D10": ("discovery", 10)}
GROUPS["P"] = ("pursuit", 4)
"""Group -> (task, agents) of its no-comms runs, whose plateau sets the group's budget."""

CODECS = {
    # kind -> (task, data, set sizes, agents of the rollouts)
    "discovery-uniform": ("discovery", "uniform", (1, 2, 3, 4), None),
    "pursuit-uniform": ("pursuit", "uniform", (1, 2, 3, 4), None),
    "flocking-rollout": ("flocking", "rollout", (1, 2, 3, 4), None),
    "discovery-rollout": ("discovery", "rollout", (1, 2, 3, 4), None),
    "discovery-r123": ("discovery", "rollout", (1, 2, 3), 3),
}
"""The five reward-free codecs (section 2), one per kind and seed."""


@dataclass(frozen=True)
class Condition:
    """One row of section 2's table: what a run computes, and whose budget it trains for."""

    id: str
    group: str
    """The group whose B this run trains for."""
    task: str
    n_agents: int
    comms: str = "none"
    codec: str | None = None
    """agnostic: a ``CODECS`` kind; specific: the id of the source condition whose
    end-to-end encoder is loaded frozen; None with specific: this run is a source run."""
    comm_range: float | None = None
    comm_dropout: float = 0.0
    noise_agents: int = 0


def _c(id: str, group: str, task: str, n: int, comms="none", codec=None, **links) -> Condition:
    return Condition(id, group, task, n, comms, codec, **links)


CONDITIONS = {
    c.id: c
    for c in (
        _c("D4-none", "D4", "discovery", 4),
        _c("D4-agn-uniform", "D4", "discovery", 4, "agnostic", "discovery-uniform"),
        _c("F-spec", "D4", "flocking", 4, "specific"),
        _c("D4-spec-flocking", "D4", "discovery", 4, "specific", "F-spec"),
        _c("D4-agn-rollout-flocking", "D4", "discovery", 4, "agnostic", "flocking-rollout"),
        _c("D4-agn-rollout-discovery", "D4", "discovery", 4, "agnostic", "discovery-rollout"),
        _c("D4-agn-r123", "D4", "discovery", 4, "agnostic", "discovery-r123"),
        _c("D5-none", "D5", "discovery", 5),
        _c("D5-agn-r123", "D5", "discovery", 5, "agnostic", "discovery-r123"),
        _c("D10-none", "D10", "discovery", 10),
        _c("D10-agn-r123", "D10", "discovery", 10, "agnostic", "discovery-r123"),
        _c("D3-agn-r123", "D4", "discovery", 3, "agnostic", "discovery-r123"),
        _c(
            "D3-agn-r123-noise1", "D4", "discovery", 3, "agnostic", "discovery-r123", noise_agents=1
        ),
        _c("P-none", "P", "pursuit", 4),
        _c("P-agn-uniform", "P", "pursuit", 4, "agnostic", "pursuit-uniform"),
        _c("D-spec", "P", "discovery", 4, "specific"),
        _c("P-spec-discovery", "P", "pursuit", 4, "specific", "D-spec"),
    )
}
"""Experiments 1-3, the controls and the source runs (section 2)."""

_AGN = CONDITIONS["D4-agn-uniform"]
EXP4 = {
    c.id: c
    for c in (
        dataclasses.replace(_AGN, id="D4-agn-uniform-range0.5", comm_range=0.5),
        dataclasses.replace(_AGN, id="D4-agn-uniform-range0.35", comm_range=0.35),
        dataclasses.replace(_AGN, id="D4-agn-uniform-dropout0.5", comm_dropout=0.5),
    )
}
"""Experiment 4's training runs; they start only once 1b holds (section 8)."""
EXP4_CLAIMED = "D4-agn-uniform-range0.35"
"""The one of them a claim (4a) reads; the other two are secondary measures."""
DEPLOYMENTS = {
    "full": (None, 0.0),
    "dropout0.2": (None, 0.2),
    "dropout0.5": (None, 0.5),
    "range0.5": (0.5, 0.0),
    "range0.35": (0.35, 0.0),
}
"""Experiment 4's evaluations of the full-links D4-agn-uniform policy: label -> links."""
RETRAINED_FOR_DEPLOYMENT = (0,)
"""Seeds whose full-links D4-agn-uniform policy is trained again, into its own folder, for
experiment 4's deployments: the recorded run's checkpoint is gone and training differs
across CPUs (preregistration, amendment 2026-12-20). Their 1b result stays the recorded run's."""
RANDOM = {"D4": ("discovery", 4), "D5": ("discovery", 5), "D10": ("discovery", 10)}
RANDOM.update(P=("pursuit", 4), F=("flocking", 4))
"""Random-policy references on each group's evaluation episodes (F: the Flocking source)."""


# ---------------------------------------------------------------------- jobs
def codec(budget: Budget, kind: str, seed: int) -> Job:
    task, data, sizes, agents = CODECS[kind]
    return pretrain_job(budget, task, data, seed, sizes, n_agents=agents)


def run(budget: Budget, cond: Condition, seed: int, steps: int) -> Job:
    """The training job of ``cond`` for ``seed``, trained for ``steps`` env steps."""
    scaled = dataclasses.replace(budget, steps=steps)
    source = None
    if cond.comms == "agnostic":
        source = codec(budget, cond.codec, seed)
    elif cond.comms == "specific" and cond.codec is not None:
        source = run(budget, CONDITIONS[cond.codec], seed, steps)  # same group, same B
    return train_job(
        scaled,
        cond.task,
        seed,
        cond.comms,
        source,
        n_agents=cond.n_agents,
        comm_range=cond.comm_range,
        comm_dropout=cond.comm_dropout,
        noise_agents=cond.noise_agents,
    )


def deployed_run(budget: Budget, seed: int, steps: int) -> Job:
    """The full-links D4-agn-uniform run whose final policy experiment 4 deploys: the
    condition's run, or for a seed of ``RETRAINED_FOR_DEPLOYMENT`` the same job trained
    again into ``RUN-retrained``."""
    job = run(budget, CONDITIONS["D4-agn-uniform"], seed, steps)
    if seed in RETRAINED_FOR_DEPLOYMENT:
        job = dataclasses.replace(job, name=f"{job.name}-retrained")
    return job


def deployment(budget: Budget, seed: int, steps: int, label: str) -> Job:
    eval_budget = dataclasses.replace(budget, steps=steps)
    return evaluate_job(eval_budget, deployed_run(budget, seed, steps), *DEPLOYMENTS[label])


def reference(budget: Budget, key: str) -> Job:
    return random_job(budget, *RANDOM[key])


# ---------------------------------------------------------------------- stage A
def iteration_steps(budget: Budget) -> int:
    return int(budget.train.get("num_envs", 64)) * int(budget.train.get("rollout_steps", 200))


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The rows of a JSON-lines file of a run (none if it does not exist); a damaged line
    raises ``ExperimentError`` naming the file, the line and what to do."""
    if not path.is_file():
        return []
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except ValueError:
            raise ExperimentError(
                f"{path} line {number} is damaged (not JSON): restore it (git checkout -- "
                f"{path}) or delete the run's DONE so that the suite computes the job again"
            ) from None
    return rows


def curve(root: Path, name: str) -> np.ndarray | None:
    """A finished run's training episode return per iteration (None if not finished, or if
    its metrics are damaged: named once on stderr, the job then counts as not finished)."""
    done = read_done(root, name)
    if done is None:
        return None
    try:
        rows = read_jsonl(root / name / "metrics.jsonl")
    except ExperimentError as err:
        log.warning("%s", err)
        return None
    return np.array([r["episode_return"] for r in rows], dtype=float)


def stage_a(root: Path, budget: Budget, seeds: tuple[int, ...], group: str) -> dict[str, Any]:
    """Where a group's stage A stands: ``budget_from_plateau`` over the seed-mean curve of
    its finished no-comms runs (every seed needed), plus ``runs``: their names."""
    cond = CONDITIONS[f"{group}-none"]
    names = [run(budget, cond, s, budget.steps).name for s in seeds]
    curves = [curve(root, n) for n in names]
    if any(c is None for c in curves):
        R = np.zeros(0)
    else:
        length = min(c.size for c in curves)
        R = np.mean([c[:length] for c in curves], axis=0)
    state = analysis.budget_from_plateau(
        R, iteration_steps(budget), budget.steps, budget.extension, budget.cap
    )
    # a seed whose extension is running or was cut short has no DONE, so the curve is
    # incomplete; the stage stays where its longest finished run has gone, never back
    # (a plan for fewer steps would find those runs finished with more, and refuse them)
    finished = [read_done(root, n) for n in names]
    longest = max((d["job"]["config"]["steps"] for d in finished if d), default=0)
    if state["B"] is None and longest > state["next_t"]:
        state = {**state, "next_t": longest}
    return {**state, "runs": names, "R": R}


NOT_LEARNABLE = (
    "not learnable at this budget: the pilot of the ladder's last version failed (section 4)"
)


def pilot_root(root: Path) -> Path:
    """The pilot of the current Pursuit version beside this suite: ``results/pilot/<version>``
    next to ``results/decisive``."""
    from swarm_mj.tasks.pursuit import Pursuit

    return Path(root).parent / "pilot" / Pursuit.version / "pilot"


def pilot_passed(root: Path) -> bool | None:
    """The pilot's verdict (section 4): None while it is not finished."""
    from training.experiments import pursuit_pilot
    from training.experiments.common import resolve_budget

    return pursuit_pilot.passed(pilot_root(root), resolve_budget("pilot"))


def budgets(
    root: Path, budget: Budget, seeds: tuple[int, ...], pilot=None
) -> dict[str, dict[str, Any]]:
    """Group -> its stage A state; Pursuit's has no runs until the pilot has passed
    (``pilot(root)``, default ``pilot_passed``). A failed pilot of the ladder's last version
    makes Pursuit ``not_learnable`` (section 4): it never runs, and 1c has p = 1."""
    from swarm_mj.tasks.pursuit import Pursuit
    from training.experiments.pursuit_pilot import LADDER_LAST

    out = {}
    for group in GROUPS:
        if group == "P":
            passed = (pilot or pilot_passed)(root)
            if not passed:
                out[group] = {
                    "B": None,
                    "next_t": None,
                    "pilot": passed,
                    "not_learnable": passed is False and Pursuit.version == LADDER_LAST,
                    "runs": [],
                    "checked": [],
                }
                continue
        out[group] = stage_a(root, budget, seeds, group)
    return out
