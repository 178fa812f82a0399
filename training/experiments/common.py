"""Budgets, jobs and the scheduler shared by the four experiments.

A *job* is one independent unit of work with a folder of its own under the results root:
pre-train a codec (``codecs/...``), train a policy (``runs/...``) or evaluate a trained
policy under other link conditions (``evals/...``). A job's name is derived from what it
computes (task, agents, comms, codec, links, seed), so experiments that need the same run
share it: the 4-agent no-comms Discovery run serves experiments 1, 2 and 4 and is trained
once.

Restarting is cheap and safe: a job that finished wrote ``DONE`` (atomically, last) and is
skipped; a training job with a checkpoint resumes from it through the trainer's resume; any
other unfinished job starts again from scratch. ``DONE`` stores the job's spec, so a results
folder can never silently mix two configurations of one name. A finished job whose files an
unfinished one reads (its codec, its checkpoint) but that this machine lacks, as in a new
checkout where git holds the job's ``DONE`` but not its ignored files, is recomputed into a
scratch folder; its result must equal the recorded one, and only the lacking files move in.

Jobs run one after another in this process (each with every core), or as Ray tasks
(``--ray``), each with its CPU share, scheduled as soon as its dependencies are done.
"""

from __future__ import annotations

import dataclasses
import heapq
import json
import logging
import os
import platform
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mj.episodes import EpisodeSink
from swarm_mj.errors import UserError, WriteError
from swarm_mj.outputs import atomic_write

log = logging.getLogger("training.experiments")

DONE = "DONE"
"""Marker file a job writes last; its presence means the job's outputs are complete."""
MANIFEST = "manifest.json"
EVENTS = "events.jsonl"
CODEC_FILE = "codec.pt"
"""Pre-training jobs and task-specific training runs both leave their codec under this name."""
MCAP_FILE = "eval.mcap"
RECOMPUTE = ".recompute"
"""Scratch folder under the results root where a finished job is recomputed (git-ignored)."""
MACHINE_FIELDS = frozenset({"train_s", "sps", "resumed"})
"""Fields of a job's result that describe the machine or the session, not the computation:
a recomputation may differ there and nowhere else."""
MCAP_SCENE_WORLDS = 2
"""Worlds drawn in the Foxglove scene of an evaluation MCAP (all worlds are still logged)."""
NOISE_STREAM = 7
"""Seed stream of the Gaussian-noise observations (apart from the trainer's streams 1-3)."""
SUITE_PRESET = "decisive"
"""The TrainConfig preset under a budget's overrides unless the budget names another: the
settings the suite registered, which later changes of the trainer's defaults leave alone."""


def preset_of(config: dict[str, Any]) -> tuple[dict[str, Any], str]:
    """A job's TrainConfig fields and the preset under them (``"preset"`` in a budget's
    ``train``; the suite's otherwise, so the stored jobs of older budgets keep their spec)."""
    rest = dict(config)
    return rest, rest.pop("preset", SUITE_PRESET)


class ExperimentError(UserError):
    """A problem the user can fix (a results folder of another budget, a missing run, ...)."""


# ---------------------------------------------------------------------- budgets
@dataclass(frozen=True)
class Budget:
    """How much compute every run of an experiment gets."""

    name: str
    seeds: tuple[int, ...]
    """Training seeds; every condition runs once per seed."""
    steps: int
    """Env steps (worlds x control steps) per policy-training run."""
    train: dict[str, Any] = field(default_factory=dict)
    """TrainConfig overrides shared by every run (batch sizes, evaluation cadence)."""
    pretrain: dict[str, Any] = field(default_factory=dict)
    """PretrainConfig overrides shared by every codec (iterations, data sizes)."""
    extension: int = 0
    """Stage A of the decisive suite: env steps a no-comms run is extended by until its
    group's plateau rule fires (0: no stage A, every run trains for ``steps``)."""
    cap: int = 0
    """Stage A: the largest budget, given when the rule has not fired by then."""

    @property
    def eval_episodes(self) -> int:
        return int(self.train.get("eval_episodes", 20))


SMOKE_TRAIN = dict(
    num_envs=4,
    max_steps=10,
    rollout_steps=10,
    width=16,
    num_epochs=1,
    minibatch_size=64,
    eval_every=1,
    eval_episodes=2,
    checkpoint_every=1,
    codec_metrics_every=2,
    latent_dim=8,
    max_set_size=16,
)

DEFAULT_PRESET_TRAIN = dict(
    preset="default",
    width=64,
    minibatch_size=6400,
    lr=2e-3,
    ent_coeff=0.01,
    threads=1,
    eval_every=39,
    eval_episodes=100,
    checkpoint_every=10,
    precision="auto",
)
"""The ``default`` budgets' training: the trainer's default preset, the fields that time to
result chose written out (see the ``default`` budget). ``ent_coeff`` joined on 2026-12-21,
when the default took it: the pilots and mixed-team runs before that trained without it,
and their folders now refuse a rerun (``is_done``: another configuration)."""

