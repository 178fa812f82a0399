"""Turn a results folder into PNG figures and markdown tables (``... report``).

Only finished jobs (with ``DONE``) are read; a condition with fewer seeds than the manifest
asks for says so, and one with none is reported as not run. Intervals are over seeds: the
mean and the central 95% Student-t interval of the mean (``training.evaluate.mean_interval``)
of one number per seed; differences between two conditions get Welch's interval. With 3
seeds t(0.975, 2) = 4.3, so these intervals are wide: two conditions are called different
only when the interval of their difference excludes zero.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from training.evaluate import mean_interval, t_quantile
from training.experiments import (
    EXPERIMENTS,
    limited_links,
    novel_tasks,
    ood_agents,
    ood_detection,
)
from training.experiments.common import (
    EVENTS,
    MANIFEST,
    Budget,
    ExperimentError,
    read_done,
    resolve_budget,
)

FIGURE_DPI = 90
LATE_FRACTION = 0.25
"""Training return is averaged over the last quarter of the iterations (at least one): one
iteration's 64 stochastic episodes are too noisy to compare runs by."""
COLOURS = {
    "agnostic": "tab:blue",
    "specific": "tab:orange",
    "none": "tab:gray",
    "reference": "tab:green",
}


# ---------------------------------------------------------------------- reading
def _rows(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def finished(root: Path, names: Sequence[str]) -> list[str]:
    return [n for n in names if read_done(root, n) is not None]


def final_eval(root: Path, name: str) -> float | None:
    """The deterministic evaluation of a finished run's final policy (or eval job)."""
    done = read_done(root, name)
    if done is None:
        return None
    result = done["result"]
    return result.get("eval_return", result.get("mean"))


def metric_curve(root: Path, name: str, key: str) -> tuple[np.ndarray, np.ndarray]:
    rows = [r for r in _rows(root / name / "metrics.jsonl") if r.get(key) is not None]
    return np.array([r["step"] for r in rows]), np.array([r[key] for r in rows], dtype=float)


def last_mean(root: Path, name: str, key: str, last: int) -> float | None:
    _, values = metric_curve(root, name, key)
    values = values[np.isfinite(values)]
    return float(values[-last:].mean()) if values.size else None


def late_return(root: Path, name: str) -> float | None:
    """Mean training episode return over the last ``LATE_FRACTION`` of a finished run."""
    if read_done(root, name) is None:
        return None
    _, values = metric_curve(root, name, "episode_return")
    values = values[np.isfinite(values)]
    if not values.size:
        return None
    return float(values[-max(1, round(LATE_FRACTION * values.size)) :].mean())


# ---------------------------------------------------------------------- statistics
def interval(values: Sequence[float | None]) -> dict[str, Any] | None:
    """Mean and 95% interval over seeds of the values that exist."""
    values = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if values.size == 0:
        return None
    mean, low, high = mean_interval(values)
    return {"mean": mean, "low": low, "high": high, "n": int(values.size), "values": values}


def difference(a: dict | None, b: dict | None) -> dict[str, Any] | None:
    """Welch's 95% interval of mean(a) - mean(b); None without two seeds on each side."""
    if a is None or b is None or a["n"] < 2 or b["n"] < 2:
        return None
    va, vb = a["values"].var(ddof=1) / a["n"], b["values"].var(ddof=1) / b["n"]
    diff = a["mean"] - b["mean"]
    se = math.sqrt(va + vb)
    if se == 0:
        return {"mean": diff, "low": diff, "high": diff}
    df = (va + vb) ** 2 / (va**2 / (a["n"] - 1) + vb**2 / (b["n"] - 1))
    half = t_quantile(0.975, df) * se
    return {"mean": diff, "low": diff - half, "high": diff + half}


def fmt(stat: dict | None, digits: int = 2, percent: bool = False, missing="not run") -> str:
    if stat is None:
        return missing
    scale, unit = (100.0, "%") if percent else (1.0, "")
    m, lo, hi = (stat[k] * scale for k in ("mean", "low", "high"))
    if percent:  # a fraction's interval is clipped to what a fraction can be
        lo, hi = max(lo, 0.0), min(hi, 100.0)
    text = f"{m:.{digits}f}{unit}"
    if stat.get("n", 2) >= 2:
        text += f" [{lo:.{digits}f}, {hi:.{digits}f}]"
    if "n" in stat:
        text += f" (n={stat['n']})"
    return text


def verdict(diff: dict | None) -> str:
    if diff is None:
        return "too few seeds"
    if diff["low"] > 0:
        return "higher"
    if diff["high"] < 0:
        return "lower"
    return "not separable"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


# ---------------------------------------------------------------------- plotting
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 8, "axes.titlesize": 9, "legend.fontsize": 7})
    return plt


