"""Running an exported policy without torch: onnxruntime on a batch or on one robot.

``swarm-mj export RUN --out policy.onnx`` writes one ONNX file holding everything acting
needs: the frozen codec's encoder (its observation normalisation, rank, keys and values),
the latent standardisation, and the policy network's deterministic action (the mean
action clipped to the action box, or the argmax of the logits). The file's metadata
(``METADATA_KEY``, JSON) names the task, robot, observation and action layout, comms,
links and versions; ``load`` refuses a policy whose task, robot or layout differ from the
env it is to act in, naming each difference.

The graph (format ``FORMAT``) takes one row per acting robot::

    obs          float32 [M, obs_dim]     each robot's own observation
    sets         float32 [K, S, obs_dim]  the received sets (agnostic / specific comms)
    set_mask     bool    [K, S]           True where a set's slot holds a message
    set_of       int64   [M]              the set (row of ``sets``) each robot encodes
    agent_index  int64   [M]              each robot's index (policies with agent ids)
    -> action    float32 [M, act_dim] (continuous) or int64 [M] (discrete)

Inputs a policy does not use are not in its graph (``ExportedPolicy.inputs``). The sets
are built outside the graph by ``neighbour_sets``, a small numpy function: who hears whom
is the deployment's business (a radio, a range, message loss), and a robot on its own
passes its own observation and those it received (``act_one``). The set encoder is
permutation invariant, so the order messages arrive in does not matter.

Mixed teams (one policy per robot kind, ``env.groups``) extend the format without
changing it for one kind: the metadata's ``groups`` maps each group to the names of its
inputs and output in the one graph (one kind: the names above, under the robot's name).
A mixed team's file (metadata ``"mixed": true``, ``ExportedTeamPolicy``) is one graph
holding the team's one codec and every kind's network::

    sets             float32 [K, S, message_dim]  received sets of messages (agnostic /
    set_mask         bool    [K, S]               specific comms), ``env.messages``' layout
    GROUP/obs        float32 [M_g, obs_dim_g]     each robot of the group, its own obs
    GROUP/set_of     int64   [M_g]                the set each of them encodes
    GROUP/agent_index int64  [M_g]                its index within the group (agent ids)
    -> GROUP/action  float32 [M_g, act_dim_g] (continuous) or int64 [M_g] (discrete)

A message is a robot's shared observation fields followed by its kind's features, the
same for every kind (``metadata["messages"]``: the layout and every agent's features), so
a robot builds the messages it sends from its own observation (``message``).

Nothing here imports torch; ``onnxruntime`` comes with the ``deploy`` extra
(``pip install 'swarm-mj[deploy]'``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mj.errors import UserError

FORMAT = "swarm_mj.policy/1"
"""The tag of an exported policy's metadata; bump it when the graph's contract changes."""
METADATA_KEY = "swarm_mj"
"""The ONNX ``metadata_props`` key (the TorchScript extra file ``swarm_mj.json``) that
holds the metadata as JSON."""
INPUTS = ("obs", "sets", "set_mask", "set_of", "agent_index")
"""Every input a policy graph may take, in this order."""
OUTPUT = "action"

Act = Callable[[np.ndarray, np.ndarray], np.ndarray]


class ExportedPolicyError(UserError):
    """A file that is not a readable exported policy, or inputs it cannot take."""


class PolicyMismatchError(ExportedPolicyError):
    """An exported policy loaded for an env of another task, robot or layout."""


# ---------------------------------------------------------------------- the sets
def neighbour_sets(
    obs: np.ndarray,
    positions: np.ndarray | None = None,
    comm_range: float | None = None,
    dropout: float = 0.0,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Received sets ``(sets, set_mask, set_of)`` of robots ``obs [B, N, D]`` at
    ``positions [B, N, 2]``, as ``swarm_mj.comms.build_sets`` builds them for training.

    Robot i of world b receives its own observation and that of every robot within
    ``comm_range`` metres (None: all, the paper's full connectivity); each message from
    another robot is lost with probability ``dropout`` (draws from ``rng``, required then).
    Under full links without loss every robot of a world receives the same set, so the B
    world sets are returned once (``set_of[b * N + i] = b``); otherwise one set per robot
    (``set_of[b * N + i] = b * N + i``), slot j holding robot j's observation.
    """
    obs = np.asarray(obs, dtype=np.float32)
    if obs.ndim != 3:
        raise ExportedPolicyError(f"expected obs [B, N, D], got shape {obs.shape}")
    B, N, D = obs.shape
    if comm_range is None and dropout == 0:
        return obs, np.ones((B, N), dtype=bool), np.repeat(np.arange(B, dtype=np.int64), N)
    linked = np.ones((B, N, N), dtype=bool)
    if comm_range is not None:
        if positions is None:
            raise ExportedPolicyError("a communication range needs the robots' positions")
        pos = np.asarray(positions, dtype=np.float32)
        if pos.shape != (B, N, 2):
            raise ExportedPolicyError(f"expected positions [{B}, {N}, 2], got {pos.shape}")
        distance = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
        linked = distance <= comm_range
    if dropout > 0:
        if rng is None:
            raise ExportedPolicyError("message dropout needs an explicit np.random.Generator")
        linked = linked & (rng.random((B, N, N)) >= dropout)
    mask = (linked | np.eye(N, dtype=bool)).reshape(B * N, N)
    sets = np.broadcast_to(obs[:, None], (B, N, N, D)).reshape(B * N, N, D)
    return sets, mask, np.arange(B * N, dtype=np.int64)


