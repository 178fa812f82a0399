"""``report --budget decisive``: docs/results.md and docs/figures/ from ``results/decisive``
alone, applying sections 5 and 6 of docs/preregistration.md mechanically.

Every number on the page is computed here from the committed compact results (each run's
``DONE``, ``metrics.jsonl`` and ``eval.jsonl``; each codec's ``DONE``; the random-policy
references' ``eval.json``). Nothing is read from elsewhere and nothing is run, so the page
and its figures are the same bytes on every run over the same data (a test checks it).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mj.outputs import check_writable
from training.experiments import analysis, decisive
from training.experiments.common import DONE as DONE_FILE
from training.experiments.common import (
    Budget,
    ExperimentError,
    Job,
    cpu_of,
    damaged_results,
    read_done,
)
from training.experiments.decisive import CONDITIONS, DEPLOYMENTS, EXP4, EXP4_CLAIMED

ALPHA, FAMILY_SIZE = 0.05, 11
LAST_CODEC_ITERATIONS = 10
DEPLOYED = {label: f"D4-agn-uniform@{label}" for label in DEPLOYMENTS}
"""Experiment 4's deployments as the report's condition ids: label -> id."""
HISTORY = "history/results-short.md"
"""The earlier pages (short budget, 2M-step runs): numbers of git-ignored logs, kept as
they were; this page links to them."""

COMPARISONS = {
    # id -> (A, B, the hypothesis, the paper's statement), as pre-registered (section 1)
    "1a": (
        "D4-agn-uniform",
        "D4-spec-flocking",
        "On Discovery, the frozen task-agnostic codec scores higher than the frozen "
        "task-specific encoder learnt on Flocking.",
        'Fig. 4, Discovery; §4.2: "both the task-specific and no-comms baselines fail to '
        'learn a useful representation"',
    ),
    "1b": (
        "D4-agn-uniform",
        "D4-none",
        "On Discovery, the frozen task-agnostic codec scores higher than no comms.",
        'Fig. 4, Discovery; §4.2: "better policy almost immediately … outperform the two '
        'baselines from just after the start and through to the end of training"',
    ),
    "1c-s": (
        "P-agn-uniform",
        "P-spec-discovery",
        "On Pursuit, agnostic scores higher than the frozen task-specific encoder learnt "
        "on Discovery.",
        'Fig. 4, Pursuit-Evasion; §4.2: "The task-agnostic outperforms both baselines"',
    ),
    "1c-n": (
        "P-agn-uniform",
        "P-none",
        "On Pursuit, agnostic scores higher than no comms.",
        "as 1c-s",
    ),
    "2-4": (
        "D4-agn-r123",
        "D4-none",
        "With a codec pre-trained on sets of 1-3 agents, agnostic scores higher than no "
        "comms with 4 agents.",
        'Fig. 5; §4.3: "significantly outperforms the baseline … with 4 and 5 agents"',
    ),
    "2-5": ("D5-agn-r123", "D5-none", "The same with 5 agents.", "as 2-4"),
    "2-10": (
        "D10-agn-r123",
        "D10-none",
        "The same with 10 agents.",
        'Fig. 5; §4.3: "although the performance gap is smaller, we continue to outperform"',
    ),
    "C1": (
        "D4-agn-rollout-flocking",
        "D4-spec-flocking",
        "(control) On Discovery, a reward-free codec of Flocking rollouts scores higher "
        "than the task-specific encoder learnt on Flocking (isolates reward-free).",
        "none (the paper has no such control)",
    ),
    "C2": (
        "D4-agn-rollout-discovery",
        "D4-agn-rollout-flocking",
        "(control) On Discovery, a codec of Discovery rollouts scores higher than one of "
        "Flocking rollouts (isolates data of the target task).",
        "none",
    ),
    "4a": (
        EXP4_CLAIMED,
        "D4-none",
        "(ours) Agnostic trained and deployed with a 0.35 m range still scores higher than "
        "no comms.",
        "none; §4.5 (Limitations) names full connectivity",
    ),
    "4b": (
        "D4-agn-uniform@dropout0.5",
        "D4-none",
        "(ours) The full-links agnostic policy deployed with message dropout 0.5 still "
        "scores higher than no comms.",
        "none",
    ),
}
SOURCES = {"1a": "F-spec", "C1": "F-spec", "1c-s": "D-spec"}
"""Comparisons whose task-specific side loads a source run's encoder (section 5's note)."""
PROBES = {"3a": "size_3", "3b-4": "size_4", "3b-5": "size_5", "3c": "noise"}
"""The codec's own check at pre-training time: its flag rate on held-out random-policy sets
of that size (or with one N(0, 1) element)."""
CLAIM3 = {
    # id -> (condition, claimed side of the threshold, the paper)
    "3a": ("D3-agn-r123", "below", "Fig. 6a: in-distribution sets (3 agents) pass"),
    "3b-4": ("D4-agn-r123", "above", 'Fig. 6a; §4.4: "easily detects the OOD agent counts"'),
    "3b-5": ("D5-agn-r123", "above", "as 3b-4"),
    "3c": (
        "D3-agn-r123-noise1",
        "above",
        "Fig. 6b (Melting Pot, not VMAS): a noise-fed agent is flagged",
    ),
}
COLOURS = {
    "none": "tab:gray",
    "agn-uniform": "tab:blue",
    "agn-r123": "tab:blue",
    "spec": "tab:orange",
    "agn-rollout-flocking": "tab:purple",
    "agn-rollout-discovery": "tab:cyan",
    "range": "tab:green",
    "dropout": "tab:olive",
    "source": "tab:red",
}
"""Fixed colours of the conditions in every figure."""


def colour(cond_id: str) -> str:
    if cond_id in ("F-spec", "D-spec"):
        return COLOURS["source"] if cond_id == "D-spec" else "tab:brown"
    for key in ("range", "dropout", "agn-rollout-flocking", "agn-rollout-discovery"):
        if key in cond_id:
            return COLOURS[key]
    for key in ("spec", "agn-uniform", "agn-r123", "none"):
        if key in cond_id:
            return COLOURS[key]
    return "black"


# ---------------------------------------------------------------------- reading
def primary(evaluation: dict[str, Any], task: str) -> dict[str, Any]:
    """A stored evaluation with ``returns`` and ``mean`` in section 5's primary measure.
    Pursuit's return includes the approach shaping from ``pursuit-v6``, so there they are
    the catches per episode (amendment of 2026-12-18); other tasks keep their return."""
    if task != "pursuit":
        return evaluation
    from training.evaluate import summary
    from training.experiments.pursuit_pilot import episode_catches

    catches = episode_catches(evaluation)
    return {**evaluation, **summary(catches), "returns": catches.tolist()}


class Results:
    """The finished jobs of one suite folder, looked up by condition and seed."""

    def __init__(self, root: Path, budget: Budget, seeds: tuple[int, ...]):
        self.root, self.budget, self.seeds = Path(root), budget, seeds
        self.state = decisive.budgets(self.root, budget, seeds, pilot=self._pilot_from_runs)

    def _pilot_from_runs(self, root: Path) -> bool | None:
        # Pursuit counts as piloted if its runs exist; else the committed pilot decides
        runs = root / "runs"
        if runs.is_dir() and any(p.name.startswith("pursuit-") for p in runs.iterdir()):
            return True
        return decisive.pilot_passed(root) if decisive.pilot_root(root).is_dir() else None

    def B(self, cond_id: str) -> int | None:
        return self.state[self.condition(cond_id).group]["B"]

    @staticmethod
    def condition(cond_id: str):
        return {**CONDITIONS, **EXP4}[cond_id.split("@")[0]]

    def job(self, cond_id: str, seed: int) -> Job | None:
        B = self.B(cond_id)
        if B is None:
            return None
        if "@" in cond_id:
            return decisive.deployment(self.budget, seed, B, cond_id.split("@")[1])
        return decisive.run(self.budget, self.condition(cond_id), seed, B)

    def done(self, job: Job | None) -> dict[str, Any] | None:
        if job is None:
            return None
        marker = read_done(self.root, job.name)
        return marker if marker is not None and marker["job"] == job.spec() else None

    def finished(self, cond_id: str) -> list[int]:
        return [s for s in self.seeds if self.done(self.job(cond_id, s)) is not None]

    def final(self, cond_id: str, seed: int) -> dict[str, Any] | None:
        """The final deterministic evaluation (mean and the 100 episode values) in the
        primary measure (``primary``)."""
        job = self.job(cond_id, seed)
        if self.done(job) is None:
            return None
        if job.kind == "evaluate":
            final = json.loads((self.root / job.name / "eval.json").read_text())
        else:
            rows = decisive.read_jsonl(self.root / job.name / "eval.jsonl")
            final = rows[-1] if rows else None
        return primary(final, self.condition(cond_id).task) if final else None

    def y(self, cond_id: str) -> list[float] | None:
        """Per-seed primary measure, only when every seed finished (section 6.2)."""
        finals = [self.final(cond_id, s) for s in self.seeds]
        if any(f is None for f in finals):
            return None
        return [float(f["mean"]) for f in finals]

    def episodes(self, cond_id: str) -> np.ndarray | None:
        finals = [self.final(cond_id, s) for s in self.seeds]
        if any(f is None for f in finals):
            return None
        return np.array([f["returns"] for f in finals], dtype=float)

    def metrics(self, cond_id: str, seed: int) -> list[dict[str, Any]]:
        job = self.job(cond_id, seed)
        return decisive.read_jsonl(self.root / job.name / "metrics.jsonl") if self.done(job) else []

    def random(self, key: str) -> dict[str, Any] | None:
        job = decisive.reference(self.budget, key)
        if self.done(job) is None:
            return None
        reference = json.loads((self.root / job.name / "eval.json").read_text())
        return primary(reference, decisive.RANDOM[key][0])

    def codec(self, kind: str, seed: int) -> dict[str, Any] | None:
        marker = self.done(decisive.codec(self.budget, kind, seed))
        return marker["result"] if marker else None


def random_key(cond_id: str) -> str:
    cond = Results.condition(cond_id)
    if cond.task == "flocking":
        return "F"
    return "P" if cond.task == "pursuit" else f"D{cond.n_agents}"


# ---------------------------------------------------------------------- the family
def family(root, budget: Budget, seeds, with_exp4: bool = True):
    """Sections 6.2-6.3 over the 11 comparisons: per id its Welch result (None if a side is
    incomplete, then p = 1), Holm's adjusted p, delta and verdict. ``with_exp4`` False
    leaves 4a and 4b at p = 1 (the gate of section 8 decides before they run)."""
    res = root if isinstance(root, Results) else Results(root, budget, seeds)
    out = {}
    for cid, (a, b, *_) in COMPARISONS.items():
        exp4 = cid.startswith("4")
        ya = None if (exp4 and not with_exp4) else res.y(a)
        yb = res.y(b)
        result = analysis.welch(ya, yb) if ya is not None and yb is not None else None
        none_y = res.y(f"{Results.condition(b).group}-none")
        rnd = res.random(random_key(b))
        d = analysis.delta(none_y, rnd["mean"]) if none_y and rnd else None
        out[cid] = {
            "A": a,
            "B": b,
            "welch": result,
            "p": result["p"] if result else 1.0,
            "delta": d,
        }
    adjusted = analysis.holm({cid: c["p"] for cid, c in out.items()})
    for cid, c in out.items():
        c["p_adj"] = adjusted[cid]
        usable = c["welch"] if c["delta"] is not None else None
        c["verdict"] = analysis.comparison_verdict(
            usable, c["p_adj"], c["delta"] or 0.0, m=FAMILY_SIZE, alpha=ALPHA
        )
    return out


def claim_level(fam: dict[str, dict]) -> dict[str, str]:
    """Section 6.3's claim level: 1c needs both halves; claim 2 all three agent counts."""

    def combine(ids: Sequence[str]) -> str:
        verdicts = [fam[i]["verdict"] for i in ids]
        if all(v == "holds" for v in verdicts):
            return "holds"
        if any(v.startswith("contradicted") for v in verdicts):
            return "contradicted"
        return "not decided"

    return {"1c": combine(["1c-s", "1c-n"]), "2": combine(["2-4", "2-5", "2-10"])}


