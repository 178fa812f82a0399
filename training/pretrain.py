"""Reward-free pre-training of the PISA set autoencoder, then OOD calibration.

Two data sources, neither using a reward:

- ``uniform``: every observation dimension drawn uniformly within the env's real bounds
  (``env.obs_bounds``: positions inside the arena, speeds within the robot's range, lidar in
  [0, range], the task slot within its bounds), not N(0, 1) as the TAC code did;
- ``rollout``: observations from uniform-random-policy rollouts in the MuJoCo env. A set of
  size k is k agents of one world at one step, a random subset when the world has more.

After training, the OOD threshold (mean + 3 std of the per-set error) is calibrated on
held-out sets of the *training* source and the metrics JSON reports the flag rate on both
sources: a threshold only judges data like its calibration data, so detect with a codec
calibrated on the source that resembles deployment (``rollout`` for policy training).

Held-out rollout sets come from worlds never used for training. Metrics (``NAME.json`` next
to the checkpoint): size accuracy, R^2 per observation field group, flag rates per set size
(in and outside the training list) and with one element replaced by N(0, 1) noise.

Run: ``swarm-mj pretrain --task discovery --set-sizes 1,2,3 --data rollout --out X.pt`` or
``python -c 'from training.pretrain import main; main([...])'``.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from swarm_mj import flags
from swarm_mj.comms.pisa import SetAutoencoder
from swarm_mj.config import check_fields
from swarm_mj.errors import EXIT_USER_ERROR, UserError
from swarm_mj.outputs import atomic_write, check_new, check_writable, hold

DATA_SOURCES = ("uniform", "rollout")
MESSAGE_LAYOUTS = ("auto", "team")
EnvFactory = Callable[..., Any]
"""``factory(task, num_envs=, n_agents=, seed=) -> env``; defaults to ``swarm_mj.make_env``."""

Sampler = Callable[[int, torch.Generator], tuple[torch.Tensor, torch.Tensor]]
"""``sampler(num_sets, generator) -> (x [S, N, D] raw, mask [S, N])``."""


class PretrainError(UserError):
    """A setting the user can fix (unknown task, impossible set sizes, ...)."""


@dataclass(frozen=True)
class PretrainConfig:
    """One pre-training run; saved into the checkpoint metadata and the metrics JSON."""

    task: str = "discovery"
    """Task whose observation layout and bounds the codec learns."""
    robot: str = "disc"
    """Robot model (built-in name or MJCF path): a codec is pre-trained per robot model."""
    set_sizes: tuple[int, ...] = ()
    """Set sizes to train on, each batch drawing uniformly from them; () = 1..n_agents."""
    latent: int = 72
    """Latent size (72 = 18 x 4 in the paper)."""
    iters: int = 15000
    """Adam steps."""
    batch: int = 256
    """Sets per step."""
    data: str = "uniform"
    """Training source: 'uniform' (within obs bounds) or 'rollout' (random policy)."""
    seed: int = 0
    """Seeds weights, batches, held-out sets and env rollouts."""
    out: str = ""
    """Checkpoint path; '' = logs/pisa/{task}-{data}-s{seed}.pt. Metrics go to .json beside."""
    n_agents: int | None = None
    """Agents per rollout world; None = max(set_sizes), or 4 when set_sizes is empty."""
    lr: float = 1e-3
    """Adam learning rate."""
    max_set_size: int = 32
    """Largest set the codec can hold (policies may later use more agents than trained on)."""
    threads: int = 1
    """torch CPU threads."""
    rollout_envs: int = 32
    """Worlds simulated in parallel for rollout data; a quarter are held out."""
    rollout_steps: int = 500
    """Random-policy steps per world."""
    heldout_sets: int = 4096
    """Sets in each held-out split (calibration, evaluation, each OOD probe)."""
    eval_every: int = 500
    """Steps between held-out loss updates on the progress bar."""
    messages: str = "auto"
    """Set elements: 'auto' (a mixed team's messages, one element layout for every kind:
    shared fields and kind features; a one-kind team's observations) or 'team' (messages
    even for one kind: a codec that a mixed team's sets can be checked against)."""

    def __post_init__(self):
        check_fields(self)  # the types of the scalar fields; the ranges follow
        if self.data not in DATA_SOURCES:
            raise PretrainError(f"data must be one of {DATA_SOURCES}, got {self.data!r}")
        if self.messages not in MESSAGE_LAYOUTS:
            raise PretrainError(f"messages must be one of {MESSAGE_LAYOUTS}, got {self.messages!r}")
        sizes = self.resolved_set_sizes
        if min(sizes) < 1:
            raise PretrainError(f"set sizes must be positive ints, got {list(self.set_sizes)}")
        if min(sizes) < 1 or max(sizes) > self.max_set_size:
            raise PretrainError(
                f"set sizes {list(sizes)} must lie in 1..max_set_size={self.max_set_size}"
            )
        if max(sizes) > self.resolved_n_agents:
            raise PretrainError(
                f"set sizes {list(sizes)} exceed n_agents={self.resolved_n_agents}: a set "
                "is drawn from the agents of one world"
            )
        for name in ("latent", "iters", "batch", "threads", "rollout_steps", "eval_every"):
            if getattr(self, name) < 1:
                raise PretrainError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.heldout_sets < 2 or self.rollout_envs < 2:
            raise PretrainError("heldout_sets and rollout_envs must be >= 2")
        if self.seed < 0:
            raise PretrainError(f"seed must be >= 0, got {self.seed}")
        if not self.lr > 0:
            raise PretrainError(f"lr must be > 0, got {self.lr}")

    @property
    def resolved_n_agents(self) -> int:
        if self.n_agents is not None:
            return self.n_agents
        return max(self.set_sizes) if self.set_sizes else 4

    @property
    def resolved_set_sizes(self) -> tuple[int, ...]:
        if self.set_sizes:
            return tuple(sorted(set(self.set_sizes)))
        return tuple(range(1, (self.n_agents or 4) + 1))

    @property
    def out_path(self) -> Path:
        return Path(self.out or f"logs/pisa/{self.task}-{self.data}-s{self.seed}.pt")

    @property
    def probe_sizes(self) -> tuple[int, ...]:
        """Sizes outside the training list that the OOD report probes: every missing size
        below the largest trained one plus the next two above it."""
        top = max(self.resolved_set_sizes)
        extra = range(1, min(top + 2, self.max_set_size) + 1)
        return tuple(k for k in extra if k not in self.resolved_set_sizes)


# --------------------------------------------------------------------------- data sources
def uniform_sampler(low: np.ndarray, high: np.ndarray, set_sizes: Sequence[int]) -> Sampler:
    """Sets whose elements are uniform within ``[low, high]`` per dimension."""
    low_t = torch.as_tensor(np.asarray(low, dtype=np.float32))
    span = torch.as_tensor(np.asarray(high, dtype=np.float32)) - low_t
    if low_t.ndim != 1 or span.shape != low_t.shape or (span < 0).any():
        raise PretrainError("obs bounds must be two [obs_dim] arrays with low <= high")
    sizes = torch.as_tensor(list(set_sizes))
    n_slots = int(sizes.max())

    def sample(num_sets: int, generator: torch.Generator):
        u = torch.rand((num_sets, n_slots, low_t.shape[0]), generator=generator)
        return low_t + span * u, _size_mask(sizes, num_sets, n_slots, generator)

    return sample


def rollout_sampler(frames: torch.Tensor, set_sizes: Sequence[int]) -> Sampler:
    """Sets of k agents of one world at one step, from ``frames [F, n_agents, D]``."""
    sizes = torch.as_tensor(list(set_sizes))
    n_slots = int(sizes.max())
    n_frames, n_agents = frames.shape[:2]
    if n_slots > n_agents:
        raise PretrainError(f"set size {n_slots} needs worlds of >= {n_slots} agents")

    def sample(num_sets: int, generator: torch.Generator):
        frame = torch.randint(n_frames, (num_sets,), generator=generator)
        agents = torch.rand((num_sets, n_agents), generator=generator).argsort(dim=1)
        x = frames[frame.unsqueeze(1), agents[:, :n_slots]]
        return x, _size_mask(sizes, num_sets, n_slots, generator)

    return sample


def _size_mask(sizes: torch.Tensor, num_sets: int, n_slots: int, generator) -> torch.Tensor:
    size = sizes[torch.randint(len(sizes), (num_sets,), generator=generator)]
    return torch.arange(n_slots).unsqueeze(0) < size.unsqueeze(1)


def collect_rollouts(env, steps: int, seed: int, messages: bool = False) -> np.ndarray:
    """Observations ``[num_envs, steps + 1, n_agents, D]`` of a uniform random policy, or
    with ``messages`` the robots' messages (``env.messages``: any team, mixed or not)."""
    if messages or getattr(env, "mixed", False):
        return _team_rollouts(env, steps, seed)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    obs = np.asarray(obs, dtype=np.float32)
    low = np.asarray(env.action_space.low, dtype=np.float32)
    high = np.asarray(env.action_space.high, dtype=np.float32)
    frames = [obs.copy()]
    for _ in range(steps):
        actions = rng.uniform(low, high, size=obs.shape[:2] + low.shape).astype(np.float32)
        obs, *_ = env.step(actions)
        frames.append(np.array(obs, dtype=np.float32, copy=True))
    return np.stack(frames, axis=1)


def _team_rollouts(env, steps: int, seed: int) -> np.ndarray:
    """``collect_rollouts`` in the message layout: per-group random actions (each kind its
    own action space), every frame as ``env.messages``."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    frames = [env.messages(obs)]
    spaces = env.group_action_spaces
    for _ in range(steps):
        actions = {
            g: rng.uniform(
                spaces[g].low, spaces[g].high, size=(env.num_envs, len(idx), *spaces[g].shape)
            ).astype(np.float32)
            for g, idx in env.groups.items()
        }
        obs, *_ = env.step(actions if env.mixed else actions[env.robot.name])
        frames.append(env.messages(obs))
    return np.stack(frames, axis=1)


def default_env_factory(task: str, num_envs: int, n_agents: int, seed: int, robot: str = "disc"):
    from swarm_mj import make_env

    return make_env(task, num_envs=num_envs, n_agents=n_agents, seed=seed, robot=robot)


def _make_env(factory: EnvFactory, task: str, num_envs: int, n_agents: int, seed: int):
    try:
        return factory(task, num_envs=num_envs, n_agents=n_agents, seed=seed)
    except (ValueError, KeyError, TypeError) as exc:
        raise PretrainError(f"cannot build the {task!r} env with {n_agents} agents: {exc}") from exc


def _close(env) -> None:
    close = getattr(env, "close", None)
    if callable(close):
        close()


# ------------------------------------------------------------------------------- metrics
def field_r2(
    x_hat: torch.Tensor, x: torch.Tensor, mask: torch.Tensor, obs_fields: Mapping[str, slice]
) -> dict[str, float]:
    """R^2 per field group over present elements, in normalised units.

    R^2 = 1 - SSE / SST with SST around the held-out mean of each dimension. A group with no
    variance in the held-out sets (SST = 0, e.g. Discovery's all-zero task slot) reports
    1 - MSE instead: its error measured against unit variance, the scale such constant
    dimensions keep after normalisation, so a perfect reconstruction reads 1.
    """
    present = mask.reshape(-1)
    xh, xt = x_hat.reshape(-1, x.shape[-1])[present], x.reshape(-1, x.shape[-1])[present]
    out = {}
    for name, cols in obs_fields.items():
        err = ((xh[:, cols] - xt[:, cols]) ** 2).double()
        target = xt[:, cols].double()
        sst = ((target - target.mean(dim=0)) ** 2).sum()
        sse = err.sum()
        if sst <= 1e-12 * err.numel():
            out[name] = float(1.0 - err.mean())
        else:
            out[name] = float(1.0 - sse / sst)
    return out


@torch.no_grad()
def evaluate(model: SetAutoencoder, x, mask, obs_fields: Mapping[str, slice]) -> dict[str, Any]:
    """Held-out loss, MSE, size accuracy and per-field R^2 of ``model`` on sets ``x, mask``."""
    parts = model.reconstruction_parts(x, mask)
    return {
        "loss": float(parts["error"].mean()),
        "mse": float(parts["mse"].mean()),
        "size_ce": float(parts["size_ce"].mean()),
        "size_accuracy": float(parts["size_correct"].float().mean()),
        "r2": field_r2(parts["x_hat_sorted"], parts["x_sorted"], parts["mask_sorted"], obs_fields),
    }


def with_noise_element(x: torch.Tensor, mask: torch.Tensor, generator: torch.Generator):
    """Copy of the sets with one present element replaced by N(0, 1) noise (raw units)."""
    x = x.clone()
    weights = mask.float() + 1e-12  # pick a present element uniformly
    slot = torch.multinomial(weights, 1, generator=generator).squeeze(1)
    rows = torch.arange(x.shape[0])
    x[rows, slot] = torch.randn((x.shape[0], x.shape[2]), generator=generator)
    return x, mask


@torch.no_grad()
def flag_rates(
    model: SetAutoencoder, samplers: Mapping[int, Sampler], noise_size: int, n: int, seed: int
) -> dict[str, float]:
    """OOD flag rate per set size (``size_K``) and with a noise element (``noise``)."""
    generator = torch.Generator().manual_seed(seed)
    rates = {}
    for k, sampler in sorted(samplers.items()):
        x, mask = sampler(n, generator)
        rates[f"size_{k}"] = float(model.is_ood(x, mask).float().mean())
        if k == noise_size:
            noisy = with_noise_element(x, mask, generator)
            rates["noise"] = float(model.is_ood(*noisy).float().mean())
    return rates


# ------------------------------------------------------------------------------ training
def _child_seeds(seed: int, count: int) -> list[int]:
    return [int(s) for s in np.random.SeedSequence(seed).generate_state(count)]


def train(
    model: SetAutoencoder,
    sampler: Sampler,
    iters: int,
    batch: int,
    lr: float,
    generator: torch.Generator,
    monitor: tuple[torch.Tensor, torch.Tensor] | None = None,
    eval_every: int = 500,
    progress: bool = True,
) -> list[dict[str, float]]:
    """Adam on the mean per-set error; returns the held-out loss history."""
    params = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.Adam(params, lr=lr, fused=True)  # fused: ~15% faster on CPU
    history, running, heldout = [], math.nan, math.nan
    bar = tqdm(range(iters), disable=not progress, desc="pretrain", leave=True)
    for step in bar:
        x, mask = sampler(batch, generator)
        loss = model.reconstruction_error(x, mask).mean()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        last = step == iters - 1
        value = float(loss.detach())
        running = value if math.isnan(running) else 0.98 * running + 0.02 * value
        if monitor is not None and ((step + 1) % eval_every == 0 or last):
            with torch.no_grad():
                heldout = float(model.reconstruction_error(*monitor).mean())
            history.append({"step": step + 1, "loss": running, "heldout": heldout})
        if step % 50 == 0 or last:
            bar.set_postfix(loss=f"{running:.2e}", heldout=f"{heldout:.2e}", refresh=False)
    bar.close()
    return history


def pretrain(
    config: PretrainConfig, env_factory: EnvFactory | None = None, progress: bool = True
) -> tuple[SetAutoencoder, dict[str, Any]]:
    """Train, calibrate and save a codec; returns it with its held-out metrics.

    The checkpoint and its metrics JSON are checked writable before any work, and held by
    this process (a second pre-training into the same file is refused) until written."""
    out = config.out_path
    if out.suffix == ".json":  # its metrics would overwrite it
        raise PretrainError(f"--out {out}: the codec file cannot end in .json; use FILE.pt")
    check_writable(out.with_suffix(".json"), what="metrics file")
    with hold(out, what="codec file"):
        return _pretrain(config, env_factory, progress)


def _pretrain(
    config: PretrainConfig, env_factory: EnvFactory | None, progress: bool
) -> tuple[SetAutoencoder, dict[str, Any]]:
    factory = env_factory or functools.partial(default_env_factory, robot=config.robot)
    torch.set_num_threads(config.threads)
    sizes, n_agents = config.resolved_set_sizes, config.resolved_n_agents
    seeds = dict(
        zip(
            ["weights", "batches", "rollout", "probe_env", "eval", "norm"],
            _child_seeds(config.seed, 6),
            strict=True,
        )
    )

    # Rollout pool: collected whatever the training source, so both can be reported.
    env = _make_env(factory, config.task, config.rollout_envs, n_agents, seeds["rollout"])
    # a mixed team's sets hold messages, one layout for every kind (or any team's: 'team')
    team_layout = getattr(env, "mixed", False) or config.messages == "team"
    bounds = env.message_bounds if team_layout else env.obs_bounds
    low, high = (np.asarray(b, dtype=np.float32) for b in bounds)
    obs_fields = dict(env.message_fields if team_layout else env.obs_fields)
    robot = getattr(getattr(env, "config", None), "robot", None)
    t0 = time.perf_counter()
    worlds = torch.from_numpy(
        collect_rollouts(env, config.rollout_steps, seeds["rollout"], messages=team_layout)
    )
    rollout_s = time.perf_counter() - t0
    _close(env)
    obs_dim = worlds.shape[-1]
    if low.shape != (obs_dim,) or high.shape != (obs_dim,):
        raise PretrainError(f"env.obs_bounds do not match the {obs_dim}-dim observations")
    n_held = max(1, config.rollout_envs // 4)  # held-out worlds, never trained on
    train_frames = worlds[:-n_held].reshape(-1, n_agents, obs_dim)
    held_frames = worlds[-n_held:].reshape(-1, n_agents, obs_dim)

    # larger probe teams: more copies of one robot (a mixed team has its own count)
    big_sizes = [k for k in config.probe_sizes if k > n_agents and not getattr(env, "mixed", 0)]
    probe_frames = None
    if big_sizes:
        probe_env = _make_env(factory, config.task, n_held, max(big_sizes), seeds["probe_env"])
        probe = collect_rollouts(
            probe_env, config.rollout_steps, seeds["probe_env"], messages=team_layout
        )
        _close(probe_env)
        probe_frames = torch.from_numpy(probe).reshape(-1, max(big_sizes), obs_dim)

    def source_sampler(source: str, set_sizes, held: bool) -> Sampler:
        if source == "uniform":
            return uniform_sampler(low, high, set_sizes)
        if max(set_sizes) > n_agents:
            return rollout_sampler(probe_frames, set_sizes)
        return rollout_sampler(held_frames if held else train_frames, set_sizes)

    model = SetAutoencoder(obs_dim, config.latent, config.max_set_size, seed=seeds["weights"])
    norm_gen = torch.Generator().manual_seed(seeds["norm"])
    norm_x, norm_mask = source_sampler(config.data, sizes, held=False)(65536, norm_gen)
    model.fit_normalisation(norm_x[norm_mask])

    eval_gen = torch.Generator().manual_seed(seeds["eval"])
    held_sampler = source_sampler(config.data, sizes, held=True)
    calibration = held_sampler(config.heldout_sets, eval_gen)
    evaluation = held_sampler(config.heldout_sets, eval_gen)
    monitor = (evaluation[0][:1024], evaluation[1][:1024])

    t0, c0 = time.perf_counter(), time.process_time()
    history = train(
        model,
        source_sampler(config.data, sizes, held=False),
        config.iters,
        config.batch,
        config.lr,
        torch.Generator().manual_seed(seeds["batches"]),
        monitor=monitor,
        eval_every=config.eval_every,
        progress=progress,
    )
    train_s, train_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    model.eval()
    error_mean, error_std = model.calibrate(*calibration)
    model.fit_latent_normalisation(*calibration)

    ood = {}
    for i, source in enumerate(DATA_SOURCES):
        probes = [k for k in config.probe_sizes if k <= n_agents or probe_frames is not None]
        samplers = {k: source_sampler(source, [k], held=True) for k in sizes + tuple(probes)}
        rates = flag_rates(model, samplers, max(sizes), config.heldout_sets, seeds["eval"] + i)
        in_dist = source_sampler(source, sizes, held=True)(config.heldout_sets, eval_gen)
        rates["in_distribution"] = float(model.is_ood(*in_dist).float().mean())
        ood[source] = rates

    metrics = {
        "config": asdict(config),
        "set_sizes": list(sizes),
        "n_agents": n_agents,
        "heldout": evaluate(model, *evaluation, obs_fields),
        "heldout_other_source": {
            other: evaluate(
                model,
                *source_sampler(other, sizes, held=True)(config.heldout_sets, eval_gen),
                obs_fields,
            )
            for other in DATA_SOURCES
            if other != config.data
        },
        "ood": {
            "calibrated_on": config.data,
            "threshold": model.ood_threshold,
            "error_mean": error_mean,
            "error_std": error_std,
            "sigmas": model.ood_sigmas,
            "flag_rate": ood,
            "noise": f"one element of a size-{max(sizes)} set replaced by N(0, 1) raw values",
        },
        "history": history,
        "timing": {
            "train_s": train_s,
            "train_cpu_s": train_cpu_s,
            "iters_per_s": config.iters / train_s,
            "rollout_collect_s": rollout_s,
            "threads": torch.get_num_threads(),
            "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
            "cpus": os.cpu_count(),
            "torch": torch.__version__,
        },
    }
    model.metadata = {
        "task": config.task,
        "obs_fields": obs_fields,
        "set_sizes": list(sizes),
        "n_agents": n_agents,
        "data": config.data,
        "robot": None if robot is None else str(robot),
        "messages": "team" if team_layout else "obs",
        "kinds": _kinds(env) if team_layout else None,
        "seed": config.seed,
        "config": asdict(config),
    }
    out = config.out_path
    model.save(out)
    text = json.dumps({"checkpoint": str(out), **metrics}, indent=2) + "\n"
    atomic_write(out.with_suffix(".json"), lambda tmp: tmp.write_text(text))
    return model, metrics


def _kinds(env) -> dict[str, list[float]]:
    """The kinds a team-layout codec saw: group -> its kind features."""
    return {g: env.kind_features[idx[0]].tolist() for g, idx in env.groups.items()}


# ----------------------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="swarm-mj pretrain",
        description="Reward-free pre-training of the PISA set autoencoder (the comms codec).",
    )
    # the same names as TrainConfig where the meaning is the same (--latent-dim), with the
    # short names the README has always used
    flags.add_config_flags(
        p,
        PretrainConfig,
        title="config (PretrainConfig fields)",
        aliases={"latent": ["--latent-dim"]},
        choices={"data": DATA_SOURCES},
        metavars={"out": "FILE.pt"},
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="overwrite an existing --out file and the metrics .json beside it",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def main(argv: Sequence[str] | None = None, env_factory: EnvFactory | None = None) -> int:
    """CLI entry point: train, save, print a summary, return 0 (call ``pretrain`` for the
    metrics). Bad settings exit with status 2 and a one-line message."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config = PretrainConfig(**flags.given_fields(args, PretrainConfig))
        # both files it writes, before the work: the metrics .json may be another file's
        check_new(config.out_path, force=args.force, what="codec file")
        check_new(config.out_path.with_suffix(".json"), force=args.force, what="metrics file")
        _, metrics = pretrain(config, env_factory=env_factory, progress=not args.no_progress)
    except UserError as exc:
        print(f"swarm-mj pretrain: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_USER_ERROR) from None
    heldout, ood = metrics["heldout"], metrics["ood"]
    summary = {
        "checkpoint": str(config.out_path),
        "train_s": round(metrics["timing"]["train_s"], 1),
        "size_accuracy": heldout["size_accuracy"],
        "r2": {k: round(v, 5) for k, v in heldout["r2"].items()},
        "ood_threshold": ood["threshold"],
        "flag_rate": ood["flag_rate"],
    }
    print(json.dumps(summary, indent=2), file=sys.stdout)
    return 0
