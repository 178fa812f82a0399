"""The acting side of IPPO: links, the communication variants, and the shared policy.

``Links`` is the one place a run's or a deployment's communication conditions live;
``Comms`` turns observations into the latent half of the policy input under those links;
``Policy`` acts for every agent of every world in one batched forward pass. ``build_policy``
makes a fresh or checkpointed policy for an env, ``load_policy`` rebuilds a trained one for
deployment (``swarm-mj evaluate``, ``swarm-mj record --policy``, the experiments).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from swarm_mj.errors import UserError
from training.checkpoint import (
    check_codec_unchanged,
    check_robot_unchanged,
    check_same_run,
    codec_record,
    load_checkpoint,
    read_run_config,
    same_robot,
)
from training.config import TrainConfig
from training.envs import build_env
from training.ippo import ActorCritic, CategoricalHead, GaussianHead


# ---------------------------------------------------------------------- links
@dataclass(frozen=True)
class Links:
    """Who hears whom: ``comm_range`` in metres (None: full connectivity, as in the paper)
    and ``dropout``, the probability that a message from another robot is lost at a step.

    Decided once per training run (``Links.of(cfg)``) or deployment (``links.deployed``)
    and held by ``Comms``; nothing else keeps a copy.
    """

    comm_range: float | None = None
    dropout: float = 0.0

    def __post_init__(self) -> None:
        if self.comm_range is not None and not (
            isinstance(self.comm_range, int | float) and self.comm_range > 0
        ):
            raise UserError(
                f"comm_range must be a range in metres > 0 or None (full), got {self.comm_range!r}"
            )
        if not (isinstance(self.dropout, int | float) and 0 <= self.dropout < 1):
            raise UserError(f"comm_dropout must be in [0, 1), got {self.dropout!r}")

    @classmethod
    def of(cls, cfg: TrainConfig) -> Links:
        """The links a run trains with."""
        return cls(cfg.comm_range, cfg.comm_dropout)

    @property
    def everyone_hears_everyone(self) -> bool:
        """Full connectivity without loss: every robot of a world receives the same set."""
        return self.comm_range is None and self.dropout == 0

    def to_dict(self) -> dict[str, Any]:
        return {"comm_range": self.comm_range, "comm_dropout": self.dropout}


class _Trained:
    """The type of ``TRAINED``: "keep the links the policy trained with"."""

    def __repr__(self) -> str:
        return "TRAINED"


TRAINED = _Trained()
"""Default of the deploy-time ``comm_range`` keyword: the range the policy trained with."""
TRAINED_LINKS = TRAINED  # the name older callers import


def deployed_links(
    cfg: TrainConfig,
    links: Links | None = None,
    comm_range: float | None | _Trained = TRAINED,
    comm_dropout: float | None = None,
) -> Links:
    """The links of a deployment: ``links`` if given, else the trained ones with
    ``comm_range`` / ``comm_dropout`` replaced where given. A no-comms policy has none."""
    trained = Links.of(cfg)
    if links is None:
        try:
            links = Links(
                trained.comm_range if comm_range is TRAINED else comm_range,
                trained.dropout if comm_dropout is None else comm_dropout,
            )
        except UserError as exc:
            raise UserError(f"deploy-time links: {exc}") from None
    if links != trained and cfg.comms == "none":
        raise UserError(
            "this policy was trained without communication; --comm-range and --comm-dropout "
            "apply only to agnostic and specific policies"
        )
    return links


# ---------------------------------------------------------------------- comms
class Comms:
    """The latent half of the policy input, one of three variants.

    none: zeros of ``latent_dim``. Frozen (agnostic, or specific with --codec): the loaded
    encoder runs once per rollout step in inference mode and its latents are stored.
    Trained (specific without --codec): a fresh encoder whose raw sets are stored and
    re-encoded with gradients in every minibatch, so the whole PPO loss (policy and value)
    shapes it.
    """

    def __init__(self, cfg: TrainConfig, links: Links, codec=None, build_sets=None):
        self.kind, self.codec, self._build_sets = cfg.comms, codec, build_sets
        self.links = links
        self.trained = cfg.trains_codec
        self.latent_dim = codec.latent_dim if codec is not None else cfg.latent_dim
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
        links: Links | None = None,
    ) -> Comms:
        links = Links.of(cfg) if links is None else links
        if cfg.comms == "none":
            return cls(cfg, links)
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
                raise UserError(str(exc)) from exc
            codec_robot = codec.metadata.get("robot")
            if codec_robot is not None and not same_robot(str(codec_robot), cfg.robot):
                raise UserError(
                    f"codec {cfg.codec} was trained on robot {codec_robot!r}, this run uses "
                    f"{cfg.robot!r}; pre-train a codec with --robot {cfg.robot}"
                )
        if n_agents > codec.max_set_size:
            raise UserError(
                f"{n_agents} agents make sets larger than the codec's "
                f"max_set_size={codec.max_set_size}"
            )
        return cls(cfg, links, codec, build_sets)

    # the links as the older attributes (read-only views of the one Links object)
    @property
    def comm_range(self) -> float | None:
        return self.links.comm_range

    @property
    def dropout(self) -> float:
        return self.links.dropout

    def parameters(self) -> list[torch.nn.Parameter]:
        if not self.trained:
            return []
        return [p for p in self.codec.parameters() if p.requires_grad]

    def sets(
        self, obs: torch.Tensor, positions: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Each agent's received set ``x [B*N, N, D]``, ``mask [B*N, N]``."""
        return self._build_sets(
            obs,
            positions,
            comm_range=self.links.comm_range,
            dropout=self.links.dropout,
            generator=generator,
        )

    def latents(self, obs: torch.Tensor, positions: torch.Tensor, generator: torch.Generator):
        """``(latents [B*N, L], sets or None)`` without gradients, for rollouts and eval.

        Under full links every robot of a world receives the same set (PISA ranks the
        elements within the set, so the order they arrive in does not matter): a frozen
        codec then encodes each world's set once, the ``sets`` returned are those B sets,
        and each latent is repeated for the N robots. A trained encoder keeps one set per
        robot, as its minibatches re-encode them row by row.
        """
        B, N = obs.shape[:2]
        if self.codec is None:
            return torch.zeros(B * N, self.latent_dim), None
        if self.links.everyone_hears_everyone and not self.trained:
            x, mask = obs, torch.ones(B, N, dtype=torch.bool)
            with torch.no_grad():
                return self.encode(x, mask).repeat_interleave(N, dim=0), (x, mask)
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


