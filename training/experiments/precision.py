"""The learning check of the update's precision: fp32 against bf16 (not one of the paper's).

Discovery, 4 agents, the default preset, 2M env steps, 3 seeds, with no comms and with a
frozen agnostic codec (rollout-pretrained, one per seed), once with the fp32 update and
once with the bf16 one; the final evaluation is 100 fixed episodes (the same seeds for
every run). The bf16 update is an acceptable default if, for both comms variants, its mean
final return over seeds lies within the 95% interval of the fp32 runs' mean, and the
policies learn (well above the random policy).

``python -m training.experiments precision --budget learning --out results`` runs it
(resumable; ``--threads 1 --seeds 0,1`` and ``--threads 1 --seeds 2`` side by side use both
cores), and the same command with ``--table`` prints the table.
"""

from __future__ import annotations

from pathlib import Path

from training.experiments.common import Budget, Job, final_returns, pretrain_job, train_job

NAME = "precision"
TITLE = "Learning check: fp32 vs bf16 updates"
PRECISIONS = ("fp32", "bf16")
COMMS = ("none", "agnostic")


def codec(budget: Budget, seed: int) -> Job:
    return pretrain_job(budget, "discovery", "rollout", seed)


def run(budget: Budget, comms: str, precision: str, seed: int) -> Job:
    source = codec(budget, seed) if comms == "agnostic" else None
    return train_job(budget, "discovery", seed, comms, source, precision=precision)


def jobs(budget: Budget, seeds: tuple[int, ...]) -> list[Job]:
    out = []
    for seed in seeds:
        out.append(codec(budget, seed))
        out += [run(budget, c, p, seed) for c in COMMS for p in PRECISIONS]
    return out


def table(root: Path, budget: Budget) -> list[str]:
    """Markdown rows: final evaluation (mean over seeds, 95% t interval) per condition."""
    from training.evaluate import mean_interval

    lines = [
        "| comms | precision | seeds | final eval return | 95% interval | train return |",
        "|---|---|---:|---:|---|---:|",
    ]
    for comms in COMMS:
        for precision in PRECISIONS:
            runs = [run(budget, comms, precision, seed) for seed in budget.seeds]
            evals, trains = final_returns(root, runs)
            if not evals:
                lines.append(f"| {comms} | {precision} | 0 | - | - | - |")
                continue
            mean, low, high = mean_interval(evals)
            train = sum(trains) / len(trains)
            lines.append(
                f"| {comms} | {precision} | {len(evals)} | {mean:.2f} | "
                f"[{low:.2f}, {high:.2f}] | {train:.2f} |"
            )
    return lines