BUDGETS: dict[str, Budget] = {
    "smoke": Budget(
        "smoke",
        seeds=(0, 1),
        steps=2 * 4 * 10,  # two iterations of 4 worlds x 10 steps
        train=SMOKE_TRAIN,
        pretrain=dict(
            iters=20,
            batch=16,
            latent=8,
            max_set_size=16,
            rollout_envs=4,
            rollout_steps=10,
            heldout_sets=64,
            eval_every=10,
        ),
    ),
    "short": Budget(
        "short",
        seeds=(0, 1, 2),
        steps=256_000,  # 20 iterations of 64 worlds x 200 steps
        train=dict(eval_every=4, eval_episodes=20, checkpoint_every=4),
        pretrain=dict(iters=3000, rollout_envs=32, rollout_steps=250),
    ),
    # the learning check of the training-speed work: fp32 against bf16 updates (precision)
    "learning": Budget(
        "learning",
        seeds=(0, 1, 2),
        steps=2_000_000,
        train=dict(eval_every=39, eval_episodes=100, checkpoint_every=10),
        pretrain=dict(iters=3000, rollout_envs=32, rollout_steps=250),
    ),
    # the Pursuit feasibility pilot of docs/preregistration.md, section 4
    "pilot": Budget(
        "pilot",
        seeds=(0, 1),
        steps=2_000_000,
        # fp32 from pursuit-v2 on (pre-registration, amendment 2026-12-17; v1 ran in bf16)
        train=dict(eval_every=39, eval_episodes=100, checkpoint_every=10, precision="fp32"),
        pretrain=dict(iters=15000, rollout_envs=64, rollout_steps=15625),
    ),
    # the pre-registered suite (docs/preregistration.md): 5 seeds, stage A from 2M in 0.5M
    # steps to 6M, fp32 (amendment 2026-12-17), evaluations every 39 iterations (~0.5M)
    "decisive": Budget(
        "decisive",
        seeds=(0, 1, 2, 3, 4),
        steps=2_000_000,
        train=dict(eval_every=39, eval_episodes=100, checkpoint_every=10, precision="fp32"),
        pretrain=dict(iters=15000, rollout_envs=64, rollout_steps=15625),
        extension=500_000,
        cap=6_000_000,
    ),
    # the learning checks of new capabilities (Transport's pilot, mixed teams), trained with
    # the trainer's default preset (the time-to-result default), 2M steps. The fields that
    # time to result chose are written out, so that a later change of the default refuses a
    # folder trained under this one ("another configuration") instead of mixing the two.
    "default": Budget(
        "default",
        seeds=(0, 1, 2),
        steps=2_000_000,
        train=DEFAULT_PRESET_TRAIN,
        pretrain=dict(iters=15000, rollout_envs=64, rollout_steps=15625),
    ),
    # the default's equivalent of the suite's 2M steps: the env steps the default preset
    # trains in the wall time the reference (the suite's settings) takes for 2M, on
    # Discovery with no comms (training.time_to_return.budget_in_steps over the lone jobs
    # of results/speed/amd-f25-m17: 539 s buy 7,398,400 steps); the pilots' longer budget,
    # kept at that figure when the default took its entropy bonus (whose lone jobs, timed a
    # session later on a slower day, give 6,272,000: the same networks, the same cost)
    "default-equivalent": Budget(
        "default-equivalent",
        seeds=(0, 1, 2),
        steps=7_398_400,
        train=DEFAULT_PRESET_TRAIN,
        pretrain=dict(iters=15000, rollout_envs=64, rollout_steps=15625),
    ),
    "paper": Budget(
        "paper",
        seeds=(0, 1, 2, 3, 4),
        steps=12_000_000,
        train=dict(eval_every=10, eval_episodes=20, checkpoint_every=10),
        # the paper: 15000 iterations of 256 sets; 64 worlds x 15625 steps = 1M env steps
        pretrain=dict(iters=15000, rollout_envs=64, rollout_steps=15625),
    ),
}


TASK_TRAIN: dict[str, dict[str, Any]] = {
    # the paper's Pursuit network (pursuit-v2, ladder step 1 of the pre-registration); a
    # budget that sets its own width (smoke) keeps it
    "pursuit": dict(width=512),
}
"""TrainConfig overrides per task, under every budget's own overrides."""


def resolve_budget(name: str, seeds: Sequence[int] | None = None) -> Budget:
    if name not in BUDGETS:
        raise ExperimentError(f"unknown budget {name!r}; choose one of {', '.join(BUDGETS)}")
    budget = BUDGETS[name]
    return dataclasses.replace(budget, seeds=tuple(seeds)) if seeds else budget