def _colour(label: str) -> str:
    if "reference" in label:
        return COLOURS["reference"]
    return COLOURS.get(label.split()[0], "tab:purple")


def _band(ax, root: Path, names: Sequence[str], key: str, label: str, **style) -> bool:
    """Mean curve over seeds with its 95% band; runs are aligned by iteration."""
    curves = [metric_curve(root, n, key) for n in finished(root, names)]
    curves = [c for c in curves if c[0].size]
    if not curves:
        return False
    length = min(c[0].size for c in curves)
    steps = curves[0][0][:length]
    values = np.stack([c[1][:length] for c in curves])
    stats = [mean_interval(values[:, i]) for i in range(length)]
    mean, low, high = (np.array(s) for s in zip(*stats, strict=True))
    colour = style.pop("color", _colour(label))
    ax.plot(steps, mean, color=colour, label=f"{label} (n={len(curves)})", **style)
    if ax.get_yscale() == "log":  # a band reaching below zero cannot be drawn on a log axis
        low = np.maximum(low, mean / 10)
    if len(curves) > 1:
        ax.fill_between(steps, low, high, color=colour, alpha=0.2, linewidth=0)
    return True


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=FIGURE_DPI, bbox_inches="tight")
    _pyplot().close(fig)
    return path


def _bars(ax, groups: Sequence[str], series: dict[str, list[dict | None]], colours=None) -> None:
    """Grouped bars with 95% error bars and each seed's value as a dot."""
    width = 0.8 / max(len(series), 1)
    for k, (label, stats) in enumerate(series.items()):
        colour = (colours or {}).get(label, _colour(label))
        for g, stat in enumerate(stats):
            if stat is None:
                continue
            x = g + (k - (len(series) - 1) / 2) * width
            err = [[stat["mean"] - stat["low"]], [stat["high"] - stat["mean"]]]
            ax.bar(
                x,
                stat["mean"],
                width * 0.9,
                color=colour,
                alpha=0.75,
                label=label if g == next(i for i, s in enumerate(stats) if s) else None,
            )
            if stat["n"] > 1:
                ax.errorbar(x, stat["mean"], yerr=err, color="black", capsize=3, linewidth=1)
            ax.scatter(np.full(stat["n"], x), stat["values"], color="black", s=6, zorder=3)
    ax.set_xticks(range(len(groups)), groups)


# ---------------------------------------------------------------------- experiment 1
def novel_tasks_section(root: Path, budget: Budget, seeds, figdir: Path) -> str:
    plt = _pyplot()
    conds = novel_tasks.conditions(budget, seeds)
    fig, axes = plt.subplots(1, len(conds), figsize=(9, 3.2), squeeze=False)
    rows, verdicts = [], []
    for ax, (task, curves) in zip(axes[0], conds.items(), strict=True):
        evals, lates = {}, {}
        for label, names in curves.items():
            style = {"linestyle": "--"} if "reference" in label else {}
            _band(ax, root, names, "episode_return", label, **style)
            evals[label] = interval([final_eval(root, n) for n in names])
            lates[label] = interval([late_return(root, n) for n in names])
            rows.append([task, label, fmt(evals[label]), fmt(lates[label])])
        ax.set_title(f"{task} (specific from {novel_tasks.SOURCE_TASK[task]})")
        ax.set_xlabel("env steps")
        ax.set_ylabel("training episode return")
        ax.legend(loc="upper left")
        for other in (k for k in evals if not k.startswith("agnostic")):
            by_eval = difference(evals["agnostic"], evals[other])
            by_late = difference(lates["agnostic"], lates[other])
            verdicts.append(
                [
                    task,
                    f"agnostic - {other}",
                    fmt(by_eval, missing="n/a"),
                    verdict(by_eval),
                    fmt(by_late, missing="n/a"),
                    verdict(by_late),
                ]
            )
    path = _save(fig, figdir / "novel_tasks.png")
    return "\n\n".join(
        [
            f"![novel tasks]({path.name})",
            f"Final deterministic evaluation return ({budget.eval_episodes} fixed episodes "
            "per seed) and the stochastic training return averaged over the last "
            f"{LATE_FRACTION:.0%} of the iterations; mean [95% interval] over seeds.",
            _table(["task", "comms", "final eval return", "late training return"], rows),
            _table(
                [
                    "task",
                    "comparison",
                    "eval: difference [95% Welch]",
                    "agnostic is",
                    "training: difference [95% Welch]",
                    "agnostic is",
                ],
                verdicts,
            ),
            input_scale_section(root, budget, seeds[0]),
        ]
    )


