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

What a file holds (JSON messages; the scene in Foxglove's schemas):

========================  ========================  ======================================
topic                     schema                    one message
========================  ========================  ======================================
``/swarm/reset``          ``swarm_mj.Reset``        per ``reset``: seed, label, iteration,
                                                    observations, poses
``/swarm/step``           ``swarm_mj.Step``         per control step, all worlds: actions,
                                                    rewards, named reward terms, events,
                                                    contacts, termination, observations,
                                                    poses (x, y, yaw, every joint's qpos,
                                                    props), velocities; optional latents,
                                                    reconstruction error, OOD flag
``/swarm/episode``        ``swarm_mj.Episode``      per episode start and end (return,
                                                    length, why it ended)
``/swarm/state``          ``swarm_mj.State``        ``env.get_state()`` at every reset and
                                                    after every step that began an episode
``/foxglove/scene``       ``foxglove.SceneUpdate``  per control step: the state its action
                                                    was taken in (robots, walls, props,
                                                    lidar rays)
``/foxglove/tf``          ``foxglove.FrameTransforms``  per reset: each world's frame
========================  ========================  ======================================

A step message at time ``T`` describes the control step that starts at ``T``: the scene
at ``T`` shows the state the actions were chosen in, the step message the actions and
what followed (poses and observations after the step; after an autoreset, of the new
episode, as the env returns them). Times advance by ``control_dt`` per step from the
recording's start (wall clock).

The file also carries the metadata record ``swarm_mj`` (resolved config, seed, task,
robot, package versions) and the compiled scene MJCF and robot file as attachments.
Chunks are zstd-compressed and closed (written and flushed to the OS) at every episode
end and whenever ``chunk_size`` bytes of messages are pending, so a killed process loses
at most the chunk in progress; ``swarm_mj.record.reader`` recovers the rest.
"""

from __future__ import annotations

import base64
import datetime
import json
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.writer import CompressionType, Writer

import swarm_mj
from swarm_mj.episodes import EpisodeSink
from swarm_mj.record.foxglove import (
    FRAME_TRANSFORMS_SCHEMA,
    SCENE_UPDATE_SCHEMA,
    SceneBuilder,
    frame_transforms,
)
from swarm_mj.scene import ARENA_HALF
from swarm_mj.sim import lidar_directions

FORMAT = "swarm-mj-episodes"
FORMAT_VERSION = 1
METADATA_NAME = "swarm_mj"
"""Name of the metadata record every recording has: how a reader knows the file is ours."""
SCENE_ATTACHMENT = "scene.xml"
ROBOT_ATTACHMENT_PREFIX = "robot/"

TOPIC_RESET = "/swarm/reset"
TOPIC_STEP = "/swarm/step"
TOPIC_EPISODE = "/swarm/episode"
TOPIC_STATE = "/swarm/state"
TOPIC_SCENE = "/foxglove/scene"
TOPIC_TF = "/foxglove/tf"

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
    "swarm_mj.Step": {
        "title": "swarm_mj.Step",
        "type": "object",
        "description": "One control step of every world; arrays are [W, ...].",
        "properties": {
            "step": {"type": "integer"},
            "episode": _ARRAY,
            "t": _ARRAY,
            "time": _ARRAY,
            "actions": _ARRAY,
            "rewards": _ARRAY,
            "reward_terms": {"type": "object"},
            "events": {"type": "object"},
            "contacts": {"type": "object"},
            "terminated": _ARRAY,
            "truncated": _ARRAY,
            "diverged": _ARRAY,
            "episode_return": _ARRAY,
            "episode_length": _ARRAY,
            "final_obs": {"type": ["array", "null"]},
            "obs": _ARRAY,
            "pose": {"type": "object"},
            "latents": {"type": ["array", "null"]},
            "recon_error": {"type": ["array", "null"]},
            "ood": {"type": ["array", "null"]},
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
    """[W, ...] poses and velocities of robots and props, as the env's physics holds them."""
    sim, props = env.sim, env.scene.props
    pose = {
        "agent_pos": sim.agent_pos(),
        "agent_yaw": sim.agent_yaw(),
        "agent_vel": sim.agent_vel(),
        "qpos": sim.qpos.copy(),  # every joint: enough to draw any robot exactly
    }
    if props.evader:
        yaw_adr = int(sim.model.joint("evader/yaw").qposadr[0])
        pose["evader_pos"] = sim.evader_pos()
        pose["evader_yaw"] = sim.qpos[:, yaw_adr].copy()
        pose["evader_vel"] = sim.evader_vel()
    if props.n_obstacles:
        pose["obstacles"] = sim.mocap_pos[:, sim.obstacle_mocap, :2].copy()
    if props.n_targets:
        pose["targets"] = sim.mocap_pos[:, sim.target_mocap, :2].copy()
    if props.flock_target:
        pose["flock_target"] = sim.mocap_pos[:, sim.flock_target_mocap, :2].copy()
    return pose


def contacts(
    pose: dict[str, np.ndarray], robot_radius: float, obstacle_radius: float
) -> dict[str, np.ndarray]:
    """[W] contact counts from the poses: robot pairs touching, robots touching a wall or an
    obstacle. The env reports only what its task rewards; these hold for every task."""
    pos = pose["agent_pos"]
    n = pos.shape[1]
    gap = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
    touching = gap < 2 * robot_radius + TOUCH_TOLERANCE
    pairs = (touching.sum(axis=(1, 2)) - n) // 2
    wall = (np.abs(pos) >= ARENA_HALF - robot_radius - TOUCH_TOLERANCE).any(axis=2).sum(axis=1)
    out = {"robot_robot": pairs.astype(np.int64), "robot_wall": wall.astype(np.int64)}
    if "obstacles" in pose:
        d = np.linalg.norm(pos[:, :, None] - pose["obstacles"][:, None], axis=-1)
        hit = d < robot_radius + obstacle_radius + TOUCH_TOLERANCE
        out["robot_obstacle"] = hit.sum(axis=(1, 2)).astype(np.int64)
    return out


def package_versions() -> dict[str, str]:
    """Versions that decide whether a re-simulation can be exact."""
    versions = {"swarm_mj": swarm_mj.__version__, "python": platform.python_version()}
    for package in ("mujoco", "mcap", "numpy"):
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


def _exact_all(d: dict[str, Any]) -> dict[str, np.ndarray]:
    return {k: exact(v) for k, v in d.items()}


class EpisodeWriter:
    """Logs one env's episodes to an MCAP file; see the module docstring.

    ``path`` must not exist unless ``force``: the writer writes to it directly (no temporary
    file), so a crash leaves a partial file that the reader recovers. ``scene`` turns the
    Foxglove scene off (smaller, faster files); ``scene_worlds`` limits it to the first
    worlds of a large batch; ``lidar`` draws the rays in it. A chunk closes at every
    episode end and once ``chunk_size`` bytes of messages are pending: what a crash can
    lose. ``metadata`` adds string key-values (e.g. a run name) as the ``swarm_mj.extra``
    metadata record; ``start_time_ns`` fixes the first message's time (default: now).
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
        self.chunk_size = chunk_size
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._file = open(self.path, "wb" if force else "xb")
        except FileExistsError:
            raise FileExistsError(
                f"{self.path} exists; choose another path or pass force=True "
                "(--force) to overwrite it"
            ) from None
        # chunks end when this writer says so (flush), never by the library's size rule
        self._mcap = Writer(self._file, chunk_size=1 << 62, compression=CompressionType.ZSTD)
        self._closed = False
        self._start_ns = time.time_ns() if start_time_ns is None else int(start_time_ns)
        self._dt_ns = round(env.config.control_dt * 1e9)
        self._k = 0
        self._pending_bytes = 0
        self._has_reset = False
        num = env.num_envs
        self._episode = np.full(num, -1, dtype=np.int64)  # -1: begun, not yet announced
        self._episode_t = np.zeros(num, dtype=np.int64)
        self._next_episode = 0
        self._context: dict[str, Any] = {"label": None, "iteration": None, "seed": None}
        self._pending_scene: tuple[dict[str, np.ndarray], np.ndarray] | None = None
        props = env.scene.props
        self._obstacle_radius = props.obstacle_radius if props.n_obstacles else 0.0
        self._lidar_slice = env.obs_fields["lidar"]
        self._scene = None
        if scene:
            self._scene = SceneBuilder(
                n_agents=env.n_agents,
                robot_radius=env.robot.radius,
                obstacle_radius=props.obstacle_radius,
                target_radius=props.target_radius,
                flock_target_radius=props.flock_target_radius,
                lidar_rays=lidar_directions(env.config.lidar_rays),
                worlds=min(num, scene_worlds or num),
                lidar=lidar,
            )
        try:
            self._start(metadata or {})
        except BaseException:
            self._file.close()
            raise

    # --- file layout ----------------------------------------------------------------------
    def _start(self, extra: dict[str, str]) -> None:
        env, w = self.env, self._mcap
        w.start(profile="", library=f"swarm-mj {swarm_mj.__version__}")
        self._channels = {}
        topics = [
            (TOPIC_RESET, "swarm_mj.Reset"),
            (TOPIC_STEP, "swarm_mj.Step"),
            (TOPIC_EPISODE, "swarm_mj.Episode"),
            (TOPIC_STATE, "swarm_mj.State"),
        ]
        schemas = dict(SWARM_SCHEMAS)
        if self._scene is not None:
            topics += [
                (TOPIC_SCENE, "foxglove.SceneUpdate"),
                (TOPIC_TF, "foxglove.FrameTransforms"),
            ]
            schemas["foxglove.SceneUpdate"] = SCENE_UPDATE_SCHEMA
            schemas["foxglove.FrameTransforms"] = FRAME_TRANSFORMS_SCHEMA
        for topic, name in topics:
            schema_id = w.register_schema(name, "jsonschema", json.dumps(schemas[name]).encode())
            self._channels[topic] = w.register_channel(topic, "json", schema_id)
        config = env.config_dict()
        robot = env.robot
        w.add_metadata(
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
                "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
                "start_time_ns": str(self._start_ns),
            },
        )
        if extra:
            w.add_metadata(f"{METADATA_NAME}.extra", {str(k): str(v) for k, v in extra.items()})
        w.add_attachment(
            self._start_ns,
            self._start_ns,
            SCENE_ATTACHMENT,
            "application/xml",
            env.scene.xml.encode(),
        )
        w.add_attachment(
            self._start_ns,
            self._start_ns,
            ROBOT_ATTACHMENT_PREFIX + robot.path.name,
            "application/xml",
            robot.xml.encode(),
        )
        self.flush()

    def _time(self, k: int) -> int:
        return self._start_ns + k * self._dt_ns

    def _write(self, topic: str, message: dict[str, Any], time_ns: int) -> None:
        # orjson: ~20x the standard library's speed on numbers, and it writes numpy arrays
        # directly; float64 text is the shortest that reads back to the same bits
        data = orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)
        self._mcap.add_message(self._channels[topic], time_ns, data, time_ns)
        self._pending_bytes += len(data)

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS (survives SIGKILL)."""
        self._mcap.flush()
        self._pending_bytes = 0

    # --- logging --------------------------------------------------------------------------
    def write_reset(
        self,
        obs: np.ndarray,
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
                "obs": exact(obs),
                "pose": _exact_all(pose),
                "contacts": _exact_all(contacts(pose, env.robot.radius, self._obstacle_radius)),
            },
            t,
        )
        self._snapshot(self._k, "reset")
        if self._scene is not None:
            self._write(TOPIC_TF, frame_transforms(self._scene.worlds, t), t)
        self._episode[:] = -1
        self._episode_t[:] = 0
        self._pending_scene = (pose, np.asarray(obs)[..., self._lidar_slice])
        self._has_reset = True
        self.flush()

    def write_step(
        self,
        actions: Any,
        obs: np.ndarray,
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
        communication layer, when one is used; they are logged as given.
        """
        self._check_open()
        if not self._has_reset:
            raise RuntimeError("write_reset(obs) must come before write_step: log the reset")
        env, k = self.env, self._k
        t = self._time(k)
        if self._scene is not None and self._pending_scene is not None:
            self._write(TOPIC_SCENE, self._scene.update(t, *self._pending_scene), t)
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
        obs = np.asarray(obs)
        terminated, truncated = np.asarray(terminated), np.asarray(truncated)
        done = terminated | truncated
        final_obs = exact(info["final_obs"]) if done.any() else None
        self._write(
            TOPIC_STEP,
            {
                "step": k,
                "episode": self._episode.copy(),
                "t": self._episode_t.copy(),
                "time": self._episode_t * env.config.control_dt,
                "actions": exact(actions),
                "rewards": exact(rewards),
                "reward_terms": _exact_all(info["reward_terms"]),
                "events": _exact_all(info["events"]),
                "contacts": _exact_all(contacts(pose, env.robot.radius, self._obstacle_radius)),
                "terminated": exact(terminated),
                "truncated": exact(truncated),
                "diverged": exact(info["diverged"]),
                "episode_return": exact(info["episode_return"]),
                "episode_length": exact(info["episode_length"]),
                "final_obs": final_obs,
                "obs": exact(obs),
                "pose": _exact_all(pose),
                "latents": exact(latents),
                "recon_error": exact(recon_error),
                "ood": exact(ood),
            },
            t,
        )
        self._episode_t += 1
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
                    else ("diverged" if info["diverged"][world] else "truncated"),
                    "return": float(info["episode_return"][world]),
                    "length": int(info["episode_length"][world]),
                    **self._context,
                },
                t,
            )
        self._episode[done] = -1
        self._episode_t[done] = 0
        self._k += 1
        self._pending_scene = (pose, obs[..., self._lidar_slice])
        if done.any():
            self._snapshot(self._k, "autoreset")
            self.flush()
        elif self._pending_bytes >= self.chunk_size:
            self.flush()

    def _snapshot(self, k: int, reason: str) -> None:
        # the standard library's JSON: the generator state holds 128-bit integers
        t = self._time(k)
        state = {"step": k, "reason": reason, "state": encode_state(self.env.get_state())}
        data = json.dumps(state, separators=(",", ":")).encode()
        self._mcap.add_message(self._channels[TOPIC_STATE], t, data, t)
        self._pending_bytes += len(data)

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

    def close(self) -> None:
        """End open episodes (as incomplete), write the summary and footer, close the file."""
        if self._closed:
            return
        try:
            self._end_open_episodes("recording stopped")
            self._mcap.finish()
        finally:
            self._closed = True
            self._file.close()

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
        if self.writer is None:
            self.writer = EpisodeWriter(self.path, env, **self.writer_options)
        elif env is not self.writer.env:
            if env.config_dict() != self.writer.env.config_dict():
                raise ValueError(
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
            self.writer.close()


# --- a policy through the loop -------------------------------------------------------------
Policy = Callable[[np.ndarray, np.ndarray], Any]
"""``act(obs [W, N, D], positions [W, N, 2]) -> actions``, as ``training.evaluate`` calls it."""


def random_policy(env: Any, seed: int | None) -> Policy:
    """Uniform random actions from a generator of their own (the env's is not touched)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))
    shape = (env.num_envs, env.n_agents)

    def act(obs: np.ndarray, positions: np.ndarray) -> np.ndarray:
        if env.config.discrete_actions:
            return rng.integers(0, env.action_space.n, size=shape)
        low, high = env.action_space.low, env.action_space.high
        return rng.uniform(low, high, size=(*shape, env.act_dim)).astype(np.float32)

    return act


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
        raise ValueError("episodes must be at least 1")
    result = RecordResult(Path(path), 0)
    completed = np.zeros(env.num_envs, dtype=np.int64)
    with EpisodeWriter(path, env, **writer_options) as writer:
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
