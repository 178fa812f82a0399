"""Replay a recording: re-simulate it exactly (``verify``) or render it (``render``).

``verify`` rebuilds the env from the recorded config and robot file, checks that it
compiles to the attached scene MJCF, then, from every logged state snapshot, steps the
logged actions and compares every logged quantity with what the env returns now. On the
same machine and versions the largest deviation of each must be exactly 0; a snapshot
after an episode end is compared too, and so is a reset whose seed was logged. Actions,
latents, reconstruction errors and OOD flags are the policy's, not the env's: they are
replayed or shown, not re-simulated.

``render`` draws the attached model with ``mujoco.Renderer`` (headless: EGL when there is
no display) in the logged poses, one frame per control step: the state the step's action
was chosen in, which is also what ``/foxglove/scene`` shows.
"""

from __future__ import annotations

import os
import struct
import tempfile
import zlib
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mj.record.reader import Recording, RecordingError
from swarm_mj.record.writer import contacts, read_poses
from swarm_mj.team import COUNT_SEPARATOR, ENTRY_SEPARATOR, is_team

STEP_FIELDS = (
    "obs",
    "rewards",
    "terminated",
    "truncated",
    "diverged",
    "episode_return",
    "episode_length",
)
"""Step-message fields compared one to one with ``env.step``'s outputs."""


# --- the env of a recording ----------------------------------------------------------------
def rebuild_env(rec: Recording) -> tuple[Any, list[str]]:
    """An env of the recorded config, built with the attached robot file.

    The recorded robot is used where it still exists with the same text; otherwise the
    attached copy (a robot whose meshes live in other files needs them beside it). Returns
    the env and notes on what was substituted. Raises ``RecordingError`` if the env cannot
    be built or does not compile to the attached scene.
    """
    import swarm_mj
    from swarm_mj.env import ENV_KEYS
    from swarm_mj.robots import RobotContractError, resolve_robot_path

    env_cfg, task_cfg = dict(rec.config["env"]), dict(rec.config["task"])
    unknown = sorted(set(env_cfg) - ENV_KEYS - {"task", "num_envs", "n_agents", "robot", "seed"})
    if unknown:
        raise RecordingError(
            f"{rec.path}: recorded with env settings this swarm-mj lacks "
            f"({', '.join(unknown)}); replay it with the recorded versions {rec.versions}"
        )
    name, text = rec.robot_file
    notes: list[str] = []
    try:
        same = resolve_robot_path(env_cfg["robot"]).read_text() == text
    except (RobotContractError, OSError):
        same = False
    options = {k: v for k, v in env_cfg.items() if k in ENV_KEYS}
    with tempfile.TemporaryDirectory(prefix="swarm-mj-replay-") as folder:
        robot = env_cfg["robot"]
        if is_team(robot):  # a mixed team: each kind's file checked and substituted alone
            robot, same = _team_robot(rec, robot, Path(folder), notes), True
        if not same:  # the env reads the file once, when it is built
            robot = str(Path(folder) / name)
            Path(robot).write_text(text)
            notes.append(
                f"robot {env_cfg['robot']!r} is missing or changed here: using the attached {name}"
            )
        try:
            env = swarm_mj.make_env(
                env_cfg["task"],
                num_envs=env_cfg["num_envs"],
                n_agents=env_cfg["n_agents"],
                robot=robot,
                seed=env_cfg["seed"],
                **options,
                **task_cfg,
            )
        except (ValueError, TypeError) as err:
            raise RecordingError(f"{rec.path}: cannot rebuild its env here ({err})") from None
    if env.scene.xml != rec.scene_xml:
        raise RecordingError(
            f"{rec.path}: the rebuilt scene differs from the attached MJCF (recorded with "
            f"{rec.versions}); an exact replay needs the recorded swarm-mj and robot"
        )
    return env, notes


def _team_robot(rec: Recording, team: str, folder: Path, notes: list[str]) -> str:
    """The team string of a recording, each member that is missing or changed here replaced
    by its attached copy (written under ``folder``, the same file name: the same group)."""
    from swarm_mj.robots import RobotContractError, resolve_robot_path

    attached = rec.robot_files
    entries = []
    for entry in team.split(ENTRY_SEPARATOR):
        name, sep, count = entry.rpartition(COUNT_SEPARATOR)
        if not sep:
            name, count = entry, ""
        try:
            path = resolve_robot_path(name)
            same = attached.get(path.name) == path.read_text()
        except (RobotContractError, OSError):
            path, same = Path(name), False
        if not same:
            if path.name not in attached:
                raise RecordingError(
                    f"{rec.path}: robot {name!r} of the team is missing here and not attached"
                )
            copy = folder / path.name
            copy.write_text(attached[path.name])
            notes.append(
                f"robot {name!r} is missing or changed here: using the attached {copy.name}"
            )
            name = str(copy)
        entries.append(f"{name}{COUNT_SEPARATOR}{count}" if count else name)
    return ENTRY_SEPARATOR.join(entries)


