"""The peer measurement of ``python -m training.bench_train --vs-benchmarl``: BenchMARL's IPPO
on VMAS Discovery, on the CPU, with the settings matched to our trainer (issue 12).

One iteration of BenchMARL is timed by BenchMARL itself: its ``Experiment._collection_loop``
measures ``timers/collection_time`` (the collector's ``next``: VMAS steps, policy inference
and TorchRL's bookkeeping), ``timers/training_time`` (the update: the GAE pass of
``IppoConfig``'s ``process_batch``, the replay-buffer fill, every epoch's minibatches and the
collector's weight update) and ``timers/iteration_time`` (both, plus the return logging in
between) and passes them to ``Logger.log``, which we wrap to read them (with no logger
configured BenchMARL writes them nowhere). Inside those, sub-phases are read with
``time.perf_counter`` around BenchMARL's and TorchRL's own calls: the collector env's
``step_and_maybe_reset`` (VMAS physics, its TorchRL wrapper, the reward-sum transform and
resets), forward hooks on the collector's policy module (actor forward and action sampling,
counted inside ``collector.rollout`` only), ``algorithm.process_batch`` (value pass + GAE)
and ``Experiment._optimizer_loop`` (one minibatch: sample, loss, backward, grad clip, Adam).

Matched settings, by default the suite's (``--preset decisive``, the trainer's defaults
until the time-to-result change; ``bench_train`` also passes its profiled run's): 64 envs x
200 steps = 12,800 env-steps (BenchMARL "frames") per iteration, 4 epochs, minibatches of
1,600 agent samples (400 frames of 4 agents: 32 minibatches per epoch), actor and critic
[256, 256] Tanh MLPs with parameters shared across the 4 agents, continuous actions, gamma
0.99, GAE lambda 0.9, PPO clip 0.2, entropy 0, critic coefficient 1, Adam lr 1e-3 (ours;
BenchMARL's default is 5e-5) with eps 1e-5, grad-norm clip 0.5, torch threads 2, VMAS
Discovery episodes of 200 steps. The learning rate and the clip values change no timing;
they are set to ours so the run is the same job.

``measure`` needs the optional extras ``.[benchmarl]`` and ``.[bench]`` (vmas); ``available``
says whether they import. Nothing is written into the repository: BenchMARL's experiment
folder is a temporary directory, with no loggers, json, checkpoints, evaluation or rendering.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.metadata
import logging
import tempfile
import time
import warnings
from collections.abc import Iterator
from typing import Any

DEFAULT_SETTINGS: dict[str, Any] = {
    "n_agents": 4,
    "max_steps": 200,  # VMAS Discovery's episode length (BenchMARL's yaml has 100)
    "num_envs": 64,
    "rollout_steps": 200,  # frames per iteration = num_envs * rollout_steps
    "num_epochs": 4,
    "minibatch_size": 1600,  # agent samples; BenchMARL's minibatch is this / n_agents frames
    "width": 256,
    "depth": 2,
    "lr": 1e-3,
    "adam_eps": 1e-5,
    "max_grad_norm": 0.5,
    "gamma": 0.99,
    "gae_lambda": 0.9,
    "clip": 0.2,
    "ent_coeff": 0.0,
    "vf_coeff": 1.0,
    "threads": 2,  # torch.set_num_threads during the run, as our trainer's default
}
"""Our trainer's names for the matched settings; ``measure(settings=...)`` overrides them."""

PHASES = ("collection", "training", "total")
"""The phases every result reports, each as ``<phase>_s`` (mean seconds per iteration) and
``<phase>_sps`` (env-steps per second of that phase)."""

SUB_PHASES = (
    "collection_env",  # inside the collector env's step_and_maybe_reset
    "collection_policy",  # the collector's policy forward (actor + sampling), per step
    "collection_other",  # the rest of collection: TorchRL's tensordict copies and stacking
    "training_gae",  # IPPO process_batch: critic value pass + GAE, under no_grad
    "training_epochs",  # all _optimizer_loop calls: sample, loss, backward, clip, Adam
    "training_other",  # buffer fill, loss logging stack, collector weight update
    "other",  # iteration minus collection and training: BenchMARL's return logging
)


def available() -> bool:
    """Whether BenchMARL and VMAS import (the extras ``.[benchmarl]`` and ``.[bench]``)."""
    try:
        with _peer_warnings_off(True):
            import benchmarl.experiment  # noqa: F401
            import vmas  # noqa: F401
    except ImportError:
        return False
    return True