# ---------------------------------------------------------------------- the policy
class ExportedPolicy:
    """An exported policy on onnxruntime: ``act`` for a batch of worlds, ``act_one`` for
    one robot. ``metadata`` is what the export recorded; ``links`` the communication
    conditions it acts under (the trained ones unless ``load`` was given others)."""

    def __init__(self, session: Any, metadata: dict[str, Any], path: str = "policy"):
        self.session, self.metadata, self.path = session, metadata, path
        self.inputs = [i.name for i in session.get_inputs()]
        self.comms: str = metadata["comms"]["kind"]
        self.links: dict[str, Any] = dict(metadata["links"])
        self.n_agents: int = int(metadata["n_agents"])
        self.agent_id: bool = bool(metadata["agent_id"])
        self.obs_dim: int = int(metadata["obs_dim"])
        action = metadata["action"]
        self.discrete: bool = bool(action["discrete"])
        self.action_low = np.asarray(action.get("low", []), dtype=np.float32)
        self.action_high = np.asarray(action.get("high", []), dtype=np.float32)

    # --------------------------------------------------------------- acting
    def run(self, feeds: Mapping[str, np.ndarray]) -> np.ndarray:
        """The graph on ``feeds`` (input name -> array; only the graph's inputs are used)."""
        missing = [name for name in self.inputs if name not in feeds]
        if missing:
            raise ExportedPolicyError(f"{self.path} needs the inputs {', '.join(missing)}")
        out = self.session.run([OUTPUT], {name: feeds[name] for name in self.inputs})
        return np.asarray(out[0])

    def act(
        self,
        obs: np.ndarray,
        positions: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """Deterministic actions ``[B, N, act_dim]`` (discrete: ``[B, N]``) of every robot of
        every world, from ``obs [B, N, obs_dim]`` and ``positions [B, N, 2]`` (needed under a
        limited range); message dropout draws from ``rng``."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 3 or obs.shape[-1] != self.obs_dim:
            raise ExportedPolicyError(f"expected obs [B, N, {self.obs_dim}], got shape {obs.shape}")
        B, N, D = obs.shape
        feeds: dict[str, np.ndarray] = {"obs": obs.reshape(B * N, D)}
        if "sets" in self.inputs:
            sets, mask, set_of = neighbour_sets(
                obs, positions, self.links["comm_range"], self.links["comm_dropout"], rng
            )
            feeds.update(sets=np.ascontiguousarray(sets), set_mask=mask, set_of=set_of)
        if "agent_index" in self.inputs:
            feeds["agent_index"] = np.tile(np.arange(N, dtype=np.int64), B)
        actions = self.run(feeds)
        return actions.reshape(B, N, *actions.shape[1:])

    def act_one(
        self,
        obs: np.ndarray,
        received: np.ndarray | Sequence[np.ndarray] = (),
        agent_index: int | None = None,
    ) -> np.ndarray:
        """One robot's deterministic action from its own observation ``[obs_dim]`` and the
        messages (other robots' observations) it ``received`` ``[K, obs_dim]``; its set is
        its own observation and those. ``agent_index`` is needed by policies with agent ids.
        """
        own = np.asarray(obs, dtype=np.float32).reshape(1, -1)
        if own.shape[1] != self.obs_dim:
            raise ExportedPolicyError(f"expected obs [{self.obs_dim}], got shape {own.shape}")
        feeds: dict[str, np.ndarray] = {"obs": own}
        if "sets" in self.inputs:
            others = np.asarray(received, dtype=np.float32).reshape(-1, self.obs_dim)
            sets = np.concatenate([own, others])[None]
            feeds.update(
                sets=sets,
                set_mask=np.ones(sets.shape[:2], dtype=bool),
                set_of=np.zeros(1, dtype=np.int64),
            )
        if "agent_index" in self.inputs:
            if agent_index is None or not 0 <= agent_index < self.n_agents:
                raise ExportedPolicyError(
                    f"this policy has agent ids: give agent_index in 0..{self.n_agents - 1}"
                )
            feeds["agent_index"] = np.array([agent_index], dtype=np.int64)
        return self.run(feeds)[0]

    def deterministic_act(self, seed: int = 0) -> Act:
        """An ``act(obs, positions)`` for ``swarm_mj.episodes.run_episodes``; message dropout
        draws from a numpy generator seeded by ``seed``."""
        rng = np.random.default_rng(seed)
        return lambda obs, positions: self.act(obs, positions, rng)

    def random_actions(self, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
        """Uniform random actions over the action space (the random baseline), drawn as the
        trainer's action heads draw them."""
        return _random_actions(self.metadata["action"], shape, rng)

    def random_env_actions(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``random_actions`` for ``obs [B, N, obs_dim]`` (``ExportedTeamPolicy``'s form)."""
        return self.random_actions(np.asarray(obs).shape[:2], rng)

    # --------------------------------------------------------------- checking
    def differences(self, env: Any) -> list[str]:
        """What differs between what this policy was trained for and ``env`` (empty: none)."""
        meta, out = self.metadata, []
        if getattr(env, "mixed", False):
            return [
                f"the env is a mixed team ({env.team.describe()}), the policy acts for one "
                "robot kind"
            ]
        task, version = env.config.task, env.task.version
        if task != meta["task"]:
            out.append(f"task {meta['task']!r} (policy) vs {task!r} (env)")
        elif version != meta.get("task_version", version):
            out.append(f"task version {meta['task_version']!r} (policy) vs {version!r} (env)")
        out += _robot_differences(meta["robot"], str(env.config.robot))
        fields = _fields(getattr(env, "obs_fields", {}))
        if int(env.obs_dim) != self.obs_dim:
            out.append(f"obs_dim {self.obs_dim} (policy) vs {env.obs_dim} (env)")
        if fields and fields != meta["obs_fields"]:
            out.append(f"obs layout {meta['obs_fields']} (policy) vs {fields} (env)")
        action = _action_layout(env.action_space)
        if action != meta["action"]:
            out.append(f"action {_describe(meta['action'])} (policy) vs {_describe(action)} (env)")
        if self.agent_id and env.n_agents != self.n_agents:
            out.append(f"{self.n_agents} agents with agent ids (policy) vs {env.n_agents} (env)")
        max_set = meta["comms"].get("max_set_size")
        if self.comms != "none" and max_set is not None and env.n_agents > max_set:
            out.append(f"sets of up to {max_set} robots (codec) vs {env.n_agents} robots (env)")
        return out

    def check(self, env: Any) -> None:
        """Raise ``PolicyMismatchError`` naming every difference if the policy cannot act in
        ``env``."""
        differs = self.differences(env)
        if differs:
            raise PolicyMismatchError(
                f"{self.path} cannot act in this env: {'; '.join(differs)}; use a policy "
                "trained for this env, or make the env the policy was trained for (task "
                f"{self.metadata['task']!r}, robot {self.metadata['robot']['robot']!r})"
            )


class ExportedTeamPolicy:
    """A mixed team's exported policies on onnxruntime, one network per robot kind in one
    graph: ``act`` takes and returns dicts group -> ``[B, n_group, ...]`` as the env does;
    ``act_one`` acts for one robot of a group from its observation and the messages it
    received. ``groups`` maps each group to its agent indices."""

    def __init__(self, session: Any, metadata: dict[str, Any], path: str = "policy"):
        self.session, self.metadata, self.path = session, metadata, path
        self.inputs = [i.name for i in session.get_inputs()]
        self.comms: str = metadata["comms"]["kind"]
        self.links: dict[str, Any] = dict(metadata["links"])
        self.n_agents: int = int(metadata["n_agents"])
        groups = metadata["groups"]
        self.groups = {g: np.asarray(e["agents"], dtype=np.intp) for g, e in groups.items()}
        self.obs_dims = {g: int(e["obs_dim"]) for g, e in groups.items()}
        self.outputs = [str(e["output"]) for e in groups.values()]
        fields = metadata["messages"]["fields"]
        self.shared = int(fields["lidar"][1])  # a message's shared fields: obs[..., :shared]
        self.message_dim = int(fields["kind"][1])
        self.kind_features = np.asarray(metadata["messages"]["kind_features"], dtype=np.float32)

    # --------------------------------------------------------------- acting
    def messages(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """``[B, n_agents, message_dim]``: every robot's message, in agent order, from the
        groups' ``obs`` (what ``env.messages`` computes)."""
        first = next(iter(obs.values()))
        out = np.empty((first.shape[0], self.n_agents, self.message_dim), np.float32)
        for group, idx in self.groups.items():
            out[:, idx, : self.shared] = obs[group][..., : self.shared]
        out[..., self.shared :] = self.kind_features
        return out

    def message(self, group: str, obs: np.ndarray, index: int = 0) -> np.ndarray:
        """The message ``[message_dim]`` robot ``index`` of ``group`` sends, from its
        observation ``[obs_dim]``."""
        own = np.asarray(obs, dtype=np.float32).reshape(-1)
        agent = int(self.groups[group][index])
        return np.concatenate([own[: self.shared], self.kind_features[agent]])

    def run(self, feeds: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The graph on ``feeds``: group -> its action rows."""
        missing = [name for name in self.inputs if name not in feeds]
        if missing:
            raise ExportedPolicyError(f"{self.path} needs the inputs {', '.join(missing)}")
        out = self.session.run(self.outputs, {name: feeds[name] for name in self.inputs})
        return {g: np.asarray(a) for g, a in zip(self.groups, out, strict=True)}

    def act(
        self,
        obs: Mapping[str, np.ndarray],
        positions: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
    ) -> dict[str, np.ndarray]:
        """Deterministic actions group -> ``[B, n_group, act_dim]`` (discrete: ``[B,
        n_group]``) from ``obs`` group -> ``[B, n_group, obs_dim]`` and ``positions [B,
        n_agents, 2]`` in agent order (needed under a limited range)."""
        if not isinstance(obs, Mapping) or set(obs) != set(self.groups):
            given = sorted(obs) if isinstance(obs, Mapping) else type(obs).__name__
            raise ExportedPolicyError(
                f"expected obs as a dict of the groups {list(self.groups)}, got {given}"
            )
        arrays = {g: np.asarray(obs[g], dtype=np.float32) for g in self.groups}
        B = next(iter(arrays.values())).shape[0]
        for group, array in arrays.items():
            want = (B, len(self.groups[group]), self.obs_dims[group])
            if array.shape != want:
                raise ExportedPolicyError(
                    f"expected obs[{group!r}] of shape {list(want)}, got {list(array.shape)}"
                )
        feeds: dict[str, np.ndarray] = {}
        set_of = None
        if "sets" in self.inputs:
            sets, mask, set_of = neighbour_sets(
                self.messages(arrays),
                positions,
                self.links["comm_range"],
                self.links["comm_dropout"],
                rng,
            )
            feeds.update(sets=np.ascontiguousarray(sets), set_mask=mask)
            set_of = set_of.reshape(B, self.n_agents)
        for group, idx in self.groups.items():
            n = len(idx)
            feeds[f"{group}/obs"] = arrays[group].reshape(B * n, -1)
            if set_of is not None:
                feeds[f"{group}/set_of"] = np.ascontiguousarray(set_of[:, idx].reshape(-1))
            feeds[f"{group}/agent_index"] = np.tile(np.arange(n, dtype=np.int64), B)
        actions = self.run(feeds)
        return {g: a.reshape(B, len(self.groups[g]), *a.shape[1:]) for g, a in actions.items()}

    def act_one(
        self,
        group: str,
        obs: np.ndarray,
        received: np.ndarray | Sequence[np.ndarray] = (),
        index: int = 0,
    ) -> np.ndarray:
        """The deterministic action of robot ``index`` of ``group`` (its index within the
        group) from its own observation ``[obs_dim]`` and the messages it ``received``
        ``[K, message_dim]`` (``message`` of each sender); its set is its own message and
        those."""
        if group not in self.groups:
            raise ExportedPolicyError(f"no group {group!r}: the groups are {list(self.groups)}")
        if not 0 <= index < len(self.groups[group]):
            raise ExportedPolicyError(
                f"group {group!r} has {len(self.groups[group])} robots: give index in "
                f"0..{len(self.groups[group]) - 1}"
            )
        own = np.asarray(obs, dtype=np.float32).reshape(1, -1)
        if own.shape[1] != self.obs_dims[group]:
            raise ExportedPolicyError(
                f"expected obs [{self.obs_dims[group]}] of {group!r}, got shape {own.shape}"
            )
        feeds: dict[str, np.ndarray] = {}
        if "sets" in self.inputs:
            others = np.asarray(received, dtype=np.float32).reshape(-1, self.message_dim)
            sets = np.concatenate([self.message(group, own, index)[None], others])[None]
            feeds.update(sets=sets, set_mask=np.ones(sets.shape[:2], dtype=bool))
        for g in self.groups:  # the other groups act for no robot here
            rows = 1 if g == group else 0
            feeds[f"{g}/obs"] = own if g == group else np.zeros((0, self.obs_dims[g]), np.float32)
            feeds[f"{g}/set_of"] = np.zeros(rows, dtype=np.int64)
            feeds[f"{g}/agent_index"] = np.full(rows, index, dtype=np.int64)
        return self.run(feeds)[group][0]

    def deterministic_act(self, seed: int = 0) -> Callable[[Any, np.ndarray], Any]:
        """An ``act(obs, positions)`` for ``swarm_mj.episodes.run_episodes``; message dropout
        draws from a numpy generator seeded by ``seed``."""
        rng = np.random.default_rng(seed)
        return lambda obs, positions: self.act(obs, positions, rng)

    def random_env_actions(
        self, obs: Mapping[str, np.ndarray], rng: np.random.Generator
    ) -> dict[str, np.ndarray]:
        """Uniform random actions of every group, drawn group by group as the trainer's
        heads draw them (the random baseline)."""
        out = {}
        for group, entry in self.metadata["groups"].items():
            shape = (np.asarray(obs[group]).shape[0], len(self.groups[group]))
            out[group] = _random_actions(entry["action"], shape, rng)
        return out

    # --------------------------------------------------------------- checking
    def differences(self, env: Any) -> list[str]:
        """What differs between the team this policy was trained for and ``env``."""
        meta, out = self.metadata, []
        task, version = env.config.task, env.task.version
        if task != meta["task"]:
            out.append(f"task {meta['task']!r} (policy) vs {task!r} (env)")
        elif version != meta.get("task_version", version):
            out.append(f"task version {meta['task_version']!r} (policy) vs {version!r} (env)")
        ours = {g: len(idx) for g, idx in self.groups.items()}
        theirs = {g: len(idx) for g, idx in getattr(env, "groups", {}).items()}
        if not getattr(env, "mixed", False) or list(ours.items()) != list(theirs.items()):
            have = ", ".join(f"{g} x{n}" for g, n in theirs.items()) or "one robot kind"
            want = ", ".join(f"{g} x{n}" for g, n in ours.items())
            return [*out, f"team {want} (policy) vs {have} (env)"]
        kinds = env.team_dict()
        for group, entry in meta["groups"].items():
            if kinds[group]["agents"] != entry["agents"]:
                out.append(
                    f"{group}'s agents {entry['agents']} (policy) vs {kinds[group]['agents']} (env)"
                )
            sha = entry["robot"].get("sha256")
            if sha and kinds[group]["sha256"] != sha:
                out.append(
                    f"robot file of {group!r} ({kinds[group]['file']}) changed since the policy "
                    "was trained (sha256 differs)"
                )
            if int(env.obs_dims[group]) != self.obs_dims[group]:
                out.append(
                    f"{group} obs_dim {self.obs_dims[group]} (policy) vs {env.obs_dims[group]} "
                    "(env)"
                )
            fields = _fields(env.group_obs_fields[group])
            if fields != entry["obs_fields"]:
                out.append(f"{group} obs layout {entry['obs_fields']} (policy) vs {fields} (env)")
            action = _action_layout(env.group_action_spaces[group])
            if action != entry["action"]:
                out.append(
                    f"{group} action {_describe(entry['action'])} (policy) vs "
                    f"{_describe(action)} (env)"
                )
        if _fields(env.message_fields) != meta["messages"]["fields"] or not np.array_equal(
            env.kind_features, self.kind_features
        ):
            out.append("the message layout or the kinds' features differ")
        return out

    def check(self, env: Any) -> None:
        """Raise ``PolicyMismatchError`` naming every difference if the team's policies
        cannot act in ``env``."""
        differs = self.differences(env)
        if differs:
            raise PolicyMismatchError(
                f"{self.path} cannot act in this env: {'; '.join(differs)}; make the env the "
                f"policy was trained for (task {self.metadata['task']!r}, robots "
                f"{self.metadata['robot']['robot']!r})"
            )


def _random_actions(
    action: Mapping[str, Any], shape: tuple[int, ...], rng: np.random.Generator
) -> np.ndarray:
    """Uniform random actions of one action layout (``_action_layout``)."""
    if action["discrete"]:
        return rng.integers(0, int(action["n"]), size=shape, dtype=np.int64)
    low = np.asarray(action["low"], dtype=np.float32)
    high = np.asarray(action["high"], dtype=np.float32)
    return rng.uniform(low, high, size=(*shape, low.size)).astype(np.float32)


def load(
    path: str | Path,
    env: Any = None,
    *,
    links: Mapping[str, Any] | None = None,
    threads: int | None = None,
) -> ExportedPolicy | ExportedTeamPolicy:
    """An exported policy (``swarm-mj export``) on onnxruntime, checked against ``env`` if
    given (a mixed team's: an ``ExportedTeamPolicy``). ``links`` (``{"comm_range": metres
    or None, "comm_dropout": p}``, either key) replaces the trained links; ``threads`` caps
    onnxruntime's intra-op threads."""
    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise ImportError(
            "running an exported policy needs onnxruntime: pip install 'swarm-mj[deploy]'"
        ) from exc
    path = Path(path)
    if not path.is_file():
        raise ExportedPolicyError(f"no exported policy at {path}; write one with swarm-mj export")
    options = ort.SessionOptions()
    if threads is not None:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    try:
        session = ort.InferenceSession(
            str(path), sess_options=options, providers=["CPUExecutionProvider"]
        )
    except Exception as exc:
        raise ExportedPolicyError(
            f"{path} is not a readable ONNX policy ({type(exc).__name__}); export it again "
            "with swarm-mj export"
        ) from exc
    text = session.get_modelmeta().custom_metadata_map.get(METADATA_KEY)
    try:
        metadata = json.loads(text) if text is not None else None
    except ValueError:
        metadata = None
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        found = metadata.get("format") if isinstance(metadata, dict) else None
        raise ExportedPolicyError(
            f"{path} is not a swarm-mj policy of format {FORMAT} (found {found!r}); export it "
            "with this version's swarm-mj export"
        )
    kind = ExportedTeamPolicy if metadata.get("mixed") else ExportedPolicy
    policy: ExportedPolicy | ExportedTeamPolicy = kind(session, metadata, str(path))
    if links:
        if policy.comms == "none":
            raise ExportedPolicyError(
                "this policy was trained without communication; links apply only to "
                "agnostic and specific policies"
            )
        unknown = sorted(set(links) - {"comm_range", "comm_dropout"})
        if unknown:
            raise ExportedPolicyError(f"unknown link settings {unknown}")
        policy.links.update(links)
        reach, loss = policy.links["comm_range"], policy.links["comm_dropout"]
        if reach is not None and not reach > 0:
            raise ExportedPolicyError(f"comm_range must be > 0 metres or None, got {reach!r}")
        if not 0 <= loss < 1:
            raise ExportedPolicyError(f"comm_dropout must be in [0, 1), got {loss!r}")
    if env is not None:
        policy.check(env)
    return policy


def load_policy(path: str, env: Any) -> Act:
    """The deterministic act of an exported policy in ``env``: a
    ``swarm_mj.episodes.PolicyLoader`` (``swarm-mj record --policy policy.onnx``)."""
    policy = load(path, env)
    return policy.deterministic_act(int(policy.metadata["train"].get("eval_seed", 0)))


# ---------------------------------------------------------------------- layouts
def _fields(fields: Mapping[str, Any]) -> dict[str, list[int]]:
    """An observation layout as ``name -> [start, stop]``."""
    out = {}
    for name, field in fields.items():
        if isinstance(field, slice):
            out[str(name)] = [int(field.start or 0), int(field.stop)]
        else:
            start, stop = field
            out[str(name)] = [int(start), int(stop)]
    return out


def _action_layout(space: Any) -> dict[str, Any]:
    """A per-agent action space as the metadata records it."""
    if hasattr(space, "n"):
        return {"discrete": True, "n": int(space.n)}
    low = np.broadcast_to(np.asarray(space.low, dtype=np.float32), space.shape)
    high = np.broadcast_to(np.asarray(space.high, dtype=np.float32), space.shape)
    return {
        "discrete": False,
        "dim": int(np.prod(space.shape)),
        "low": [float(v) for v in low.reshape(-1)],
        "high": [float(v) for v in high.reshape(-1)],
    }


def _describe(action: Mapping[str, Any]) -> str:
    if action["discrete"]:
        return f"discrete of {action['n']}"
    return f"box of {action['dim']} in [{action['low']}, {action['high']}]"


def _robot_differences(saved: Mapping[str, Any], robot: str) -> list[str]:
    """The robot a policy was trained with vs ``robot`` (a name or path): the same name or
    the same file bytes is the same robot; an edited file is another."""
    from swarm_mj.robots import robot_sha256

    name, sha = str(saved["robot"]), saved.get("sha256")
    now = robot_sha256(robot)
    if sha and now == sha:
        return []
    if robot != name:
        return [f"robot {name!r} (policy) vs {robot!r} (env)"]
    if sha and now != sha:
        return [f"robot file {robot} changed since the policy was trained (sha256 differs)"]
    return []