def claim3(res: Results) -> dict[str, dict[str, Any]]:
    """Rule 6.4 per case: each seed's mean error over the last 10 iterations against its
    codec's threshold."""
    out = {}
    for cid, (cond_id, side, _) in CLAIM3.items():
        errors, thresholds, flagged, first, probe = [], [], [], [], []
        for s in res.seeds:
            rows = [r for r in res.metrics(cond_id, s) if r.get("codec/recon_error") is not None]
            codec = res.codec("discovery-r123", s)
            if not rows or codec is None:
                continue
            last = rows[-LAST_CODEC_ITERATIONS:]
            errors.append(float(np.mean([r["codec/recon_error"] for r in last])))
            flagged.append(float(np.mean([r["codec/ood_rate"] for r in last])))
            first.append(float(rows[0]["codec/ood_rate"]))
            thresholds.append(float(codec["threshold"]))
            probe.append(float(codec["flag_rate"]["rollout"][PROBES[cid]]))
        verdict = analysis.threshold_verdict(errors, thresholds, side) if errors else "not decided"
        out[cid] = {
            "condition": cond_id,
            "side": side,
            "errors": errors,
            "thresholds": thresholds,
            "flagged": flagged,
            "first": first,
            "probe": probe,
            "verdict": verdict,
        }
    return out


