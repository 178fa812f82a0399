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
  is the last), or after 2M env steps (the reference's own budget, ``until="2M"``), or
  after the env steps that its configuration trains in that wall budget
  (``until="budget-steps"``, the quality check on a shared machine; see
  ``budget_in_steps``).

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
import dataclasses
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

KEEP_THREADS = ("2M", "budget-steps")
"""Jobs whose final evaluation is the result: they keep their configuration's torch threads
when run beside others (a thread count can change the float sums), so that a shared-machine
run is bit for bit the lone one; their threads wait passively (``OMP_WAIT_POLICY``)."""

ONE_THREAD = {"preset": "decisive", "threads": 1, "precision": "fp32"}
"""The reference's settings with one torch thread (the physics keeps every core) in fp32:
torch's second OpenMP thread spins on the core the physics threads need (a rollout took 8x
longer beside other work with 2 torch threads than with 1, AMD EPYC f25 m17)."""

D_LR2E3 = {**ONE_THREAD, "precision": "auto", "width": 64, "minibatch_size": 6400, "lr": 2e-3}
"""The default of 2026-12-20 (``d-lr2e-3``), which the later ``d-*`` candidates change."""

CONFIGS: dict[str, dict[str, Any]] = {
    # the settings of commit 0ac2d38, today's default until this sweep
    REFERENCE: {"preset": "decisive"},
    # the trainer's default preset as it is in this checkout (its stored jobs: the rows of
    # "d-ent0.01", which it became on 2026-12-21; before that "d-lr2e-3", and the first
    # default of this change "w64-lr4e-3")
    "default": {"preset": "default"},
    # the first default of this change (its runs were stored as "default", renamed to this)
    "w64-lr4e-3": {
        **ONE_THREAD,
        "precision": "auto",
        "width": 64,
        "minibatch_size": 6400,
        "lr": 4e-3,
    },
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
    # "w64-lr4e-3" with one change, screened on agnostic comms, where it needed 1.44x the
    # reference's steps; d-lr2e-3 became the default
    "d-w128-lr2e-3": {
        **ONE_THREAD,
        "precision": "auto",
        "width": 128,
        "minibatch_size": 6400,
        "lr": 2e-3,
    },
    "d-lr2e-3": D_LR2E3,
    # today's default with the learning rate falling linearly to 0 at the run's steps: the
    # remedy screened for its late fall in the quality check (docs/speed.md)
    "d-linear": {**D_LR2E3, "lr_schedule": "linear"},
    # the third quality screen's two remedies for d-lr2e-3's late fall (docs/speed.md): an
    # entropy bonus against the collapse of the policy's spread (the default since it
    # passed the quality check), and a step size between (0.54x agnostic: not checked)
    "d-ent0.01": {**D_LR2E3, "ent_coeff": 0.01},
    "d-lr1.5e-3": {**D_LR2E3, "lr": 1.5e-3},
    # measured and dropped: "d-lr2e-3-overlap", the rollout overlapped with the update one
    # iteration stale (commit 3555d12's TrainConfig.overlap), ~3x the steps (docs/speed.md)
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
    """threshold | budget | budget-steps | 2M."""
    budget_s: float = 0.0
    """Wall budget in seconds (until="budget" or "budget-steps")."""
    steps: int = 0
    """The env steps that the wall budget buys this configuration (until="budget-steps")."""
    backend: str = "c"
    """The env's engine (``--backend``); the policy and the update stay on the CPU."""
    device: str = "cpu"
    """The engine's device (``--device``: cuda for Warp on a GPU)."""

    @property
    def engine(self) -> str:
        """The name's suffix: empty on the C engine (so every earlier name stands), else
        ``-BACKEND-DEVICE``."""
        on_c = (self.backend, self.device) == ("c", "cpu")
        return "" if on_c else f"-{self.backend}-{self.device.replace(':', '')}"

    @property
    def name(self) -> str:
        return f"{self.config}-{self.comms}-s{self.seed}-{self.until}{self.engine}"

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
        "steps": job.steps
        or steps
        or (100 * REFERENCE_STEPS if job.until == "budget" else REFERENCE_STEPS),
        "eval_every": 10**9,  # the final evaluation only
        "eval_episodes": EVAL_EPISODES,
        "backend": job.backend,
        "device": job.device,
    }
    if parallel > 1 and job.until not in KEEP_THREADS:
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


def result_path(root: Path, cpu: str, job: SpeedJob, parallel: int = 1) -> Path:
    """A lone job's file, or a screen's (``parallel`` jobs at once), which stands beside it:
    a configuration screened first can still be timed alone."""
    screen = f"-{parallel}-at-once" if parallel > 1 else ""
    return root / cpu / f"{job.name}{screen}.json"


def spawn(job: SpeedJob, parallel: int = 1) -> dict[str, Any]:
    """Run ``job`` in a fresh Python process, so its seconds include the start-up."""
    env = {**os.environ, T0_VARIABLE: repr(time.time())}
    if parallel > 1:  # a spinning OpenMP thread starves the other jobs' (numbers unchanged)
        env["OMP_WAIT_POLICY"] = "PASSIVE"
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
        and r.get("parallel_jobs", 1) == 1  # a shared machine's seconds do not count
        and r["job"].get("backend", "c") == "c"
    ]
    return statistics.median(seconds) if seconds else None