def input_scale_section(root: Path, budget: Budget, seed: int) -> str:
    """Scale of the frozen latents next to the observation they join in the policy input,
    on random-policy Discovery sets, raw and as the policy receives it (standardised with
    the codec's pre-training statistics; a task-specific codec has none and goes raw): a
    latent far larger than the observation dominates the first layer of a fresh policy."""
    import torch

    import swarm_mj
    from swarm_mj.comms import SetAutoencoder, build_sets

    codecs = {
        "agnostic (uniform)": novel_tasks.agnostic_codec(budget, "discovery", seed).name,
        "agnostic (rollout, sets 1-3)": ood_agents.small_sets_codec(budget, seed).name,
        "specific (from flocking)": novel_tasks.source_run(budget, "flocking", seed).name,
    }
    codecs = {k: v for k, v in codecs.items() if read_done(root, v) is not None}
    if not codecs:
        return ""
    env = swarm_mj.make_env("discovery", num_envs=16, n_agents=4, seed=seed, nthread=1)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(50):
        actions = rng.uniform(-1, 1, size=(16, 4, env.act_dim)).astype(np.float32)
        obs, *_ = env.step(actions)
        frames.append(obs)
    obs = torch.from_numpy(np.concatenate(frames))
    sets = build_sets(obs, torch.zeros(*obs.shape[:2], 2))
    scale = lambda x: [f"{x.abs().mean():.2f}", f"{x.std():.2f}"]  # noqa: E731
    rows = [["own observation", *scale(obs), *scale(obs)]]
    for label, name in codecs.items():
        codec = SetAutoencoder.load(root / name / "codec.pt")
        with torch.no_grad():
            raw, fed = codec.encode(*sets), codec.encode(*sets, standardise=True)
        rows.append([f"latent, {label}", *scale(raw), *scale(fed)])
    header = ["input", "raw: mean abs", "raw: std", "policy input: mean abs", "policy input: std"]
    return "\n\n".join(
        [
            f"Policy input scale on 800 random-policy Discovery frames of 4 agents (seed {seed}):",
            _table(header, rows),
        ]
    )


# ---------------------------------------------------------------------- experiment 2
def ood_agents_section(root: Path, budget: Budget, seeds, figdir: Path) -> str:
    plt = _pyplot()
    conds = ood_agents.conditions(budget, seeds)
    series: dict[str, list] = {comms: [] for comms in ood_agents.COMMS}
    rows = []
    for n, by_comms in conds.items():
        stats = {c: interval([final_eval(root, r) for r in names]) for c, names in by_comms.items()}
        late = {c: interval([late_return(root, r) for r in names]) for c, names in by_comms.items()}
        for comms in ood_agents.COMMS:
            series[comms].append(stats[comms])
        by_eval = difference(stats["agnostic"], stats["none"])
        by_late = difference(late["agnostic"], late["none"])
        rows.append(
            [
                str(n),
                fmt(stats["agnostic"]),
                fmt(stats["none"]),
                fmt(by_eval, missing="n/a"),
                verdict(by_eval),
                fmt(late["agnostic"]),
                fmt(late["none"]),
                fmt(by_late, missing="n/a"),
                verdict(by_late),
            ]
        )
    fig, ax = plt.subplots(figsize=(5, 3.2))
    _bars(ax, [f"{n} agents" for n in conds], series)
    ax.set_ylabel("final eval return")
    ax.set_title("codec pre-trained on sets of 1-3 agents")
    ax.legend()
    path = _save(fig, figdir / "ood_agents.png")
    header = [
        "agents",
        "eval: agnostic",
        "eval: none",
        "difference [95% Welch]",
        "agnostic is",
        "training: agnostic",
        "training: none",
        "difference [95% Welch]",
        "agnostic is",
    ]
    return "\n\n".join(
        [
            f"![ood agents]({path.name})",
            "Final deterministic evaluation return and late training return (last "
            f"{LATE_FRACTION:.0%} of the iterations), mean [95% interval] over seeds.",
            _table(header, rows),
        ]
    )


