"""Write episodes of a batched env to one self-contained MCAP file.

Use::

    env = swarm_mj.make_env("discovery", seed=0)
    with EpisodeWriter("logs/episodes/run.mcap", env) as writer:
        obs, info = env.reset(seed=0)
        writer.write_reset(obs, seed=0)
        while ...:
            actions = policy(obs)
            obs, rewards, terminated, truncated, info = env.step(actions)
            writer.write_step(actions, obs, rewards, terminated, truncated, info,
                              latents=None, recon_error=None, ood=None)

Call each ``write_*`` right after the env call it logs: it also reads the poses and, at
episode boundaries, the exact state from the env. ``record_episodes`` runs a policy
through this loop; ``McapEpisodeSink`` is the same writer behind the trainer's
evaluation-episode hooks (``on_reset`` / ``on_step`` / ``close``).

What a file holds (the step in protobuf, exact; the views in Foxglove's own schemas, in
protobuf, from the Foxglove SDK; the rare records in JSON):

========================  ==========================  ====================================
topic                     schema                      one message
========================  ==========================  ====================================
``/swarm/reset``          ``swarm_mj.Reset`` (JSON)   per ``reset``: seed, label,
                                                      iteration, observations, poses
``/swarm/step``           ``swarm_mj.Step``           per control step, all worlds:
                          (protobuf)                  actions, rewards, named reward
                                                      terms, events, contacts,
                                                      termination, observations, poses
                                                      (x, y, yaw, every joint's qpos,
                                                      props), velocities; optional
                                                      latents, reconstruction error, OOD
``/swarm/episode``        ``swarm_mj.Episode`` (JSON) per episode start and end (return,
                                                      length, why it ended)
``/swarm/state``          ``swarm_mj.State`` (JSON)   ``env.get_state()`` at every reset
                                                      and after every step that began an
                                                      episode
``/foxglove/scene``       ``foxglove.SceneUpdate``    per control step: the state its
                                                      action was taken in (robots, props)
``/world_W/poses``        ``foxglove.PosesInFrame``   per control step: world W's robots,
                                                      then its props (channel metadata
                                                      ``names``)
``/world_W/lidar``        ``foxglove.PointCloud``     ... where its lidar rays hit
``/foxglove/tf``          ``foxglove.FrameTransforms``  per reset: each world's frame
``/foxglove/arena``       ``foxglove.SceneUpdate``    per reset: floors and walls
========================  ==========================  ====================================

``/swarm/step`` holds each array's raw bytes (``swarm_mj.record.arrays``): exact, in the
env's own dtypes. A step message at time ``T`` describes the control step that starts at
``T``: the scene at ``T`` shows the state the actions were chosen in, the step message the
actions and what followed (poses and observations after the step; after an autoreset, of
the new episode, as the env returns them). Times advance by ``control_dt`` per step from
the recording's start (wall clock).

The file also carries the metadata record ``swarm_mj`` (resolved config, seed, task,
robot, package versions) and the compiled scene MJCF and robot file as attachments. It is
written by the Foxglove SDK's MCAP writer (native code) in zstd chunks, each closed (written
and flushed to the OS) at every episode end and once ``chunk_size`` bytes of messages are
pending, so a killed process loses at most the chunk in progress;
``swarm_mj.record.reader`` recovers the rest. The file is locked (``flock``) while it is
written: a second writer of the same file is refused.
"""

from __future__ import annotations

import base64
import contextlib
import datetime
import fcntl
import json
import os
import platform
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
import orjson
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

import swarm_mj
from swarm_mj.episodes import EpisodeSink
from swarm_mj.errors import UserError
from swarm_mj.outputs import check_name_lengths, check_not_held
from swarm_mj.record.arrays import LAYOUT_KEY, Layout
from swarm_mj.record.foxglove import (
    SCHEMAS,
    SceneBuilder,
    SceneSpec,
    agent_shapes,
    frame_transforms,
)
from swarm_mj.scene import ARENA_HALF
from swarm_mj.sim import lidar_directions

FORMAT = "swarm-mj-episodes"
FORMAT_VERSION = 2
"""1: every message JSON (read still); 2: ``/swarm/step`` in protobuf, Foxglove's schemas in
protobuf, per-world poses and lidar points."""
METADATA_NAME = "swarm_mj"
"""Name of the metadata record every recording has: how a reader knows the file is ours."""
CHANNELS_METADATA = "swarm_mj.channels"
"""Metadata record after the first step: the swarm-mj channels, for a damaged file."""
SCENE_ATTACHMENT = "scene.xml"
ROBOT_ATTACHMENT_PREFIX = "robot/"

