"""The paper's three experiments and one beyond it, as resumable sweeps of independent jobs.

``python -m training.experiments {novel-tasks,ood-agents,ood-detection,limited-links,all}
--budget smoke|short|paper --out logs/experiments`` runs one (or every) experiment into
``OUT/BUDGET/``; ``report`` turns that folder into figures and markdown tables.
``decisive --budget decisive --out results`` runs the pre-registered suite
(docs/preregistration.md) stage by stage; ``report --budget decisive`` rebuilds
docs/results.md and docs/figures/ from ``results/decisive``. See
``common`` for budgets, jobs and scheduling, one module per experiment for its design, and
``report`` for what is plotted.
"""

from training.experiments import (
    decisive_plan,
    limited_links,
    mixed_team,
    novel_tasks,
    ood_agents,
    ood_detection,
    precision,
    pursuit_pilot,
    transport_pilot,
)

EXPERIMENTS = {
    module.NAME: module for module in (novel_tasks, ood_agents, ood_detection, limited_links)
}
"""The paper's experiments (and limited links): name -> module with ``jobs(budget, seeds)``;
in the order ``all`` runs them."""
CHECKS = {module.NAME: module for module in (precision, pursuit_pilot, transport_pilot, mixed_team)}
"""Checks of the testbed itself and pilots, run by name only (not by ``all``)."""

SUITES = {decisive_plan.NAME: decisive_plan}
"""Pre-registered suites, planned in stages (``plan(root, budget, seeds)``), run by name."""

__all__ = ["CHECKS", "EXPERIMENTS", "SUITES"]