# ---------------------------------------------------------------------- jobs
@dataclass(frozen=True)
class Job:
    """One independent run; ``spec()`` is what is stored, compared and shipped to Ray."""

    name: str
    """Folder under the results root, unique per computation (``runs/discovery-n4-none-s0``)."""
    kind: str
    """pretrain | train | evaluate | random."""
    seed: int
    config: dict[str, Any]
    """PretrainConfig / TrainConfig fields (without paths and threads); for evaluate, the
    link conditions and episodes."""
    deps: tuple[str, ...] = ()
    """Jobs whose outputs this one reads; they finish first."""
    codec_from: str | None = None
    """The job whose folder holds the codec this run loads frozen (``codec.pt``)."""
    source: str | None = None
    """evaluate: the training run whose final checkpoint is evaluated."""
    noise_agents: int = 0
    """Agents whose observation is replaced by N(0, 1) noise (an OOD sensor)."""
    cpus: int = 1
    """CPU share of the job under Ray (its torch and physics threads)."""

    def spec(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> Job:
        return cls(**{**spec, "deps": tuple(spec["deps"])})


def _fmt(value: float) -> str:
    return f"{value:g}"


def pretrain_job(
    budget: Budget,
    task: str,
    data: str,
    seed: int,
    set_sizes: tuple[int, ...] = (),
    n_agents: int | None = None,
) -> Job:
    """A reward-free codec: ``data`` uniform (within the obs bounds) or rollout (random policy)."""
    sizes = "".join(str(k) for k in set_sizes)
    config = {"task": task, "data": data, "set_sizes": list(set_sizes), "seed": seed}
    if n_agents is not None:
        config["n_agents"] = n_agents
    return Job(
        f"codecs/{task}-{data}{sizes}-s{seed}", "pretrain", seed, {**budget.pretrain, **config}
    )


def final_returns(root: Path, runs: Iterable[Job]) -> tuple[list[float], list[float]]:
    """``(final evaluation means, last training returns)`` of the finished runs among
    ``runs`` (a table's cell over seeds)."""
    evals, trains = [], []
    for job in runs:
        folder = root / job.name
        if not (folder / DONE).is_file():
            continue
        rows = (folder / "eval.jsonl").read_text().splitlines()
        evals.append(json.loads(rows[-1])["mean"])
        metrics = (folder / "metrics.jsonl").read_text().splitlines()
        trains.append(json.loads(metrics[-1])["episode_return"])
    return evals, trains


def codec_label(codec: Job) -> str:
    """``codecs/discovery-rollout123-s0`` -> ``rollout123``."""
    stem = codec.name.split("/", 1)[1].rsplit("-s", 1)[0]
    return stem.split("-", 1)[1]


def train_job(
    budget: Budget,
    task: str,
    seed: int,
    comms: str = "none",
    codec: Job | None = None,
    n_agents: int = 4,
    comm_range: float | None = None,
    comm_dropout: float = 0.0,
    noise_agents: int = 0,
    precision: str | None = None,
) -> Job:
    """A policy run. ``codec``: the pre-training job (agnostic) or the task-specific run whose
    encoder is loaded frozen (specific); specific without it trains its encoder end to end.
    ``precision`` of the update, when given, is also named in the run's name."""
    if comms == "agnostic":
        # a codec pre-trained on another task's data names that task
        other = "" if codec.config["task"] == task else f"{codec.config['task']}-"
        label = f"agnostic-{other}{codec_label(codec)}"
    elif comms == "specific":
        label = "specific-trained" if codec is None else f"specific-{codec.config['task']}"
    else:
        label = "none"
    extras = ""
    if comm_range is not None:
        extras += f"-range{_fmt(comm_range)}"
    if comm_dropout:
        extras += f"-dropout{_fmt(comm_dropout)}"
    if noise_agents:
        extras += f"-noise{noise_agents}"
    if precision is not None:
        extras += f"-{precision}"
    config = {
        **TASK_TRAIN.get(task, {}),
        **budget.train,
        "task": task,
        "n_agents": n_agents,
        "comms": comms,
        "comm_range": comm_range,
        "comm_dropout": comm_dropout,
        # explicit, so a results folder started under another default is refused, not mixed
        "standardise_latent": True,
        # fp32 unless the budget says otherwise: the budgets that existed before the
        # precision field keep computing what their results folders hold
        "precision": precision or budget.train.get("precision", "fp32"),
        "steps": budget.steps,
        "seed": seed,
    }
    return Job(
        f"runs/{task}-n{n_agents}-{label}{extras}-s{seed}",
        "train",
        seed,
        config,
        deps=(codec.name,) if codec is not None else (),
        codec_from=codec.name if codec is not None else None,
        noise_agents=noise_agents,
    )


def evaluate_job(
    budget: Budget, run: Job, comm_range: float | None = None, comm_dropout: float = 0.0
) -> Job:
    """Deterministic evaluation of ``run``'s final policy under other link conditions."""
    conditions = (
        f"range{'full' if comm_range is None else _fmt(comm_range)}-dropout{_fmt(comm_dropout)}"
    )
    base = run.name.split("/", 1)[1]
    return Job(
        f"evals/{base}@{conditions}",
        "evaluate",
        run.seed,
        {
            "comm_range": comm_range,
            "comm_dropout": comm_dropout,
            "episodes": budget.eval_episodes,
            "eval_seed": int(budget.train.get("eval_seed", 12345)),
        },
        deps=(run.name,),
        source=run.name,
    )


def unique(jobs: Iterable[Job]) -> list[Job]:
    """Drop repeated jobs (experiments share runs), keeping the first; same name must mean
    same job."""
    seen: dict[str, Job] = {}
    for job in jobs:
        if job.name in seen:
            if seen[job.name] != job:
                raise ExperimentError(f"two different jobs are both named {job.name}")
            continue
        seen[job.name] = job
    return list(seen.values())


def ordered(jobs: Sequence[Job], done: Iterable[str] = (), seed_major: bool = True) -> list[Job]:
    """Jobs in dependency order; among ready jobs, lower seed first, then list order.

    Seed-major order means an interrupted suite leaves whole seeds of every experiment
    rather than all seeds of the first experiments only. Without it, list order alone (a
    suite whose first jobs gate the rest).
    """
    index = {job.name: i for i, job in enumerate(jobs)}
    finished = set(done)
    for job in jobs:
        missing = [d for d in job.deps if d not in index and d not in finished]
        if missing:
            raise ExperimentError(f"{job.name} needs {', '.join(missing)}, which is not scheduled")
    waiting = {job.name: {d for d in job.deps if d in index} for job in jobs}

    def key(job: Job) -> tuple[int, int]:
        return (job.seed if seed_major else 0, index[job.name])

    heap = [key(job) for job in jobs if not waiting[job.name]]
    heapq.heapify(heap)
    out = []
    while heap:
        _, i = heapq.heappop(heap)
        job = jobs[i]
        out.append(job)
        for other in jobs:
            deps = waiting[other.name]
            if job.name in deps:
                deps.discard(job.name)
                if not deps:
                    heapq.heappush(heap, key(other))
    if len(out) != len(jobs):
        raise ExperimentError("the jobs' dependencies form a cycle")
    return out


# ---------------------------------------------------------------------- files
def write_json_atomic(path: Path, value: Any) -> None:
    """Write then rename, so a kill never leaves a torn marker or manifest; a full disk
    leaves the file as it was, no temporary beside it, and one ``WriteError``."""
    text = json.dumps(value, indent=2, default=_json_default) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: tmp.write_text(text))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def read_done(root: Path, name: str) -> dict[str, Any] | None:
    """The job's ``DONE`` marker, None while it has not finished. A damaged marker (torn,
    not JSON) is named once on stderr and counts as not finished, so that a plan still
    prints and a run of the suite computes the job again."""
    path = root / name / DONE
    if not path.is_file():
        return None
    marker, problem = _read_result(path)
    if problem is None:
        return marker
    if path not in _DAMAGED:
        _DAMAGED.add(path)
        log.warning(
            "%s is damaged (%s): its job counts as not finished and is computed again when "
            "the suite runs; or restore the file (git checkout -- %s)",
            path,
            problem,
            path,
        )
    return None


_DAMAGED: set[Path] = set()
"""The damaged result files already named in this process."""


