"""The decisive suite's plan (``python -m training.experiments decisive``): what can run
now, in the order it should run, and what it will cost.

``plan(root, budget, seeds)`` returns the jobs that can be known now: stage A first (it
gates the rest), then the random-policy references and the codecs, then the conditions
of every group whose budget is known, and experiment 4 once claim 1b holds. The command
runs them, plans again and stops when a plan holds nothing unfinished; codecs, references
and finished groups' conditions run beside stage A, so both cores stay busy. The
conditions and stage A are ``decisive``'s; the claims are ``decisive_report``'s.
"""

from __future__ import annotations

from pathlib import Path

from training.experiments import decisive, decisive_report
from training.experiments.common import Budget, Job, is_done, unique
from training.experiments.decisive import (
    CODECS,
    CONDITIONS,
    DEPLOYMENTS,
    EXP4,
    EXP4_CLAIMED,
    RANDOM,
    budgets,
    codec,
    deployed_run,
    deployment,
    pilot_root,
    reference,
    run,
)
from training.experiments.estimate import estimate

NAME = decisive.NAME
TITLE = "Decisive suite (pre-registered)"


# ---------------------------------------------------------------------- the plan
def plan(root: Path, budget: Budget, seeds: tuple[int, ...]) -> list[Job]:
    """Every job that can be known now, stage A first (it gates the rest), then the
    references and codecs, then the conditions of groups whose budget is known."""
    state = budgets(root, budget, seeds)
    first, rest = [], []
    for group, st in state.items():
        if st["B"] is None and st.get("next_t") is not None:
            first += [run(budget, CONDITIONS[f"{group}-none"], s, st["next_t"]) for s in seeds]
    rest += [reference(budget, key) for key in RANDOM if key != "P" or state["P"]["runs"]]
    rest += [codec(budget, kind, s) for s in seeds for kind in CODECS]
    for s in seeds:
        for cond in CONDITIONS.values():
            B = state[cond.group]["B"]
            if B is not None:
                rest.append(run(budget, cond, s, B))
    if exp4_ready(root, budget, seeds, state):
        B = state["D4"]["B"]
        for s in seeds:
            # the run the deployments read first (the condition's own run unless retrained):
            # with its five evaluations of seconds, it completes the seed's 4b
            rest.append(deployed_run(budget, s, B))
            rest += [deployment(budget, s, B, label) for label in DEPLOYMENTS]
        # then 4a's condition for every seed, so that a session's time box decides 4a
        # before it trains the secondary conditions
        conditions = sorted(EXP4.values(), key=lambda cond: cond.id != EXP4_CLAIMED)
        rest += [run(budget, cond, s, B) for cond in conditions for s in seeds]
    return first + rest


def exp4_ready(root: Path, budget: Budget, seeds, state) -> bool:
    """Section 8: experiment 4 runs once 1b is decided, and only if it holds. 1b's verdict
    rests on Holm over the whole family, so every other comparison must be complete (Pursuit
    too, unless its pilot ladder is exhausted: then 1c-s and 1c-n are final at p = 1)."""
    if any(st["B"] is None and not st.get("not_learnable") for st in state.values()):
        return False
    family = decisive_report.family(root, budget, seeds, with_exp4=False)
    final = {group for group, st in state.items() if st.get("not_learnable")}
    others = [
        c
        for cid, c in family.items()
        if not cid.startswith("4") and decisive_report.Results.condition(c["B"]).group not in final
    ]
    return all(c["welch"] is not None for c in others) and family["1b"]["verdict"] == "holds"


def unfinished(root: Path, jobs: list[Job]) -> list[Job]:
    return [job for job in jobs if not is_done(root, job)]


def describe(root: Path, budget: Budget, seeds, jobs: list[Job], workers: int) -> list[str]:
    """What the next invocation will do, and the whole suite's projection (B = 3M where a
    group's budget is not known yet), printed before it starts."""
    state = budgets(root, budget, seeds)
    lines = []
    for group, st in state.items():
        if st.get("not_learnable"):
            lines.append(f"  {group}: {decisive.NOT_LEARNABLE} ({pilot_root(root)})")
        elif group == "P" and not st.get("runs"):
            lines.append(f"  {group}: waits for the Pursuit pilot ({pilot_root(root)})")
        elif st["B"] is None:
            lines.append(f"  {group}: stage A, no-comms runs to {st['next_t'] / 1e6:g}M")
        else:
            note = "" if st["plateaued"] else " (baseline not plateaued: the cap)"
            lines.append(f"  {group}: B = {st['B'] / 1e6:g}M{note}")
    now = estimate(root, jobs, workers)
    again = f" (+{now['recompute']} finished, recomputed: their files are not on this machine)"
    lines.append(
        f"  now: {len(unfinished(root, jobs))} jobs{again if now['recompute'] else ''}, "
        f"{now['steps'] / 1e6:.0f}M env steps, ~{now['core_h']:.1f} core-hours, "
        f"~{now['wall_h']:.1f} h with {workers} job(s) at once"
    )
    guess = {g: st["B"] or max(3_000_000, st.get("next_t") or 0) for g, st in state.items()}
    whole = []  # a group found not learnable never runs
    for s in seeds:
        whole += [codec(budget, kind, s) for kind in CODECS]
        whole += [
            run(budget, c, s, guess[c.group])
            for c in (*CONDITIONS.values(), *EXP4.values())
            if not state[c.group].get("not_learnable")
        ]
        whole.append(deployed_run(budget, s, guess["D4"]))
    total = estimate(root, unique(whole), workers)
    lines.append(
        f"  whole suite still to run (B = 3M where unknown): ~{total['core_h']:.0f} core-hours, "
        f"~{total['wall_h']:.0f} h with {workers} job(s) at once"
    )
    return lines