# ---------------------------------------------------------------------- experiment 3
def ood_detection_section(root: Path, budget: Budget, seeds, figdir: Path) -> str:
    plt = _pyplot()
    conds = ood_detection.conditions(budget, seeds)
    codecs = [read_done(root, c) for c in ood_detection.codecs(budget, seeds)]
    codecs = [c["result"] for c in codecs if c is not None]
    thresholds = [c["threshold"] for c in codecs if c.get("threshold") is not None]
    last = ood_detection.LAST_ITERATIONS
    fig, (ax_err, ax_flag) = plt.subplots(1, 2, figsize=(9, 3.2))
    colours = dict(zip(conds, ["tab:blue", "tab:orange", "tab:red", "tab:purple"], strict=True))
    rows, flagged, parts = [], [], []
    probe_keys = {
        case: "noise" if noise else f"size_{n}" for case, (n, noise) in ood_detection.CASES.items()
    }
    ax_err.set_yscale("log")
    for case, names in conds.items():
        _band(ax_err, root, names, "codec/recon_error", case, color=colours[case])
        done = finished(root, names)
        error = interval([last_mean(root, n, "codec/recon_error", last) for n in done])
        flags = interval([last_mean(root, n, "codec/ood_rate", last) for n in done])
        first = interval([_first(root, n, "codec/ood_rate") for n in done])
        probe = interval([c["flag_rate"]["rollout"].get(probe_keys[case]) for c in codecs])
        flagged.append(flags)
        rows.append(
            [case, fmt(error, 3), fmt(flags, 1, True), fmt(first, 1, True), fmt(probe, 1, True)]
        )
        terms = [
            interval([last_mean(root, n, f"codec/recon_{term}", last) for n in done])
            for term in ("mse", "size_ce")
        ]
        if any(terms):  # runs from before the trainer logged the two terms have neither
            parts.append([case, *(fmt(t, 3, missing="not logged") for t in terms)])
    if thresholds:
        ax_err.axhline(
            float(np.mean(thresholds)),
            color="black",
            linestyle="--",
            label="threshold (mean + 3 std)",
        )
    ax_err.set_xlabel("env steps")
    ax_err.set_ylabel("set reconstruction error")
    ax_err.legend(loc="best")
    _bars(
        ax_flag,
        [c.replace(" (in distribution)", "\n(in dist.)").replace(", 1", "\n1") for c in conds],
        {"flagged": flagged},
        colours={"flagged": "tab:red"},
    )
    ax_flag.set_ylabel(f"flagged fraction, last {last} iterations")
    ax_flag.set_ylim(0, 1.05)
    path = _save(fig, figdir / "ood_detection.png")
    threshold = interval(thresholds)
    header = [
        "case",
        f"recon error, last {last} it.",
        f"flagged, last {last} it.",
        "flagged, first iteration",
        "flagged, held-out random-policy sets",
    ]
    return "\n\n".join(
        [
            f"![ood detection]({path.name})",
            f"Threshold (mean + 3 std of the held-out pre-training error): {fmt(threshold, 3)}. "
            "The last column is the codec's own check at pre-training time, on held-out "
            "random-policy sets of that size (or a size-3 set with one N(0, 1) element).",
            _table(header, rows),
            *(
                [
                    "The error's two terms over the same iterations: the element MSE (in the "
                    "codec's normalised units) and the cross-entropy of the predicted set size.",
                    _table(["case", "element MSE", "set-size cross-entropy"], parts),
                ]
                if parts
                else []
            ),
        ]
    )


def _first(root: Path, name: str, key: str) -> float | None:
    _, values = metric_curve(root, name, key)
    return float(values[0]) if values.size else None