def _read_result(path: Path) -> tuple[Any, str | None]:
    """A result file (a ``DONE`` marker, or ``eval.json``) and what is wrong with it: None
    if it reads as a JSON object (a ``DONE`` also holding its job)."""
    try:
        value = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        return None, f"not JSON: {exc}"
    if not isinstance(value, dict) or (path.name == DONE and "job" not in value):
        return None, "not a result of this suite"
    return value, None


def damaged_results(root: Path) -> list[str]:
    """'PATH (problem)' for every damaged ``DONE``, ``eval.json``, ``metrics.jsonl`` or
    ``eval.jsonl`` under ``root``."""
    found = []
    for name in (DONE, "eval.json"):
        for path in sorted(root.rglob(name)):
            problem = _read_result(path)[1]
            if problem is not None:
                found.append(f"{path} ({problem})")
    for name in ("metrics.jsonl", "eval.jsonl"):
        for path in sorted(root.rglob(name)):
            lines = path.read_text(errors="replace").splitlines()
            for number, line in enumerate(lines, 1):
                try:
                    line.strip() and json.loads(line)
                except ValueError:
                    found.append(f"{path} (line {number} is not JSON)")
                    break
    return found


def extends(job: Job, done_spec: dict[str, Any]) -> bool:
    """True if ``job`` is the finished training run ``done_spec`` with more steps: the run is
    extended by resuming it (bit-identical to a run started with the larger budget, as the
    trainer's resets are seeded per iteration and its learning rate is constant)."""
    spec = job.spec()
    if job.kind != "train" or done_spec.get("kind") != "train":
        return False
    shorter = {**done_spec, "config": {**done_spec["config"], "steps": job.config["steps"]}}
    return shorter == spec and done_spec["config"]["steps"] < job.config["steps"]


def is_done(root: Path, job: Job) -> bool:
    """True if ``job`` finished; a finished job of another spec under its name is an error,
    except a training run with fewer steps, which the job extends."""
    done = read_done(root, job.name)
    if done is None:
        return False
    if extends(job, done["job"]):
        return False
    if done["job"] != job.spec():
        raise ExperimentError(
            f"{root / job.name} holds a finished job of another configuration; "
            "use a fresh --out folder for a changed budget or code"
        )
    return True


def append_event(root: Path, **event: Any) -> None:
    root.mkdir(parents=True, exist_ok=True)
    try:
        with (root / EVENTS).open("a") as f:
            f.write(json.dumps({"time": time.time(), **event}, default=_json_default) + "\n")
    except OSError as exc:
        raise WriteError(exc, root / EVENTS, "appending to") from exc


def machine() -> dict[str, Any]:
    """What the wall times were measured on. ``cpu_id`` (vendor, family, model, stepping)
    tells apart CPUs under one model name: two "AMD EPYC" generations train differently
    (preregistration, amendment 2026-12-20)."""
    info: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if not key.strip():
                break  # the first processor's block is enough
            info.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    out = {
        "cpu": info.get("model name") or platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
    }
    ids = [info.get(k) for k in ("vendor_id", "cpu family", "model", "stepping")]
    if all(ids):
        out["cpu_id"] = "{} family {} model {} stepping {}".format(*ids)
    return out


def update_manifest(root: Path, budget: Budget, experiment: str, jobs: Sequence[Job]) -> None:
    """Record which budget, seeds and jobs an experiment used; refuse a mixed-budget folder."""
    path = root / MANIFEST
    manifest = json.loads(path.read_text()) if path.is_file() else {}
    if manifest.get("budget", budget.name) != budget.name:
        raise ExperimentError(
            f"{root} holds results of the {manifest['budget']!r} budget; "
            f"give the {budget.name!r} budget its own --out folder"
        )
    entry = manifest.setdefault("experiments", {}).get(experiment, {})
    seeds = sorted(set(entry.get("seeds", [])) | set(budget.seeds))
    names = list(dict.fromkeys([*entry.get("jobs", []), *(job.name for job in jobs)]))
    manifest.update(budget=budget.name, steps=budget.steps, machine=machine())
    manifest["experiments"][experiment] = {"seeds": seeds, "jobs": names}
    write_json_atomic(path, manifest)


# ---------------------------------------------------------------------- env hooks
class NoisyObservations:
    """An env whose first ``noise_agents`` robots observe N(0, 1) noise instead of the world.

    The paper's OOD-observation probe: such a robot's broken sensor reaches the others
    through communication. Everything else (physics, rewards, positions) is the wrapped
    env's. The noise is re-seeded at every seeded reset, so the trainer's per-iteration
    resets (and therefore --resume) stay exact.
    """

    def __init__(self, env: Any, noise_agents: int, seed: int = 0):
        if not 0 < noise_agents <= env.n_agents:
            raise ValueError(f"noise_agents must be in 1..{env.n_agents}, got {noise_agents}")
        self._env, self.noise_agents = env, noise_agents
        self._rng = np.random.default_rng([seed, NOISE_STREAM])

    def __getattr__(self, name: str) -> Any:
        return getattr(self._env, name)

    def _noisy(self, obs: np.ndarray) -> np.ndarray:
        obs = np.array(obs, dtype=np.float32, copy=True)
        shape = obs[:, : self.noise_agents].shape
        obs[:, : self.noise_agents] = self._rng.standard_normal(shape, dtype=np.float32)
        return obs

    def reset(self, seed: int | None = None):
        obs, info = self._env.reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng([seed, NOISE_STREAM])
        return self._noisy(obs), info

    def step(self, actions: np.ndarray):
        obs, rewards, terminated, truncated, info = self._env.step(actions)
        info = {**info, "final_obs": self._noisy(info["final_obs"])}
        return self._noisy(obs), rewards, terminated, truncated, info


def env_factory(nthread: int, noise_agents: int = 0) -> Callable:
    """The trainer's ``make_env`` hook: swarm_mj's env with ``nthread`` physics threads (so
    parallel jobs do not oversubscribe the cores), optionally with noisy agents."""
    from training.envs import default_make_env

    def make(cfg, num_envs: int, seed: int, n_agents: int | None = None):
        env = default_make_env(cfg, num_envs, seed, n_agents, nthread=nthread)
        return NoisyObservations(env, noise_agents, seed) if noise_agents else env

    return make