# ---------------------------------------------------------------------- formatting
def _num(x: float | None, digits: int = 2) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:+.{digits}f}" if x < 0 else f"{x:.{digits}f}"


def _interval(stat: dict | None, digits: int = 2) -> str:
    if stat is None:
        return "-"
    return (
        f"{_num(stat['diff'], digits)} [{_num(stat['low'], digits)}, {_num(stat['high'], digits)}]"
    )


def _mean_ci(values: Sequence[float] | None, digits: int = 2) -> str:
    if not values:
        return "-"
    from training.evaluate import mean_interval

    m, lo, hi = mean_interval(np.asarray(values, dtype=float))
    if len(values) < 2:
        return f"{_num(m, digits)} (n=1)"
    return f"{_num(m, digits)} [{_num(lo, digits)}, {_num(hi, digits)}] (n={len(values)})"


def _steps(n: int) -> str:
    """Env steps as the page writes them: 2.5M (tiny test budgets: 80)."""
    return f"{n / 1e6:g}M" if n >= 100_000 else f"{n:,}"


def _p(p: float) -> str:
    return "1" if p >= 1 else (f"{p:.2g}" if p >= 1e-4 else f"{p:.1e}")


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


# ---------------------------------------------------------------------- sections
def verdict_section(res: Results, fam: dict, c3: dict, figdir: Path) -> str:
    rows = []
    for cid, c in fam.items():
        _, _, hypothesis, paper = COMPARISONS[cid]
        notes = _notes(res, cid, c)
        rows.append(
            [
                cid,
                hypothesis,
                paper,
                f"{_mean_ci(res.y(c['A']))} vs {_mean_ci(res.y(c['B']))}",
                _interval(c["welch"]),
                _p(c["p"]),
                _p(c["p_adj"]),
                _num(c["delta"]),
                f"**{c['verdict']}**",
                notes,
            ]
        )
    levels = claim_level(fam)
    header = [
        "id",
        "hypothesis",
        "the paper",
        "A vs B: final eval return, mean [95%] over seeds",
        "D = A − B [95% Welch]",
        "p",
        "Holm p̃",
        "δ",
        "verdict",
        "notes",
    ]
    c3_rows = []
    for cid, c in c3.items():
        below = c["side"] == "below"
        pairs = zip(c["errors"], c["thresholds"], strict=True)
        claimed = sum((e < t) if below else (e > t) for e, t in pairs)
        c3_rows.append(
            [
                cid,
                f"{c['condition']}: error {'<' if below else '>'} threshold",
                CLAIM3[cid][2],
                f"{claimed} of {len(c['errors'])} seeds on the claimed side",
                _mean_ci(c["errors"], 3),
                _mean_ci(c["thresholds"], 3),
                _mean_ci(c["flagged"], 3),
                _mean_ci(c["first"], 3),
                _mean_ci(c["probe"], 3),
                f"**{c['verdict']}**",
            ]
        )
    halves = [c3[k]["verdict"] for k in ("3b-4", "3b-5")]
    claim3b = (
        "holds"
        if all(v == "holds" for v in halves)
        else ("contradicted" if "contradicted" in halves else "not decided")
    )
    return "\n\n".join(
        [
            "## Verdicts, claim by claim",
            "Primary measure: each policy's final deterministic evaluation over the same 100 "
            "episodes (`eval_seed` 12345); one number per seed, 5 seeds per condition. "
            "Welch's t over seeds; Holm over the 11 comparisons (a comparison not run has "
            "p = 1); δ is a tenth of what no comms learns over random (section 6.3).",
            _table(header, rows),
            f"Claim level: **1c {levels['1c']}** (both halves must hold); **claim 2 "
            f"{levels['2']}** (4, 5 and 10 agents must all hold).",
            "Claim 3, the threshold rule (section 6.4; mean of `codec/recon_error` over each "
            f"run's last {LAST_CODEC_ITERATIONS} iterations against its codec's threshold):",
            _table(
                [
                    "id",
                    "rule",
                    "the paper",
                    "found",
                    "error, last 10 it.",
                    "threshold",
                    "flagged, last 10 it.",
                    "flagged, first it.",
                    "flagged, held-out sets",
                    "verdict",
                ],
                c3_rows,
            ),
            f"Claim 3b as a whole (4 and 5 agents): **{claim3b}**.",
            claim3_figure(res, c3, figdir),
        ]
    )


