"""Wall-clock time to a learnt policy: ``python -m training.bench_train --time-to-return``.

What a researcher waits for is not env-steps/s at fixed PPO settings but the seconds until
the policy has learnt. Each job trains one named configuration (``CONFIGS``) on Discovery
with 4 agents, no comms or a frozen agnostic codec, in a fresh process, and records:

- the wall seconds from that process's start (imports, codec load, env build included) to
  the end of the first iteration whose ``WINDOW``-iteration mean training return reaches
  the threshold (``THRESHOLDS``), and the env steps that took;
- the env-steps/s of its iterations;
- the final evaluation return (``EVAL_EPISODES`` fixed episodes, the suite's eval seed)
  when it stops: at the threshold (``until="threshold"``, the sweep), or after a wall
  budget (``until="budget"``, the quality check: the first iteration that ends past it
  is the last), or after 2M env steps (the reference's own budget, ``until="2M"``).

The thresholds were fixed before the first measurement, from the committed curves of the
suite's settings (``results/decisive/``, Discovery, 4 agents, 5 seeds): no comms reaches
an 8-iteration mean of 6.0 after a median 0.99M env steps (the issue's figure); with the
frozen uniform codec of claim 1b (``codecs/discovery-uniform1234-s{seed}``) 8.0, reached
by all 5 seeds after a median 0.72M, the same stage of learning.

Jobs are data: ``results/speed/<cpu>/<config>-<comms>-s<seed>-<until>.json``, one small
file per finished job (committed with ``--commit``), skipped when present, so a sweep that
a session end interrupts goes on where it stopped. ``--table`` rebuilds the table from the
files alone. Ratios are only taken between jobs of the same CPU kind.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

TASK, N_AGENTS = "discovery", 4
THRESHOLDS = {"none": 6.0, "agnostic": 8.0}
"""Training-return thresholds (8-iteration mean), fixed before measuring; see above."""
WINDOW = 8
EVAL_EPISODES = 100
REFERENCE = "reference"
REFERENCE_STEPS = 2_000_000
"""The reference's budget, and where a job that has not reached its threshold stops."""
CODEC = "results/decisive/codecs/discovery-uniform1234-s{seed}/codec.pt"  # under the repo
"""The frozen agnostic codec of each training seed (the suite's claim-1b codec)."""
T0_VARIABLE = "SWARM_MJ_T0"
"""The job's spawn time (``time.time()`` in the parent), read by the child process."""

ONE_THREAD = {"preset": "decisive", "threads": 1, "precision": "fp32"}
"""The reference's settings with one torch thread (the physics keeps every core) in fp32:
torch's second OpenMP thread spins on the core the physics threads need (a rollout took 8x
longer beside other work with 2 torch threads than with 1, AMD EPYC f25 m17)."""

CONFIGS: dict[str, dict[str, Any]] = {
    # the settings of commit 0ac2d38, today's default until this sweep
    REFERENCE: {"preset": "decisive"},
    # the trainer's default preset as it is in this checkout
    "default": {"preset": "default"},
    # the default of commit 449af19 (its runs were stored as "default" and renamed to this)
    "t1-w64-lr2e-3-auto": {"preset": "decisive", "threads": 1, "width": 64, "lr": 2e-3},
    # candidates: the reference with one torch thread, fp32, and the changes named
    "t1": dict(ONE_THREAD),
    "t1-w64": {**ONE_THREAD, "width": 64},
    "t1-w64-lr2e-3": {**ONE_THREAD, "width": 64, "lr": 2e-3},
    "t1-w64-mb3200": {**ONE_THREAD, "width": 64, "minibatch_size": 3200},
    "t1-w64-mb3200-lr2e-3": {**ONE_THREAD, "width": 64, "minibatch_size": 3200, "lr": 2e-3},
    "t1-w128": {**ONE_THREAD, "width": 128},
    "t1-w64-envs32": {**ONE_THREAD, "width": 64, "num_envs": 32},
    "t1-w64-lr3e-3": {**ONE_THREAD, "width": 64, "lr": 3e-3},
    "t1-w64-lr2e-3-e8": {**ONE_THREAD, "width": 64, "lr": 2e-3, "num_epochs": 8},
    "t1-w64-lr2e-3-envs32": {**ONE_THREAD, "width": 64, "lr": 2e-3, "num_envs": 32},
    "t1-w64-lr2e-3-e2": {**ONE_THREAD, "width": 64, "lr": 2e-3, "num_epochs": 2},
    "t1-w64-mb3200-lr3e-3": {**ONE_THREAD, "width": 64, "minibatch_size": 3200, "lr": 3e-3},
    "t1-w32-lr2e-3": {**ONE_THREAD, "width": 32, "lr": 2e-3},
    "t1-w64-lr2e-3-envs16": {**ONE_THREAD, "width": 64, "lr": 2e-3, "num_envs": 16},
    "t1-w128-lr2e-3-envs32": {**ONE_THREAD, "width": 128, "lr": 2e-3, "num_envs": 32},
    # fewer, larger minibatches: at width 64 the update is bound by the per-step overhead
    "t1-w64-mb6400-lr2e-3": {**ONE_THREAD, "width": 64, "minibatch_size": 6400, "lr": 2e-3},
    "t1-w64-mb6400-lr3e-3": {**ONE_THREAD, "width": 64, "minibatch_size": 6400, "lr": 3e-3},
    "t1-w64-mb6400-lr4e-3": {**ONE_THREAD, "width": 64, "minibatch_size": 6400, "lr": 4e-3},
    "t1-w64-mb6400-lr6e-3": {**ONE_THREAD, "width": 64, "minibatch_size": 6400, "lr": 6e-3},
    # the default (width 64, minibatch 6400, lr 4e-3, one thread, precision auto) with one
    # change, screened on agnostic comms, where the default needs 1.44x the reference's steps
    "d-w128": {"preset": "default", "width": 128},
    "d-w128-lr2e-3": {"preset": "default", "width": 128, "lr": 2e-3},
    "d-lr2e-3": {"preset": "default", "lr": 2e-3},
    # seconds long, for the tests: checks the plumbing, learns nothing
    "smoke": {
        "preset": "decisive",
        "num_envs": 4,
        "max_steps": 10,
        "rollout_steps": 10,
        "width": 16,
        "minibatch_size": 40,
        "steps": 80,
    },
}
"""Named configurations: a TrainConfig preset and the fields over it. A name, once
measured, keeps its meaning (its result files hold the resolved config it ran)."""