class FinalEvaluationSink(EpisodeSink):
    """Passes only the final evaluation of a run to ``inner`` (an MCAP sink): the episodes of
    the policy as trained, without a file per intermediate evaluation."""

    def __init__(self, inner: EpisodeSink, final_iteration: int):
        self.inner, self.final_iteration, self.active = inner, final_iteration, False

    def on_reset(self, env, obs, info, *, label: str, iteration: int, seed: int) -> None:
        self.active = iteration == self.final_iteration
        if self.active:
            self.inner.on_reset(env, obs, info, label=label, iteration=iteration, seed=seed)

    def on_step(self, *args: Any, **kwargs: Any) -> None:
        if self.active:
            self.inner.on_step(*args, **kwargs)

    def on_episode_end(self, world: int, episode_return: float, episode_length: int) -> None:
        if self.active:
            self.inner.on_episode_end(world, episode_return, episode_length)

    def close(self) -> None:
        self.inner.close()


# ---------------------------------------------------------------------- running one job
def _pretrain(job: Job, root: Path, folder: Path, threads: int) -> dict[str, Any]:
    from training.pretrain import PretrainConfig, pretrain

    config = {**job.config, "set_sizes": tuple(job.config["set_sizes"])}
    cfg = PretrainConfig(**config, out=str(folder / CODEC_FILE), threads=threads)

    def factory(task: str, num_envs: int, n_agents: int, seed: int):
        import swarm_mj

        nthread = min(threads, num_envs)  # the config's robot: a team's codec reads its messages
        return swarm_mj.make_env(
            task, num_envs=num_envs, n_agents=n_agents, seed=seed, robot=cfg.robot, nthread=nthread
        )

    _, metrics = pretrain(cfg, env_factory=factory, progress=False)
    ood = metrics["ood"]
    return {
        "threshold": ood["threshold"],
        "size_accuracy": metrics["heldout"]["size_accuracy"],
        "r2": metrics["heldout"]["r2"],
        "flag_rate": ood["flag_rate"],
        "train_s": metrics["timing"]["train_s"],
    }


STALE_RUN_FILES = ("config.json", "metrics.jsonl", "eval.jsonl", MCAP_FILE, CODEC_FILE)
"""Files of a run killed before its first checkpoint; a fresh start must not append to them."""


def _last_eval(folder: Path) -> dict[str, Any] | None:
    path = folder / "eval.jsonl"
    if not path.is_file():
        return None
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return rows[-1] if rows else None


def _train(job: Job, root: Path, folder: Path, threads: int) -> dict[str, Any]:
    from swarm_mj.record import McapEpisodeSink
    from training.checkpoint import save_policy
    from training.config import TrainConfig
    from training.train import CHECKPOINT, train

    codec = str(root / job.codec_from / CODEC_FILE) if job.codec_from else None
    config, preset = preset_of(job.config)
    cfg = TrainConfig.from_dict({**config, "codec": codec, "threads": threads}, preset=preset)
    # an extension of a shorter finished run: unfinished again until it reaches its steps
    (folder / DONE).unlink(missing_ok=True)
    resume = (folder / CHECKPOINT).is_file()
    if not resume:
        for name in STALE_RUN_FILES:
            (folder / name).unlink(missing_ok=True)
    sink = FinalEvaluationSink(
        McapEpisodeSink(folder / MCAP_FILE, force=True, scene_worlds=MCAP_SCENE_WORLDS),
        cfg.num_iterations,
    )
    train(
        cfg,
        folder,
        resume=resume,
        make_env=env_factory(threads, job.noise_agents),
        episode_sink=sink,
        progress=False,
    )
    save_policy(folder)  # what an evaluation job loads; git may keep it where a checkpoint is not
    rows = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]
    evaluation = _last_eval(folder) or {}
    return {
        "resumed": resume,
        "iterations": rows[-1]["iteration"],
        "env_steps": rows[-1]["step"],
        "train_return": rows[-1]["episode_return"],
        "eval_return": evaluation.get("mean"),
        "sps": float(np.mean([r["sps"] for r in rows])),
    }


def _evaluate(job: Job, root: Path, folder: Path, threads: int) -> dict[str, Any]:
    import torch

    from swarm_mj.episodes import run_episodes
    from swarm_mj.record import McapEpisodeSink
    from training.evaluate import episodes_record
    from training.policy import Links, load_policy

    source = root / job.source
    run_done = read_done(root, job.source)
    noise = run_done["job"]["noise_agents"] if run_done else 0
    episodes, seed = job.config["episodes"], job.config["eval_seed"]
    cfg, env, policy, ckpt = load_policy(
        final_policy(source),
        make_env=env_factory(threads, noise),
        num_envs=episodes,
        links=Links(job.config["comm_range"], job.config["comm_dropout"]),
    )
    torch.set_num_threads(threads)
    folder.mkdir(parents=True, exist_ok=True)
    sink = McapEpisodeSink(folder / MCAP_FILE, force=True, scene_worlds=MCAP_SCENE_WORLDS)
    term_sums: dict[str, np.ndarray] = {}
    returns, lengths = run_episodes(
        env,
        policy.deterministic_act(seed),
        seed,
        cfg.max_steps,
        sink,
        iteration=ckpt["iteration"],
        term_sums=term_sums,
    )
    sink.close()
    result = {
        **episodes_record(returns, lengths, term_sums),
        "source": job.source,
        "trained_with": {"comm_range": cfg.comm_range, "comm_dropout": cfg.comm_dropout},
        "evaluated_with": {k: job.config[k] for k in ("comm_range", "comm_dropout")},
        "iteration": ckpt["iteration"],
    }
    write_json_atomic(folder / "eval.json", result)
    return {k: result[k] for k in ("mean", "ci_low", "ci_high", "n")}


