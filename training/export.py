"""Exporting a trained policy for deployment (``swarm-mj export RUN --out policy.onnx``).

One file holds what acting needs: the frozen codec's encoder with its normalisation, the
latent standardisation and the policy network's deterministic action (the mean clipped to
the action box, or the argmax), with metadata naming the task, robot, observation and action
layouts, comms, links, the run and the versions. ``swarm_mj.deploy`` runs it with
onnxruntime and no torch; its docstring is the graph's contract (inputs, output, metadata).
``--format torchscript`` writes the same graph as a TorchScript file (metadata in its extra
file ``swarm_mj.json``), for C++ deployments with libtorch.

The torch policy's own deterministic action is the reference: ``ActingGraph`` computes the
same function from the same modules (tests compare both within 1e-5 on every task, robot
and comms variant). A mixed team's run is one file too: ``TeamActingGraph``, one graph
with the team's one codec and each group's network, inputs ``GROUP/obs`` and outputs
``GROUP/action`` (``swarm_mj.deploy`` documents them).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

import swarm_mj
from swarm_mj.deploy import FORMAT, INPUTS, METADATA_KEY, OUTPUT, _action_layout, _fields
from swarm_mj.errors import EXIT_USER_ERROR, UserError
from swarm_mj.outputs import atomic_write, check_new
from training.checkpoint import resolve_checkpoint
from training.config import TrainConfig
from training.policy import Policy, TeamPolicy, load_policy

FORMATS = ("onnx", "torchscript")
OPSET = 18


# ---------------------------------------------------------------------- the graph
class ActingGraph(nn.Module):
    """A ``Policy``'s deterministic action as one graph over the inputs ``swarm_mj.deploy``
    documents; ``input_names`` are those this policy uses."""

    def __init__(self, policy: Policy, codec: bool = True):
        super().__init__()
        comms, head = policy.comms, policy.head
        # copies, frozen: exporting leaves the policy (and its gradients) as it was; a
        # team's groups share one codec (``TeamActingGraph``), so theirs hold none
        self.codec = copy.deepcopy(comms.codec) if codec else None
        self.standardise = bool(comms.standardise)
        self.latent_dim = int(comms.latent_dim)
        self.actor = copy.deepcopy(policy.agent.actor)
        self.discrete = bool(head.discrete)
        self.n_agents = policy.n_agents
        self.agent_id = bool(policy.agent_id)
        if not self.discrete:
            self.register_buffer("low", torch.as_tensor(np.array(head.low), dtype=torch.float32))
            self.register_buffer("high", torch.as_tensor(np.array(head.high), dtype=torch.float32))
        names = ["obs"]
        if self.codec is not None:
            names += ["sets", "set_mask", "set_of"]
        if self.agent_id:
            names.append("agent_index")
        self.input_names = [name for name in INPUTS if name in names]
        self.requires_grad_(False)

    def latents(self, sets: torch.Tensor, set_mask: torch.Tensor) -> torch.Tensor:
        return encode_sets(self.codec, self.standardise, sets, set_mask)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        given = dict(zip(self.input_names, inputs, strict=True))
        obs = given["obs"]
        if self.codec is None:
            z = obs.new_zeros((obs.shape[0], self.latent_dim))
        else:
            z = self.latents(given["sets"], given["set_mask"])[given["set_of"]]
        return self.act(z, obs, given.get("agent_index"))

    def act(
        self, z: torch.Tensor, obs: torch.Tensor, agent_index: torch.Tensor | None
    ) -> torch.Tensor:
        """The deterministic action of rows ``[latent, obs(, one-hot id)]``."""
        parts = [z, obs]
        if self.agent_id:
            assert agent_index is not None
            ids = nn.functional.one_hot(agent_index, self.n_agents)
            parts.append(ids.to(obs.dtype))
        out = self.actor(torch.cat(parts, dim=-1))
        if self.discrete:
            return out.argmax(dim=-1)
        return torch.minimum(torch.maximum(out, self.low), self.high)

    def example_inputs(self, obs_dim: int, rows: int = 3, slots: int = 3) -> tuple:
        """Inputs of the right dtypes for tracing: ``rows`` robots, one set of ``slots``."""
        example = {
            "obs": torch.zeros(rows, obs_dim),
            "sets": torch.zeros(rows, slots, obs_dim),
            "set_mask": torch.ones(rows, slots, dtype=torch.bool),
            "set_of": torch.arange(rows),
            "agent_index": torch.arange(rows) % self.n_agents,
        }
        return tuple(example[name] for name in self.input_names)


def encode_sets(codec, standardise: bool, sets: torch.Tensor, set_mask: torch.Tensor):
    """``SetAutoencoder.encode`` without its input checks (a graph cannot raise) and with
    an unstable sort: elements tie only when identical, and then contribute alike."""
    xn = codec.normalise(torch.where(set_mask.unsqueeze(-1), sets, codec.obs_mean))
    rank = (xn * codec.rank.weight[0]).sum(-1) + codec.rank.bias[0]
    order = torch.argsort(torch.where(set_mask, rank, torch.inf), dim=1)
    xs = torch.gather(xn, 1, order.unsqueeze(-1).expand_as(xn))
    ms = torch.gather(set_mask, 1, order)
    z = codec._encode_sorted(xs, ms, torch.gather(rank, 1, order))
    return (z - codec.latent_mean) / codec.latent_std if standardise else z


class TeamActingGraph(nn.Module):
    """A mixed team's deterministic actions as one graph: the team's one codec encodes the
    received sets of messages (``sets``, ``set_mask``: ``env.messages``' layout) once, and
    each group's network acts on its rows, with inputs ``GROUP/obs`` (``GROUP/set_of``,
    ``GROUP/agent_index``) and output ``GROUP/action`` (``swarm_mj.deploy``)."""

    def __init__(self, team: TeamPolicy):
        super().__init__()
        comms = team.comms
        self.codec = copy.deepcopy(comms.codec)
        self.standardise = bool(comms.standardise)
        self.latent_dim = int(comms.latent_dim)
        self.groups = list(team.policies)
        self.parts = nn.ModuleList(
            [ActingGraph(policy, codec=False) for policy in team.policies.values()]
        )
        self.message_dim = int(team.element_dim)
        self.input_names = ["sets", "set_mask"] if self.codec is not None else []
        self.group_inputs: dict[str, list[str]] = {}
        for group, part in zip(self.groups, self.parts, strict=True):
            names = [f"{group}/obs"]
            if self.codec is not None:
                names.append(f"{group}/set_of")
            if part.agent_id:
                names.append(f"{group}/agent_index")
            self.group_inputs[group] = names
            self.input_names += names
        self.output_names = [f"{group}/{OUTPUT}" for group in self.groups]
        self.requires_grad_(False)

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        given = dict(zip(self.input_names, inputs, strict=True))
        latents = None
        if self.codec is not None:
            latents = encode_sets(self.codec, self.standardise, given["sets"], given["set_mask"])
        out = []
        for group, part in zip(self.groups, self.parts, strict=True):
            obs = given[f"{group}/obs"]
            if latents is None:
                z = obs.new_zeros((obs.shape[0], self.latent_dim))
            else:
                z = latents[given[f"{group}/set_of"]]
            out.append(part.act(z, obs, given.get(f"{group}/agent_index")))
        return tuple(out)

    def example_inputs(self, obs_dims: dict[str, int], slots: int = 3) -> tuple:
        """Inputs for tracing: group k has k + 2 robots (sizes differ, so none is fixed to
        another's), all of them in one set of ``slots``."""
        example = {
            "sets": torch.zeros(1, slots, self.message_dim),
            "set_mask": torch.ones(1, slots, dtype=torch.bool),
        }
        for k, (group, part) in enumerate(zip(self.groups, self.parts, strict=True)):
            rows = k + 2
            example[f"{group}/obs"] = torch.zeros(rows, obs_dims[group])
            example[f"{group}/set_of"] = torch.zeros(rows, dtype=torch.int64)
            example[f"{group}/agent_index"] = torch.arange(rows) % part.n_agents
        return tuple(example[name] for name in self.input_names)


# ---------------------------------------------------------------------- metadata
def policy_metadata(
    cfg: TrainConfig, env: Any, policy: Policy, source: dict[str, Any] | None = None
) -> dict[str, Any]:
    """What the exported file records of the policy: ``swarm_mj.deploy`` reads it."""
    from swarm_mj.robots import robot_sha256

    comms = policy.comms
    robot = (source or {}).get("robot") or {"robot": cfg.robot, "sha256": robot_sha256(cfg.robot)}
    graph = ActingGraph(policy)
    return {
        "format": FORMAT,
        "task": cfg.task,
        "task_version": env.task.version,
        "robot": robot,
        "n_agents": int(env.n_agents),
        "agent_id": bool(cfg.agent_id),
        "obs_dim": int(env.obs_dim),
        "obs_fields": _fields(getattr(env, "obs_fields", {})),
        "action": _action_layout(env.action_space),
        "comms": _comms_record(cfg, comms),
        "links": comms.links.to_dict(),
        "inputs": graph.input_names,
        "output": OUTPUT,
        "groups": {str(env.robot.name): {"inputs": graph.input_names, "output": OUTPUT}},
        "train": cfg.to_dict(),
        "env": env.config_dict(),
        "source": {k: v for k, v in (source or {}).items() if k != "robot"},
        "versions": _versions(),
    }


def _versions() -> dict[str, Any]:
    """The versions that made the exported file."""
    return {
        "swarm_mj": swarm_mj.__version__,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "opset": OPSET,
    }


def _comms_record(cfg: TrainConfig, comms: Any) -> dict[str, Any]:
    """The exported file's ``comms``: the variant, the latent's size and standardisation,
    and the frozen codec's config and source (None without one)."""
    codec = comms.codec
    return {
        "kind": cfg.comms,
        "latent_dim": int(comms.latent_dim),
        "standardised": bool(comms.standardise),
        "max_set_size": None if codec is None else int(codec.max_set_size),
        "codec": None if codec is None else {**codec.config, **_codec_source(codec)},
    }


def team_metadata(
    cfg: TrainConfig, env: Any, team: TeamPolicy, source: dict[str, Any] | None = None
) -> dict[str, Any]:
    """What the exported file records of a mixed team's policies: the team's robot record
    (each kind's file and sha256), the message layout and every agent's kind features
    (``swarm_mj.deploy`` builds the messages from them), and per group its agents, robot,
    observation and action layouts and its inputs and output in the one graph."""
    from training.checkpoint import robot_record

    comms = team.comms
    robot = (source or {}).get("robot")
    if not (robot and robot.get("kinds")):  # a run from before each kind was recorded
        robot = robot_record(cfg)
    graph = TeamActingGraph(team)
    kinds = env.team_dict()
    groups = {}
    for group, policy in team.policies.items():
        groups[group] = {
            "agents": kinds[group]["agents"],
            "robot": {"robot": kinds[group]["robot"], "sha256": kinds[group]["sha256"]},
            "agent_id": bool(policy.agent_id),
            "obs_dim": int(env.obs_dims[group]),
            "obs_fields": _fields(env.group_obs_fields[group]),
            "action": _action_layout(env.group_action_spaces[group]),
            "inputs": graph.group_inputs[group],
            "output": f"{group}/{OUTPUT}",
        }
    return {
        "format": FORMAT,
        "mixed": True,
        "task": cfg.task,
        "task_version": env.task.version,
        "robot": robot,
        "n_agents": int(env.n_agents),
        "agent_id": bool(cfg.agent_id),
        "messages": {
            "fields": _fields(env.message_fields),
            "kind_features": env.kind_features.tolist(),
        },
        "comms": _comms_record(cfg, comms),
        "links": comms.links.to_dict(),
        "inputs": graph.input_names,
        "outputs": graph.output_names,
        "groups": groups,
        "train": cfg.to_dict(),
        "env": env.config_dict(),
        "source": {k: v for k, v in (source or {}).items() if k != "robot"},
        "versions": _versions(),
    }


def _codec_source(codec) -> dict[str, Any]:
    meta = getattr(codec, "metadata", {}) or {}
    return {k: meta[k] for k in ("path", "kind", "task", "robot") if meta.get(k) is not None}


# ---------------------------------------------------------------------- writing
def export_policy(
    policy: Policy, metadata: dict[str, Any], out: str | Path, fmt: str = "onnx"
) -> Path:
    """Write ``policy``'s acting graph and ``metadata`` to ``out`` (atomically)."""
    if fmt not in FORMATS:
        raise UserError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    out = Path(out)
    graph: ActingGraph | TeamActingGraph
    if isinstance(policy, TeamPolicy):  # a mixed team: one graph, each group's outputs
        graph = TeamActingGraph(policy).eval()
        dims = {group: int(entry["obs_dim"]) for group, entry in metadata["groups"].items()}
        example = graph.example_inputs(dims)
        outputs = graph.output_names
    else:
        graph = ActingGraph(policy).eval()
        example = graph.example_inputs(int(metadata["obs_dim"]))
        outputs = [OUTPUT]
    text = json.dumps(metadata)
    if fmt == "torchscript":
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            traced = torch.jit.trace(graph, example, check_trace=False)

        def save(tmp: Path) -> None:
            with warnings.catch_warnings():  # torch deprecates TorchScript for torch.export
                warnings.simplefilter("ignore", DeprecationWarning)
                torch.jit.save(traced, str(tmp), _extra_files={"swarm_mj.json": text})

        atomic_write(out, save)
        return out
    atomic_write(out, lambda tmp: _write_onnx(graph, example, text, tmp, outputs))
    return out


def _write_onnx(
    graph: ActingGraph | TeamActingGraph,
    example: tuple,
    text: str,
    path: Path,
    outputs: list[str],
) -> None:
    import onnx
    from torch.export import Dim

    rows, sets, slots = Dim("robots"), Dim("sets"), Dim("slots")
    axes = {
        "obs": {0: rows},
        "sets": {0: sets, 1: slots},
        "set_mask": {0: sets, 1: slots},
        "set_of": {0: rows},
        "agent_index": {0: rows},
    }
    for k, group in enumerate(getattr(graph, "groups", [])):  # a team: each group's rows
        group_rows = Dim(f"robots_{k}")
        for name in ("obs", "set_of", "agent_index"):
            axes[f"{group}/{name}"] = {0: group_rows}
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            graph,
            example,
            input_names=graph.input_names,
            output_names=outputs,
            dynamic_shapes=(tuple(axes[name] for name in graph.input_names),),  # *inputs
            opset_version=OPSET,
            dynamo=True,
            verbose=False,
        )
    model = program.model_proto
    entry = model.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, text
    model.producer_name = "swarm-mj"
    onnx.save_model(model, str(path))