# ---------------------------------------------------------------------- experiment 4
def limited_links_section(root: Path, budget: Budget, seeds, figdir: Path) -> str:
    plt = _pyplot()
    floor = interval([final_eval(root, limited_links.floor(budget, s).name) for s in seeds])
    full = interval([final_eval(root, limited_links.trained(budget, s).name) for s in seeds])
    evals = [limited_links.evaluations(budget, s) for s in seeds]

    def evaluated(key) -> dict | None:
        return interval([final_eval(root, e[key].name) for e in evals])

    range_labels = ["full" if r is None else f"{r:g} m" for r in limited_links.RANGES]
    trained_at = [
        interval(
            [final_eval(root, limited_links.trained(budget, s, comm_range=r).name) for s in seeds]
        )
        for r in limited_links.RANGES
    ]
    deployed = [full] + [
        evaluated(("range", "trained with full links", r, 0.0)) for r in limited_links.RANGES[1:]
    ]
    robust_label = f"trained with dropout {limited_links.TRAIN_DROPOUT:g}"
    dropout_series = {
        label: [evaluated(("dropout", label, None, p)) for p in limited_links.DROPOUTS]
        for label in ("trained without dropout", robust_label)
    }
    fig, (ax_r, ax_d) = plt.subplots(1, 2, figsize=(9, 3.2))
    range_series = {"trained at this range": trained_at, "trained with full links": deployed}
    colours = {
        "trained at this range": "tab:blue",
        "trained with full links": "tab:cyan",
        "trained without dropout": "tab:cyan",
        robust_label: "tab:blue",
    }
    _bars(ax_r, range_labels, range_series, colours)
    _bars(ax_d, [f"{p:g}" for p in limited_links.DROPOUTS], dropout_series, colours)
    for ax in (ax_r, ax_d):
        if floor is not None:
            ax.axhspan(floor["low"], floor["high"], color="tab:gray", alpha=0.25, linewidth=0)
            ax.axhline(floor["mean"], color="tab:gray", linestyle="--", label="no comms")
        ax.set_ylabel("eval return")
        ax.legend(loc="lower left")
    ax_r.set_xlabel("communication range at evaluation")
    ax_d.set_xlabel("message dropout at evaluation")
    path = _save(fig, figdir / "limited_links.png")
    rows = []
    for label, stat_list in range_series.items():
        for r, stat in zip(range_labels, stat_list, strict=True):
            rows.append([f"range {r}", label, fmt(stat), verdict(difference(stat, floor))])
    for label, stat_list in dropout_series.items():
        for p, stat in zip(limited_links.DROPOUTS, stat_list, strict=True):
            rows.append([f"dropout {p:g}", label, fmt(stat), verdict(difference(stat, floor))])
    rows.append(["no messages", "no comms (floor)", fmt(floor), ""])
    header = ["evaluated with", "policy", "eval return", "vs no comms"]
    return "\n\n".join(
        [
            f"![limited links]({path.name})",
            "Agnostic codec (Discovery, uniform pre-training), 4 agents; deterministic "
            "evaluation, mean [95% interval] over seeds; the grey band is no comms.",
            _table(header, rows),
        ]
    )


# ---------------------------------------------------------------------- timing
def timing_section(root: Path, manifest: dict) -> str:
    rows = []
    for name in EXPERIMENTS:
        entry = manifest.get("experiments", {}).get(name)
        if entry is None:
            continue
        markers = [read_done(root, j) for j in entry["jobs"]]
        walls = [m["wall_s"] for m in markers if m is not None]
        rows.append([name, f"{len(walls)} / {len(entry['jobs'])}", f"{sum(walls) / 60:.1f}"])
    total = invocations_wall(_rows(root / EVENTS))
    header = ["experiment", "jobs finished", "job wall time, min (shared jobs in each)"]
    machine = manifest.get("machine", {})
    return "\n\n".join(
        [
            _table(header, rows),
            f"Wall time of all invocations together: {total / 60:.1f} min on "
            f"{machine.get('cpu', '?')}, {machine.get('cores', '?')} cores.",
        ]
    )


def invocations_wall(events: Sequence[dict]) -> float:
    """Seconds from each invocation's start to its last logged event, summed: counts the
    invocations that were killed as well as those that ended."""
    total, start, last = 0.0, None, None
    for event in events:
        if event.get("event") == "invocation":
            if start is not None:
                total += last - start
            start = event["time"]
        last = event["time"]
    if start is not None:
        total += last - start
    return total


SECTIONS = {
    novel_tasks.NAME: novel_tasks_section,
    ood_agents.NAME: ood_agents_section,
    ood_detection.NAME: ood_detection_section,
    limited_links.NAME: limited_links_section,
}


def write_report(root: Path, figures: Path | None = None) -> Path:
    """Figures and ``results.md`` into ``root/report``; PNGs also copied to ``figures``."""
    manifest_path = root / MANIFEST
    if not manifest_path.is_file():
        raise ExperimentError(f"no {MANIFEST} in {root}: run an experiment into it first")
    manifest = json.loads(manifest_path.read_text())
    out = root / "report"
    parts = [
        f"# Results: {manifest['budget']} budget",
        f"{manifest['steps']:,} env steps per policy run. Generated from `{root}`.",
    ]
    for name, module in EXPERIMENTS.items():
        entry = manifest.get("experiments", {}).get(name)
        parts.append(f"## {module.TITLE}")
        if entry is None:
            parts.append("Not run.")
            continue
        seeds = tuple(entry["seeds"])
        budget = resolve_budget(manifest["budget"], seeds)
        parts.append(f"Seeds {', '.join(map(str, seeds))}.")
        parts.append(SECTIONS[name](root, budget, seeds, out))
    parts += ["## Wall time", timing_section(root, manifest)]
    path = out / "results.md"
    path.write_text("\n\n".join(parts) + "\n")
    if figures is not None:
        figures.mkdir(parents=True, exist_ok=True)
        for png in sorted(out.glob("*.png")):
            shutil.copy2(png, figures / png.name)
    return path