def random_job(budget: Budget, task: str, n_agents: int = 4) -> Job:
    """The uniform-random policy on the final evaluation's episodes of ``task`` with
    ``n_agents`` (the same env config, world count and ``eval_seed`` as a run's evaluation):
    the floor every return is read against."""
    config = {**train_job(budget, task, 0, n_agents=n_agents).config, "seed": 0}
    return Job(f"evals/random-{task}-n{n_agents}", "random", 0, config)


def _random(job: Job, root: Path, folder: Path, threads: int) -> dict[str, Any]:
    from swarm_mj.episodes import run_episodes
    from training.config import TrainConfig
    from training.evaluate import episodes_record
    from training.policy import random_act

    config, preset = preset_of(job.config)
    cfg = TrainConfig.from_dict({**config, "threads": threads}, preset=preset)
    env = env_factory(threads)(cfg, cfg.eval_episodes, cfg.eval_seed)
    term_sums: dict[str, np.ndarray] = {}
    returns, lengths = run_episodes(
        env,
        random_act(env, np.random.default_rng(cfg.eval_seed)),
        cfg.eval_seed,
        cfg.max_steps,
        term_sums=term_sums,
    )
    result = episodes_record(returns, lengths, term_sums)
    write_json_atomic(folder / "eval.json", result)
    return {k: result[k] for k in ("mean", "ci_low", "ci_high", "n")}


RUNNERS = {"pretrain": _pretrain, "train": _train, "evaluate": _evaluate, "random": _random}


def execute(job: Job, root: Path, threads: int) -> dict[str, Any]:
    """Run ``job`` into ``root / job.name`` and write its ``DONE`` marker; returns the marker.
    A job already finished (the scheduler runs one only when this machine lacks its outputs)
    is recomputed instead."""
    recorded = read_done(root, job.name)
    if recorded is not None and recorded["job"] == job.spec():
        return recompute(job, root, threads, recorded)
    folder = root / job.name
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    result = RUNNERS[job.kind](job, root, folder, threads)
    marker = {
        "job": job.spec(),
        "wall_s": time.perf_counter() - t0,
        "threads": threads,
        "machine": machine(),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "result": result,
    }
    write_json_atomic(folder / DONE, marker)
    return marker


def recompute(job: Job, root: Path, threads: int, recorded: dict[str, Any]) -> dict[str, Any]:
    """Run the finished ``job`` again into a scratch folder and move into its folder only the
    files that folder lacks, after checking that the result equals ``recorded`` (jobs are
    deterministic, so a difference means another machine or code). The recorded ``DONE``
    and compact results stay as they are; returns the recorded marker with this wall time
    and ``recomputed``: the files moved in."""
    import shutil

    folder, scratch = root / job.name, root / RECOMPUTE / job.name
    shutil.rmtree(scratch, ignore_errors=True)
    scratch.mkdir(parents=True)
    t0 = time.perf_counter()
    result = json.loads(
        json.dumps(RUNNERS[job.kind](job, root, scratch, threads), default=_json_default)
    )
    differs = {
        key: (recorded["result"].get(key), value)
        for key, value in result.items()
        if key not in MACHINE_FIELDS and recorded["result"].get(key) != value
    }
    if differs:
        detail = "; ".join(f"{k}: recorded {a!r}, now {b!r}" for k, (a, b) in differs.items())
        raise ExperimentError(
            f"{folder} was recomputed because this machine lacks files that other jobs read, "
            f"but the result differs from its DONE ({detail}). Nothing in it was changed; the "
            f"recomputation is in {scratch}. Run what needs it on the machine that made it "
            f"({cpu_of(recorded)}), or move {folder} aside "
            "to train it again (what was trained on it must then train again too)"
        )
    moved = []
    for path in sorted(scratch.iterdir()):
        if path.suffix == ".lock" or path.name == ".lock":  # a writer's lock, not an output
            continue
        if path.is_file() and not (folder / path.name).exists():
            os.replace(path, folder / path.name)
            moved.append(path.name)
    shutil.rmtree(scratch, ignore_errors=True)
    return {**recorded, "wall_s": time.perf_counter() - t0, "recomputed": moved}


def cpu_of(marker: dict[str, Any]) -> str:
    """The CPU a ``DONE`` names: its ``cpu_id`` where recorded, else its model name."""
    made = marker.get("machine", {})
    return made.get("cpu_id") or made.get("cpu", "unknown")


def lacking_outputs(root: Path, jobs: Sequence[Job], todo: Sequence[Job]) -> list[Job]:
    """The finished jobs among ``jobs`` with a file that an unfinished job of ``todo`` reads,
    or that one of them does, missing on this machine (git keeps a job's ``DONE`` and compact
    results, not its checkpoint); ``run_jobs`` recomputes them first."""
    by_name = {job.name: job for job in jobs}
    lacking: dict[str, Job] = {}
    frontier = list(todo)
    while frontier:
        job = frontier.pop()
        for name, file in _reads(job):
            dep = by_name.get(name)
            if dep is None or name in lacking or _here(root / name, file):
                continue
            if is_done(root, dep):
                lacking[name] = dep
                frontier.append(dep)
    return [job for job in jobs if job.name in lacking]


def _here(folder: Path, file: str) -> bool:
    """Whether ``folder`` has ``file``, or a checkpoint to make the policy from."""
    from training.checkpoint import CHECKPOINT, POLICY

    return (folder / file).is_file() or (file == POLICY and (folder / CHECKPOINT).is_file())


def _reads(job: Job) -> list[tuple[str, str]]:
    """(job, file) of each output of another job that ``job`` loads."""
    from training.checkpoint import POLICY

    needs = [(job.codec_from, CODEC_FILE), (job.source, POLICY)]
    return [(name, file) for name, file in needs if name]


def final_policy(run: Path) -> Path:
    """``RUN/policy.pt``, made from the run's checkpoint where a run finished before runs
    exported it (the checkpoint holds the same final policy)."""
    from training.checkpoint import CHECKPOINT, POLICY, save_policy

    if not (run / POLICY).is_file() and (run / CHECKPOINT).is_file():
        save_policy(run)
    return run / POLICY