def versions() -> dict[str, str | None]:
    """The installed versions of the peer's stack."""
    out: dict[str, str | None] = {}
    for name in ("benchmarl", "torchrl", "tensordict", "vmas", "torch"):
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def resolve_settings(settings: dict[str, Any] | None = None) -> dict[str, Any]:
    """The default settings with ``settings`` over them; an unknown key or a minibatch that
    does not hold whole frames of ``n_agents`` raises ``ValueError``."""
    merged = dict(DEFAULT_SETTINGS)
    for key, value in (settings or {}).items():
        if key not in DEFAULT_SETTINGS:
            known = ", ".join(DEFAULT_SETTINGS)
            raise ValueError(f"unknown BenchMARL bench setting {key!r}; known: {known}")
        merged[key] = value
    if merged["minibatch_size"] % merged["n_agents"]:
        raise ValueError(
            f"minibatch_size {merged['minibatch_size']} is not a multiple of n_agents "
            f"{merged['n_agents']}: BenchMARL's minibatches are whole frames of all agents"
        )
    return merged


class _Clock:
    """Seconds accumulated per sub-phase within the current iteration."""

    KEYS = ("collection_rollout", "collection_env", "collection_policy", "training_gae",
            "training_epochs")  # fmt: skip

    def __init__(self) -> None:
        self.acc = dict.fromkeys(self.KEYS, 0.0)
        self.minibatches = 0
        self.in_rollout = False
        self._policy_start = 0.0

    def wrap(self, fn, key: str):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            if key == "collection_rollout":
                self.in_rollout = True
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.acc[key] += time.perf_counter() - start
                if key == "training_epochs":
                    self.minibatches += 1
                elif key == "collection_rollout":
                    self.in_rollout = False

        return timed

    def hook_policy(self, module) -> None:
        """Time the collector's policy module's forward calls made inside a rollout (the
        same module may serve the loss; those calls are not collection)."""

        def pre(_module, _args):
            if self.in_rollout:
                self._policy_start = time.perf_counter()

        def post(_module, _args, _out):
            if self.in_rollout:
                self.acc["collection_policy"] += time.perf_counter() - self._policy_start

        module.register_forward_pre_hook(pre)
        module.register_forward_hook(post)

    def take(self) -> tuple[dict[str, float], int]:
        acc, n = self.acc, self.minibatches
        self.acc, self.minibatches = dict.fromkeys(acc, 0.0), 0
        return acc, n


@contextlib.contextmanager
def _peer_warnings_off(quiet: bool) -> Iterator[None]:
    """TorchRL's deprecation notices and BenchMARL's "No episode terminated this iteration"
    (an iteration of 200 steps ends no episode of 200 steps) say nothing about the timing;
    nor does TorchRL's INFO line about its storage."""
    torchrl_log = logging.getLogger("torchrl")
    level = torchrl_log.level
    with warnings.catch_warnings():
        if quiet:
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.filterwarnings("ignore", message="No episode terminated this iteration")
            warnings.filterwarnings("ignore", message="max_n_frames and max_n_iters")
            torchrl_log.setLevel(logging.WARNING)
        try:
            yield
        finally:
            torchrl_log.setLevel(level)


@contextlib.contextmanager
def _global_rng_kept() -> Iterator[None]:
    """BenchMARL's ``seed_everything`` reseeds torch, numpy and random globally; put the
    caller's generator states back afterwards."""
    import random

    import numpy as np
    import torch

    legacy = np.random.get_state()  # noqa: NPY002 - the global state seed_everything sets
    states = torch.get_rng_state(), legacy, random.getstate()
    try:
        yield
    finally:
        torch.set_rng_state(states[0])
        np.random.set_state(states[1])  # noqa: NPY002
        random.setstate(states[2])


@contextlib.contextmanager
def _torch_threads(n: int | None) -> Iterator[None]:
    import torch

    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


@contextlib.contextmanager
def _quiet_progress_bar(quiet: bool) -> Iterator[None]:
    """BenchMARL's loop draws a tqdm bar on stderr; ``quiet`` turns it off for the run."""
    import benchmarl.experiment.experiment as bx

    original = bx.tqdm
    if quiet:
        bx.tqdm = functools.partial(original, disable=True)
    try:
        yield
    finally:
        bx.tqdm = original