# ---------------------------------------------------------------------- the policy
def head_for(env) -> GaussianHead | CategoricalHead:
    """The action head of ``env``'s per-agent action space."""
    space = env.action_space
    if hasattr(space, "n"):
        return CategoricalHead(int(space.n))
    return GaussianHead(int(np.prod(space.shape)), space.low, space.high)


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

    def parameters(self) -> list[torch.nn.Parameter]:
        """Everything the PPO loss trains: both networks and a codec trained end to end."""
        return [*self.agent.parameters(), *self.comms.parameters()]


def build_policy(
    cfg: TrainConfig,
    env,
    *,
    codec_state: dict | None = None,
    links: Links | None = None,
    seed: int = 0,
) -> Policy:
    """A policy for ``env`` as ``cfg`` describes it, networks initialised from ``seed``."""
    N, D = env.n_agents, env.obs_dim
    head = head_for(env)
    comms = Comms.build(
        cfg, D, N, getattr(env, "obs_fields", None), codec_state=codec_state, links=links
    )
    in_dim = comms.latent_dim + D + (N if cfg.agent_id else 0)
    action_dim = head.n if head.discrete else head.act_dim
    agent = ActorCritic(
        in_dim, action_dim, head.discrete, cfg.width, cfg.depth, cfg.init_log_std, seed=seed
    )
    return Policy(agent, comms, head, N, cfg.agent_id)


# ---------------------------------------------------------------------- deployment
def load_policy(
    checkpoint: Path,
    make_env: Callable | None = None,
    num_envs: int = 1,
    n_agents: int | None = None,
    *,
    links: Links | None = None,
    comm_range: float | None | _Trained = TRAINED,
    comm_dropout: float | None = None,
):
    """Rebuild ``(cfg, env, policy, ckpt)`` from a checkpoint, with an env of ``num_envs``.

    ``cfg`` is the training config. The policy acts under ``links`` if given, else under the
    trained links with ``comm_range`` / ``comm_dropout`` replaced where given; then
    ``policy.comms.links`` holds them.
    """
    ckpt = load_checkpoint(checkpoint)
    try:
        cfg = TrainConfig.from_dict(ckpt["config"])
    except UserError as exc:
        raise UserError(f"{checkpoint}: {exc}") from exc
    config_file = checkpoint.parent / "config.json"
    saved = {"codec": codec_record(cfg)}
    if config_file.is_file():  # the run folder's config must describe this checkpoint's run
        saved = read_run_config(checkpoint.parent)
        check_same_run(ckpt, TrainConfig.from_dict(saved["train"]), checkpoint.parent, "evaluate")
    cfg = check_codec_unchanged(cfg, saved.get("codec"))
    check_robot_unchanged(cfg, ckpt.get("robot") or saved.get("robot"))
    if n_agents is not None and cfg.agent_id and n_agents != cfg.n_agents:
        raise UserError(
            f"this policy was trained with agent ids for {cfg.n_agents} agents; "
            "it cannot run other counts"
        )
    links = deployed_links(cfg, links, comm_range, comm_dropout)
    env = build_env(make_env, cfg, num_envs, cfg.eval_seed, n_agents)
    policy = build_policy(cfg, env, codec_state=ckpt["codec"], links=links)
    policy.agent.load_state_dict(ckpt["agent"])
    return cfg, env, policy, ckpt