# --- verify -------------------------------------------------------------------------------
@dataclass
class VerifyReport:
    """Largest absolute deviation of every logged quantity, over every re-simulated step."""

    deviations: dict[str, float] = field(default_factory=dict)
    steps: int = 0
    segments: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def exact(self) -> bool:
        return all(v == 0 for v in self.deviations.values())


def deviation(logged: Any, now: Any) -> float:
    """max |logged - now| as a float; a shape mismatch is an infinite deviation. A mixed
    team's per-group dicts compare group by group (other groups: infinite)."""
    if isinstance(logged, dict) or isinstance(now, dict):
        if not (isinstance(logged, dict) and isinstance(now, dict)) or logged.keys() != now.keys():
            return float("inf")
        return max((deviation(logged[g], now[g]) for g in logged), default=0.0)
    a = np.asarray(logged)
    b = np.asarray(now)
    if a.shape != b.shape:
        return float("inf")
    if a.size == 0:
        return 0.0
    a, b = a.astype(np.float64), b.astype(np.float64)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    return 0.0 if same.all() else float(np.nanmax(np.where(same, 0.0, np.abs(a - b))))


def _state_deviations(
    prefix: str,
    logged: dict[str, Any],
    now: dict[str, Any],
    out: dict[str, float],
    notes: list[str] | None = None,
) -> None:
    for key in logged.keys() | now.keys():
        name = f"{prefix}/{key}"
        if key not in logged and notes is not None and prefix.count("/") <= 1:
            # a part of the state that this swarm-mj keeps and the recording's did not:
            # nothing to compare (an older recording)
            note = f"the recorded states have no {key!r}: not compared"
            if note not in notes:
                notes.append(note)
        elif key not in logged or key not in now:
            out[name] = float("inf")
        elif key == "rng":
            out[name] = 0.0 if logged[key] == now[key] else float("inf")
        elif isinstance(logged[key], dict):
            _state_deviations(name, logged[key], now[key], out, notes)
        else:
            out[name] = deviation(logged[key], now[key])


def _keep_max(total: dict[str, float], new: dict[str, float]) -> None:
    for k, v in new.items():
        total[k] = max(total.get(k, 0.0), v)


def _step_deviations(env: Any, logged: dict[str, Any], result: tuple) -> dict[str, float]:
    obs, rewards, terminated, truncated, info = result
    now = {
        "obs": obs,
        "rewards": rewards,
        "terminated": terminated,
        "truncated": truncated,
        "diverged": info["diverged"],
        "episode_return": info["episode_return"],
        "episode_length": info["episode_length"],
    }
    out = {k: deviation(logged[k], now[k]) for k in STEP_FIELDS}
    done = np.asarray(terminated) | np.asarray(truncated)
    final = logged["final_obs"]
    if isinstance(final, dict) and all(v is None for v in final.values()):
        final = None  # a mixed team's groups, left out at a step that ended nothing
    if done.any() or final is not None:
        out["final_obs"] = float("inf") if final is None else deviation(final, info["final_obs"])
    pose = read_poses(env)
    groups = {
        "reward_terms": info["reward_terms"],
        "events": info["events"],
        "pose": pose,
        "contacts": contacts(env, pose),
    }
    for group, values in groups.items():
        for key in logged[group].keys() | values.keys():
            out[f"{group}/{key}"] = (
                deviation(logged[group][key], values[key])
                if key in logged[group] and key in values
                else float("inf")
            )
    return out


