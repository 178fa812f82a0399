"""The run folder on disk: config, metric logs, checkpoints, and the frozen codec's identity.

A run folder holds ``config.json`` (train + env config, the codec's identity),
``metrics.jsonl`` (one line per iteration), ``eval.jsonl`` (one line per evaluation),
``checkpoint.pt`` (the latest, written atomically), ``codec.pt`` when ``--comms
specific`` trains its encoder there, and ``policy.pt`` (the final policy alone) where the
experiments export it. Every write that replaces a file goes through a temporary sibling and
a rename, so a kill never leaves a torn file.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from swarm_mj.errors import UserError, WriteError
from swarm_mj.outputs import atomic_write
from swarm_mj.robots import robot_sha256  # the library's: a run and an export keep it
from training.config import TrainConfig

CHECKPOINT = "checkpoint.pt"
CHECKPOINT_FORMAT = "swarm_mj.ippo/1"
CODEC = "codec.pt"
POLICY = "policy.pt"
POLICY_KEYS = ("format", "iteration", "global_step", "config", "agent", "codec")
"""What ``policy.pt`` keeps of a checkpoint: enough for ``load_policy``, not to resume."""
RESUMABLE = ("steps", "checkpoint_every", "eval_every", "eval_episodes", "eval_seed")
"""Fields --resume may change: they decide how long and how often, not what is learnt."""
NOT_DECIDING = (*RESUMABLE, "threads", "codec")
"""Fields a run's checkpoint and its config may differ in: the above, the threads, and the
codec's path (its bytes are checked by their sha256)."""
LATENT_STATS_SETS = 16384
"""At most this many rollout sets (evenly strided) fit a task-specific codec's latent
statistics when it is saved."""


# ---------------------------------------------------------------------- plain files
def torch_save(payload: Any, path: Path) -> None:
    """``torch.save`` through a Python file, so that a full disk is an ``OSError`` with its
    errno (torch's own writer reports it as a bare ``RuntimeError``)."""
    with open(path, "wb") as f:
        torch.save(payload, f)


def json_safe(value: Any) -> Any:
    """``value`` with non-finite floats as None and numpy scalars as Python ones."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return json_safe(value.item())
    return value


def append_jsonl(path: Path, row: dict) -> None:
    """Append one row; on a full disk the row may be torn, which ``truncate_jsonl`` drops on
    ``--resume``."""
    try:
        with path.open("a") as f:
            f.write(json.dumps(json_safe(row)) + "\n")
    except OSError as exc:
        raise WriteError(exc, path, "appending to") from exc


def truncate_jsonl(path: Path, iterations: int) -> None:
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
    atomic_write(path, lambda tmp: tmp.write_text("".join(kept)))


def write_run_config(run: Path, run_config: dict[str, Any]) -> None:
    atomic_write(
        run / "config.json",
        lambda tmp: tmp.write_text(json.dumps(json_safe(run_config), indent=2)),
    )


def read_run_config(run: Path) -> dict[str, Any]:
    """The run's ``config.json``, or one clear error if it is missing or broken."""
    path = run / "config.json"
    if not path.is_file():
        raise UserError(f"no {path}: {run} is not a run folder written by swarm-mj train")
    try:
        saved = json.loads(path.read_text())
        if not isinstance(saved, dict) or not isinstance(saved.get("train"), dict):
            raise ValueError("no 'train' section")
    except (ValueError, UnicodeDecodeError) as exc:
        raise UserError(
            f"{path} is not a readable run config ({exc}); restore it or start a new run"
        ) from None
    return saved


# ---------------------------------------------------------------------- the frozen codec
def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def codec_record(cfg: TrainConfig) -> dict[str, Any] | None:
    """The codec's identity as ``config.json`` keeps it: the path given, the absolute path
    and the file's sha256."""
    if cfg.codec is None:
        return None
    path = Path(cfg.codec)
    return {
        "path": str(path),
        "abspath": str(path.resolve()),
        "sha256": sha256(path) if path.is_file() else None,
    }


def saved_codec_record(run: Path) -> dict[str, Any] | None:
    return read_run_config(run).get("codec")


def check_codec_unchanged(cfg: TrainConfig, saved: dict[str, Any] | None) -> TrainConfig:
    """Find the run's frozen codec (as given, else by absolute path) and refuse a changed one."""
    if cfg.codec is None or saved is None:
        return cfg
    for candidate in (Path(saved["path"]), Path(saved["abspath"])):
        if candidate.is_file():
            if saved.get("sha256") and sha256(candidate) != saved["sha256"]:
                raise UserError(
                    f"codec {candidate} changed since this run started "
                    "(sha256 differs); restore it or start a new run"
                )
            return dataclasses.replace(cfg, codec=str(candidate))
    raise UserError(
        f"the run's codec {saved['path']} is missing; restore it to resume or evaluate this run"
    )