def claim3_figure(res: Results, c3: dict, figdir: Path) -> str:
    """Experiment 3 as the paper draws it: the codec's error during training per case,
    against the threshold."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.2), layout="constrained")
    ax.set_yscale("log")
    colours = ["tab:blue", "tab:orange", "tab:red", "tab:purple"]
    for (cid, c), col in zip(c3.items(), colours, strict=True):
        _band(ax, res, c["condition"], "codec/recon_error", f"{cid}: {c['condition']}", col)
    thresholds = [t for c in c3.values() for t in c["thresholds"]]
    if thresholds:
        ax.axhline(float(np.mean(thresholds)), color="black", linestyle="--", label="threshold")
        ax.legend(loc="best")
    ax.set_xlabel("env steps")
    ax.set_ylabel("codec reconstruction error")
    ax.set_title("Experiment 3: OOD detection during training")
    path = _save(fig, figdir / "ood_detection.png")
    return f"![ood detection](figures/{path.name})"


def _notes(res: Results, cid: str, c: dict) -> str:
    notes = []
    missing = [x for x in (c["A"], c["B"]) if res.y(x) is None]
    if missing:
        done = {x: len(res.finished(x)) if res.B(x) else 0 for x in missing}
        notes.append("not run: " + ", ".join(f"{x} {n}/5" for x, n in done.items()))
    group = Results.condition(c["B"]).group
    st = res.state[group]
    if st["B"] is not None and not st.get("plateaued", True):
        notes.append("baseline not plateaued")
    if st.get("not_learnable"):
        notes.append(f"Pursuit {decisive.NOT_LEARNABLE}; p = 1")
    elif group == "P" and not st.get("runs"):
        notes.append("Pursuit pilot not passed")
    if cid.startswith("4") and res.y(c["A"]) is None and not exp4_started(res):
        notes.append("experiment 4 runs only once 1b holds (section 8)")
    if cid in SOURCES:
        failed = [s for s, ok in source_learnt(res, SOURCES[cid]).items() if ok is False]
        if failed:
            notes.append(f"source encoder did not learn (seeds {', '.join(map(str, failed))})")
    return "; ".join(notes)


def exp4_started(res: Results) -> bool:
    """Whether any job of experiment 4 has finished: it is planned only once 1b holds."""
    return any(res.finished(cond_id) for cond_id in (*EXP4, *DEPLOYED.values()))


def source_learnt(res: Results, source: str) -> dict[int, bool | None]:
    """Section 5: a source run learnt when the paired episode-level 95% interval of its
    final evaluation minus the random policy excludes 0 from below."""
    rnd = res.random(random_key(source))
    out = {}
    for s in res.seeds:
        final = res.final(source, s)
        if final is None or rnd is None:
            out[s] = None
            continue
        diff = analysis.paired_t(final["returns"], rnd["returns"])
        out[s] = bool(diff and diff["low"] > 0)
    return out


def pilot_section(res: Results) -> str:
    """Section 4's ladder as piloted: each Pursuit version's no-comms seeds against random."""
    from training.experiments import pursuit_pilot
    from training.experiments.common import resolve_budget

    pilots = decisive.pilot_root(res.root).parent.parent
    versions = pursuit_pilot.ladder(pilots, resolve_budget("pilot"))
    rows = []
    for version, verdicts in versions.items():
        if verdicts is None:
            rows.append([version, "no random reference stored", "-", "-"])
            continue
        cells, passes = [], []
        for outcome in verdicts.values():
            if outcome is None:
                cells.append("not finished")
                passes.append(None)
                continue
            ok, f = outcome
            cells.append(f"{f['diff']:+.2f} [{f['low']:.2f}, {f['high']:.2f}]")
            passes.append(ok)
        pilot = "not finished" if None in passes else ("passes" if all(passes) else "fails")
        rows.append([version, *cells, pilot])
    header = (
        "## Pursuit's feasibility pilot\n\n"
        "Section 4: no comms, seeds 0 and 1, 2M env steps; final evaluation catches per "
        "episode over the random policy's on the same 100 episodes, mean [95% t]. A seed "
        "passes with at least +0.5 (and twice random) and the interval above 0; each failed "
        "version moves one step up the registered ladder (`swarm_mj/tasks/pursuit.py`'s "
        "version history), from `results/pilot/<version>/`."
    )
    if not rows:
        return header + "\n\nNo pilot has run."
    text = header + "\n\n" + _table(["version", "seed 0", "seed 1", "pilot"], rows)
    if res.state["P"].get("not_learnable"):
        text += (
            "\n\nThe last registered version failed too: Pursuit is **not learnable at this "
            "budget**, no Pursuit condition of the suite runs, and 1c-s and 1c-n are not "
            "decided (p = 1)."
        )
    return text


def stage_a_section(res: Results, figdir: Path) -> str:
    rows = []
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.2), layout="constrained")
    for group, st in res.state.items():
        if group == "P" and not st.get("runs"):
            status = (
                decisive.NOT_LEARNABLE if st.get("not_learnable") else "waits for the Pursuit pilot"
            )
            rows.append([group, status, "-", "-", "-", "-"])
            continue
        for check in st.get("checked", []):
            rows.append(
                [
                    group,
                    f"{_steps(check['t'])}",
                    _num(check["W"]),
                    _num(check["W_prev"]),
                    f"{_num(check['gain'])} ≤ {_num(check['threshold'])}?",
                    "plateaued" if check["fired"] else "still rising",
                ]
            )
        if st["B"] is None:
            rows.append([group, f"runs to {_steps(st['next_t'])} not finished", "-", "-", "-", "-"])
        R = st.get("R")
        if R is not None and R.size:
            steps = decisive.iteration_steps(res.budget) * np.arange(1, R.size + 1)
            ax.plot(steps, R, color=colour(f"{group}-none"), alpha=0.25, linewidth=0.8)
            # the checked t too: B steps end a little short of B (whole iterations)
            checks = st.get("checked", [])
            ext = res.budget.extension
            ends = sorted({*np.arange(ext, steps[-1] + 1, ext).tolist(), *(c["t"] for c in checks)})
            W = [R[(steps > e - ext) & (steps <= e)].mean() for e in ends]
            (line,) = ax.plot(ends, W, marker="o", label=f"{group} W(t)", linewidth=1.2)
            # the rule: W(t) above W(t - 0.5M) + 5% of W(t) - R0 is "still rising"
            ax.scatter(
                [c["t"] for c in checks],
                [c["W_prev"] + max(c["threshold"], 0.0) for c in checks],
                marker="_",
                s=200,
                color=line.get_color(),
            )
    ax.set_xlabel("env steps")
    ax.set_ylabel("no-comms training return (seed mean)")
    ax.set_title("stage A: no-comms plateau (bars: the level W(t) must pass to count as rising)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="lower right")
    path = _save(fig, figdir / "plateau.png")
    header = ["group", "t", "W(t)", "W(t − 0.5M)", "gain ≤ 5% of W(t) − R0?", "rule"]
    budgets = ", ".join(
        f"B({g}) = {_steps(st['B'])}" + ("" if st.get("plateaued") else " (cap)")
        for g, st in res.state.items()
        if st["B"] is not None
    )
    return "\n\n".join(
        [
            "## Stage A: how long every condition trains",
            "Each group's no-comms runs train until the seed-mean training return gains less "
            "than 5% of what it has learnt in the last 0.5M env steps (section 3): W(t) is "
            "the mean over the iterations ending in (t − 0.5M, t], R0 the first iteration's.",
            f"![no-comms plateau](figures/{path.name})",
            _table(header, rows),
            f"Budgets: {budgets or 'none known yet'}.",
        ]
    )


CURVE_PANELS = {
    "exp1_discovery": (
        "Experiment 1, Discovery (4 agents)",
        ["D4-agn-uniform", "D4-spec-flocking", "D4-none", "D-spec"],
    ),
    "exp1_pursuit": (
        "Experiment 1, Pursuit (4 agents)",
        ["P-agn-uniform", "P-spec-discovery", "P-none"],
    ),
    "exp1_pursuit_catches": (
        "Experiment 1, Pursuit: catches",
        ["P-agn-uniform", "P-spec-discovery", "P-none"],
    ),
    "controls": (
        "Controls, Discovery (4 agents)",
        [
            "D4-agn-uniform",
            "D4-agn-rollout-discovery",
            "D4-agn-rollout-flocking",
            "D4-spec-flocking",
            "D4-none",
        ],  # fmt: skip
    ),
    "exp2_4": ("Experiment 2, 4 agents", ["D4-agn-r123", "D4-none"]),
    "exp2_5": ("Experiment 2, 5 agents", ["D5-agn-r123", "D5-none"]),
    "exp2_10": ("Experiment 2, 10 agents", ["D10-agn-r123", "D10-none"]),
    "exp4": (
        "Experiment 4, Discovery (4 agents)",
        [
            "D4-agn-uniform",
            "D4-agn-uniform-range0.5",
            "D4-agn-uniform-range0.35",
            "D4-agn-uniform-dropout0.5",
            "D4-none",
        ],  # fmt: skip
    ),
    "sources": ("Source runs (own task)", ["F-spec", "D-spec"]),
}
CURVE_METRIC = {"exp1_pursuit_catches": ("reward/catch", "training catches")}
"""Panels that draw another metric than the training return: Pursuit's return includes
the approach shaping from ``pursuit-v6``, so its catches are drawn beside it."""


def curves_section(res: Results, figdir: Path) -> str:
    """Mean training return over env steps with a 95% band, one panel per task and
    experiment, the conditions in fixed colours (as the paper draws them)."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 3, figsize=(14, 9), squeeze=False, layout="constrained")
    for ax, (panel, (title, conds)) in zip(axes.flat, CURVE_PANELS.items(), strict=True):
        key, label = CURVE_METRIC.get(panel, ("episode_return", "training return"))
        for cond_id in conds:
            style = "--" if cond_id == "D-spec" and "Discovery" in title else "-"
            _band(ax, res, cond_id, key, cond_id, colour(cond_id), style)
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper left")
        else:
            ax.text(0.5, 0.5, "not run yet", ha="center", va="center", transform=ax.transAxes)
    path = _save(fig, figdir / "training_curves.png")
    return "\n\n".join(
        [
            "## Training curves",
            "Mean training episode return (64 episodes per iteration per seed) over env "
            "steps, with the 95% t band over seeds; the dashed Discovery curve is the "
            "Discovery source run (D-spec), the reference the paper draws. Pursuit's "
            "return includes the approach shaping (from `pursuit-v6`), so its training "
            "catches per episode are drawn beside it.",
            f"![training curves](figures/{path.name})",
        ]
    )