def _configs(s: dict[str, Any], iterations: int, folder: str):
    """BenchMARL's own config objects for the settings ``s``."""
    import torch
    from benchmarl.algorithms import IppoConfig
    from benchmarl.environments import VmasTask
    from benchmarl.experiment import ExperimentConfig
    from benchmarl.models import MlpConfig

    frames = s["num_envs"] * s["rollout_steps"]
    exp = ExperimentConfig.get_from_yaml()
    exp.sampling_device = exp.train_device = exp.buffer_device = "cpu"
    exp.share_policy_params = True
    exp.prefer_continuous_actions = True
    exp.collect_with_grad = False
    exp.gamma = s["gamma"]
    exp.lr = s["lr"]
    exp.adam_eps = s["adam_eps"]
    exp.clip_grad_norm = True
    exp.clip_grad_val = s["max_grad_norm"]
    exp.max_n_iters, exp.max_n_frames = iterations, None
    exp.on_policy_collected_frames_per_batch = frames
    exp.on_policy_n_envs_per_worker = s["num_envs"]
    exp.on_policy_n_minibatch_iters = s["num_epochs"]
    exp.on_policy_minibatch_size = s["minibatch_size"] // s["n_agents"]  # frames
    exp.evaluation, exp.render = False, False
    exp.evaluation_episodes = 1  # BenchMARL builds its test env even without evaluation
    exp.loggers, exp.create_json = [], False
    exp.save_folder, exp.restore_file = folder, None
    exp.checkpoint_interval, exp.checkpoint_at_end = 0, False

    algo = IppoConfig.get_from_yaml()
    algo.share_param_critic = True
    algo.clip_epsilon = s["clip"]
    algo.entropy_coef = s["ent_coeff"]
    algo.critic_coef = s["vf_coeff"]
    algo.loss_critic_type = "l2"
    algo.lmbda = s["gae_lambda"]
    algo.minibatch_advantage = False

    def mlp():
        m = MlpConfig.get_from_yaml()
        m.num_cells = [s["width"]] * s["depth"]
        m.layer_class, m.activation_class = torch.nn.Linear, torch.nn.Tanh
        m.norm_class = None
        return m

    task = VmasTask.DISCOVERY.get_from_yaml()
    task.config.update({"n_agents": s["n_agents"], "max_steps": s["max_steps"]})
    return exp, algo, mlp(), mlp(), task


def _plain(config) -> dict[str, Any]:
    """A config's fields as JSON-friendly values (classes by name)."""
    out = {}
    for key, value in vars(config).items():
        if isinstance(value, type):
            value = value.__name__
        elif not isinstance(value, (int, float, str, bool, list, dict, type(None))):
            value = repr(value)
        out[key] = value
    return out


