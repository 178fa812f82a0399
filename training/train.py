"""Headless IPPO training with three communication variants (``swarm-mj train``).

The trainer (``train``) reads top to bottom like CleanRL's: build env, comms and networks;
then per iteration reset, collect a rollout, compute GAE, run the PPO epochs, adapt the KL
coefficient, log, evaluate, checkpoint. The pieces tests call live in ``training.ippo``.

Reproducibility and --resume: every random draw comes from objects seeded by ``seed``
(network init, one torch.Generator for actions and message dropout, one numpy Generator for
minibatch order) and each iteration's rollout starts from ``env.reset`` seeded by
(seed, iteration). Iterations therefore never inherit env state, so a checkpoint of the
networks, optimiser, KL coefficient and the two generator states is all a bit-identical
resume needs; no simulator state is saved.

Run folder: config.json (train + env config), metrics.jsonl (one line per iteration),
eval.jsonl (one line per evaluation), checkpoint.pt (the latest, written atomically), and
codec.pt when ``--comms specific`` trains its encoder here.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from training.config import ConfigError, TrainConfig, add_config_arguments, config_overrides
from training.evaluate import TRAINED_LINKS, EpisodeSink, run_episodes, summary
from training.ippo import (
    ActorCritic,
    CategoricalHead,
    GaussianHead,
    RolloutStorage,
    ppo_loss,
    update_kl_coeff,
)

CHECKPOINT = "checkpoint.pt"
CHECKPOINT_FORMAT = "swarm_mj.ippo/1"
RESUMABLE = ("steps", "checkpoint_every", "eval_every", "eval_episodes", "eval_seed")
"""Fields --resume may change: they decide how long and how often, not what is learnt."""
LATENT_STATS_SETS = 16384
"""At most this many rollout sets (evenly strided) fit a task-specific codec's latent
statistics when it is saved."""


class UsageError(Exception):
    """A bad input the user can fix; the CLI prints it as one line and exits with 2."""


# ---------------------------------------------------------------------- seeds
def _seed(seed: int, *stream: int) -> int:
    """An independent 32-bit seed for one named stream of a run."""
    return int(np.random.SeedSequence([seed, *stream]).generate_state(1)[0])


STREAM_ACTIONS, STREAM_MINIBATCH, STREAM_RESET = 1, 2, 3


# ---------------------------------------------------------------------- env
def default_make_env(
    cfg: TrainConfig,
    num_envs: int,
    seed: int,
    n_agents: int | None = None,
    *,
    nthread: int | None = None,
):
    """The real batched MuJoCo env for ``cfg``; ``nthread`` physics threads (None: every
    core), so that parallel jobs need not oversubscribe the cores."""
    import swarm_mj

    return swarm_mj.make_env(
        cfg.task,
        num_envs=num_envs,
        n_agents=n_agents or cfg.n_agents,
        robot=cfg.robot,
        seed=seed,
        discrete_actions=cfg.discrete_actions,
        max_steps=cfg.max_steps,
        nthread=None if nthread is None else min(nthread, num_envs),
    )


def _build_env(
    make_env: Callable, cfg: TrainConfig, num_envs: int, seed: int, n_agents: int | None = None
):
    try:
        return make_env(cfg, num_envs, seed, n_agents)
    except (ValueError, KeyError, TypeError, FileNotFoundError) as exc:
        raise UsageError(f"cannot build the {cfg.task!r} env: {exc}") from exc


def _head_for(env) -> GaussianHead | CategoricalHead:
    space = env.action_space
    if hasattr(space, "n"):
        return CategoricalHead(int(space.n))
    return GaussianHead(int(np.prod(space.shape)), space.low, space.high)


# ---------------------------------------------------------------------- comms
def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


class Comms:
    """The latent half of the policy input, one of three variants.

    none: zeros of ``latent_dim``. Frozen (agnostic, or specific with --codec): the loaded
    encoder runs once per rollout step in inference mode and its latents are stored.
    Trained (specific without --codec): a fresh encoder whose raw sets are stored and
    re-encoded with gradients in every minibatch, so the whole PPO loss (policy and value)
    shapes it.
    """

    def __init__(self, cfg: TrainConfig, codec=None, build_sets=None):
        self.kind, self.codec, self._build_sets = cfg.comms, codec, build_sets
        self.trained = cfg.trains_codec
        self.latent_dim = codec.latent_dim if codec is not None else cfg.latent_dim
        self.comm_range, self.dropout = cfg.comm_range, cfg.comm_dropout
        # an encoder trained end to end learns its own output scale; a frozen one is scaled
        self.standardise = cfg.standardise_latent and not self.trained
        if codec is not None and not self.trained:
            codec.eval()
            codec.requires_grad_(False)

    @classmethod
    def build(
        cls,
        cfg: TrainConfig,
        obs_dim: int,
        n_agents: int,
        obs_fields=None,
        codec_state: dict | None = None,
    ) -> Comms:
        if cfg.comms == "none":
            return cls(cfg)
        from swarm_mj.comms import SetAutoencoder, build_sets

        if cfg.trains_codec:
            codec = SetAutoencoder(
                obs_dim, latent_dim=cfg.latent_dim, max_set_size=cfg.max_set_size, seed=cfg.seed
            )
            if codec_state is not None:
                codec.load_state_dict(codec_state)
        else:
            try:
                codec = SetAutoencoder.load(cfg.codec)
                codec.check_obs_dim(obs_dim, obs_fields)
            except (FileNotFoundError, ValueError) as exc:
                raise UsageError(str(exc)) from exc
        if n_agents > codec.max_set_size:
            raise UsageError(
                f"{n_agents} agents make sets larger than the codec's "
                f"max_set_size={codec.max_set_size}"
            )
        return cls(cfg, codec, build_sets)

    def parameters(self) -> list[torch.nn.Parameter]:
        if not self.trained:
            return []
        return [p for p in self.codec.parameters() if p.requires_grad]

    def sets(
        self, obs: torch.Tensor, positions: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Each agent's received set ``x [B*N, N, D]``, ``mask [B*N, N]``."""
        return self._build_sets(
            obs, positions, comm_range=self.comm_range, dropout=self.dropout, generator=generator
        )

    def latents(self, obs: torch.Tensor, positions: torch.Tensor, generator: torch.Generator):
        """``(latents [B*N, L], sets or None)`` without gradients, for rollouts and eval."""
        if self.codec is None:
            return torch.zeros(obs.shape[0] * obs.shape[1], self.latent_dim), None
        x, mask = self.sets(obs, positions, generator)
        with torch.no_grad():
            return self.encode(x, mask), (x, mask)

    def encode(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The policy's latents of sets ``x``, ``mask`` (with gradients if the codec trains)."""
        return self.codec.encode(x, mask, standardise=self.standardise)

    def metrics(self, x: torch.Tensor, mask: torch.Tensor) -> dict[str, float]:
        """Reconstruction error and OOD flag rate of a pre-trained codec on rollout sets.

        Only a codec pre-trained as an autoencoder has a meaningful decoder; a task-specific
        encoder's decoder was never trained, so it reports nothing.
        """
        if self.kind != "agnostic":
            return {}
        with torch.no_grad():
            parts = self.codec.reconstruction_parts(x, mask)
        error = parts["error"]
        out = {
            "codec/recon_error": float(error.mean()),
            # the error's two terms: element MSE (normalised units) and set-size cross-entropy
            "codec/recon_mse": float(parts["mse"].mean()),
            "codec/recon_size_ce": float(parts["size_ce"].mean()),
        }
        threshold = self.codec.ood_threshold
        if threshold is not None:
            out["codec/ood_rate"] = float((error > threshold).float().mean())
        return out


class Policy:
    """Networks + comms + action head: observations of all worlds and agents -> actions."""

    def __init__(self, agent: ActorCritic, comms: Comms, head, n_agents: int, agent_id: bool):
        self.agent, self.comms, self.head = agent, comms, head
        self.n_agents, self.agent_id = n_agents, agent_id

    def inputs(
        self, latents: torch.Tensor, obs: torch.Tensor, rows: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``[latent, own obs(, one-hot id)]`` per row; sample row k (``rows``, default
        0..M-1, of a [..., B, N] flattening) is agent k % N."""
        parts = [latents, obs]
        if self.agent_id:
            rows = torch.arange(obs.shape[0]) if rows is None else rows
            ids = rows % self.n_agents
            parts.append(torch.nn.functional.one_hot(ids, self.n_agents).to(obs.dtype))
        return torch.cat(parts, dim=-1)

    @torch.no_grad()
    def observe(
        self,
        obs: np.ndarray,
        positions: np.ndarray,
        generator: torch.Generator,
        details: dict | None = None,
    ) -> torch.Tensor:
        """Policy inputs ``[B*N, in_dim]`` of every agent of every world."""
        obs_t = torch.from_numpy(np.asarray(obs, dtype=np.float32))
        pos_t = torch.from_numpy(np.asarray(positions, dtype=np.float32))
        B, N, D = obs_t.shape
        latents, sets = self.comms.latents(obs_t, pos_t, generator)
        if details is not None:
            details.update(obs=obs_t, latents=latents, sets=sets)
        return self.inputs(latents, obs_t.reshape(B * N, D))

    @torch.no_grad()
    def step(
        self,
        obs: np.ndarray,
        positions: np.ndarray,
        generator: torch.Generator,
        deterministic: bool = False,
    ) -> dict[str, Any]:
        """Act for every agent of every world in one batched forward pass of the policy."""
        out: dict[str, Any] = {}
        x = self.observe(obs, positions, generator, out)
        params = self.agent.dist_params(x)
        actions = self.head.mode(params) if deterministic else self.head.sample(params, generator)
        B, N = out["obs"].shape[:2]
        env_actions = self.head.to_env(actions).reshape(B, N, *self.head.action_shape)
        out.update(x=x, params=params, actions=actions, env_actions=env_actions)
        return out

    @torch.no_grad()
    def value_rows(self, x: torch.Tensor, chunk: int = 16384) -> torch.Tensor:
        """V of many input rows, in large chunks (big matmuls are the fast ones)."""
        return torch.cat([self.agent.value(part) for part in torch.split(x, chunk)])

    def deterministic_act(self, seed: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """An ``act`` for ``run_episodes``: mean action / argmax, message dropout seeded."""
        generator = torch.Generator().manual_seed(seed)
        return lambda obs, pos: self.step(obs, pos, generator, deterministic=True)["env_actions"]


def _final_positions(info: dict, env, comm_range: float | None) -> np.ndarray:
    """Positions of the ended episodes' last states, for their sets' neighbourhoods."""
    if comm_range is None:
        return env.agent_positions()  # unused: full connectivity ignores positions
    if "final_positions" in info:
        return info["final_positions"]
    # the observation carries the world-frame position (obs_fields["pos"])
    return info["final_obs"][..., env.obs_fields["pos"]]


# ---------------------------------------------------------------------- files
def _atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Write to a temporary sibling then rename, so a kill never leaves a torn file."""
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    return value


def _append_jsonl(path: Path, row: dict) -> None:
    with path.open("a") as f:
        f.write(json.dumps(_json_safe(row)) + "\n")


def _truncate_jsonl(path: Path, iterations: int) -> None:
    """Drop rows logged after the checkpoint a resume starts from (and a torn last line)."""
    if not path.exists():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["iteration"] <= iterations:
                kept.append(line + "\n")
        except (json.JSONDecodeError, KeyError, TypeError):
            continue
    _atomic_write(path, lambda tmp: tmp.write_text("".join(kept)))


def _codec_record(cfg: TrainConfig) -> dict[str, Any] | None:
    if cfg.codec is None:
        return None
    path = Path(cfg.codec)
    return {
        "path": str(path),
        "abspath": str(path.resolve()),
        "sha256": _sha256(path) if path.is_file() else None,
    }


def _check_codec_unchanged(cfg: TrainConfig, saved: dict[str, Any] | None) -> TrainConfig:
    """Find the run's frozen codec (as given, else by absolute path) and refuse a changed one."""
    if cfg.codec is None or saved is None:
        return cfg
    for candidate in (Path(saved["path"]), Path(saved["abspath"])):
        if candidate.is_file():
            if saved.get("sha256") and _sha256(candidate) != saved["sha256"]:
                raise UsageError(
                    f"codec {candidate} changed since this run started "
                    "(sha256 differs); restore it or start a new run"
                )
            return dataclasses.replace(cfg, codec=str(candidate))
    raise UsageError(
        f"the run's codec {saved['path']} is missing; restore it to resume or evaluate this run"
    )


def _load_checkpoint(path: Path) -> dict[str, Any]:
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise UsageError(f"{path} is not a readable checkpoint ({type(exc).__name__})") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise UsageError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint")
    return ckpt


# ---------------------------------------------------------------------- the trainer
def train(
    cfg: TrainConfig,
    out_dir: str | Path,
    *,
    resume: bool = False,
    make_env: Callable | None = None,
    episode_sink: EpisodeSink | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Train ``cfg`` into the run folder ``out_dir``; returns the last metrics row.

    ``make_env(cfg, num_envs, seed, n_agents)`` builds the batched env (default: swarm_mj's);
    ``episode_sink`` receives the evaluation episodes (e.g. an MCAP writer).
    """
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    make_env = make_env or default_make_env
    run = Path(out_dir)
    ckpt_path = run / CHECKPOINT
    ckpt = None
    if resume:
        if not ckpt_path.is_file():
            raise UsageError(f"nothing to resume: no {ckpt_path}; start the run without --resume")
        ckpt = _load_checkpoint(ckpt_path)
    elif ckpt_path.exists():
        raise UsageError(
            f"{run} already holds a run; pass --resume to continue it or choose another --out"
        )
    else:
        stale = [name for name in ("metrics.jsonl", "eval.jsonl") if (run / name).exists()]
        if stale:  # a run cut before its first checkpoint: appending would mix two runs
            raise UsageError(
                f"{run} holds {' and '.join(stale)} but no checkpoint (a run stopped before its "
                "first checkpoint); delete those files or choose another --out"
            )

    # --- env, comms, networks, optimiser
    env = _build_env(make_env, cfg, cfg.num_envs, cfg.seed)
    eval_env = (
        _build_env(make_env, cfg, cfg.eval_episodes, cfg.eval_seed) if cfg.eval_every else None
    )
    B, N, D = env.num_envs, env.n_agents, env.obs_dim
    T = cfg.rollout_steps
    head = _head_for(env)
    comms = Comms.build(
        cfg, D, N, getattr(env, "obs_fields", None), codec_state=ckpt["codec"] if ckpt else None
    )
    L = comms.latent_dim
    in_dim = L + D + (N if cfg.agent_id else 0)
    action_dim = head.n if head.discrete else head.act_dim
    agent = ActorCritic(
        in_dim, action_dim, head.discrete, cfg.width, cfg.depth, cfg.init_log_std, seed=cfg.seed
    )
    policy = Policy(agent, comms, head, N, cfg.agent_id)
    params = [*agent.parameters(), *comms.parameters()]
    optimizer = torch.optim.Adam(params, lr=cfg.lr, eps=cfg.adam_eps)
    generator = torch.Generator().manual_seed(_seed(cfg.seed, STREAM_ACTIONS))
    rng = np.random.default_rng(_seed(cfg.seed, STREAM_MINIBATCH))
    kl_coeff, start, global_step = cfg.kl_coeff, 0, 0

    if ckpt is not None:
        agent.load_state_dict(ckpt["agent"])
        optimizer.load_state_dict(ckpt["optimizer"])
        generator.set_state(ckpt["torch_rng"])
        rng.bit_generator.state = ckpt["numpy_rng"]
        kl_coeff, start, global_step = ckpt["kl_coeff"], ckpt["iteration"], ckpt["global_step"]
        for name in ("metrics.jsonl", "eval.jsonl"):
            _truncate_jsonl(run / name, start)
    run.mkdir(parents=True, exist_ok=True)
    run_config = {
        "train": cfg.to_dict(),
        "env": env.config_dict(),
        "codec": _codec_record(cfg) if ckpt is None else _saved_codec_record(run),
        "obs_dim": D,
        "latent_dim": L,
        "policy_in_dim": in_dim,
        "versions": {"torch": torch.__version__, "numpy": np.__version__},
    }
    _atomic_write(
        run / "config.json",
        lambda tmp: tmp.write_text(json.dumps(_json_safe(run_config), indent=2)),
    )

    storage = RolloutStorage(
        T,
        B,
        N,
        D,
        in_dim,
        head.param_dim,
        head.action_shape,
        head.action_dtype,
        store_sets=comms.trained,
    )

    def save_checkpoint(iterations_done: int) -> None:
        payload = {
            "format": CHECKPOINT_FORMAT,
            "iteration": iterations_done,
            "global_step": global_step,
            "kl_coeff": kl_coeff,
            "agent": agent.state_dict(),
            "optimizer": optimizer.state_dict(),
            "codec": comms.codec.state_dict() if comms.trained else None,
            "torch_rng": generator.get_state(),
            "numpy_rng": rng.bit_generator.state,
            "config": cfg.to_dict(),
        }
        if comms.trained:  # the task-specific codec, loadable frozen by another run
            # its latent statistics, for that run, from this task's latest rollout sets (the
            # agnostic codec's come from its pre-training sets), so both are scaled alike
            shipped = copy.deepcopy(comms.codec)
            sets = storage.set_x.flatten(0, 2), storage.set_mask.flatten(0, 2)
            stride = max(1, sets[0].shape[0] // LATENT_STATS_SETS)
            shipped.fit_latent_normalisation(sets[0][::stride], sets[1][::stride])
            shipped.save(
                run / "codec.pt",
                metadata={
                    "kind": "task-specific",
                    "trained_by": "ppo",
                    "task": cfg.task,
                    "obs_fields": getattr(env, "obs_fields", None),
                    "iteration": iterations_done,
                    "global_step": global_step,
                },
            )
        _atomic_write(ckpt_path, lambda tmp: torch.save(payload, tmp))

    bar = tqdm(
        total=cfg.num_iterations * cfg.batch_env_steps,
        initial=global_step,
        unit="step",
        unit_scale=True,
        disable=not progress,
        dynamic_ncols=True,
    )
    row: dict[str, Any] = {}
    for iteration in range(start, cfg.num_iterations):
        # --- rollout: T steps of all B worlds from a reset seeded by (seed, iteration)
        t_start = time.perf_counter()
        episodes, bootstrap = collect_rollout(
            env, policy, storage, generator, _seed(cfg.seed, STREAM_RESET, iteration), cfg
        )
        rollout_time = time.perf_counter() - t_start

        # --- update: values in one batched pass, GAE, then the PPO epochs
        t_update = time.perf_counter()
        fill_values(policy, storage, *bootstrap)
        storage.compute_returns(cfg.gamma, cfg.gae_lambda)
        losses = ppo_update(policy, optimizer, params, storage, cfg, kl_coeff, rng)
        kl_used, kl_coeff = kl_coeff, update_kl_coeff(kl_coeff, losses["kl"], cfg.kl_target)
        update_time = time.perf_counter() - t_update
        global_step += B * T

        # --- log, evaluate, checkpoint
        var_returns = float(storage.returns.var())
        row = {
            "iteration": iteration + 1,
            "step": global_step,
            **episodes,
            "reward_per_step": float(storage.rewards.mean()),
            **losses,
            "kl_coeff": kl_used,
            "kl_coeff_next": kl_coeff,
            "explained_variance": (
                1 - float((storage.returns - storage.values).var()) / var_returns
            )
            if var_returns > 0
            else math.nan,
            "rollout_sps": B * T / rollout_time,
            "update_sps": B * T / update_time,
            "sps": B * T / (rollout_time + update_time),
        }
        _append_jsonl(run / "metrics.jsonl", row)
        last = iteration + 1 == cfg.num_iterations
        if eval_env is not None and ((iteration + 1) % cfg.eval_every == 0 or last):
            returns, lengths = run_episodes(
                eval_env,
                policy.deterministic_act(cfg.eval_seed),
                cfg.eval_seed,
                cfg.max_steps,
                episode_sink,
                iteration=iteration + 1,
            )
            evaluation = {
                "iteration": iteration + 1,
                "step": global_step,
                **summary(returns),
                "mean_length": float(lengths.mean()),
                "returns": returns.tolist(),
            }
            _append_jsonl(run / "eval.jsonl", evaluation)
            row["eval_return"] = evaluation["mean"]
        if last or (cfg.checkpoint_every and (iteration + 1) % cfg.checkpoint_every == 0):
            save_checkpoint(iteration + 1)
        bar.update(B * T)
        bar.set_postfix(ret=f"{row['episode_return']:.2f}", sps=f"{row['sps']:.0f}", refresh=False)
    bar.close()
    if episode_sink is not None:
        episode_sink.close()
    return row


# ---------------------------------------------------------------------- the phases
def collect_rollout(
    env,
    policy: Policy,
    storage: RolloutStorage,
    generator: torch.Generator,
    reset_seed: int,
    cfg: TrainConfig,
):
    """Fill ``storage`` with one rollout from ``env.reset(seed=reset_seed)``.

    Only the policy runs per step; the values are left to ``fill_values``, one batched pass
    over every visited state. Returns the finished episodes' statistics and what
    ``fill_values`` needs to bootstrap: the inputs after the last step and, per step with
    a time-limit end, the inputs of the ended episodes' final obs.
    """
    T, B, N = storage.shape
    head, comms = policy.head, policy.comms
    obs, info = env.reset(seed=reset_seed)
    returns, lengths, term_totals = [], [], defaultdict(list)
    term_running: dict[str, np.ndarray] = {}
    codec_rows: list[dict[str, float]] = []
    final_inputs: list[tuple[int, torch.Tensor]] = []
    for t in range(T):
        out = policy.step(obs, env.agent_positions(), generator)
        storage.obs[t] = out["obs"]
        storage.inputs[t] = out["x"].reshape(B, N, -1)
        if storage.set_x is not None:
            storage.set_x[t] = out["sets"][0].reshape(B, N, N, -1)
            storage.set_mask[t] = out["sets"][1].reshape(B, N, N)
        storage.actions[t] = out["actions"].reshape(B, N, *head.action_shape)
        storage.dist_params[t] = out["params"].reshape(B, N, -1)
        storage.logprobs[t] = head.log_prob(out["params"], out["actions"]).reshape(B, N)
        if out["sets"] is not None and t % cfg.codec_metrics_every == 0:
            codec_rows.append(comms.metrics(*out["sets"]))

        obs, rewards, terminated, truncated, info = env.step(out["env_actions"])
        terminated, truncated = np.asarray(terminated), np.asarray(truncated)
        storage.rewards[t] = torch.from_numpy(np.asarray(rewards, dtype=np.float32))
        storage.terminated[t] = torch.from_numpy(terminated)
        storage.truncated[t] = torch.from_numpy(truncated)
        if truncated.any():  # time-limit ends bootstrap with V(final obs)
            final_pos = _final_positions(info, env, cfg.comm_range)
            final_inputs.append((t, policy.observe(info["final_obs"], final_pos, generator)))
        for name, term in info.get("reward_terms", {}).items():
            term_running[name] = term_running.get(name, 0.0) + np.asarray(term)
        done = terminated | truncated
        if done.any():
            returns += np.asarray(info["episode_return"])[done].tolist()
            lengths += np.asarray(info["episode_length"])[done].tolist()
            for name, running in term_running.items():
                term_totals[name] += running[done].tolist()
                running[done] = 0.0
    last_inputs = policy.observe(obs, env.agent_positions(), generator)
    episodes = {
        "episode_return": float(np.mean(returns)) if returns else math.nan,
        "episode_length": float(np.mean(lengths)) if lengths else math.nan,
        "episodes": len(returns),
        **{f"reward/{k}": float(np.mean(v)) for k, v in sorted(term_totals.items())},
        **{
            k: float(np.mean([r[k] for r in codec_rows]))
            for k in (codec_rows[0] if codec_rows else {})
        },
    }
    return episodes, (last_inputs, final_inputs)


def fill_values(
    policy: Policy,
    storage: RolloutStorage,
    last_inputs: torch.Tensor,
    final_inputs: list[tuple[int, torch.Tensor]],
) -> None:
    """``values`` and ``next_values`` of the rollout in one batched critic pass."""
    T, B, N = storage.shape
    rows = storage.inputs.reshape(storage.num_samples, -1)
    extra = torch.cat([last_inputs, *(x for _, x in final_inputs)])
    values = policy.value_rows(torch.cat([rows, extra]))
    storage.values.copy_(values[: storage.num_samples].reshape(T, B, N))
    rest = values[storage.num_samples :].reshape(-1, B, N)
    storage.next_values[:-1] = storage.values[1:]
    storage.next_values[-1] = rest[0]
    for k, (t, _) in enumerate(final_inputs):
        storage.next_values[t] = torch.where(
            storage.truncated[t, :, None], rest[k + 1], storage.next_values[t]
        )


def ppo_update(
    policy: Policy,
    optimizer: torch.optim.Optimizer,
    params: list,
    storage: RolloutStorage,
    cfg: TrainConfig,
    kl_coeff: float,
    rng: np.random.Generator,
) -> dict[str, float]:
    """``num_epochs`` passes of shuffled minibatches; returns mean losses and the mean KL
    of the last epoch (the one the KL coefficient adapts to)."""
    agent, head, comms = policy.agent, policy.head, policy.comms
    data = storage.flat()
    advantages = data["advantages"]
    if cfg.norm_adv:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    sums: dict[str, float] = defaultdict(float)
    count, last_kl = 0, []
    for epoch in range(cfg.num_epochs):
        for idx in storage.minibatches(cfg.minibatch_size, rng):
            if comms.trained:  # re-encode the raw sets so the loss reaches the encoder
                z = comms.encode(data["set_x"][idx], data["set_mask"][idx])
                x = policy.inputs(z, data["obs"][idx], rows=idx)
            else:  # frozen or zero latents: the stored rollout inputs
                x = data["inputs"][idx]
            new_params = agent.dist_params(x)
            loss, stats = ppo_loss(
                head.log_prob(new_params, data["actions"][idx]),
                data["logprobs"][idx],
                advantages[idx],
                agent.value(x),
                data["returns"][idx],
                head.kl(data["dist_params"][idx], new_params),
                head.entropy(new_params),
                cfg.clip,
                kl_coeff,
                cfg.vf_coeff,
                cfg.ent_coeff,
            )
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.max_grad_norm > 0:
                stats["grad_norm"] = torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            optimizer.step()
            for key, value in stats.items():
                sums[key] += float(value)
            count += 1
            if epoch == cfg.num_epochs - 1:
                last_kl.append(float(stats["kl"]))
    out = {key: value / count for key, value in sums.items() if key != "kl"}
    out["kl"] = float(np.mean(last_kl))
    return out


def _saved_codec_record(run: Path) -> dict[str, Any] | None:
    return json.loads((run / "config.json").read_text()).get("codec")


# ---------------------------------------------------------------------- loading runs
def resolve_checkpoint(path: Path) -> Path:
    if path.is_dir():
        path = path / CHECKPOINT
    if not path.is_file():
        raise UsageError(
            f"no checkpoint at {path}; give a run folder written by swarm-mj "
            "train or its checkpoint.pt"
        )
    return path


def deploy_links(
    cfg: TrainConfig,
    comms: Comms,
    comm_range: float | None | str = TRAINED_LINKS,
    comm_dropout: float | None = None,
) -> None:
    """Run ``comms`` under other link conditions than ``cfg`` trained it with: ``comm_range``
    in metres (None: full connectivity), ``comm_dropout`` the message loss probability."""
    if comm_range == TRAINED_LINKS and comm_dropout is None:
        return
    if cfg.comms == "none":
        raise UsageError(
            "this policy was trained without communication; --comm-range and --comm-dropout "
            "apply only to agnostic and specific policies"
        )
    try:
        deployed = dataclasses.replace(
            cfg,
            comm_range=cfg.comm_range if comm_range == TRAINED_LINKS else comm_range,
            comm_dropout=cfg.comm_dropout if comm_dropout is None else comm_dropout,
        )
    except ConfigError as exc:
        raise UsageError(f"deploy-time links: {exc}") from exc
    comms.comm_range, comms.dropout = deployed.comm_range, deployed.comm_dropout


def load_policy(
    checkpoint: Path,
    make_env: Callable | None = None,
    num_envs: int = 1,
    n_agents: int | None = None,
    *,
    comm_range: float | None | str = TRAINED_LINKS,
    comm_dropout: float | None = None,
):
    """Rebuild ``(cfg, env, policy, ckpt)`` from a checkpoint, with an env of ``num_envs``.

    ``cfg`` is the training config; ``comm_range`` and ``comm_dropout`` deploy the policy
    under other link conditions (``deploy_links``), which ``policy.comms`` then holds.
    """
    ckpt = _load_checkpoint(checkpoint)
    try:
        cfg = TrainConfig.from_dict(ckpt["config"])
    except ConfigError as exc:
        raise UsageError(f"{checkpoint}: {exc}") from exc
    config_file = checkpoint.parent / "config.json"
    saved_codec = (
        json.loads(config_file.read_text()).get("codec")
        if config_file.is_file()
        else _codec_record(cfg)
    )
    cfg = _check_codec_unchanged(cfg, saved_codec)
    if n_agents is not None and cfg.agent_id and n_agents != cfg.n_agents:
        raise UsageError(
            f"this policy was trained with agent ids for {cfg.n_agents} agents; "
            "it cannot run other counts"
        )
    env = _build_env(make_env or default_make_env, cfg, num_envs, cfg.eval_seed, n_agents)
    head = _head_for(env)
    comms = Comms.build(
        cfg, env.obs_dim, env.n_agents, getattr(env, "obs_fields", None), codec_state=ckpt["codec"]
    )
    in_dim = comms.latent_dim + env.obs_dim + (env.n_agents if cfg.agent_id else 0)
    agent = ActorCritic(
        in_dim,
        head.n if head.discrete else head.act_dim,
        head.discrete,
        cfg.width,
        cfg.depth,
        cfg.init_log_std,
    )
    agent.load_state_dict(ckpt["agent"])
    deploy_links(cfg, comms, comm_range, comm_dropout)
    return cfg, env, Policy(agent, comms, head, env.n_agents, cfg.agent_id), ckpt


def evaluate_checkpoint(
    path: Path,
    episodes: int = 20,
    seed: int | None = None,
    n_agents: int | None = None,
    make_env: Callable | None = None,
    sink: EpisodeSink | None = None,
    *,
    comm_range: float | None | str = TRAINED_LINKS,
    comm_dropout: float | None = None,
) -> dict[str, Any]:
    """Deterministic policy vs uniform-random actions on the same ``episodes`` seeds, with
    the trained link conditions or those given (see ``load_policy``)."""
    checkpoint = resolve_checkpoint(path)
    cfg, env, policy, ckpt = load_policy(
        checkpoint,
        make_env,
        episodes,
        n_agents,
        comm_range=comm_range,
        comm_dropout=comm_dropout,
    )
    torch.set_num_threads(cfg.threads)
    seed = cfg.eval_seed if seed is None else seed
    returns, _ = run_episodes(
        env, policy.deterministic_act(seed), seed, cfg.max_steps, sink, iteration=ckpt["iteration"]
    )
    rng = np.random.default_rng(seed)
    random_act = lambda obs, pos: policy.head.random(obs.shape[:2], rng)  # noqa: E731
    random_returns, _ = run_episodes(
        env, random_act, seed, cfg.max_steps, sink, label="random", iteration=ckpt["iteration"]
    )
    return {
        "checkpoint": str(checkpoint),
        "iteration": ckpt["iteration"],
        "global_step": ckpt["global_step"],
        "task": cfg.task,
        "comms": cfg.comms,
        "n_agents": env.n_agents,
        "links": {
            "trained": {"comm_range": cfg.comm_range, "comm_dropout": cfg.comm_dropout},
            "evaluated": {
                "comm_range": policy.comms.comm_range,
                "comm_dropout": policy.comms.dropout,
            },
        },
        "seed": seed,
        "policy": summary(returns),
        "random": summary(random_returns),
        "returns": returns.tolist(),
        "random_returns": random_returns.tolist(),
    }


# ---------------------------------------------------------------------- command line
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm-mj train",
        description="Headless IPPO training with none / agnostic / specific communication.",
    )
    parser.add_argument(
        "--out",
        required=True,
        metavar="RUN",
        help="run folder (config.json, metrics.jsonl, eval.jsonl, checkpoints)",
    )
    parser.add_argument(
        "--preset",
        choices=("default", "paper"),
        default=None,
        help="default: learns Discovery in 2M steps on 2 cores; paper: the "
        "paper's VMAS table (see training/config.py)",
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its last checkpoint"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--no-record",
        action="store_true",
        help="do not log evaluation episodes to MCAP (default: RUN/episodes/eval-NNN.mcap)",
    )
    add_config_arguments(parser)
    return parser


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The run's config: a fresh run from preset + flags, a resumed one from its folder."""
    overrides = config_overrides(args)
    if not args.resume:
        return TrainConfig.from_dict(overrides, preset=args.preset or "default")
    config_file = Path(args.out) / "config.json"
    if not config_file.is_file():
        raise UsageError(f"nothing to resume: no {config_file}")
    saved = TrainConfig.from_dict(json.loads(config_file.read_text())["train"])
    if args.preset is not None:
        raise UsageError("--preset cannot change on --resume; the run keeps its config")
    changed = sorted(
        k for k, v in overrides.items() if k not in RESUMABLE and v != getattr(saved, k)
    )
    if changed:
        raise UsageError(
            f"--resume keeps the run's config; cannot change {', '.join(changed)} "
            f"(only {', '.join(RESUMABLE)} may change)"
        )
    cfg = dataclasses.replace(saved, **{k: v for k, v in overrides.items() if k in RESUMABLE})
    return _check_codec_unchanged(cfg, _saved_codec_record(Path(args.out)))


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``swarm-mj train``; bad inputs exit with status 2 and one line."""
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
        if cfg.codec is not None and not Path(cfg.codec).is_file():
            raise UsageError(
                f"no codec file at {cfg.codec}; write one with swarm-mj pretrain "
                "(or use RUN/codec.pt of a --comms specific run)"
            )
        sink = None
        if not args.no_record:
            from swarm_mj.record import McapEpisodeSink

            # one file per invocation, so a resumed run never touches an earlier file
            folder = Path(args.out) / "episodes"
            index = len(list(folder.glob("eval-*.mcap"))) if folder.is_dir() else 0
            sink = McapEpisodeSink(folder / f"eval-{index:03d}.mcap")
        train(cfg, args.out, resume=args.resume, progress=not args.quiet, episode_sink=sink)
    except (UsageError, ConfigError) as exc:
        print(f"swarm-mj train: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