def secondary_section(res: Results, fam: dict, figdir: Path) -> str:
    """Section 5's secondary measures: training-return windows, 1b's onset, the sources,
    the codec metrics, the sensitivity bootstrap. No verdict comes from these."""
    windows = {"last 25% of iterations": None, "0.25-0.5M": (250_000, 500_000)}
    windows["0.75-1M"] = (750_000, 1_000_000)
    windows["last 0.5M"] = "last"
    rows, boot = [], []
    for cid, c in fam.items():
        cells = [cid]
        for _label, span in windows.items():
            a, b = (_window(res, x, span) for x in (c["A"], c["B"]))
            cells.append(_interval(analysis.welch(a, b)) if a and b else "-")
        rows.append(cells)
        ea, eb = res.episodes(c["A"]), res.episodes(c["B"])
        if ea is not None and eb is not None and c["welch"]:
            bs = analysis.hierarchical_bootstrap(ea, eb)
            same = np.sign(bs["low"]) == np.sign(bs["high"])
            welch_sep = c["welch"]["low"] > 0 or c["welch"]["high"] < 0
            boot.append([cid, _interval(bs), "same" if same == welch_sep else "**differs**"])
    parts = [
        "## Secondary measures (no verdict comes from these)",
        "Training return, A − B by Welch over seeds, in fixed windows of env steps:",
        _table(["id", *windows], rows),
    ]
    onset_rows = _onset(res, fam["1b"])
    parts += ["Claim 1b's onset (the first 0.5M window from which agnostic − none stays "
              f"above 0 in every later window): {onset_rows}."]  # fmt: skip
    parts += [
        "Sensitivity: hierarchical paired bootstrap (10,000 resamples of seeds per "
        "condition and one shared draw of the 100 episodes, generator seed 0), percentile "
        "95% interval of A − B, and whether its call (excludes 0 or not) matches Welch's:",
        _table(["id", "D [95% bootstrap]", "call vs Welch"], boot)
        if boot
        else "No comparison complete yet.",
    ]
    parts += [source_table(res), codec_table(res, figdir), gain_table(res), deployment_table(res)]
    return "\n\n".join(p for p in parts if p)