@dataclass(frozen=True)
class SpeedJob:
    config: str
    comms: str
    seed: int
    until: str
    """threshold | budget | 2M."""
    budget_s: float = 0.0
    """Wall budget in seconds (until="budget")."""

    @property
    def name(self) -> str:
        return f"{self.config}-{self.comms}-s{self.seed}-{self.until}"

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


# ---------------------------------------------------------------------- the child process
def train_config(job: SpeedJob, parallel: int = 1):
    """The TrainConfig of ``job``: its named configuration on the bench's task (one torch
    thread when ``parallel`` jobs share the machine)."""
    from training.config import TrainConfig

    fields = dict(CONFIGS[job.config])
    preset = fields.pop("preset")
    steps = fields.pop("steps", None)
    repo = Path(__file__).resolve().parents[1]
    codec = str(repo / CODEC.format(seed=job.seed)) if job.comms == "agnostic" else None
    values = {
        **fields,
        "task": TASK,
        "n_agents": N_AGENTS,
        "comms": job.comms,
        "codec": codec,
        "seed": job.seed,
        # a threshold job stops there or at 2M steps, a budget job at its budget
        "steps": steps or (100 * REFERENCE_STEPS if job.until == "budget" else REFERENCE_STEPS),
        "eval_every": 10**9,  # the final evaluation only
        "eval_episodes": EVAL_EPISODES,
    }
    if parallel > 1:
        values["threads"] = 1
    return TrainConfig.from_dict(values, preset=preset)


def run_child(job: SpeedJob, t0: float, parallel: int = 1) -> dict[str, Any]:
    """Train ``job`` in this process (spawned at ``t0``); returns its result record.

    With ``parallel`` > 1 jobs at once, each has one torch and one physics thread: their
    seconds do not compare with a lone job's, their env steps do (the physics threads do
    not change the numbers, and one torch thread is what the candidates run with)."""
    from training.experiments.common import env_factory, machine
    from training.train import train

    cfg = train_config(job, parallel)
    make_env = env_factory(1) if parallel > 1 else None
    threshold = THRESHOLDS[job.comms]
    timeline: list[list[float]] = []
    returns: list[float] = []
    reached: dict[str, Any] | None = None
    busy: list[float] = []  # seconds of each iteration's rollout and update

    def stop_after(row: dict[str, Any]) -> bool:
        nonlocal reached
        t = time.time() - t0
        returns.append(row["episode_return"])
        timeline.append([row["iteration"], row["step"], round(t, 3), row["episode_return"]])
        steps_done = row["step"] - (timeline[-2][1] if len(timeline) > 1 else 0)
        busy.append(steps_done / row["sps"])
        window = returns[-WINDOW:]
        if reached is None and len(window) == WINDOW and sum(window) / WINDOW >= threshold:
            reached = {"seconds": round(t, 3), "steps": row["step"], "iteration": row["iteration"]}
        if job.until == "threshold":
            return reached is not None
        if job.until == "budget":
            return t >= job.budget_s
        return False

    with tempfile.TemporaryDirectory(prefix="ttr-") as run:
        last = train(
            cfg, Path(run) / "run", make_env=make_env, progress=False, stop_after=stop_after
        )
        evaluation = [json.loads(line) for line in (Path(run) / "run/eval.jsonl").open()][-1]
    return {
        "job": job.to_dict(),
        "machine": machine(),
        "parallel_jobs": parallel,
        "threshold": threshold,
        "window": WINDOW,
        "reached": reached,
        "trained_s": timeline[-1][2],
        "env_steps": last["step"],
        "sps": round(last["step"] / sum(busy), 1),  # of the iterations, start-up excluded
        "startup_s": round(timeline[0][2] - busy[0], 3),
        # the job itself loads about `threads`; more means it shared the cores
        "load_average_at_end": [round(x, 2) for x in os.getloadavg()],
        "final_eval": {k: evaluation[k] for k in ("mean", "ci_low", "ci_high", "n")},
        "timeline": timeline,
        # the codec as the repository names it, not as this machine's path
        "config": {**cfg.to_dict(), "codec": CODEC.format(seed=job.seed) if cfg.codec else None},
    }


