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
from swarm_mj.team import canonical_team, is_team, team_members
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
from training.ippo import ActorCritic, CategoricalHead, GaussianHead, RolloutStorage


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
        robot: str | None = None,
    ) -> Comms:
        """The comms of ``cfg`` for elements of ``obs_dim``; a loaded codec must have been
        pre-trained on ``robot`` (the env's robot or team; default ``cfg.robot``), checked
        first, as it is the difference a user can name."""
        links = Links.of(cfg) if links is None else links
        robot = cfg.robot if robot is None else robot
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
            except (FileNotFoundError, ValueError) as exc:
                raise UserError(str(exc)) from exc
            codec_robot = codec.metadata.get("robot")
            if codec_robot is not None and not same_robot(str(codec_robot), robot):
                raise UserError(
                    f"codec {cfg.codec} was trained on robot {codec_robot!r}, this run uses "
                    f"{robot!r}; pre-train a codec with --robot {robot}"
                )
            try:
                codec.check_obs_dim(obs_dim, obs_fields)
            except ValueError as exc:
                raise UserError(str(exc)) from exc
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
            return torch.zeros(B * N, self.latent_dim, device=obs.device), None
        if self.links.everyone_hears_everyone and not self.trained:
            x, mask = obs, torch.ones(B, N, dtype=torch.bool, device=obs.device)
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
    return head_for_space(env.action_space)


def random_act(env, rng: np.random.Generator) -> Callable[[Any, np.ndarray], Any]:
    """An ``act`` of uniform random actions for every agent of ``env`` (the random
    baseline), each group of a mixed team in its own action space."""
    if not getattr(env, "mixed", False):
        head = head_for(env)
        return lambda obs, pos: head.random(obs.shape[:2], rng)
    heads = {g: head_for_space(space) for g, space in env.group_action_spaces.items()}
    return lambda obs, pos: {g: h.random(obs[g].shape[:2], rng) for g, h in heads.items()}


def head_for_space(space) -> GaussianHead | CategoricalHead:
    """The action head of one agent's action space (a Box or a Discrete)."""
    if hasattr(space, "n"):
        return CategoricalHead(int(space.n))
    return GaussianHead(int(np.prod(space.shape)), space.low, space.high)