TOPIC_RESET = "/swarm/reset"
TOPIC_STEP = "/swarm/step"
TOPIC_EPISODE = "/swarm/episode"
TOPIC_STATE = "/swarm/state"
TOPIC_SCENE = "/foxglove/scene"
TOPIC_TF = "/foxglove/tf"
TOPIC_ARENA = "/foxglove/arena"
STEP_SCHEMA = "swarm_mj.Step"


def world_topic(world: int, kind: str) -> str:
    """``/world_W/poses``, ``/world_W/lidar``."""
    return f"/world_{world}/{kind}"


TOUCH_TOLERANCE = 1e-3
"""Centre distances within this of touching count as contact (as the tasks count it)."""

_ARRAY = {"type": "array"}
SWARM_SCHEMAS: dict[str, dict[str, Any]] = {
    "swarm_mj.Reset": {
        "title": "swarm_mj.Reset",
        "type": "object",
        "description": "All worlds were reset; the first observations and poses.",
        "properties": {
            "step": {"type": "integer"},
            "seed": {"type": ["integer", "null"]},
            "label": {"type": ["string", "null"]},
            "iteration": {"type": ["integer", "null"]},
            "obs": _ARRAY,
            "pose": {"type": "object"},
            "contacts": {"type": "object"},
        },
    },
    "swarm_mj.Episode": {
        "title": "swarm_mj.Episode",
        "type": "object",
        "description": "An episode of one world started or ended.",
        "properties": {
            "event": {"enum": ["start", "end"]},
            "episode": {"type": "integer"},
            "world": {"type": "integer"},
            "step": {"type": "integer"},
            "complete": {"type": "boolean"},
            "return": {"type": "number"},
            "length": {"type": "integer"},
        },
    },
    "swarm_mj.State": {
        "title": "swarm_mj.State",
        "type": "object",
        "description": "env.get_state() of every world; arrays as base64 of their bytes.",
        "properties": {
            "step": {"type": "integer"},
            "reason": {"enum": ["reset", "autoreset"]},
            "state": {"type": "object"},
        },
    },
}


class RecordingError(UserError):
    """A file that cannot be read or written as a recording; the message names the file,
    the problem and what to do."""


class OutputExistsError(RecordingError, FileExistsError):
    """The output file exists and ``force`` was not given."""


class OutputLockedError(RecordingError):
    """Another process is writing the output file."""


# --- the output file: checked before any work, held by one writer ---------------------------
def check_output(path: str | Path, force: bool = False) -> Path:
    """Raise ``RecordingError`` unless a recording can be written to ``path`` (creating its
    folder): call it before the work that fills the file. Creates nothing but the folder."""
    path = Path(path)
    try:  # a name too long, a folder another process holds: refused before the work
        check_name_lengths(path, what="recording")
        check_not_held(path, what="recording")
    except UserError as err:
        raise RecordingError(str(err)) from None
    if path.is_dir():
        raise RecordingError(
            f"--out {path} is a folder; give a file path such as {path / 'episodes.mcap'}"
        )
    if path.exists() and not force:
        raise OutputExistsError(
            f"{path} exists; choose another path or pass force=True (--force) to overwrite it"
        )
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RecordingError(
            f"cannot create the folder of {path} ({err.strerror or err}); choose a path in "
            "a folder you can write"
        ) from None
    if not os.access(path.parent, os.W_OK):
        raise RecordingError(
            f"cannot write to the folder {path.parent}; choose a path in a folder you can write"
        )
    return path


@contextlib.contextmanager
def writing(path: Path, *, remove: bool = False) -> Iterator[None]:
    """Turn a write the machine refuses (a full disk: an ``OSError``, or the MCAP SDK's
    ``RuntimeError`` for an I/O error) into one ``RecordingError`` naming the file;
    ``remove`` deletes the partial file. Any other exception is a bug and passes."""
    try:
        yield
    except (OSError, RuntimeError) as err:
        if isinstance(err, RecordingError) or (
            isinstance(err, RuntimeError) and "I/O error" not in str(err)
        ):
            raise
        cause = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
        if _disk_full(path):
            cause = "the disk is full"
        if remove:
            Path(path).unlink(missing_ok=True)
        left = "the partial file was removed" if remove else "it is cut off there"
        raise RecordingError(
            f"writing {path} failed ({cause}); {left}: free some space, or choose another "
            "path, and record again"
        ) from None


def _disk_full(path: Path) -> bool:
    try:
        return os.statvfs(Path(path).parent).f_bavail == 0
    except OSError:
        return False


