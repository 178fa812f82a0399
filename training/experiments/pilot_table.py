"""What the learnability pilots (``pursuit_pilot``, ``transport_pilot``) share: a seed's
figures against the random policy on the same evaluation episodes, each seed's verdict from
the stored results alone, and the rows of their tables. Each pilot keeps its own pass rule,
its per-episode measure and its verdict line."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from training.experiments.common import DONE

Verdict = tuple[bool, dict[str, float]]
"""A seed's outcome: whether it passes, and its figures (``paired_figures``)."""


def paired_figures(policy: np.ndarray, random: np.ndarray) -> dict[str, float]:
    """The policy's and the random policy's means over the same episodes, and the mean
    per-episode difference (policy - random) with its 95% t interval."""
    from training.evaluate import mean_interval

    diff, low, high = mean_interval(np.asarray(policy) - np.asarray(random))
    return {
        "policy": float(np.mean(policy)),
        "random": float(np.mean(random)),
        "diff": diff,
        "low": low,
        "high": high,
    }


def final_evaluation(folder: Path) -> dict | None:
    """A finished run's final evaluation (the last row of its ``eval.jsonl``); None while
    the run is not finished."""
    if not (folder / DONE).is_file():
        return None
    return json.loads((folder / "eval.jsonl").read_text().splitlines()[-1])


def seed_verdicts(
    folders: dict[int, Path],
    per_episode: Callable[[dict], np.ndarray],
    random: Callable[[], np.ndarray],
    verdict: Callable[[np.ndarray, np.ndarray], Verdict],
) -> dict[int, Verdict | None]:
    """Seed -> ``verdict`` of its run's final evaluation (``per_episode`` of it) against
    ``random()``, asked for only once some seed has finished; None while a run is not."""
    out: dict[int, Verdict | None] = {}
    for seed, folder in folders.items():
        evaluation = final_evaluation(folder)
        out[seed] = None if evaluation is None else verdict(per_episode(evaluation), random())
    return out


def table_rows(
    verdicts: dict[int, Verdict | None], measure: str, unfinished: str
) -> tuple[list[str], list[bool | None]]:
    """The table's header and a row per seed (``measure`` names the policy's column,
    ``unfinished`` fills a seed not finished), and each seed's pass (None: not finished)."""
    lines = [
        f"| seed | {measure} | random | difference [95% interval] | passes |",
        "|---:|---:|---:|---|---|",
    ]
    passes: list[bool | None] = []
    for seed, outcome in verdicts.items():
        if outcome is None:
            lines.append(f"| {seed} | - | - | {unfinished} | - |")
            passes.append(None)
            continue
        ok, f = outcome
        passes.append(ok)
        lines.append(
            f"| {seed} | {f['policy']:.2f} | {f['random']:.2f} | {f['diff']:+.2f} "
            f"[{f['low']:.2f}, {f['high']:.2f}] | {'yes' if ok else 'no'} |"
        )
    return lines, passes