def _execute_spec(spec: dict[str, Any], root: str, threads: int) -> dict[str, Any]:
    """One job in a Ray task or a pool's process, with ``threads`` torch and physics
    threads."""
    return execute(Job.from_spec(spec), Path(root), threads)


# ---------------------------------------------------------------------- scheduling
@dataclass
class Outcome:
    """What a scheduler invocation did, job by job."""

    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    blocked: list[str] = field(default_factory=list)
    deferred: list[str] = field(default_factory=list)
    """Jobs not started because they would not end in the time box (``--hours``)."""
    on_done: Callable[[Job], None] | None = None
    """Called after each job's ``DONE`` (``--commit``: commit its compact results)."""

    def finish(self, root: Path, job: Job, marker: dict[str, Any]) -> None:
        self.done.append(job.name)
        if "recomputed" in marker:
            append_event(
                root,
                event="recomputed",
                job=job.name,
                wall_s=marker["wall_s"],
                files=marker["recomputed"],
            )
        else:
            append_event(root, event="done", job=job.name, wall_s=marker["wall_s"])
        if self.on_done is not None:
            self.on_done(job)

    @property
    def ok(self) -> bool:
        return not self.failed and not self.blocked


def _describe(marker: dict[str, Any]) -> str:
    result = marker["result"]
    parts = [f"{marker['wall_s']:.0f} s"]
    for key in ("eval_return", "mean", "threshold"):
        if result.get(key) is not None:
            parts.append(f"{key} {result[key]:.4g}")
    if result.get("resumed"):
        parts.append("resumed")
    if "recomputed" in marker:
        moved = ", ".join(marker["recomputed"]) or "nothing"
        parts.append(f"recomputed, the recorded result; moved in: {moved}")
    return ", ".join(parts)


def run_jobs(
    jobs: Sequence[Job],
    root: Path,
    *,
    use_ray: bool = False,
    ray_address: str | None = None,
    threads: int | None = None,
    workers: int = 1,
    seed_major: bool = True,
    on_done: Callable[[Job], None] | None = None,
    fits: Callable[[Job], bool] | None = None,
) -> Outcome:
    """Run every unfinished job, skipping finished ones; a failed job blocks only its
    dependents, the rest go on (a long sweep should not die of one bad run). ``workers`` >
    1 runs that many jobs at once in local processes, each with one thread. ``fits(job)``
    false leaves a job (and what needs it) for a later start: the time box of ``--hours``."""
    root = Path(root)
    outcome = Outcome(on_done=on_done)
    todo, jobs = [], unique(jobs)
    for job in jobs:
        if is_done(root, job):
            outcome.skipped.append(job.name)
        else:
            todo.append(job)
    if outcome.skipped:
        log.info("%d of %d jobs already finished, skipped", len(outcome.skipped), len(jobs))
    lacking = {job.name: job for job in lacking_outputs(root, jobs, todo)}
    if lacking:
        log.info(
            "%d finished job(s) to recompute: this machine lacks files others read (%s)",
            len(lacking),
            ", ".join(lacking),
        )
        outcome.skipped = [name for name in outcome.skipped if name not in lacking]
        todo = _before_first_reader(todo, lacking)
    todo = ordered(todo, done=outcome.skipped, seed_major=seed_major)
    fits = fits or (lambda job: True)
    if use_ray:
        _run_ray(todo, root, outcome, ray_address, seed_major, fits)
    elif workers > 1:
        _run_pool(todo, root, outcome, workers, seed_major, fits)
    else:
        _run_sequential(todo, root, outcome, threads or os.cpu_count() or 1, fits)
    if outcome.deferred:
        log.info(
            "%d job(s) left for a later start: they would not end within --hours",
            len(outcome.deferred),
        )
    return outcome


def _before_first_reader(todo: list[Job], lacking: dict[str, Job]) -> list[Job]:
    """``todo`` with each job of ``lacking`` just before the first job that reads its files,
    so that a recomputation runs when it is needed, not ahead of the whole plan."""
    out: list[Job] = []
    placed: set[str] = set()

    def place(job: Job) -> None:
        for name, _ in _reads(job):
            if name in lacking and name not in placed:
                placed.add(name)
                place(lacking[name])
                out.append(lacking[name])

    for job in todo:
        place(job)
        out.append(job)
    return out


def git_committer(root: Path) -> Callable[[Job], None]:
    """``--commit``: each finished job's compact results (the files git does not ignore)
    committed at once, so a session that ends loses no finished job. Best effort: a failed
    commit (another git process, no repository) is logged and the suite goes on."""
    import subprocess

    def commit(job: Job) -> None:
        paths = [str((root / job.name).resolve()), str((root / MANIFEST).resolve())]
        message = f"results: {root / job.name}"
        for argv in (["add", "--", *paths], ["commit", "-q", "-m", message, "--", *paths]):
            # run inside the results folder, so git finds the repository that holds it
            done = subprocess.run(
                ["git", *argv], capture_output=True, text=True, check=False, cwd=root
            )
            if done.returncode != 0:
                log.warning("--commit: git %s failed: %s", argv[0], done.stderr.strip())
                return

    return commit


def _run_sequential(todo: list[Job], root: Path, outcome: Outcome, threads: int, fits) -> None:
    broken: set[str] = set()
    for k, job in enumerate(todo, 1):
        if broken & set(job.deps):
            broken.add(job.name)
            outcome.blocked.append(job.name)
            log.warning("[%d/%d] %s: not run, a dependency failed", k, len(todo), job.name)
            continue
        if set(outcome.deferred) & set(job.deps) or not fits(job):
            outcome.deferred.append(job.name)
            continue
        log.info("[%d/%d] %s: started", k, len(todo), job.name)
        append_event(root, event="start", job=job.name)
        try:
            marker = execute(job, root, threads)
        except Exception as exc:  # noqa: BLE001 - reported, dependents blocked, others go on
            broken.add(job.name)
            outcome.failed[job.name] = f"{type(exc).__name__}: {exc}"
            append_event(root, event="failed", job=job.name, error=outcome.failed[job.name])
            log.exception("[%d/%d] %s: failed", k, len(todo), job.name)
            continue
        outcome.finish(root, job, marker)
        log.info("[%d/%d] %s: done (%s)", k, len(todo), job.name, _describe(marker))