# ---------------------------------------------------------------------- the robot file
def robot_record(cfg: TrainConfig) -> dict[str, Any]:
    """The robot a run learns with: its name or path and the sha256 of its files; a mixed
    team's ``kinds`` name each kind's file and sha256 (group -> ``{"robot", "sha256"}``),
    and its ``sha256`` is that of those records together."""
    kinds = team_kinds(cfg.robot)
    if kinds is None:  # one kind, maybe written as a team (disc:4)
        return {"robot": cfg.robot, "sha256": robot_sha256(_one_kind(cfg.robot))}
    records = {group: {"robot": entry, "sha256": robot_sha256(entry)} for group, entry in kinds}
    known = all(r["sha256"] for r in records.values())
    team_sha = hashlib.sha256(json.dumps(records, sort_keys=True).encode()).hexdigest()
    return {"robot": cfg.robot, "sha256": team_sha if known else None, "kinds": records}


def team_kinds(robot: str) -> list[tuple[str, str]] | None:
    """A mixed team's kinds as (group, the team's entry naming its file), in team order;
    None for a one-kind team (written as a team or not)."""
    from swarm_mj.robots import resolve_robot_path
    from swarm_mj.team import canonical_team, is_team, team_members

    if not is_team(robot) or not is_team(spec := canonical_team(robot)[0]):
        return None
    kinds: dict[Path, tuple[str, str]] = {}
    for entry in team_members(spec):
        try:
            path = resolve_robot_path(entry)
        except UserError:  # a missing robot: the env names it when it is built
            path = Path(entry)
        kinds.setdefault(path, (path.stem, entry))
    return list(kinds.values())


def _one_kind(robot: str) -> str:
    """A one-kind team's robot entry (``disc:4`` -> ``disc``); a plain name as it is."""
    from swarm_mj.team import canonical_team, is_team

    return canonical_team(robot)[0] if is_team(robot) else robot


def check_robot_unchanged(cfg: TrainConfig, saved: dict[str, Any] | None) -> None:
    """Refuse a robot file, or a file it includes or names, edited since the run started:
    its physics would not be the physics the policy learnt (runs from before this record
    was kept are not checked). A mixed team's kinds are checked one by one, and the
    message names the kind whose file changed."""
    if saved and isinstance(saved.get("kinds"), dict):
        for group, kind in saved["kinds"].items():
            if kind.get("sha256"):
                _check_file_unchanged(
                    str(kind["robot"]), kind["sha256"], f" (the team's {group!r})"
                )
        return
    if not saved or not saved.get("sha256"):
        return
    _check_file_unchanged(_one_kind(cfg.robot), saved["sha256"], "")


def _check_file_unchanged(robot: str, saved_sha: str, what: str) -> None:
    now = robot_sha256(robot)
    if now != saved_sha:
        state = (
            "or a file it includes is missing"
            if now is None
            else "or a file it includes changed since this run started (sha256 differs)"
        )
        raise UserError(
            f"robot file {robot}{what} {state}; restore it, or start a new run with the new robot"
        )


def same_robot(a: str, b: str) -> bool:
    """Whether two robot names or paths name the same MJCF model (same name, or files with
    the same bytes)."""
    if a == b:
        return True
    sha_a, sha_b = robot_sha256(a), robot_sha256(b)
    return sha_a is not None and sha_a == sha_b


# ---------------------------------------------------------------------- checkpoints
def resolve_checkpoint(path: Path) -> Path:
    """A run folder's ``checkpoint.pt``, or the checkpoint file given."""
    if path.is_dir():
        path = path / CHECKPOINT
    if not path.is_file():
        raise UserError(
            f"no checkpoint at {path}; give a run folder written by swarm-mj "
            "train or its checkpoint.pt"
        )
    return path


def load_checkpoint(path: Path) -> dict[str, Any]:
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise UserError(f"{path} is not a readable checkpoint ({type(exc).__name__})") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise UserError(f"{path} is not a {CHECKPOINT_FORMAT} checkpoint")
    return ckpt


def save_checkpoint(run: Path, state: dict[str, Any]) -> None:
    """``state`` (networks, optimiser, generators, counters, config) as ``RUN/checkpoint.pt``."""
    payload = {"format": CHECKPOINT_FORMAT, **state}
    atomic_write(run / CHECKPOINT, lambda tmp: torch_save(payload, tmp))


def save_policy(run: Path) -> Path:
    """``RUN/policy.pt``: the latest checkpoint without the optimiser and generator state
    (a third of its size), which deploys the policy on any machine but cannot resume it."""
    ckpt = load_checkpoint(run / CHECKPOINT)
    policy = {key: ckpt[key] for key in POLICY_KEYS}
    atomic_write(run / POLICY, lambda tmp: torch_save(policy, tmp))
    return run / POLICY