def verify(rec: Recording) -> VerifyReport:
    """Re-simulate every logged step from the logged snapshots; see the module docstring."""
    env, notes = rebuild_env(rec)
    report = VerifyReport(notes=notes)
    env.reset()
    ready = False  # a snapshot has been loaded: steps can be re-simulated
    reset_seed: int | None = None
    for kind, message in rec.timeline:
        if kind == "reset":
            reset_seed = message.get("seed")
            if reset_seed is not None:
                obs, _ = env.reset(seed=reset_seed)
                found: dict[str, float] = {"reset/obs": deviation(message["obs"], obs)}
                pose = read_poses(env)
                for key in message["pose"].keys() | pose.keys():
                    found[f"reset/pose/{key}"] = (
                        deviation(message["pose"][key], pose[key])
                        if key in message["pose"] and key in pose
                        else float("inf")
                    )
                _keep_max(report.deviations, found)
            else:
                report.notes.append(
                    f"a reset at step {message['step']} has no logged seed: "
                    "its re-simulation starts from the logged state"
                )
        elif kind == "state":
            state = message["state"]
            found = {}
            if message["reason"] == "reset" and reset_seed is not None:
                _state_deviations("reset/state", state, env.get_state(), found, report.notes)
            elif message["reason"] == "autoreset" and ready:
                _state_deviations("state", state, env.get_state(), found, report.notes)
            _keep_max(report.deviations, found)
            env.set_state(state)
            ready = True
            report.segments += 1
        elif kind == "gap":  # a damaged chunk was skipped: wait for the next snapshot
            if ready:
                report.notes.append(
                    f"a damaged chunk at byte {message['offset']:,} was skipped: the steps "
                    "after it are re-simulated from the next state snapshot"
                )
            ready = False
        elif ready:
            actions = message["actions"]
            result = env.step(actions)
            _keep_max(report.deviations, _step_deviations(env, message, result))
            report.steps += 1
    if not ready:
        report.notes.append("no state snapshot in the file: nothing to re-simulate")
    return report


# --- render -------------------------------------------------------------------------------
def _headless_gl() -> None:
    """mujoco picks its GL backend when first imported (swarm_mj imports it early), GLFW by
    default, which needs a display: without one, switch the renderer to EGL before any
    context exists. Setting MUJOCO_GL=egl before starting Python avoids the switch."""
    from mujoco.rendering.classic import gl_context

    os.environ.setdefault("MUJOCO_GL", "egl")
    backend = getattr(gl_context, "GLContext", None)
    headless = not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY")
    if backend is not None and backend.__module__ == "mujoco.glfw" and headless:
        from mujoco.egl import GLContext

        gl_context.GLContext = GLContext