def measure(
    iterations: int = 3,
    warmup: int = 1,
    seed: int = 0,
    settings: dict[str, Any] | None = None,
    quiet: bool = True,
) -> dict[str, Any]:
    """Run BenchMARL's IPPO Experiment on VMAS Discovery for ``warmup + iterations``
    iterations and return the timings of the last ``iterations``, phase by phase. ``quiet``
    hides BenchMARL's progress bar and the peer's deprecation and no-episode warnings.

    Keys: ``collection_s``, ``training_s``, ``total_s`` (mean seconds per iteration, from
    BenchMARL's own timers) with ``collection_sps``, ``training_sps``, ``total_sps``
    (env-steps per second: frames per iteration over that time); the sub-phases of
    ``SUB_PHASES`` as ``<name>_s``; ``per_iteration`` (each measured iteration's figures);
    ``frames_per_iteration``, ``agent_samples_per_iteration``, ``minibatches_per_iteration``,
    ``iterations``, ``warmup``, ``seed``, ``torch_threads``, ``settings`` (ours, resolved),
    ``benchmarl_config`` (the experiment, algorithm, model and task configs exactly as run),
    ``versions`` and ``peer`` (a one-line description).
    """
    if iterations < 1 or warmup < 0:
        raise ValueError(f"need iterations >= 1 and warmup >= 0, got {iterations}, {warmup}")
    if not available():
        raise RuntimeError(
            "the BenchMARL peer needs BenchMARL and VMAS: pip install -e '.[benchmarl,bench]'"
        )
    import torch

    with _peer_warnings_off(quiet):
        from benchmarl.experiment import Experiment

    s = resolve_settings(settings)
    frames = s["num_envs"] * s["rollout_steps"]
    clock = _Clock()
    rows: list[dict[str, float]] = []

    with (
        tempfile.TemporaryDirectory(prefix="bench_benchmarl_") as folder,
        _torch_threads(s["threads"]),
        _quiet_progress_bar(quiet),
        _peer_warnings_off(quiet),
        _global_rng_kept(),
    ):
        exp_cfg, algo_cfg, actor_cfg, critic_cfg, task = _configs(s, warmup + iterations, folder)
        experiment = Experiment(
            task=task,
            algorithm_config=algo_cfg,
            model_config=actor_cfg,
            critic_model_config=critic_cfg,
            seed=seed,
            config=exp_cfg,
        )
        threads = torch.get_num_threads()
        collector = experiment.collector
        collector.rollout = clock.wrap(collector.rollout, "collection_rollout")
        env = collector.env
        env.step_and_maybe_reset = clock.wrap(env.step_and_maybe_reset, "collection_env")
        policy = collector._wrapped_policy
        if not isinstance(policy, torch.nn.Module):
            raise RuntimeError(f"the collector's policy is a {type(policy).__name__}")
        clock.hook_policy(policy)
        algorithm = experiment.algorithm
        algorithm.process_batch = clock.wrap(algorithm.process_batch, "training_gae")
        experiment._optimizer_loop = clock.wrap(experiment._optimizer_loop, "training_epochs")
        log = experiment.logger.log

        def read_timers(dict_to_log: dict, step: int | None = None):
            if "timers/iteration_time" in dict_to_log:
                acc, n_minibatches = clock.take()
                coll = float(dict_to_log["timers/collection_time"])
                train = float(dict_to_log["timers/training_time"])
                total = float(dict_to_log["timers/iteration_time"])
                rows.append(
                    {
                        "collection_s": coll,
                        "training_s": train,
                        "total_s": total,
                        "collection_env_s": acc["collection_env"],
                        "collection_policy_s": acc["collection_policy"],
                        "collection_other_s": (
                            coll - acc["collection_env"] - acc["collection_policy"]
                        ),
                        "training_gae_s": acc["training_gae"],
                        "training_epochs_s": acc["training_epochs"],
                        "training_other_s": train - acc["training_gae"] - acc["training_epochs"],
                        "other_s": total - coll - train,
                        "frames": float(dict_to_log["counters/current_frames"]),
                        "minibatches": float(n_minibatches),
                    }
                )
            return log(dict_to_log, step=step)

        experiment.logger.log = read_timers
        benchmarl_config = {
            "experiment": _plain(exp_cfg),
            "algorithm": {"name": "IppoConfig", **_plain(algo_cfg)},
            "model": _plain(actor_cfg),
            "critic_model": _plain(critic_cfg),
            "task": {"name": "vmas/discovery", **dict(task.config)},
            "continuous_actions": experiment.continuous_actions,
        }
        benchmarl_config["experiment"]["save_folder"] = "<temporary directory>"
        experiment.run()  # closes the experiment (collector and envs) at its end

    if len(rows) != warmup + iterations:
        raise RuntimeError(f"BenchMARL logged {len(rows)} iterations, not {warmup + iterations}")
    measured = rows[warmup:]
    for row in measured:
        if row["frames"] != frames:
            raise RuntimeError(f"BenchMARL collected {row['frames']:.0f} frames, not {frames}")
    keys = [k for k in measured[0] if k.endswith("_s")]
    mean = {k: sum(r[k] for r in measured) / len(measured) for k in keys}
    result: dict[str, Any] = {
        "peer": (
            f"BenchMARL {versions()['benchmarl']} IPPO on VMAS Discovery, CPU, "
            f"{s['num_envs']} envs x {s['rollout_steps']} steps, {s['n_agents']} agents"
        ),
        **mean,
        **{f"{p}_sps": frames / mean[f"{p}_s"] for p in PHASES},
        "frames_per_iteration": frames,
        "agent_samples_per_iteration": frames * s["n_agents"],
        "minibatches_per_iteration": int(measured[0]["minibatches"]),
        "iterations": iterations,
        "warmup": warmup,
        "seed": seed,
        "torch_threads": threads,
        "per_iteration": measured,
        "settings": s,
        "benchmarl_config": benchmarl_config,
        "versions": versions(),
    }
    return result


def format_result(result: dict[str, Any]) -> str:
    """A short phase-by-phase table of one ``measure`` result."""
    frames = result["frames_per_iteration"]
    lines = [result["peer"], f"{'phase':<20} {'s/iter':>8} {'env-steps/s':>12}"]
    for name in (*PHASES[:2], *SUB_PHASES, PHASES[2]):
        sec = result[f"{name}_s"]
        sps = f"{frames / sec:>12,.0f}" if sec > 0 else f"{'-':>12}"
        lines.append(f"{name:<20} {sec:>8.3f} {sps}")
    return "\n".join(lines)


if __name__ == "__main__":
    import json
    import sys

    out = measure()
    print(format_result(out))
    if "--json" in sys.argv[1:]:
        print(json.dumps(out, indent=2, default=str))
