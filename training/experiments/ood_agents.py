"""Experiment 2, out-of-distribution agent counts.

The codec is pre-trained without reward on sets of 1, 2 and 3 agents taken from
random-policy rollouts of 3-agent Discovery worlds; policies then train with 4, 5 and 10
agents (sets of 4, 5 and 10 under full connectivity, all larger than any set the codec
saw), with the agnostic codec or no communication. Claim: agnostic > none at 4 and 5
agents, and still (by less) at 10.
"""

from __future__ import annotations

from training.experiments.common import Budget, Job, pretrain_job, train_job

NAME = "ood-agents"
TITLE = "Out-of-distribution agent counts"
TRAIN_SET_SIZES = (1, 2, 3)
AGENT_COUNTS = (4, 5, 10)
COMMS = ("agnostic", "none")


def small_sets_codec(budget: Budget, seed: int) -> Job:
    return pretrain_job(budget, "discovery", "rollout", seed, TRAIN_SET_SIZES, n_agents=3)


def run(budget: Budget, n_agents: int, comms: str, seed: int, noise_agents: int = 0) -> Job:
    codec = small_sets_codec(budget, seed) if comms == "agnostic" else None
    return train_job(
        budget, "discovery", seed, comms, codec, n_agents=n_agents, noise_agents=noise_agents
    )


def jobs(budget: Budget, seeds: tuple[int, ...]) -> list[Job]:
    out = []
    for seed in seeds:
        out.append(small_sets_codec(budget, seed))
        out += [run(budget, n, comms, seed) for n in AGENT_COUNTS for comms in COMMS]
    return out


def conditions(budget: Budget, seeds: tuple[int, ...]) -> dict[int, dict[str, list[str]]]:
    """Agent count -> comms -> run names over seeds."""
    return {
        n: {comms: [run(budget, n, comms, s).name for s in seeds] for comms in COMMS}
        for n in AGENT_COUNTS
    }