def export_run(
    run: str | Path, out: str | Path, fmt: str = "onnx", *, force: bool = False
) -> dict[str, Any]:
    """Export a run folder's (or checkpoint's) policy to ``out``; returns the metadata."""
    check_new(out, force=force, what="exported policy")
    checkpoint = resolve_checkpoint(Path(run))
    cfg, env, policy, ckpt = load_policy(checkpoint)
    source = {
        "checkpoint": str(checkpoint),
        "iteration": int(ckpt["iteration"]),
        "global_step": int(ckpt["global_step"]),
        "robot": ckpt.get("robot"),
    }
    if isinstance(policy, TeamPolicy):  # a mixed team: one policy per robot kind
        metadata = team_metadata(cfg, env, policy, source)
    else:
        metadata = policy_metadata(cfg, env, policy, source)
    export_policy(policy, metadata, out, fmt)
    return metadata


# ---------------------------------------------------------------------- command line
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm-mj export",
        description="Export a run's policy (codec encoder, latent standardisation, "
        "deterministic action) to one ONNX file that swarm_mj.deploy runs without torch.",
    )
    parser.add_argument(
        "run", metavar="RUN_OR_CHECKPOINT", help="a run folder or a checkpoint file"
    )
    parser.add_argument("--out", required=True, metavar="PATH", help="the file to write")
    parser.add_argument(
        "--format",
        choices=FORMATS,
        default="onnx",
        help="onnx (default; runs on onnxruntime) or torchscript (libtorch)",
    )
    parser.add_argument("--force", action="store_true", help="overwrite an existing --out")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``swarm-mj export``; bad inputs exit with status 2 and one line."""
    args = build_parser().parse_args(argv)
    try:
        meta = export_run(args.run, args.out, args.format, force=args.force)
    except UserError as exc:
        print(f"swarm-mj export: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_USER_ERROR) from None
    links = meta["links"]
    reach = "full" if links["comm_range"] is None else f"{links['comm_range']:g} m"
    if meta.get("mixed"):
        sizes = ", ".join(f"{g} obs {e['obs_dim']}" for g, e in meta["groups"].items())
        what = f"team {meta['robot']['robot']}, comms"
        shape = f"{sizes}, outputs {', '.join(meta['outputs'])}"
    else:
        what = f"robot {meta['robot']['robot']}, comms"
        shape = f"obs {meta['obs_dim']}, inputs {', '.join(meta['inputs'])}"
    print(
        f"{args.out}: task {meta['task']}, {what} {meta['comms']['kind']} (links {reach}, "
        f"dropout {links['comm_dropout']:g}), {shape}"
    )
    return 0


if __name__ == "__main__":  # a machine failure or Ctrl-C is one line, as in swarm-mj
    from swarm_mj.errors import run_reporting

    raise SystemExit(run_reporting("python -m training.export", main))