def _window(res: Results, cond_id: str, span) -> list[float] | None:
    values = []
    for s in res.seeds:
        rows = res.metrics(cond_id, s)
        if not rows:
            return None
        steps = np.array([r["step"] for r in rows])
        ret = np.array([r["episode_return"] for r in rows], dtype=float)
        if span is None:
            keep = np.arange(ret.size) >= ret.size - max(1, round(0.25 * ret.size))
        elif span == "last":
            keep = steps > steps[-1] - 500_000
        else:
            keep = (steps > span[0]) & (steps <= span[1])
        if not keep.any():  # the run is shorter than the window
            return None
        values.append(float(ret[keep].mean()))
    return values


def _onset(res: Results, c: dict) -> str:
    B = res.B(c["A"])
    if B is None or res.y(c["A"]) is None or res.y(c["B"]) is None:
        return "not known yet"
    results = []
    width = res.budget.extension
    for end in range(width, B + 1, width):
        a, b = (_window(res, x, (end - width, end)) for x in (c["A"], c["B"]))
        results.append((end, analysis.welch(a, b)))
    first = analysis.onset(results)
    return "never" if first is None else f"the window ending at {_steps(first)}"


def source_table(res: Results) -> str:
    rows = []
    for source in ("F-spec", "D-spec"):
        rnd = res.random(random_key(source))
        for s in res.seeds:
            final = res.final(source, s)
            if final is None or rnd is None:
                continue
            diff = analysis.paired_t(final["returns"], rnd["returns"])
            rows.append([source, str(s), _num(final["mean"]), _num(rnd["mean"]), _interval(diff)])
    if not rows:
        return ""
    return "\n\n".join(
        [
            "Source runs on their own task: final evaluation against the random policy on the "
            "same 100 episodes, paired by episode (section 5):",
            _table(["source", "seed", "final eval", "random", "difference [95% paired]"], rows),
        ]
    )