def ship_specific_codec(
    run: Path,
    codec,
    set_x: torch.Tensor,
    set_mask: torch.Tensor,
    metadata: dict[str, Any],
) -> None:
    """Save a task-specific encoder as ``RUN/codec.pt``, loadable frozen by another run.

    It ships latent statistics of this task's latest rollout sets (the agnostic codec's come
    from its pre-training sets), so both kinds reach a frozen-codec policy scaled alike.
    """
    shipped = copy.deepcopy(codec)
    x, mask = set_x.flatten(0, 2), set_mask.flatten(0, 2)
    stride = max(1, x.shape[0] // LATENT_STATS_SETS)
    shipped.fit_latent_normalisation(x[::stride], mask[::stride])
    shipped.save(run / CODEC, metadata={"kind": "task-specific", "trained_by": "ppo", **metadata})


def starting_checkpoint(run: Path, resume: bool) -> dict[str, Any] | None:
    """The checkpoint a resume starts from (None for a fresh run, and for a resumed one cut
    before its first checkpoint, which starts again from step 0), after refusing a folder
    whose state does not match the request."""
    ckpt_path = run / CHECKPOINT
    if resume:
        if ckpt_path.is_file():
            return load_checkpoint(ckpt_path)
        if not (run / "config.json").is_file():
            raise UserError(f"nothing to resume: no {ckpt_path}; start the run without --resume")
        for name in ("metrics.jsonl", "eval.jsonl"):  # rows of the cut start are dropped
            truncate_jsonl(run / name, 0)
        return None
    if ckpt_path.exists():
        raise UserError(
            f"{run} already holds a run; pass --resume to continue it or choose another --out"
        )
    stale = [name for name in ("metrics.jsonl", "eval.jsonl") if (run / name).exists()]
    if stale:  # a run cut before its first checkpoint: appending would mix two runs
        raise UserError(
            f"{run} holds {' and '.join(stale)} but no checkpoint (a run stopped before its "
            "first checkpoint); pass --resume to start it again from step 0, or delete those "
            "files, or choose another --out"
        )
    return None


def _plain(config: dict[str, Any]) -> dict[str, Any]:
    """A config as JSON holds it (tuples as lists), so that two records compare by value."""
    return json.loads(json.dumps(json_safe(config)))


def config_differences(
    ckpt_config: dict[str, Any], config: dict[str, Any], ignore: tuple[str, ...] = NOT_DECIDING
) -> list[str]:
    """'field: value in the checkpoint, value now' for every field both records hold that
    decides the run and differs; a field newer than the checkpoint counts as the value runs
    had before it existed (``FIELDS_ADDED``), so a later default cannot slip into a resume."""
    from training.config import FIELDS_ADDED

    saved, now = _plain({**FIELDS_ADDED, **ckpt_config}), _plain(config)
    return [
        f"{key} {saved[key]!r} in the checkpoint, {now[key]!r} in the config"
        for key in sorted(saved.keys() & now.keys())
        if key not in ignore and saved[key] != now[key]
    ]


def check_same_run(ckpt: dict[str, Any], cfg: TrainConfig, where: Path, doing: str) -> None:
    """Refuse a checkpoint whose run is not ``cfg`` (an edited config.json, a checkpoint of
    another run copied in), naming each difference."""
    differs = config_differences(ckpt.get("config") or {}, cfg.to_dict())
    if differs:
        raise UserError(
            f"cannot {doing} {where}: its checkpoint is not the run its config.json describes "
            f"({'; '.join(differs)}); restore the run's own config.json or checkpoint.pt, or "
            "start a new run"
        )


def check_resume(run: Path, ckpt: dict[str, Any], cfg: TrainConfig) -> dict[str, Any] | None:
    """Refuse a resume that would not continue the run its checkpoint holds: another config,
    an edited robot, or a ``steps`` below what the run has done. Returns the robot record
    the run started with."""
    check_same_run(ckpt, cfg, run, "resume")
    robot = ckpt.get("robot") or read_run_config(run).get("robot")
    check_robot_unchanged(cfg, robot)
    if cfg.num_iterations < ckpt["iteration"]:
        raise UserError(
            f"--steps {cfg.steps:,} is below the {ckpt['global_step']:,} env steps this run "
            f"has done ({ckpt['iteration']} iterations): a resume cannot undo them; give "
            f"--steps of at least {ckpt['global_step']:,}, or evaluate the run as it is"
        )
    return robot


def next_episode_file(folder: Path) -> Path:
    """``folder/eval-NNN.mcap`` numbered one past the highest there, so that a name never
    collides with a file of an earlier invocation, even after some were deleted."""
    numbers = [-1]
    if folder.is_dir():
        for path in folder.glob("eval-*.mcap"):
            digits = path.stem.removeprefix("eval-")
            if digits.isdigit():
                numbers.append(int(digits))
    return folder / f"eval-{max(numbers) + 1:03d}.mcap"