class PoseRenderer:
    """Draws a compiled scene with every robot and prop at given poses, from a camera."""

    def __init__(
        self, scene_xml: str, width: int = 480, height: int = 480, camera: str = "arena/top"
    ):
        import mujoco

        _headless_gl()
        self.mujoco = mujoco
        self.model = mujoco.MjModel.from_xml_string(scene_xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        width = min(width, m.vis.global_.offwidth)
        height = min(height, m.vis.global_.offheight)
        # seen from straight above, shadows and multisampling add little and cost 10x on a
        # software GL: off
        m.vis.quality.offsamples = 0
        self.renderer = mujoco.Renderer(m, height, width)
        self.camera = camera
        self.options = mujoco.MjvOption()
        self.options.geomgroup[:] = 1  # every group: floor, targets and evader are not 0-2
        self.mocap = {kind: self._mocap_ids(kind) for kind in ("obstacle", "target")}
        self.flock_mocap = (
            int(m.body("flock_target").mocapid[0]) if _has(m.body, "flock_target") else None
        )
        self.goal_mocap = int(m.body("goal").mocapid[0]) if _has(m.body, "goal") else None

    def _mocap_ids(self, stem: str) -> np.ndarray:
        ids, k = [], 0
        while _has(self.model.body, f"{stem}_{k}"):
            ids.append(int(self.model.body(f"{stem}_{k}").mocapid[0]))
            k += 1
        return np.array(ids, dtype=np.intp)

    def pose(self, pose: dict[str, np.ndarray], world: int) -> None:
        """Put world ``world``'s logged poses into the model's data and update kinematics."""
        d = self.data
        d.qpos[:] = pose["qpos"][world]  # every joint, wheels included
        for kind, key in (("obstacle", "obstacles"), ("target", "targets")):
            if key in pose and len(self.mocap[kind]):
                d.mocap_pos[self.mocap[kind], :2] = pose[key][world]
        if self.flock_mocap is not None and "flock_target" in pose:
            d.mocap_pos[self.flock_mocap, :2] = pose["flock_target"][world]
        if self.goal_mocap is not None and "goal" in pose:  # the payload is in qpos
            d.mocap_pos[self.goal_mocap, :2] = pose["goal"][world]
        self.mujoco.mj_kinematics(self.model, d)
        self.mujoco.mj_camlight(self.model, d)  # cameras follow the bodies

    def render(self) -> np.ndarray:
        self.renderer.update_scene(self.data, camera=self.camera, scene_option=self.options)
        self.renderer.scene.flags[self.mujoco.mjtRndFlag.mjRND_SHADOW] = False
        return self.renderer.render()

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """Pixel (column, row) of world points [..., 3] in the camera's image."""
        m, d = self.model, self.data
        cam = m.camera(self.camera).id
        pos, rot = d.cam_xpos[cam], d.cam_xmat[cam].reshape(3, 3)
        local = (np.asarray(xyz, dtype=np.float64) - pos) @ rot  # camera frame: looks along -z
        height, width = self.renderer.height, self.renderer.width
        focal = 0.5 * height / np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
        col = width / 2 + focal * local[..., 0] / -local[..., 2]
        row = height / 2 - focal * local[..., 1] / -local[..., 2]
        return np.stack([col, row], axis=-1)

    def close(self) -> None:
        self.renderer.close()


def _has(lookup: Any, name: str) -> bool:
    try:
        lookup(name)
    except KeyError:
        return False
    return True


def frames(rec: Recording, world: int = 0) -> Iterator[tuple[int, int, dict[str, np.ndarray]]]:
    """``(episode, t, pose)`` of every control step of world ``world``: the poses the step's
    action was chosen in (after a reset, or the poses logged by the step before)."""
    before: dict[str, np.ndarray] | None = None
    for kind, message in rec.timeline:
        if kind == "reset":
            before = message["pose"]
        elif kind == "gap":
            before = None  # the poses before the next step were lost
        elif kind == "step":
            if before is not None:
                yield (int(message["episode"][world]), int(message["t"][world]), before)
            before = message["pose"]


def write_png(path: str | Path, image: np.ndarray) -> None:
    """An RGB uint8 image [H, W, 3] as PNG, with the standard library only."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    height, width, _ = image.shape
    raw = b"".join(b"\x00" + image[row].tobytes() for row in range(height))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data))
            + kind
            + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        )

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    Path(path).write_bytes(
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )


def render(
    rec: Recording,
    out: str | Path,
    *,
    world: int = 0,
    episodes: list[int] | None = None,
    width: int = 480,
    height: int = 480,
    fps: float | None = None,
) -> list[Path]:
    """Render world ``world``'s steps: PNG frames ``OUT/episode_E/frame_T.png``, or one MP4
    when ``out`` ends in ``.mp4`` (needs imageio with its ffmpeg plugin). Returns the files."""
    n_worlds = int(rec.metadata["num_envs"])
    if not 0 <= world < n_worlds:
        raise RecordingError(f"{rec.path} has worlds 0..{n_worlds - 1}; no world {world}")
    out = Path(out)
    ours = {e.episode for e in rec.episodes if e.world == world}
    if episodes is not None and not set(episodes) & ours:
        raise RecordingError(
            f"{rec.path}: world {world} has no episode {', '.join(map(str, episodes))}; its "
            f"episodes: {', '.join(map(str, sorted(ours))) or 'none'}"
        )
    video = out.suffix.lower() == ".mp4"
    writer = None
    if video:
        try:
            import imageio.v2 as imageio
        except ImportError:
            raise RecordingError(
                "MP4 output needs imageio and imageio-ffmpeg (pip install "
                "imageio imageio-ffmpeg); or give a folder for PNG "
                "frames"
            ) from None
        out.parent.mkdir(parents=True, exist_ok=True)
        writer = imageio.get_writer(
            out, fps=fps or 1.0 / float(rec.metadata["control_dt"]), macro_block_size=1
        )
    drawer = PoseRenderer(rec.scene_xml, width, height)
    written: list[Path] = []
    try:
        for episode, t, pose in frames(rec, world):
            if episodes is not None and episode not in episodes:
                continue
            drawer.pose(pose, world)
            image = drawer.render()
            if writer is not None:
                writer.append_data(image)
            else:
                folder = out / f"episode_{episode:04d}"
                folder.mkdir(parents=True, exist_ok=True)
                path = folder / f"frame_{t:04d}.png"
                write_png(path, image)
                written.append(path)
    finally:
        drawer.close()
        if writer is not None:
            writer.close()
            written.append(out)
    return written


def episode_counts(rec: Recording) -> dict[str, int]:
    """Complete, cut-short (by a reset or the writer) and cut-off (lost) episodes."""
    counts: dict[str, int] = defaultdict(int)
    for e in rec.episodes:
        counts["complete" if e.complete else ("cut short" if e.ended else "cut off")] += 1
    return dict(counts)