def codec_figure(res: Results, figdir: Path) -> str:
    """Section 5: every frozen codec's error and OOD rate over env steps."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), layout="constrained")
    axes[0].set_yscale("log")
    agnostic = [c for c, cond in {**CONDITIONS, **EXP4}.items() if cond.comms == "agnostic"]
    cmap = plt.get_cmap("tab20")
    drawn = False
    for k, cond_id in enumerate(agnostic):
        for ax, key in zip(axes, ("codec/recon_error", "codec/ood_rate"), strict=True):
            drawn |= _band(ax, res, cond_id, key, cond_id, cmap(k % 20))
    for ax, label in zip(axes, ("reconstruction error", "OOD-flagged fraction"), strict=True):
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
    if drawn:
        axes[1].legend(loc="center left", bbox_to_anchor=(1.0, 0.5))
    path = _save(fig, figdir / "codec_metrics.png")
    return f"![codec metrics](figures/{path.name})"


def codec_table(res: Results, figdir: Path) -> str:
    keys = ("codec/recon_error", "codec/recon_mse", "codec/recon_size_ce", "codec/ood_rate")
    rows = []
    for cond_id, cond in {**CONDITIONS, **EXP4}.items():
        if cond.comms != "agnostic" or not res.finished(cond_id):
            continue
        cells = [cond_id]
        for key in keys:
            means = []
            for s in res.finished(cond_id):
                vals = [r[key] for r in res.metrics(cond_id, s) if r.get(key) is not None]
                if vals:
                    means.append(float(np.mean(vals[-LAST_CODEC_ITERATIONS:])))
            cells.append(_mean_ci(means, 3))
        rows.append(cells)
    if not rows:
        return ""
    return "\n\n".join(
        [
            f"Frozen codecs during policy training, means over the last {LAST_CODEC_ITERATIONS} "
            "iterations, 95% interval over seeds:",
            _table(["condition", "recon error", "element MSE", "set-size CE", "OOD rate"], rows),
            codec_figure(res, figdir),
        ]
    )


def gain_table(res: Results) -> str:
    rows = []
    for cond_id in {**CONDITIONS, **EXP4}:
        seeds = res.finished(cond_id)
        if len(seeds) != len(res.seeds):
            continue
        runs = [res.metrics(cond_id, s) for s in seeds]
        n = min(len(r) for r in runs)
        R = np.mean([[row["episode_return"] for row in r[:n]] for r in runs], axis=0)
        B = res.B(cond_id)
        check = analysis.plateau(R, decisive.iteration_steps(res.budget), B, res.budget.extension)
        rule = "plateaued" if check["fired"] else "still rising"
        rows.append([cond_id, f"{_steps(B)}", _num(check["gain"]), rule])
    if not rows:
        return ""
    return "\n\n".join(
        [
            "Plateau gain W(B) − W(B − 0.5M) of every finished condition:",
            _table(["condition", "B", "gain", "rule"], rows),
        ]
    )


def deployment_table(res: Results) -> str:
    full = [res.final(DEPLOYED["full"], s) for s in res.seeds]
    if any(f is None for f in full):
        return ""
    rows = []
    for label in DEPLOYMENTS:
        if label == "full":
            continue
        other = [res.final(DEPLOYED[label], s) for s in res.seeds]
        if any(o is None for o in other):
            continue
        cost = analysis.paired_t([o["mean"] for o in other], [f["mean"] for f in full])
        rows.append([label, _interval(cost)])
    return "\n\n".join(
        [
            "Experiment 4 deployment costs of the full-links agnostic policy (deployed − full "
            "links, paired t over seeds, df 4):",
            _table(["deployed with", "cost [95% paired]"], rows),
            *filter(None, (retrained_note(res, s) for s in decisive.RETRAINED_FOR_DEPLOYMENT)),
        ]
    )


def retrained_note(res: Results, seed: int) -> str:
    """Where a deployed policy is not the recorded run's (amendment 2026-12-20): both
    runs' final evaluations, the CPUs that made them, and on how many episodes they agree
    (equal means need not be one policy)."""
    B = res.B("D4-agn-uniform")
    jobs = (
        decisive.deployed_run(res.budget, seed, B),
        decisive.run(res.budget, CONDITIONS["D4-agn-uniform"], seed, B),
    )
    again, recorded = (res.done(job) for job in jobs)
    if again is None or recorded is None:
        return ""
    episodes = [
        decisive.read_jsonl(res.root / job.name / "eval.jsonl")[-1]["returns"] for job in jobs
    ]
    agree = sum(a == b for a, b in zip(*episodes, strict=True))

    def made(marker: dict[str, Any]) -> str:
        return f"{marker['result']['eval_return']:.2f} ({cpu_of(marker)})"

    return (
        f"Seed {seed}'s deployed policy is its run trained again (amendment 2026-12-20), "
        f"since training differs across CPUs and the recorded run's checkpoint is gone: final "
        f"evaluation {made(again)} against the recorded run's {made(recorded)}, equal on "
        f"{agree} of the {len(episodes[0])} episodes. Claim 1b and the training curves use "
        "the recorded run; 4b and the costs above, the retrained one."
    )


def progress_section(res: Results) -> str:
    rows = []
    for cond_id in {**CONDITIONS, **EXP4}:
        B, group = res.B(cond_id), res.condition(cond_id).group
        if B is not None:
            status = f"{len(res.finished(cond_id))}/{len(res.seeds)}"
        elif cond_id == f"{group}-none" and res.state[group].get("runs"):
            status = f"stage A: {_stage_a_status(res, group)}"
        elif res.state[group].get("not_learnable"):
            status = "not learnable at this budget (section 4)"
        elif group == "P" and not res.state[group].get("runs"):
            status = "waits for the Pursuit pilot"
        else:
            status = "waits for B"
        rows.append([cond_id, group, _steps(B) if B else "-", status])
    rows += exp4_deployment_progress(res)
    codecs = [
        [kind, f"{sum(res.codec(kind, s) is not None for s in res.seeds)}/{len(res.seeds)}"]
        for kind in decisive.CODECS
    ]
    return "\n\n".join(
        [
            "## Progress of the suite",
            _table(["condition", "group", "B", "seeds finished"], rows),
            _table(["codec", "seeds finished"], codecs),
        ]
    )


def exp4_deployment_progress(res: Results) -> list[list[str]]:
    """Progress rows of experiment 4's deployments and of the runs trained again for them
    (amendment 2026-12-20), once the D4 budget is known."""
    B = res.B("D4-agn-uniform")
    if B is None:
        return []
    again = decisive.RETRAINED_FOR_DEPLOYMENT
    done = sum(res.done(decisive.deployed_run(res.budget, s, B)) is not None for s in again)
    seeds = ", ".join(str(s) for s in again)
    name = f"D4-agn-uniform, seed {seeds} trained again"
    rows = [[name, "D4", _steps(B), f"{done}/{len(again)}"]]
    for cond_id in DEPLOYED.values():
        rows.append([cond_id, "D4", _steps(B), f"{len(res.finished(cond_id))}/{len(res.seeds)}"])
    return rows


def _stage_a_status(res: Results, group: str) -> str:
    """How far a group's no-comms runs are while its budget is open: seeds finished at
    the steps stage A asks for now."""
    st = res.state[group]
    finished = 0
    for name in st["runs"]:
        marker = read_done(res.root, name)
        finished += marker is not None and marker["job"]["config"]["steps"] >= st["next_t"]
    return f"{finished}/{len(res.seeds)} at {_steps(st['next_t'])}"


# ---------------------------------------------------------------------- plotting
def _band(ax, res: Results, cond_id: str, key: str, label: str, col: str, style="-") -> bool:
    """The seed mean of ``key`` over env steps with its 95% t band, runs aligned by row."""
    from training.evaluate import mean_interval

    runs = [res.metrics(cond_id, s) for s in res.finished(cond_id)]
    runs = [[r for r in rows if r.get(key) is not None] for rows in runs]
    runs = [r for r in runs if r]
    if not runs:
        return False
    n = min(len(r) for r in runs)
    steps = np.array([row["step"] for row in runs[0][:n]])
    values = np.array([[row[key] for row in r[:n]] for r in runs], dtype=float)
    stats = np.array([mean_interval(values[:, i]) for i in range(n)])
    ax.plot(steps, stats[:, 0], style, color=col, label=f"{label} (n={len(runs)})")
    if len(runs) > 1:
        low = stats[:, 1]
        if ax.get_yscale() == "log":  # a band below zero cannot be drawn on a log axis
            low = np.maximum(low, stats[:, 0] / 10)
        ax.fill_between(steps, low, stats[:, 2], color=col, alpha=0.2, linewidth=0)
    return True


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 8, "axes.titlesize": 9, "legend.fontsize": 6})
    return plt


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    # no version or date in the file, so the same data give the same bytes
    fig.savefig(path, dpi=90, bbox_inches="tight", metadata={"Software": None})
    _pyplot().close(fig)
    return path


# ---------------------------------------------------------------------- the page
def _made_from(root: Path) -> str:
    """The line of the page that names the results it was made from."""
    return (
        "Generated by `python -m training.experiments report --budget decisive` from "
        f"`{root.as_posix()}` alone"
    )


def check_outputs(root: Path, docs: Path, force: bool = False) -> None:
    """Refuse, before anything is written, a report over no results or damaged ones, and a
    page or figures folder that this report did not make from ``root`` (another results
    folder's page, a page by hand) unless ``force``: the report replaces only its own page."""
    if not root.is_dir() or next(root.rglob(DONE_FILE), None) is None:
        raise ExperimentError(
            f"no finished jobs under {root}: there is nothing to report, and {docs} is left "
            "as it is; give --out the folder that holds the suite's results (e.g. results)"
        )
    damaged = damaged_results(root)
    if damaged:  # a page over them would report their jobs as not run
        more = f" and {len(damaged) - 3} more" if len(damaged) > 3 else ""
        raise ExperimentError(
            f"damaged result files: {', '.join(damaged[:3])}{more}; compute their jobs again "
            "(run the suite: it plans them again) or restore them from git, then report"
        )
    page, figdir = docs / "results.md", docs / "figures"
    check_writable(page, what="report page")
    check_writable(figdir, what="figures folder", folder=True)
    if force:
        return
    if page.is_file():
        if _made_from(root) not in page.read_text(errors="replace")[:2000]:
            raise ExperimentError(
                f"{page} is not the page this report made from {root}; pass --force to "
                "replace it (and the figures beside it), or give --docs another folder"
            )
    elif figdir.is_dir() and next(figdir.glob("*.png"), None) is not None:
        raise ExperimentError(
            f"{figdir} holds figures of no page of this report; pass --force to replace "
            "them, or give --docs another folder"
        )


def write(root: Path, budget: Budget, docs: Path, *, force: bool = False) -> Path:
    """Write ``docs/results.md`` and ``docs/figures/*.png`` from ``root`` alone, after
    ``check_outputs``."""
    check_outputs(root, docs, force)
    res = Results(root, budget, budget.seeds)
    figdir = docs / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    for stale in figdir.glob("*.png"):  # the folder holds this report's figures only
        stale.unlink()
    fam = family(res, budget, budget.seeds)
    parts = [
        "# Results: the paper's claims on MuJoCo physics (pre-registered suite)",
        f"{_made_from(root)}; do not edit by hand. The design, the measures and the "
        "decision rules are fixed in [the pre-registration](preregistration.md), and "
        "applied here as registered. Earlier results (the `short` budget and the 2M-step "
        f"Discovery runs, from logs not in the repository) are kept in [history]({HISTORY}).",
        verdict_section(res, fam, claim3(res), figdir),
        pilot_section(res),
        stage_a_section(res, figdir),
        curves_section(res, figdir),
        secondary_section(res, fam, figdir),
        progress_section(res),
    ]
    path = docs / "results.md"
    path.write_text("\n\n".join(parts) + "\n")
    return path