# ---------------------------------------------------------------------- the parent
def cpu_key(info: dict[str, Any]) -> str:
    """A folder name per CPU kind: ``AuthenticAMD family 25 model 17 ...`` -> ``amd-f25-m17``."""
    parts = str(info.get("cpu_id", "unknown")).split()
    if len(parts) >= 5:
        vendor = {"AuthenticAMD": "amd", "GenuineIntel": "intel"}.get(parts[0], parts[0].lower())
        return f"{vendor}-f{parts[2]}-m{parts[4]}"
    return "unknown"


def result_path(root: Path, cpu: str, job: SpeedJob) -> Path:
    return root / cpu / f"{job.name}.json"


def spawn(job: SpeedJob, parallel: int = 1) -> dict[str, Any]:
    """Run ``job`` in a fresh Python process, so its seconds include the start-up."""
    env = {**os.environ, T0_VARIABLE: repr(time.time())}
    argv = [sys.executable, "-m", "training.time_to_return", json.dumps(job.to_dict())]
    done = subprocess.run(
        [*argv, "--parallel", str(parallel)], env=env, capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise RuntimeError(f"{job.name} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def read_results(root: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted(root.glob("*/*.json"))]


def reference_budget(results: list[dict[str, Any]], cpu: str, comms: str) -> float | None:
    """The median wall seconds of the reference's 2M-step jobs on ``cpu``."""
    seconds = [
        r["trained_s"]
        for r in results
        if cpu_key(r["machine"]) == cpu
        and r["job"]["config"] == REFERENCE
        and r["job"]["comms"] == comms
        and r["job"]["until"] == "2M"
    ]
    return statistics.median(seconds) if seconds else None


def measure(
    root: Path,
    configs: list[str],
    comms_list: list[str],
    seeds: list[int],
    until: str,
    parallel: int = 1,
    commit: bool = False,
) -> int:
    """Run every job not stored yet, ``parallel`` at once, each stored when it ends."""
    from concurrent.futures import ThreadPoolExecutor
    from threading import Lock

    from training.experiments.common import machine

    cpu, lock = cpu_key(machine()), Lock()

    def one(job: SpeedJob) -> None:
        if job.until == "budget":
            # the reference's 2M job of each seed comes first in its list
            budget = reference_budget(read_results(root), cpu, job.comms)
            if budget is None:
                print(f"{job.name}: skipped, no reference 2M job on {cpu} yet", flush=True)
                return
            job = SpeedJob(job.config, job.comms, job.seed, job.until, round(budget, 1))
        path = result_path(root, cpu, job)
        if path.is_file():
            print(f"{job.name}: done before ({path})", flush=True)
            return
        result = spawn(job, parallel)
        reached = result["reached"]
        with lock:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(result, indent=1) + "\n")
            print(
                f"{job.name}: "
                + (f"{reached['seconds']:.0f} s, {reached['steps']:,} steps" if reached else "none")
                + f"; {result['sps']:,.0f} env-steps/s; eval {result['final_eval']['mean']:.2f}",
                flush=True,
            )
            if commit:
                message = f"results: speed {cpu}/{job.name}"
                for argv in (
                    ["add", "--", str(path)],
                    ["commit", "-q", "-m", message, "--", str(path)],
                ):
                    subprocess.run(["git", *argv], check=False, cwd=root)

    jobs = [
        SpeedJob(config, comms, seed, "2M" if config == REFERENCE and until == "budget" else until)
        for comms in comms_list
        for seed in seeds
        for config in configs
    ]
    with ThreadPoolExecutor(max_workers=parallel) as pool:
        list(pool.map(one, jobs))
    return 0


def table(root: Path) -> str:
    """The time-to-return table of every CPU kind under ``root``, from the files alone."""
    results = read_results(root)
    lines = []
    for cpu in sorted({cpu_key(r["machine"]) for r in results}):
        mine = [r for r in results if cpu_key(r["machine"]) == cpu]
        info = mine[0]["machine"]
        lines.append(f"\n{cpu} ({info.get('cpu')}, {info.get('cpu_id')}):")
        lines.append(
            "| config | comms | until | seeds | s to threshold (per seed) | median s | "
            "median steps | env-steps/s | ratio to reference | final eval (mean of seeds) |"
        )
        lines.append("|---|---|---|---|---|---|---|---|---|---|")
        groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
        for r in mine:
            j = r["job"]
            until = j["until"]
            if r.get("parallel_jobs", 1) > 1:  # a screen: its steps count, its seconds do not
                until += f", {r['parallel_jobs']} at once"
            groups.setdefault((j["comms"], j["config"], until), []).append(r)
        ref_median: dict[str, float] = {}
        for (comms, config, until), rs in sorted(groups.items()):
            if config == REFERENCE and "at once" not in until:
                secs = [r["reached"]["seconds"] if r["reached"] else float("inf") for r in rs]
                ref_median[comms] = min(ref_median.get(comms, 1e9), statistics.median(secs))
        for (comms, config, until), rs in sorted(groups.items()):
            rs = sorted(rs, key=lambda r: r["job"]["seed"])
            secs = [r["reached"]["seconds"] if r["reached"] else None for r in rs]
            shown = ", ".join(f"{s:.0f}" if s is not None else "n/r" for s in secs)
            known = [s if s is not None else float("inf") for s in secs]
            median = statistics.median(known)
            steps = statistics.median(
                [r["reached"]["steps"] if r["reached"] else float("inf") for r in rs]
            )
            sps = statistics.median([r["sps"] for r in rs])
            comparable = comms in ref_median and "at once" not in until
            ratio = f"{median / ref_median[comms]:.2f}" if comparable else "n/c"
            evals = statistics.mean([r["final_eval"]["mean"] for r in rs])
            budget = f" ({rs[0]['job']['budget_s']:.0f} s)" if until == "budget" else ""
            lines.append(
                f"| {config} | {comms} | {until}{budget} | {len(rs)} | {shown} | {median:.0f} | "
                f"{steps:,.0f} | {sps:,.0f} | {ratio} | {evals:.2f} |"
            )
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("--time-to-return")
    group.add_argument("--configs", default=f"{REFERENCE},default", help="names from CONFIGS")
    group.add_argument("--comms", default="none", help="none, agnostic or both (comma list)")
    group.add_argument("--seeds", default="0,1,2")
    group.add_argument(
        "--until",
        choices=("threshold", "budget"),
        default="threshold",
        help="threshold: stop at the threshold (the sweep); budget: the reference trains 2M "
        "steps and every other configuration its median wall time (the quality check)",
    )
    group.add_argument("--out", default="results/speed", help="results folder")
    group.add_argument("--commit", action="store_true", help="git-commit each result file")
    group.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="jobs at once, one torch and one physics thread each: screens the env steps to "
        "the threshold (deterministic), not the seconds (stored, flagged, not comparable)",
    )
    group.add_argument("--table", action="store_true", help="only print the table of --out")


def main(args: argparse.Namespace) -> int:
    root = Path(args.out)
    if not args.table:
        configs = args.configs.split(",")
        unknown = [c for c in configs if c not in CONFIGS]
        if unknown:
            print(f"unknown --configs {', '.join(unknown)}; known: {', '.join(CONFIGS)}")
            return 2
        comms = args.comms.split(",")
        seeds = [int(s) for s in args.seeds.split(",")]
        if args.jobs > 1 and args.until != "threshold":
            print("--jobs > 1 screens env steps only; --until budget needs --jobs 1")
            return 2
        measure(root, configs, comms, seeds, args.until, args.jobs, args.commit)
    print(table(root))
    return 0


if __name__ == "__main__":  # the child: one job, its record as the last line of stdout
    t0 = float(os.environ[T0_VARIABLE])
    parser = argparse.ArgumentParser()
    parser.add_argument("job")
    parser.add_argument("--parallel", type=int, default=1)
    ns = parser.parse_args()
    record = run_child(SpeedJob(**json.loads(ns.job)), t0, ns.parallel)
    print(json.dumps(record))