def _holder(fd: int) -> str:
    """Which process holds the lock of the open file ``fd`` (Linux: /proc/locks)."""
    inode = os.fstat(fd).st_ino
    try:
        for line in Path("/proc/locks").read_text().splitlines():
            parts = line.split()
            if len(parts) > 5 and parts[1] == "FLOCK" and parts[5].endswith(f":{inode}"):
                return f"process {parts[4]}"
    except OSError:
        pass
    return "another process"


def claim_output(path: Path, force: bool) -> int:
    """Open ``path`` for writing and lock it (``flock``): the file descriptor that holds
    the lock. Nothing is truncated before the lock is held."""
    flags = os.O_WRONLY | os.O_CREAT | (0 if force else os.O_EXCL)
    check_output(path, force)
    try:
        fd = os.open(path, flags, 0o644)
    except FileExistsError:
        raise OutputExistsError(
            f"{path} exists; choose another path or pass force=True (--force) to overwrite it"
        ) from None
    except OSError as err:
        raise RecordingError(
            f"cannot write {path} ({err.strerror or err}); choose a path in a folder you can write"
        ) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _holder(fd)
        os.close(fd)
        raise OutputLockedError(
            f"{path} is being written by {holder}; wait for it to finish or choose another path"
        ) from None
    return fd