def _run_ray(todo: list[Job], root: Path, outcome: Outcome, address, seed_major, fits) -> None:
    """The jobs as Ray tasks, on a local instance sized to this machine or a cluster."""
    try:
        import ray
    except ImportError:
        raise ExperimentError(
            "--ray needs Ray: pip install 'swarm-mj[cluster]' (or pip install ray)"
        ) from None
    if not ray.is_initialized():
        if address is None:  # a local instance sized to this machine
            ray.init(
                num_cpus=os.cpu_count(),
                include_dashboard=False,
                object_store_memory=256 * 1024**2,
                log_to_driver=False,
            )
        else:
            ray.init(address=address, log_to_driver=False)
    capacity = max(1, int(ray.cluster_resources().get("CPU", 1)))
    remote = ray.remote(_execute_spec)

    def submit(job: Job):
        return remote.options(num_cpus=job.cpus, name=job.name, max_retries=0).remote(
            job.spec(), str(root.resolve()), job.cpus
        )

    def wait_one(handles):
        (ref,), _ = ray.wait(list(handles), num_returns=1)
        try:
            return ref, ray.get(ref), None
        except ray.exceptions.RayTaskError as exc:
            return ref, None, str(exc.cause if exc.cause else exc)

    _schedule(todo, root, outcome, capacity, submit, wait_one, seed_major, fits)


def _run_pool(
    todo: list[Job], root: Path, outcome: Outcome, workers: int, seed_major, fits
) -> None:
    """The jobs in ``workers`` local processes (one core each), without Ray."""
    import concurrent.futures
    import multiprocessing

    # spawn: a fresh interpreter per worker, not a fork of one holding torch's thread pools
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(
        workers, mp_context=context, initializer=die_with_parent, initargs=(os.getpid(),)
    ) as pool:

        def submit(job: Job):
            # the root as given: the workers share this process's working folder, and a
            # relative root keeps this machine's paths out of the results
            return pool.submit(_execute_spec, job.spec(), str(root), job.cpus)

        def wait_one(handles):
            done, _ = concurrent.futures.wait(
                list(handles), return_when=concurrent.futures.FIRST_COMPLETED
            )
            future = next(iter(done))
            try:
                return future, future.result(), None
            except Exception as exc:  # noqa: BLE001 - reported, dependents blocked
                return future, None, f"{type(exc).__name__}: {exc}"

        _schedule(todo, root, outcome, workers, submit, wait_one, seed_major, fits)


def die_with_parent(parent: int) -> None:
    """Pool initializer: the worker is sent SIGTERM when the command that started it ends,
    however it ends (Linux), so a killed command does not leave its workers training on
    the jobs already handed to them."""
    import sys

    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != parent:  # the command ended before the call above took effect
        os._exit(1)


def _schedule(todo, root, outcome, capacity, submit, wait_one, seed_major, fits) -> None:
    """Submit jobs as their dependencies finish, lowest (seed, position) first, keeping no
    more CPUs in flight than ``capacity``: a pool alone would run every dependency-free job
    of every seed before the dependents of seed 0, so a cut-short sweep would hold no
    complete seed. A ready job that ``fits`` refuses is passed over for the next one, and
    is asked again whenever a core frees. ``submit(job) -> handle``; ``wait_one(handles)
    -> (handle, marker, error)`` for the first job to end."""
    index = {job.name: i for i, job in enumerate(todo)}
    waiting = {job.name: {d for d in job.deps if d in index} for job in todo}

    def key(job: Job) -> tuple[int, int]:
        return (job.seed if seed_major else 0, index[job.name])

    ready = [key(job) for job in todo if not waiting[job.name]]
    heapq.heapify(ready)
    in_flight: dict[Any, Job] = {}
    started: set[str] = set()
    used = 0
    while ready or in_flight:
        passed_over = []
        while ready and (not in_flight or used + todo[ready[0][1]].cpus <= capacity):
            item = heapq.heappop(ready)
            job = todo[item[1]]
            if not fits(job):
                passed_over.append(item)
                continue
            in_flight[submit(job)] = job
            started.add(job.name)
            used += job.cpus
            append_event(root, event="start", job=job.name)
            log.info("%s: started", job.name)
        for item in passed_over:
            heapq.heappush(ready, item)
        if not in_flight:  # every ready job is passed over: nothing will change
            break
        handle, marker, error = wait_one(in_flight)
        job = in_flight.pop(handle)
        used -= job.cpus
        if error is not None:
            outcome.failed[job.name] = error
            append_event(root, event="failed", job=job.name, error=error)
            log.error("%s: failed: %s", job.name, error)
            _block_dependents(job.name, todo, waiting, outcome)
            continue
        outcome.finish(root, job, marker)
        log.info("[%d/%d] %s: done (%s)", len(outcome.done), len(todo), job.name, _describe(marker))
        for other in todo:
            deps = waiting[other.name]
            if job.name in deps:
                deps.discard(job.name)
                if not deps:
                    heapq.heappush(ready, key(other))
    outcome.deferred += [
        job.name for job in todo if job.name not in started and job.name not in outcome.blocked
    ]


def _block_dependents(failed: str, todo: list[Job], waiting: dict[str, set], outcome) -> None:
    """Every job that needs ``failed``, directly or not, will never be ready."""
    frontier = [failed]
    while frontier:
        name = frontier.pop()
        for job in todo:
            if name in waiting[job.name] and job.name not in outcome.blocked:
                outcome.blocked.append(job.name)
                log.warning("%s: not run, a dependency failed", job.name)
                frontier.append(job.name)
