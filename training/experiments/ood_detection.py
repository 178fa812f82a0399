"""Experiment 3, out-of-distribution detection by reconstruction error.

The codec of experiment 2 (sets of 1-3 agents, random-policy rollouts, threshold = mean +
3 std of its held-out pre-training error) watches the sets it encodes while policies train
with 3 agents (in distribution), 4 and 5 agents (OOD counts), and 3 agents of which one
observes N(0, 1) noise instead of the world (an OOD observation). The trainer logs the mean
error and the flagged fraction of sets every ``codec_metrics_every`` rollout steps; the
paper reports the mean over the last 10 iterations. Claim: the threshold passes 3 agents
and flags 4, 5 and the noise agent.
"""

from __future__ import annotations

from training.experiments import ood_agents
from training.experiments.common import Budget, Job

NAME = "ood-detection"
TITLE = "Out-of-distribution detection"
CASES = {
    "3 agents (in distribution)": (3, 0),
    "4 agents": (4, 0),
    "5 agents": (5, 0),
    "3 agents, 1 observes noise": (3, 1),
}
"""Label -> (agents, agents observing Gaussian noise)."""
LAST_ITERATIONS = 10


def run(budget: Budget, case: str, seed: int) -> Job:
    n_agents, noise = CASES[case]
    return ood_agents.run(budget, n_agents, "agnostic", seed, noise_agents=noise)


def jobs(budget: Budget, seeds: tuple[int, ...]) -> list[Job]:
    out = []
    for seed in seeds:
        out.append(ood_agents.small_sets_codec(budget, seed))
        out += [run(budget, case, seed) for case in CASES]
    return out


def conditions(budget: Budget, seeds: tuple[int, ...]) -> dict[str, list[str]]:
    """Case label -> run names over seeds."""
    return {case: [run(budget, case, s).name for s in seeds] for case in CASES}


def codecs(budget: Budget, seeds: tuple[int, ...]) -> list[str]:
    return [ood_agents.small_sets_codec(budget, s).name for s in seeds]