def _wall_model(record: dict[str, Any]) -> tuple[float, float, int]:
    """(seconds when the first iteration ended, seconds per env step after it, steps per
    iteration) of one job's timeline."""
    (_, first_step, first_t, _), (_, last_step, last_t, _) = (
        record["timeline"][0],
        record["timeline"][-1],
    )
    return first_t, (last_t - first_t) / (last_step - first_step), first_step


def budget_in_steps(
    results: list[dict[str, Any]], cpu: str, config: str, comms: str
) -> tuple[float, int] | None:
    """The quality check's wall budget and the env steps ``config`` trains in it on ``cpu``.

    Both come from the lone (quiet) threshold jobs' timelines of that CPU kind: the budget
    is the median over the reference's seeds of the first iteration's end plus 2M env steps
    at the rate of its later iterations; the steps are those of the first iteration of
    ``config`` (at its median rate) that ends past the budget, the rule of ``until=budget``.
    A job trained for those steps is deterministic for its seed, so it can run beside
    others, where a wall-clock stop would depend on their load."""

    def lone(name: str) -> list[dict[str, Any]]:
        return [
            r
            for r in results
            if cpu_key(r["machine"]) == cpu
            and r["job"]["config"] == name
            and r["job"]["comms"] == comms
            and r["job"]["until"] == "threshold"
            and r.get("parallel_jobs", 1) == 1
            and r["job"].get("backend", "c") == "c"
            and len(r["timeline"]) > 1
        ]

    references, mine = lone(REFERENCE), lone(config)
    if not references or not mine:
        return None
    budget = statistics.median(
        first + (REFERENCE_STEPS - per_iteration) * rate
        for first, rate, per_iteration in map(_wall_model, references)
    )
    models = [_wall_model(r) for r in mine]
    first = statistics.median(m[0] for m in models)
    rate = statistics.median(m[1] for m in models)
    per_iteration = models[0][2]
    iterations = max(1, -(-(budget - first) // (rate * per_iteration)) + 1)
    return round(budget, 1), int(iterations) * per_iteration


def commit_result(path: Path, message: str) -> bool:
    """``--commit``: one finished job's file committed alone (best effort: a failed git
    command is printed and the jobs go on). Git runs in the file's folder, so it finds the
    repository that holds it; the path is absolute, as that folder is not the caller's."""
    path = path.resolve()
    for argv in (["add", "--", str(path)], ["commit", "-q", "-m", message, "--", str(path)]):
        done = subprocess.run(
            ["git", *argv], capture_output=True, text=True, check=False, cwd=path.parent
        )
        if done.returncode != 0:
            print(f"--commit: git {argv[0]} failed: {done.stderr.strip()}", flush=True)
            return False
    return True


def engine_refusal(until: str, backend: str, device: str) -> str | None:
    """Why jobs that stop at ``until`` cannot run on that engine, or None: off the C engine
    only threshold jobs run, since the budgets come from the C reference's wall time."""
    if (backend, device) != ("c", "cpu") and until != "threshold":
        return f"--until {until} runs on the C backend only; use --until threshold"
    return None


def measure(
    root: Path,
    configs: list[str],
    comms_list: list[str],
    seeds: list[int],
    until: str,
    parallel: int = 1,
    commit: bool = False,
    backend: str = "c",
    device: str = "cpu",
) -> int:
    """Run every job not stored yet, ``parallel`` at once, each stored when it ends; their
    envs on ``backend`` and ``device`` (only ``until="threshold"`` off the C engine: the
    budgets come from the C reference's wall time)."""
    refused = engine_refusal(until, backend, device)
    if refused:
        raise ValueError(refused)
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
            job = dataclasses.replace(job, budget_s=round(budget, 1))
        elif job.until == "budget-steps":
            bought = budget_in_steps(read_results(root), cpu, job.config, job.comms)
            if bought is None:
                print(f"{job.name}: skipped, no lone threshold jobs on {cpu} yet", flush=True)
                return
            job = dataclasses.replace(job, budget_s=bought[0], steps=bought[1])
        path = result_path(root, cpu, job, parallel)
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
                commit_result(path, f"results: speed {cpu}/{job.name}")

    jobs = [
        SpeedJob(
            config,
            comms,
            seed,
            "2M" if config == REFERENCE and until.startswith("budget") else until,
            backend=backend,
            device=device,
        )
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
            if (j.get("backend", "c"), j.get("device", "cpu")) != ("c", "cpu"):
                until += f", env on {j['backend']} {j['device']}"
            groups.setdefault((j["comms"], j["config"], until), []).append(r)
        ref_median: dict[str, float] = {}
        for (comms, config, until), rs in sorted(groups.items()):
            if config == REFERENCE and until in ("threshold", "2M"):  # lone, on the C engine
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
            budget = f" ({rs[0]['job']['budget_s']:.0f} s)" if "budget" in until else ""
            lines.append(
                f"| {config} | {comms} | {until}{budget} | {len(rs)} | {shown} | {median:.0f} | "
                f"{steps:,.0f} | {sps:,.0f} | {ratio} | {evals:.2f} |"
            )
        lines.extend(quality_table(mine))
    return "\n".join(lines)


def _pooled(rs: list[dict[str, Any]]) -> tuple[float, float]:
    """The mean of the seeds' final evaluations and the half-width of its 95% interval
    (the seeds' own intervals combined: the mean of independent means)."""
    means = [r["final_eval"]["mean"] for r in rs]
    halves = [(r["final_eval"]["ci_high"] - r["final_eval"]["ci_low"]) / 2 for r in rs]
    return statistics.mean(means), sum(h * h for h in halves) ** 0.5 / len(halves)


def quality_table(results: list[dict[str, Any]]) -> list[str]:
    """The quality check of one CPU kind: each configuration's final evaluation at the wall
    budget against the reference's at 2M env steps, per comms (empty before any ran)."""
    at_budget = [
        r
        for r in results
        if r["job"]["until"] in ("2M", "budget", "budget-steps")
        and r["job"].get("backend", "c") == "c"
    ]
    if not at_budget:
        return []
    lines = [
        "",
        "Quality at the reference's wall time for 2M env steps (final evaluation, "
        f"{EVAL_EPISODES} fixed episodes per seed):",
        "| config | comms | until | budget s | env steps | eval per seed | mean [95%] | "
        "vs reference |",
        "|---|---|---|---|---|---|---|---|",
    ]
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in at_budget:
        groups.setdefault((r["job"]["comms"], r["job"]["config"], r["job"]["until"]), []).append(r)
    for (comms, config, until), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["job"]["seed"])
        mean, half = _pooled(rs)
        references = groups.get((comms, REFERENCE, "2M"))
        verdict = "-"
        if config != REFERENCE and references:
            ref_mean, ref_half = _pooled(references)
            same_seeds = [r["job"]["seed"] for r in rs] == [r["job"]["seed"] for r in references]
            kept = mean >= ref_mean - ref_half
            verdict = ("kept" if kept else "dropped") + ("" if same_seeds else " (other seeds)")
        seeds = ", ".join(f"{r['final_eval']['mean']:.2f}" for r in rs)
        budget = f"{rs[0]['job']['budget_s']:.0f}" if until != "2M" else "-"
        steps = statistics.median(r["env_steps"] for r in rs)
        lines.append(
            f"| {config} | {comms} | {until} | {budget} | {steps:,.0f} | {seeds} | "
            f"{mean:.2f} [{mean - half:.2f}, {mean + half:.2f}] | {verdict} |"
        )
    return lines


def add_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("--time-to-return")
    group.add_argument("--configs", default=f"{REFERENCE},default", help="names from CONFIGS")
    group.add_argument("--comms", default="none", help="none, agnostic or both (comma list)")
    group.add_argument("--seeds", default="0,1,2")
    group.add_argument(
        "--until",
        choices=("threshold", "budget", "budget-steps"),
        default="threshold",
        help="threshold: stop at the threshold (the sweep); budget: the reference trains 2M "
        "steps and every other configuration its median wall time (the quality check); "
        "budget-steps: the same budget as the env steps that each configuration's lone "
        "threshold jobs show it trains in that time (deterministic, so --jobs may be > 1)",
    )
    group.add_argument("--out", default="results/speed", help="results folder")
    group.add_argument("--commit", action="store_true", help="git-commit each result file")
    group.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="jobs at once, one torch and one physics thread each (a 2M or budget-steps job "
        "keeps its torch threads): screens the env steps to the threshold (deterministic), "
        "not the seconds (stored, flagged, not comparable)",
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
        if args.jobs > 1 and args.until == "budget":
            print("--jobs > 1 screens env steps only; --until budget needs --jobs 1")
            return 2
        from training.config import TrainConfig

        TrainConfig.from_dict({"backend": args.backend, "device": args.device})  # or one error
        refused = engine_refusal(args.until, args.backend, args.device)
        if refused:
            print(refused)
            return 2
        engine = {"backend": args.backend, "device": args.device}
        measure(root, configs, comms, seeds, args.until, args.jobs, args.commit, **engine)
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