class Policy:
    """Networks + comms + action head: observations of all worlds and agents -> actions."""

    def __init__(self, agent: ActorCritic, comms: Comms, head, n_agents: int, agent_id: bool):
        self.agent, self.comms, self.head = agent, comms, head
        self.n_agents, self.agent_id = n_agents, agent_id

    @property
    def obs_dim(self) -> int:
        """Size of one agent's own observation in the policy input."""
        ids = self.n_agents if self.agent_id else 0
        return self.agent.in_dim - self.comms.latent_dim - ids

    def inputs(
        self, latents: torch.Tensor, obs: torch.Tensor, rows: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``[latent, own obs(, one-hot id)]`` per row; sample row k (``rows``, default
        0..M-1, of a [..., B, N] flattening) is agent k % N."""
        parts = [latents, obs]
        if self.agent_id:
            rows = torch.arange(obs.shape[0], device=obs.device) if rows is None else rows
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
        """Policy inputs ``[B*N, in_dim]`` of every agent of every world (``obs`` and
        ``positions`` arrays, or tensors on the policy's device)."""
        obs_t, pos_t = on_device(obs, self.device), on_device(positions, self.device)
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
        out.update(self.act(x, *out["obs"].shape[:2], generator, deterministic))
        return out

    @torch.no_grad()
    def act(
        self,
        x: torch.Tensor,
        num_envs: int,
        n_agents: int,
        generator: torch.Generator,
        deterministic: bool = False,
    ) -> dict[str, Any]:
        """Actions of the policy inputs ``x [B*N, in_dim]``: the distribution parameters,
        the sampled (or mean / argmax) actions, and the env's ``[B, N, ...]`` array."""
        params = self.agent.dist_params(x)
        actions = self.head.mode(params) if deterministic else self.head.sample(params, generator)
        env_actions = self.head.to_env(actions).reshape(num_envs, n_agents, *self.head.action_shape)
        return {"x": x, "params": params, "actions": actions, "env_actions": env_actions}

    @torch.no_grad()
    def value_rows(self, x: torch.Tensor, chunk: int = 16384) -> torch.Tensor:
        """V of many input rows, in large chunks (big matmuls are the fast ones)."""
        return torch.cat([self.agent.value(part) for part in torch.split(x, chunk)])

    @property
    def device(self) -> torch.device:
        """Where the networks are (a GPU with a device-resident rollout, else the CPU)."""
        return next(self.agent.parameters()).device

    def to(self, device: torch.device | str) -> Policy:
        """The networks and the codec moved to ``device``, in place."""
        self.agent.to(device)
        if self.comms.codec is not None:
            self.comms.codec.to(device)
        return self

    def deterministic_act(self, seed: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """An ``act`` for ``run_episodes``: mean action / argmax, message dropout seeded;
        numpy actions wherever the policy is (``run_episodes`` steps a host env)."""
        generator = torch.Generator(device=self.device).manual_seed(seed)
        return lambda obs, pos: _host(
            self.step(obs, pos, generator, deterministic=True)["env_actions"]
        )

    def random_env_actions(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Uniform random env actions for ``obs`` ``[B, N, D]`` (the random baseline)."""
        return self.head.random(obs.shape[:2], rng)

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
    comms = Comms.build(
        cfg, D, N, getattr(env, "obs_fields", None), codec_state=codec_state, links=links
    )
    return _policy(cfg, comms, head_for(env), D, N, seed)


def _policy(cfg: TrainConfig, comms: Comms, head, obs_dim: int, n_agents: int, seed: int):
    """One fresh Policy over ``comms`` for agents of ``obs_dim`` observations."""
    in_dim = comms.latent_dim + obs_dim + (n_agents if cfg.agent_id else 0)
    action_dim = head.n if head.discrete else head.act_dim
    agent = ActorCritic(
        in_dim, action_dim, head.discrete, cfg.width, cfg.depth, cfg.init_log_std, seed=seed
    )
    return Policy(agent, comms, head, n_agents, cfg.agent_id)


# ---------------------------------------------------------------------- teams
class TeamPolicy:
    """A team's policies, one ``Policy`` per group (convention 15): parameters are shared
    within a robot kind, not across kinds.

    A mixed team's groups share one ``Comms`` that reads every robot's message
    (``env.messages``: one element layout for every kind), so one frozen codec or one
    encoder trained end to end serves every kind; a group's policy input is ``[latent, own
    obs(, one-hot id within the group)]``. A one-kind team is one group whose ``Policy``
    acts on the plain arrays exactly as alone, and ``plain`` keeps its records in the
    forms of runs before teams.
    """

    def __init__(
        self,
        policies: dict[str, Policy],
        groups: dict[str, np.ndarray],
        element_dim: int,
        messages: Callable[[Any], np.ndarray] | None = None,
        kinds: dict[str, dict[str, Any]] | None = None,
    ):
        self.policies, self.groups, self.element_dim = policies, groups, element_dim
        self.comms = next(iter(policies.values())).comms
        self._messages, self._kinds = messages, kinds or {}
        self.n_agents = sum(len(agents) for agents in groups.values())

    @classmethod
    def of(cls, policy: Policy, group: str = "agents") -> TeamPolicy:
        """A one-kind team: ``policy`` as its one group."""
        return cls({group: policy}, {group: np.arange(policy.n_agents)}, policy.obs_dim)

    @property
    def mixed(self) -> bool:
        """More than one kind: observations and actions are dicts group -> array."""
        return self._messages is not None

    @property
    def only(self) -> Policy:
        """The one policy of a one-kind team."""
        (policy,) = self.policies.values()
        return policy

    # --- records: a one-kind team keeps the plain forms --------------------------------
    def plain(self, per_group: dict[str, Any]) -> Any:
        """What a record keeps of ``per_group``: a one-kind team's one value as it is, a
        mixed team's dict group -> value."""
        return dict(per_group) if self.mixed else next(iter(per_group.values()))

    def by_group(self, saved: Any, what: str = "the checkpoint") -> dict[str, Any]:
        """``plain``'s inverse: group -> value of a saved record, refusing one of another
        team (its groups named)."""
        if not self.mixed:
            return {next(iter(self.policies)): saved}
        if not isinstance(saved, dict) or list(saved) != list(self.policies):
            have = list(saved) if isinstance(saved, dict) else "one robot kind"
            raise UserError(
                f"{what} holds policies for {have}, this team's groups are "
                f"{list(self.policies)}: it belongs to another team"
            )
        return dict(saved)

    def record(self) -> dict[str, Any]:
        """Which network acts for which agents, as a mixed team's run folder keeps it:
        group -> its robot kind, agent indices, the checkpoint key of its network
        (``agent[group]``) and its sizes."""
        return {
            group: {
                **self._kinds.get(group, {}),
                "agents": [int(k) for k in self.groups[group]],
                "network": f"agent[{group!r}]",
                "policy_in_dim": policy.agent.in_dim,
            }
            for group, policy in self.policies.items()
        }

    def agent_state(self) -> Any:
        return self.plain({g: p.agent.state_dict() for g, p in self.policies.items()})

    def load_agent_state(self, saved: Any, what: str = "the checkpoint") -> None:
        for group, state in self.by_group(saved, what).items():
            self.policies[group].agent.load_state_dict(state)

    def parameters(self) -> list[torch.nn.Parameter]:
        """Every group's networks, then a codec trained end to end (once)."""
        agents = [p for policy in self.policies.values() for p in policy.agent.parameters()]
        return [*agents, *self.comms.parameters()]

    # --- acting -------------------------------------------------------------------------
    @torch.no_grad()
    def observe(
        self, obs: Any, positions: np.ndarray, generator: torch.Generator, details=None
    ) -> dict[str, torch.Tensor]:
        """Each group's policy inputs ``[B*n_group, in_dim]``; ``details`` receives the
        received sets (``sets``) and each group's obs, latents and stored sets (``groups``)."""
        if not self.mixed:
            ((group, policy),) = self.policies.items()
            return {group: policy.observe(obs, positions, generator, details)}
        device = self.device
        messages = on_device(self._messages(obs), device)
        B, N = messages.shape[:2]
        pos_t = on_device(positions, device)
        latents, sets = self.comms.latents(messages, pos_t, generator)
        latents = latents.reshape(B, N, -1)
        inputs, parts = {}, {}
        for group, policy in self.policies.items():
            idx = torch.from_numpy(self.groups[group]).to(device)
            obs_g = on_device(obs[group], device)
            z = latents[:, idx].reshape(B * len(idx), -1)
            inputs[group] = policy.inputs(z, obs_g.reshape(B * len(idx), -1))
            own = None
            if sets is not None and self.comms.trained:  # one set per robot: its group's rows
                x, mask = sets
                own = (
                    x.reshape(B, N, *x.shape[1:])[:, idx].flatten(0, 1),
                    mask.reshape(B, N, -1)[:, idx].flatten(0, 1),
                )
            parts[group] = {"obs": obs_g, "latents": z, "sets": own}
        if details is not None:
            details.update(sets=sets, groups=parts)
        return inputs

    @torch.no_grad()
    def step(
        self,
        obs: Any,
        positions: np.ndarray,
        generator: torch.Generator,
        deterministic: bool = False,
    ) -> dict[str, Any]:
        """Act for every agent: ``groups`` holds each group's ``Policy.step`` outputs,
        ``env_actions`` what the env takes, ``sets`` the received sets."""
        if not self.mixed:
            ((group, policy),) = self.policies.items()
            out = policy.step(obs, positions, generator, deterministic)
            return {"groups": {group: out}, "env_actions": out["env_actions"], "sets": out["sets"]}
        details: dict[str, Any] = {}
        inputs = self.observe(obs, positions, generator, details)
        groups = details["groups"]
        for group, policy in self.policies.items():
            B, n = groups[group]["obs"].shape[:2]
            groups[group].update(policy.act(inputs[group], B, n, generator, deterministic))
        actions = {group: part["env_actions"] for group, part in groups.items()}
        return {"groups": groups, "env_actions": actions, "sets": details["sets"]}

    def deterministic_act(self, seed: int) -> Callable[[Any, np.ndarray], Any]:
        """An ``act`` for ``run_episodes`` (see ``Policy.deterministic_act``)."""
        if not self.mixed:
            return self.only.deterministic_act(seed)
        generator = torch.Generator(device=self.device).manual_seed(seed)

        def act(obs: Any, pos: np.ndarray) -> Any:
            actions = self.step(obs, pos, generator, deterministic=True)["env_actions"]
            return {group: _host(a) for group, a in actions.items()}

        return act

    def random_env_actions(self, obs: Any, rng: np.random.Generator) -> Any:
        """Uniform random env actions of every group (the random baseline)."""
        if not self.mixed:
            return self.only.random_env_actions(obs, rng)
        return {g: p.random_env_actions(obs[g], rng) for g, p in self.policies.items()}

    # --- the update ---------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        """Where the networks are (every group's on one device)."""
        return next(iter(self.policies.values())).device

    def to(self, device: torch.device | str) -> TeamPolicy:
        """Every group's networks and the team's codec moved to ``device``, in place."""
        for policy in self.policies.values():
            policy.to(device)  # the codec is the team's: moved once, then already there
        return self

    def storages(self, steps: int, num_envs: int) -> dict[str, RolloutStorage]:
        """One ``RolloutStorage`` per group, on the team's device: its agents' rows, each
        holding its received set of all N robots' elements when the encoder trains."""
        out = {}
        for group, policy in self.policies.items():
            head = policy.head
            out[group] = RolloutStorage(
                steps,
                num_envs,
                policy.n_agents,
                policy.obs_dim,
                policy.agent.in_dim,
                head.param_dim,
                head.action_shape,
                head.action_dtype,
                store_sets=self.comms.trained,
                set_size=self.n_agents,
                element_dim=self.element_dim,
                device=self.device,
            )
        return out


def build_team(
    cfg: TrainConfig,
    env,
    *,
    codec_state: dict | None = None,
    links: Links | None = None,
    seed: int = 0,
) -> TeamPolicy:
    """The policies of ``env``'s team: a one-kind team's ``build_policy`` as its one group;
    a mixed team's one Policy per kind (networks seeded from ``seed`` and the group's
    place) over one Comms of the team's messages."""
    if not getattr(env, "mixed", False):
        policy = build_policy(cfg, env, codec_state=codec_state, links=links, seed=seed)
        return TeamPolicy.of(policy, next(iter(getattr(env, "groups", {"agents": 0}))))
    fields = env.message_fields
    element_dim = fields["kind"].stop
    comms = Comms.build(
        cfg,
        element_dim,
        env.n_agents,
        fields,
        codec_state=codec_state,
        links=links,
        robot=str(env.config.robot),
    )
    policies = {}
    for k, (group, agents) in enumerate(env.groups.items()):
        group_seed = int(np.random.SeedSequence([seed, k]).generate_state(1)[0])
        head = head_for_space(env.group_action_spaces[group])
        policies[group] = _policy(cfg, comms, head, env.obs_dims[group], len(agents), group_seed)
    kinds = {
        group: {k: entry[k] for k in ("robot", "file", "sha256", "obs_dim")}
        for group, entry in env.team_dict().items()
    }
    return TeamPolicy(policies, dict(env.groups), element_dim, env.messages, kinds)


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
    ``policy.comms.links`` holds them. A mixed team's run gives a ``TeamPolicy`` (one
    policy per kind), and an env of another team is refused, naming the difference.
    """
    ckpt = load_checkpoint(checkpoint)
    try:
        cfg = TrainConfig.from_saved(ckpt["config"])
    except UserError as exc:
        raise UserError(f"{checkpoint}: {exc}") from exc
    config_file = checkpoint.parent / "config.json"
    saved = {"codec": codec_record(cfg)}
    if config_file.is_file():  # the run folder's config must describe this checkpoint's run
        saved = read_run_config(checkpoint.parent)
        check_same_run(ckpt, TrainConfig.from_saved(saved["train"]), checkpoint.parent, "evaluate")
    cfg = check_codec_unchanged(cfg, saved.get("codec"))
    check_robot_unchanged(cfg, ckpt.get("robot") or saved.get("robot"))
    if n_agents is not None and cfg.agent_id and n_agents != cfg.n_agents:
        raise UserError(
            f"this policy was trained with agent ids for {cfg.n_agents} agents; "
            "it cannot run other counts"
        )
    links = deployed_links(cfg, links, comm_range, comm_dropout)
    if n_agents is not None and is_mixed_team(cfg.robot) and n_agents != cfg.n_agents:
        raise UserError(
            f"this policy was trained for the team {cfg.robot!r}, one policy per kind for its "
            f"{cfg.n_agents} agents; it cannot run {n_agents}"
        )
    env = build_env(make_env, cfg, num_envs, cfg.eval_seed, n_agents)
    check_same_team(cfg, env)
    if getattr(env, "mixed", False):
        team = build_team(cfg, env, codec_state=ckpt["codec"], links=links)
        team.load_agent_state(ckpt["agent"], str(checkpoint))
        return cfg, env, team, ckpt
    policy = build_policy(cfg, env, codec_state=ckpt["codec"], links=links)
    policy.agent.load_state_dict(ckpt["agent"])
    return cfg, env, policy, ckpt


def is_mixed_team(robot: str) -> bool:
    """Whether a ``robot`` setting names a team of more than one kind."""
    return is_team(_canonical(robot))


def check_same_team(cfg: TrainConfig, env) -> None:
    """Refuse an env whose team is not the mixed team a policy trained for (or a mixed env
    for a one-kind policy): one policy per kind acts for its own kind's agents only. The
    message names both teams and each kind's counts."""
    if not (is_mixed_team(cfg.robot) or getattr(env, "mixed", False)):
        return
    spec = _canonical(cfg.robot)
    ours: dict[str, int] = {}
    for entry in team_members(spec) if is_team(spec) else [spec] * cfg.n_agents:
        ours[Path(entry).stem] = ours.get(Path(entry).stem, 0) + 1
    theirs = {group: len(agents) for group, agents in env.groups.items()}
    if list(ours.items()) == list(theirs.items()):
        return
    differs = [
        f"{kind}: {ours.get(kind, 0)} (policy) vs {theirs.get(kind, 0)} (env)"
        for kind in dict.fromkeys([*ours, *theirs])
        if ours.get(kind, 0) != theirs.get(kind, 0)
    ] or ["the same kinds in another order"]
    raise UserError(
        f"this policy was trained for the team {spec!r}, the env's team is "
        f"{str(env.config.robot)!r} ({'; '.join(differs)}): one policy per kind acts for its "
        f"kind's agents only; make the env with --robot {spec}"
    )


def _canonical(robot: str) -> str:
    """A ``robot`` setting in its canonical form (a one-kind team as the plain name)."""
    return canonical_team(robot)[0] if is_team(robot) else robot


def on_device(array: Any, device: torch.device) -> torch.Tensor:
    """A float32 tensor of ``array`` on ``device``: a CPU array's memory is shared (no
    copy), a tensor already there is itself."""
    if isinstance(array, torch.Tensor):
        return array.to(device=device, dtype=torch.float32)
    return torch.from_numpy(np.asarray(array, dtype=np.float32)).to(device)


def _host(actions: Any) -> Any:
    """Env actions as numpy, for an env on the host (``run_episodes``)."""
    return actions.cpu().numpy() if isinstance(actions, torch.Tensor) else actions