# --- exact, JSON-ready encoding of env states -------------------------------------------------
def encode_state(value: Any) -> Any:
    """A JSON-ready copy of ``env.get_state()``: arrays become their bytes in base64 (exact)."""
    if isinstance(value, np.ndarray):
        data = np.ascontiguousarray(value)
        return {
            "__ndarray__": base64.b64encode(data.tobytes()).decode("ascii"),
            "dtype": data.dtype.str,
            "shape": list(data.shape),
        }
    if isinstance(value, dict):
        return {str(k): encode_state(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [encode_state(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def decode_state(value: Any) -> Any:
    """The inverse of ``encode_state``."""
    if isinstance(value, dict):
        if "__ndarray__" in value:
            raw = base64.b64decode(value["__ndarray__"])
            return np.frombuffer(raw, dtype=np.dtype(value["dtype"])).reshape(value["shape"]).copy()
        return {k: decode_state(v) for k, v in value.items()}
    if isinstance(value, list):
        return [decode_state(v) for v in value]
    return value


# --- what is logged of the env, shared with the verifier -------------------------------------
def read_poses(env: Any) -> dict[str, np.ndarray]:
    """[W, ...] poses and velocities of robots and props, through ``BatchSim``'s views."""
    sim, props = env.sim, env.scene.props
    pose = {
        "agent_pos": sim.agent_pos(),
        "agent_yaw": sim.agent_yaw(),
        "agent_vel": sim.agent_vel(),
        "qpos": sim.qpos.copy(),  # every joint: enough to draw any robot exactly
    }
    if props.evader:
        pose["evader_pos"] = sim.evader_pos()
        pose["evader_yaw"] = sim.evader_yaw()
        pose["evader_vel"] = sim.evader_vel()
    if props.n_obstacles:
        pose["obstacles"] = sim.obstacle_xy()
    if props.n_targets:
        pose["targets"] = sim.target_xy()
    if props.flock_target:
        pose["flock_target"] = sim.flock_target_xy()
    if props.payload is not None or props.goal_radius > 0:
        pose.update(_transport_poses(env))
    return pose


def _transport_poses(env: Any) -> dict[str, np.ndarray]:
    """Transport's payload (centre, heading) and goal (centre), found by name."""
    sim, model, props, out = env.sim, env.scene.model, env.scene.props, {}
    if props.payload is not None:
        x, y, yaw = (int(model.joint(f"payload/{j}").qposadr[0]) for j in ("x", "y", "yaw"))
        out["payload_pos"] = sim.qpos[:, [x, y]]
        out["payload_yaw"] = sim.qpos[:, yaw].copy()
    if props.goal_radius > 0:
        out["goal"] = sim.mocap_pos[:, int(model.body("goal").mocapid[0]), :2].copy()
    return out


def contacts(env: Any, pose: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """[W] contact counts: robot pairs touching (the task's own ``agent_collisions``), robots
    touching a wall or an obstacle. The env reports only what its task rewards; these hold
    for every task."""
    pos, props = pose["agent_pos"], env.scene.props
    radius = env.task.agent_radii  # [N]: each robot's own (one value for a one-kind team)
    pairs = env.task.agent_collisions(pos).sum(axis=1) // 2
    wall = (np.abs(pos).max(axis=2) >= ARENA_HALF - radius - TOUCH_TOLERANCE).sum(axis=1)
    out = {"robot_robot": pairs, "robot_wall": wall}  # int64: sums of bools
    if "obstacles" in pose:
        gap = pos[:, :, None] - pose["obstacles"][:, None]
        reach = (radius + props.obstacle_radius + TOUCH_TOLERANCE)[None, :, None]
        hit = np.einsum("wnok,wnok->wno", gap, gap) < reach * reach
        out["robot_obstacle"] = hit.sum(axis=(1, 2))
    return out


def _team_metadata(env: Any) -> dict[str, str]:
    """Each robot's kind and file (``agents``), and of a mixed team its groups (``team``)."""
    kind = {int(k): g for g, idx in env.groups.items() for k in idx}
    robots = env.team.members
    agents = [
        {"agent": k, "kind": kind[k], "file": robots[k].path.name} for k in range(env.n_agents)
    ]
    out = {"agents": json.dumps(agents)}
    if env.mixed:
        out["team"] = json.dumps(env.team_dict())
    return out


def package_versions() -> dict[str, str]:
    """Versions that decide whether a re-simulation can be exact."""
    versions = {"swarm_mj": swarm_mj.__version__, "python": platform.python_version()}
    for package in ("mujoco", "mcap", "numpy", "foxglove-sdk"):
        try:
            versions[package] = version(package)
        except PackageNotFoundError:
            versions[package] = "unknown"
    return versions


def exact(value: Any) -> np.ndarray | None:
    """An array as the JSON encoder writes it exactly: float32 values widen to float64
    (exact), whose shortest round-trip text reads back to the same bits."""
    if value is None:
        return None
    array = np.asarray(value)
    if array.dtype.kind == "f" and array.dtype != np.float64:
        array = array.astype(np.float64)
    return np.ascontiguousarray(array)


def _exact_all(d: dict[str, Any]) -> dict[str, np.ndarray | None]:
    return {k: exact(v) for k, v in d.items()}


_OPTIONAL = ("latents", "recon_error", "ood")


class EpisodeWriter:
    """Logs one env's episodes to an MCAP file; see the module docstring.

    ``path`` must not exist unless ``force``; it is locked while written, and written
    directly (no temporary file), so a crash leaves a partial file that the reader
    recovers. ``scene`` turns the Foxglove and Rerun views off (smaller, faster files);
    ``scene_worlds`` limits them to the first worlds of a large batch; ``lidar`` logs
    where the rays hit (``/world_W/lidar``). A chunk closes at every episode end and once
    ``chunk_size`` bytes of messages are pending: what a crash can lose. ``metadata`` adds
    string key-values (e.g. a run name) as the ``swarm_mj.extra`` metadata record;
    ``start_time_ns`` fixes the first message's time (default: now).
    """

    def __init__(
        self,
        path: str | Path,
        env: Any,
        *,
        force: bool = False,
        scene: bool = True,
        scene_worlds: int | None = None,
        lidar: bool = True,
        chunk_size: int = 1 << 20,
        start_time_ns: int | None = None,
        metadata: dict[str, str] | None = None,
    ):
        self.path = Path(path)
        self.env = env
        self._lock = claim_output(self.path, force)
        self._closed = False
        self._start_ns = time.time_ns() if start_time_ns is None else int(start_time_ns)
        self._dt_ns = round(env.config.control_dt * 1e9)
        self._k = 0
        self._has_reset = False
        num = env.num_envs
        self._episode = np.full(num, -1, dtype=np.int64)  # -1: begun, not yet announced
        self._unannounced = True
        self._episode_t = np.zeros(num, dtype=np.int64)
        self._next_episode = 0
        self._context: dict[str, Any] = {"label": None, "iteration": None, "seed": None}
        self._pending_scene: tuple[dict[str, np.ndarray], np.ndarray] | None = None
        self._lidar_slice = env.obs_fields["lidar"]
        self._step_layout: Layout | None = None
        self._scene: SceneBuilder | None = None
        if scene:
            props = env.scene.props
            self._scene = SceneBuilder(
                SceneSpec(
                    n_agents=env.n_agents,
                    robot_radius=env.robot.radius,
                    n_obstacles=props.n_obstacles,
                    obstacle_radius=props.obstacle_radius,
                    n_targets=props.n_targets,
                    target_radius=props.target_radius,
                    evader=bool(props.evader),
                    flock_target=bool(props.flock_target),
                    flock_target_radius=props.flock_target_radius,
                    payload_half_size=props.payload.half_size if props.payload else 0.0,
                    payload_half_height=props.payload.half_height if props.payload else 0.0,
                    goal_radius=props.goal_radius,
                    agent_shapes=agent_shapes(env.scene.model, env.n_agents, env.task.agent_radii)
                    if env.mixed
                    else (),
                ),
                worlds=min(num, scene_worlds or num),
                lidar_directions=lidar_directions(env.config.lidar_rays) if lidar else None,
                lidar_range=env.config.lidar_range,
            )
        self._context_fox = foxglove.Context()
        try:
            self._mcap = foxglove.open_mcap(
                self.path,
                allow_overwrite=True,  # the file is ours: created or claimed (locked) above
                context=self._context_fox,
                writer_options=MCAPWriteOptions(
                    compression=MCAPCompression.Zstd,
                    profile="",
                    chunk_size=chunk_size,
                    compression_threads=0,  # on this thread: no pool to compete with physics
                    compression_level=1,  # zstd's fastest: 3% larger files than its default
                ),
            )
            self._start(metadata or {})
        except BaseException:
            try:
                self._release()
            except Exception:  # closing a file that failed fails again: report the first
                pass
            raise

    # --- file layout ----------------------------------------------------------------------
    def _channel(self, topic: str, name: str, encoding: str, data: bytes, **meta: str):
        """A channel's ``log(data: bytes, log_time_ns, sink)``: the SDK's native call."""
        message_encoding = "json" if encoding == "jsonschema" else encoding
        channel = foxglove.Channel(
            topic,
            message_encoding=message_encoding,
            schema=foxglove.Schema(name=name, encoding=encoding, data=data),
            context=self._context_fox,
            metadata=meta or None,
        )
        self._opened.append(channel)
        return channel.base.log

    def _start(self, extra: dict[str, str]) -> None:
        env, w = self.env, self._mcap
        config = env.config_dict()
        robot = env.robot
        # the metadata first: a reader knows the file is ours before any data
        w.write_metadata(
            METADATA_NAME,
            {
                "format": FORMAT,
                "format_version": str(FORMAT_VERSION),
                "task": env.config.task,
                "task_version": str(config.get("task_version", "")),
                "robot": str(env.config.robot),
                "robot_file": robot.path.name,
                "seed": json.dumps(env.config.seed),
                "num_envs": str(env.num_envs),
                "n_agents": str(env.n_agents),
                "control_dt": repr(env.config.control_dt),
                "config": json.dumps(config),
                "versions": json.dumps(package_versions()),
                "obs_fields": json.dumps({k: [s.start, s.stop] for k, s in env.obs_fields.items()}),
                **_team_metadata(env),
                "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
                "start_time_ns": str(self._start_ns),
            },
        )
        if extra:
            w.write_metadata(f"{METADATA_NAME}.extra", {str(k): str(v) for k, v in extra.items()})
        robot_files = [
            (ROBOT_ATTACHMENT_PREFIX + kind.path.name, "application/xml", kind.xml.encode())
            for kind in env.team.kinds  # one file per kind; the first is env.robot's
        ]
        for name, media, data in (
            (SCENE_ATTACHMENT, "application/xml", env.scene.xml.encode()),
            *robot_files,
        ):
            w.attach(
                log_time=self._start_ns,
                create_time=self._start_ns,
                name=name,
                media_type=media,
                data=data,
            )
        self._opened: list = []
        self._channels = {
            topic: self._channel(
                topic, name, "jsonschema", json.dumps(SWARM_SCHEMAS[name]).encode()
            )
            for topic, name in (
                (TOPIC_RESET, "swarm_mj.Reset"),
                (TOPIC_EPISODE, "swarm_mj.Episode"),
                (TOPIC_STATE, "swarm_mj.State"),
            )
        }
        self._world_channels: dict[str, list] = {}
        if self._scene is not None:
            fox = {
                TOPIC_SCENE: "foxglove.SceneUpdate",
                TOPIC_TF: "foxglove.FrameTransforms",
                TOPIC_ARENA: "foxglove.SceneUpdate",
            }
            for topic, name in fox.items():
                self._channels[topic] = self._channel(topic, name, "protobuf", SCHEMAS[name].data)
            kinds = {"poses": "foxglove.PosesInFrame"}
            if self._scene.rays is not None:
                kinds["lidar"] = "foxglove.PointCloud"
            names = {"names": json.dumps(self._scene.spec.pose_names)}
            for kind, name in kinds.items():
                self._world_channels[kind] = [
                    self._channel(
                        world_topic(world, kind),
                        name,
                        "protobuf",
                        SCHEMAS[name].data,
                        **(names if kind == "poses" else {}),
                    )
                    for world in range(self._scene.worlds)
                ]
        self.flush()

    def _time(self, k: int) -> int:
        return self._start_ns + k * self._dt_ns

    def _write(self, topic: str, message: dict[str, Any], time_ns: int) -> None:
        # orjson: ~20x the standard library's speed on numbers, and it writes numpy arrays
        # directly; float64 text is the shortest that reads back to the same bits
        data = orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)
        self._channels[topic](data, time_ns, None)

    def _write_scene(
        self,
        scene: SceneBuilder,
        pending: tuple[dict[str, np.ndarray], np.ndarray],
        time_ns: int,
    ) -> None:
        messages = scene.update(time_ns, *pending)
        self._channels[TOPIC_SCENE](messages.pop("scene"), time_ns, None)
        for kind, per_world in messages.items():
            for log, data in zip(self._world_channels[kind], per_world, strict=True):
                log(data, time_ns, None)

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS (survives SIGKILL)."""
        self._mcap.flush()

    # --- logging --------------------------------------------------------------------------
    def write_reset(
        self,
        obs: np.ndarray | dict[str, np.ndarray],
        *,
        seed: int | None = None,
        label: str | None = None,
        iteration: int | None = None,
    ) -> None:
        """Log ``env.reset(seed=seed)``, just returned ``obs``; ``label`` and ``iteration`` tag
        the episodes that follow (e.g. "policy" / "random" at a training iteration)."""
        self._check_open()
        self._end_open_episodes("reset")
        env, t = self.env, self._time(self._k)
        pose = read_poses(env)
        self._context = {"label": label, "iteration": iteration, "seed": seed}
        self._write(
            TOPIC_RESET,
            {
                "step": self._k,
                "seed": seed,
                "label": label,
                "iteration": iteration,
                "obs": _exact_all(obs) if isinstance(obs, dict) else exact(obs),
                "pose": _exact_all(pose),
                "contacts": _exact_all(contacts(env, pose)),
            },
            t,
        )
        self._snapshot(self._k, "reset")
        if self._scene is not None:
            self._channels[TOPIC_TF](frame_transforms(self._scene.worlds, t), t, None)
            self._channels[TOPIC_ARENA](self._scene.arena(t), t, None)
        self._episode[:] = -1
        self._unannounced = True
        self._episode_t[:] = 0
        self._pending_scene = (pose, self._lidar(obs))
        self._has_reset = True

    def write_step(
        self,
        actions: Any,
        obs: np.ndarray | dict[str, np.ndarray],
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        info: dict[str, Any],
        *,
        latents: Any = None,
        recon_error: Any = None,
        ood: Any = None,
    ) -> None:
        """Log the ``env.step(actions)`` that just returned the other arguments.

        ``latents`` [W, N, L], ``recon_error`` [W, N] and ``ood`` [W, N] come from a
        communication layer, when one is used; they are logged as given (every step of a
        recording with them, or none).
        """
        self._check_open()
        if not self._has_reset:
            raise RuntimeError("write_reset(obs) must come before write_step: log the reset")
        env, k = self.env, self._k
        t = self._time(k)
        if self._scene is not None and self._pending_scene is not None:
            self._write_scene(self._scene, self._pending_scene, t)
        if self._unannounced:  # episodes that began with the last reset or step
            self._unannounced = False
            for world in np.flatnonzero(self._episode < 0):
                self._episode[world] = self._next_episode
                self._next_episode += 1
                self._write(
                    TOPIC_EPISODE,
                    {
                        "event": "start",
                        "episode": int(self._episode[world]),
                        "world": int(world),
                        "step": k,
                        **self._context,
                    },
                    t,
                )
        pose = read_poses(env)
        terminated, truncated = np.asarray(terminated), np.asarray(truncated)
        done = terminated | truncated
        any_done = bool(done.any())
        diverged = info["diverged"]
        message = {
            "step": np.int64(k),
            "episode": self._episode,
            "t": self._episode_t,
            "time": self._episode_t * env.config.control_dt,
            "actions": actions,
            "rewards": rewards,
            "reward_terms": info["reward_terms"],
            "events": info["events"],
            "contacts": contacts(env, pose),
            "terminated": terminated,
            "truncated": truncated,
            "diverged": diverged,
            "episode_return": info["episode_return"],
            "episode_length": info["episode_length"],
            "final_obs": info["final_obs"] if any_done else None,
            "obs": obs,
            "pose": pose,
            "latents": latents,
            "recon_error": recon_error,
            "ood": ood,
        }
        layout = self._step_layout
        first = layout is None
        if layout is None:
            layout = self._start_steps(message)
        elif self._missing and (latents is not None or recon_error is not None or ood is not None):
            given = [key for key in self._missing if message[key] is not None]
            if given:
                raise UserError(
                    f"{self.path}: {', '.join(given)} given now but not at the first step: "
                    "log them at every step or at none"
                )
        self._step_channel(layout.encode(message), t, None)
        if first:
            self._write_channel_table(layout)
        self._episode_t += 1
        self._k += 1
        self._pending_scene = (pose, self._lidar(obs))
        if not any_done:
            return
        for world in np.flatnonzero(done):
            self._write(
                TOPIC_EPISODE,
                {
                    "event": "end",
                    "episode": int(self._episode[world]),
                    "world": int(world),
                    "step": k,
                    "complete": True,
                    "reason": "terminated"
                    if terminated[world]
                    else ("diverged" if diverged[world] else "truncated"),
                    "return": float(info["episode_return"][world]),
                    "length": int(info["episode_length"][world]),
                    **self._context,
                },
                t,
            )
        self._episode[done] = -1
        self._unannounced = True
        self._episode_t[done] = 0
        # the chunk closes with the episode end; the next one opens with the state its
        # steps start from, so that every chunk re-simulates on its own
        self.flush()
        self._snapshot(self._k, "autoreset")

    def _write_channel_table(self, layout: Layout) -> None:
        """The ``swarm_mj.channels`` metadata record: the swarm-mj topics, their encodings
        and the step layout, outside any chunk. The MCAP channel records sit inside the
        chunk of each channel's first message (and in the summary, which a killed writer
        never writes): with this table a reader still decodes later chunks when that first
        chunk is damaged. It closes the first chunk after the first step."""
        table = {
            TOPIC_RESET: {"schema": "swarm_mj.Reset", "encoding": "json"},
            TOPIC_EPISODE: {"schema": "swarm_mj.Episode", "encoding": "json"},
            TOPIC_STATE: {"schema": "swarm_mj.State", "encoding": "json"},
            TOPIC_STEP: {
                "schema": STEP_SCHEMA,
                "encoding": "protobuf",
                LAYOUT_KEY: layout.to_json(),
            },
        }
        self._mcap.write_metadata(CHANNELS_METADATA, {"channels": json.dumps(table)})

    def _start_steps(self, message: dict[str, Any]) -> Layout:
        """The step channel, laid out by the first step (final observations as the
        observations; the communication fields as given); returns the step layout."""
        first = dict(message)
        obs = message["obs"]
        first["final_obs"] = dict(obs) if isinstance(obs, dict) else np.asarray(obs)
        self._missing = [key for key in _OPTIONAL if message[key] is None]
        layout = self._step_layout = Layout.of(STEP_SCHEMA, first)
        self._step_channel = self._channel(
            TOPIC_STEP,
            STEP_SCHEMA,
            "protobuf",
            layout.schema(),
            **{LAYOUT_KEY: layout.to_json()},
        )
        return layout

    def _lidar(self, obs: Any) -> np.ndarray:
        """[W, N, R] lidar readings of ``obs``, in agent order (a mixed team's groups
        gathered back: the lidar is a shared field of every kind)."""
        if not isinstance(obs, dict):
            return np.asarray(obs)[..., self._lidar_slice]
        first = next(iter(obs.values()))
        out = np.empty((first.shape[0], self.env.n_agents, self.env.config.lidar_rays), first.dtype)
        for group, agents in self.env.groups.items():
            out[:, agents] = obs[group][..., self._lidar_slice]
        return out

    def _snapshot(self, k: int, reason: str) -> None:
        # the standard library's JSON: the generator state holds 128-bit integers
        t = self._time(k)
        state = {"step": k, "reason": reason, "state": encode_state(self.env.get_state())}
        data = json.dumps(state, separators=(",", ":")).encode()
        self._channels[TOPIC_STATE](data, t, None)

    def _end_open_episodes(self, reason: str) -> None:
        """Episodes cut short by a reset or the end of the recording: marked incomplete."""
        t = self._time(self._k)
        for world in np.flatnonzero(self._episode >= 0):
            self._write(
                TOPIC_EPISODE,
                {
                    "event": "end",
                    "episode": int(self._episode[world]),
                    "world": int(world),
                    "step": self._k - 1,
                    "complete": False,
                    "reason": reason,
                    "length": int(self._episode_t[world]),
                    **self._context,
                },
                t,
            )
        self._episode[:] = -1

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"the writer of {self.path} is closed")

    def _release(self) -> None:
        self._closed = True
        mcap = getattr(self, "_mcap", None)
        try:
            if mcap is not None:
                mcap.close()
            for channel in getattr(self, "_opened", ()):
                channel.close()
        finally:
            os.close(self._lock)  # the lock goes with it

    def close(self) -> None:
        """End open episodes (as incomplete), write the summary and footer, close the file."""
        if self._closed:
            return
        try:
            self._end_open_episodes("recording stopped")
        finally:
            self._release()

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- the trainer's hook ------------------------------------------------------------------------
class McapEpisodeSink(EpisodeSink):
    """Evaluation episodes of training into one MCAP file: the ``swarm_mj.episodes``
    ``EpisodeSink`` protocol (``on_reset``, ``on_step``, ``on_episode_end``, ``close``).

    The writer opens on the first ``on_reset`` (it needs the env); every later reset must
    come from an env of the same config. Extra keyword arguments go to ``EpisodeWriter``.
    """

    def __init__(self, path: str | Path, **writer_options: Any):
        self.path = Path(path)
        self.writer_options = writer_options
        self.writer: EpisodeWriter | None = None

    def on_reset(
        self, env: Any, obs: np.ndarray, info: dict, *, label: str, iteration: int, seed: int
    ) -> None:
        with writing(self.path):
            self._on_reset(env, obs, label=label, iteration=iteration, seed=seed)

    def _on_reset(self, env: Any, obs: np.ndarray, *, label: str, iteration: int, seed: int):
        if self.writer is None:
            self.writer = EpisodeWriter(self.path, env, **self.writer_options)
        elif env is not self.writer.env:
            if env.config_dict() != self.writer.env.config_dict():
                raise UserError(
                    f"{self.path} records one env config; this reset comes from "
                    "an env of another config: use one sink per config"
                )
            self.writer.env = env
        self.writer.write_reset(obs, seed=seed, label=label, iteration=iteration)

    def on_step(
        self,
        env: Any,
        t: int,
        actions: np.ndarray,
        obs: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        info: dict,
        active: np.ndarray,
        *,
        latents: Any = None,
        recon_error: Any = None,
        ood: Any = None,
    ) -> None:
        if self.writer is None:
            raise RuntimeError("on_reset(env, obs, ...) must come before on_step: log the reset")
        with writing(self.path):
            self.writer.write_step(
                actions,
                obs,
                rewards,
                terminated,
                truncated,
                info,
                latents=latents,
                recon_error=recon_error,
                ood=ood,
            )

    def on_episode_end(self, world: int, episode_return: float, episode_length: int) -> None:
        """The writer sees episode ends in ``on_step`` itself."""

    def close(self) -> None:
        if self.writer is not None:
            with writing(self.path):
                self.writer.close()


# --- a policy through the loop -------------------------------------------------------------
Policy = Callable[[np.ndarray, np.ndarray], Any]
"""``act(obs [W, N, D], positions [W, N, 2]) -> actions``, as ``training.evaluate`` calls it."""


def random_policy(env: Any, seed: int | None) -> Policy:
    """Uniform random actions from a generator of their own (the env's is not touched)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))
    shape = (env.num_envs, env.n_agents)

    def act(obs: np.ndarray, positions: np.ndarray) -> np.ndarray | dict[str, np.ndarray]:
        if env.mixed:
            return random_group_actions(env, rng)
        if env.config.discrete_actions:
            return rng.integers(0, env.action_space.n, size=shape)
        low, high = env.action_space.low, env.action_space.high
        return rng.uniform(low, high, size=(*shape, env.act_dim)).astype(np.float32)

    return act


def random_group_actions(env: Any, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A mixed team's uniform random actions: group -> [num_envs, n_in_group, ...]."""
    out = {}
    for group, space in env.group_action_spaces.items():
        shape = (env.num_envs, len(env.groups[group]))
        if env.config.discrete_actions:
            out[group] = rng.integers(0, space.n, size=shape)
        else:
            out[group] = rng.uniform(space.low, space.high, size=(*shape, *space.shape)).astype(
                np.float32
            )
    return out


@dataclass
class RecordResult:
    path: Path
    steps: int
    returns: list[float] = field(default_factory=list)
    """Return of every completed episode, in the order they ended."""


def record_episodes(
    env: Any,
    policy: Policy,
    episodes: int,
    path: str | Path,
    seed: int | None,
    **writer_options: Any,
) -> RecordResult:
    """Play until every world has completed ``episodes`` episodes, logging all of it."""
    if episodes < 1:
        raise UserError(f"episodes must be at least 1, not {episodes}")
    result = RecordResult(Path(path), 0)
    completed = np.zeros(env.num_envs, dtype=np.int64)
    # a file the disk cannot hold is removed: a partial file would only fill it further
    with writing(result.path, remove=True), EpisodeWriter(path, env, **writer_options) as writer:
        obs, _ = env.reset(seed=seed)
        writer.write_reset(obs, seed=seed)
        while (completed < episodes).any():
            actions = policy(obs, env.agent_positions())
            obs, rewards, terminated, truncated, info = env.step(actions)
            writer.write_step(actions, obs, rewards, terminated, truncated, info)
            done = np.asarray(terminated) | np.asarray(truncated)
            completed += done
            result.returns.extend(np.asarray(info["episode_return"])[done].tolist())
            result.steps += 1
    return result
