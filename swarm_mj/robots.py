"""The robot-model contract: load, validate and describe an MJCF robot file.

The contract itself is documented in ``assets/robots/README.md``; this module enforces it
when a file is loaded, so that a broken robot fails with one message naming the file, the
problem and the fix, long before a scene is compiled around it.
"""

from __future__ import annotations

import hashlib
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from swarm_mj.errors import UserError

ASSETS_DIR = (Path(__file__).resolve().parent / "assets").resolve()
"""The robot files: in a checkout ``swarm_mj/assets`` links to the top-level ``assets/``; an
installed package carries a copy (package data)."""
ROBOTS_DIR = ASSETS_DIR / "robots"

ROOT_BODY = "base"
RADIUS_NUMERIC = "radius"
"""The <numeric> holding the footprint radius."""
TOP_SPEED_NUMERIC = "top_speed"
"""Optional <numeric>: speed per axis at full command (m/s), for robots whose top speed is
not force over damping (wheeled robots)."""
HEADING_NUMERIC = "observe_heading"
"""Optional <numeric>, 1: the env appends cos(yaw), sin(yaw) to the observation."""
FLOOR_BIT = 4
"""Collision bit of the floor: a robot geom whose contype has it rolls on the floor."""
# Planar root joints, by name: (type, axis). They make the robot move in the plane only.
PLANAR_JOINTS = {
    "x": (mujoco.mjtJoint.mjJNT_SLIDE, (1.0, 0.0, 0.0)),
    "y": (mujoco.mjtJoint.mjJNT_SLIDE, (0.0, 1.0, 0.0)),
    "yaw": (mujoco.mjtJoint.mjJNT_HINGE, (0.0, 0.0, 1.0)),
}
# Prefixes the scene gives its own elements; a robot name starting with one would clash.
SCENE_PREFIXES = ("agent_", "arena/", "obstacle_", "target_", "evader/", "flock_target")
FOOTPRINT_TOLERANCE = 0.01
"""How far a geom may stick out of the declared footprint radius: half the clearance that
spawns keep between footprints (``spawn.MARGIN``), so robots still never spawn overlapping."""
CTRL_LIMIT = 1e3
"""Largest control bound, and largest gear, a robot file may declare: beyond it an action
means no physical command (the built-in robots use 1 and gears up to 2)."""
MAX_TOP_SPEED = 10.0
"""Largest top speed per axis (m/s), declared or force over damping: 25 times the built-in
robots', five arena widths a second."""


class RobotContractError(UserError):
    """A robot file breaks the contract in ``assets/robots/README.md``."""

    def __init__(self, path: Path | str, problem: str, fix: str):
        self.path, self.problem, self.fix = str(path), problem, fix
        super().__init__(f"robot file {path}: {problem}. Fix: {fix}")


@dataclass(frozen=True)
class RobotModel:
    """A validated robot file and what the scene and the env need to know of it."""

    name: str
    """Model name: the built-in name, or the file's stem for a user file."""
    path: Path
    """The MJCF file."""
    radius: float
    """Footprint radius in metres: spawn spacing, lidar origin, contact checks."""
    actuators: tuple[str, ...]
    """Actuator names in file order: one action component each."""
    ctrl_low: np.ndarray
    """Lower control bound per actuator."""
    ctrl_high: np.ndarray
    """Upper control bound per actuator."""
    xml: str = field(repr=False)
    """The file's text (its includes inlined), kept so that recordings can attach it."""
    holonomic: bool = True
    """Its actuators push the root slides x, y directly (forces in the world frame);
    otherwise it is a differential drive: actuators 0 and 1 are the left and right wheel."""
    touches_floor: bool = False
    """Some geom rolls on the floor (FLOOR_BIT): the scene then turns gravity on, and the
    root has a vertical slide z so that the robot's weight presses it down."""
    observe_heading: bool = False
    """The observation appends cos(yaw), sin(yaw)."""
    top_speed: float | None = None
    """Declared top speed per axis, or None to derive it from force over damping."""
    sha256: str | None = None
    """``robot_sha256`` of its files when it was loaded: what a run folder or a recording
    names it by, read once (a copy it was loaded from may be gone later)."""

    @property
    def act_dim(self) -> int:
        return len(self.actuators)

    def spec(self) -> mujoco.MjSpec:
        """A fresh MjSpec of the robot: attaching one spec twice fails, so one per robot."""
        spec = mujoco.MjSpec.from_string(self.xml)
        spec.modelfiledir = str(self.path.parent)
        return spec


def builtin_robots() -> list[str]:
    """Names of the robot files shipped in ``assets/robots``."""
    return sorted(p.stem for p in ROBOTS_DIR.glob("*.xml"))


def resolve_robot_path(robot: str | Path) -> Path:
    """A built-in robot name or a path to a user's MJCF file -> the file's path."""
    candidate = Path(robot)
    if candidate.suffix == ".xml" or candidate.parent != Path("."):
        if not candidate.is_file():
            raise RobotContractError(
                candidate,
                "file not found",
                f"pass an existing MJCF file or a built-in name ({', '.join(builtin_robots())})",
            )
        return candidate.resolve()
    path = ROBOTS_DIR / f"{robot}.xml"
    if not path.is_file():
        raise RobotContractError(
            robot,
            "no such built-in robot",
            f"use one of {', '.join(builtin_robots())}, or a path to an MJCF file",
        )
    return path


def expand_includes(path: Path, xml: str) -> str:
    """``xml`` (the text of ``path``) with every ``<include file="F"/>`` replaced by the
    children of F's root, F resolved against the robot file's folder as MuJoCo does for a
    file it opens (``MjSpec.from_string`` would resolve it against the working folder).
    A file without includes is returned as it is, byte for byte."""
    if "<include" not in xml:
        return xml
    root = ET.fromstring(xml)
    if not _inline(root, path.parent, [path]):
        return xml
    return ET.tostring(root, encoding="unicode")


def _inline(node: ET.Element, folder: Path, chain: list[Path]) -> bool:
    """Replace the includes under ``node`` in place; whether there were any."""
    found = False
    for i, child in enumerate(list(node)):
        if child.tag != "include":
            found = _inline(child, folder, chain) or found
            continue
        found = True
        part = _include_path(chain[0], folder, child.get("file"))
        if part in chain:
            raise RobotContractError(
                chain[0],
                f"{part.name} includes itself (through {chain[-1].name})",
                "break the loop",
            )
        try:
            sub = ET.fromstring(part.read_text(encoding="utf-8"))
        except (ET.ParseError, UnicodeDecodeError) as err:
            raise RobotContractError(
                chain[0], f"included file {part} is not well-formed UTF-8 XML ({err})", "fix it"
            ) from None
        _inline(sub, folder, [*chain, part])
        node.remove(child)
        for k, grandchild in enumerate(sub):
            node.insert(i + k, grandchild)
    return found


def _include_path(robot: Path, folder: Path, name: str | None) -> Path:
    if not name:
        raise RobotContractError(robot, "an <include> has no file attribute", "name the file")
    part = (folder / name).resolve()
    if not part.is_file():
        raise RobotContractError(
            robot,
            f'<include file="{name}"> not found at {part}',
            "give the path relative to the robot file's folder",
        )
    return part


def robot_sources(robot: str | Path) -> list[Path]:
    """Every file the robot compiles from: its MJCF file, each file it includes, and the
    asset files (meshes, textures, height fields) it names that exist."""
    path = resolve_robot_path(robot)
    sources, seen = [path], {path}
    try:
        root = ET.fromstring(expand_includes(path, path.read_text(encoding="utf-8")))
    except (OSError, UnicodeDecodeError, ET.ParseError):
        return sources  # load_robot names the problem
    text = path.read_text(encoding="utf-8")
    for include in ET.fromstring(text).iter("include") if "<include" in text else ():
        _collect_includes(path, include.get("file"), sources, seen)
    compiler = root.find("compiler")
    keys = ("meshdir", "texturedir", "assetdir")
    dirs = [compiler.get(k) for k in keys] if compiler is not None else []
    for node in root.iter():
        name = node.get("file")
        if node.tag == "include" or not name:
            continue
        for base in [*(d for d in dirs if d), ""]:
            candidate = (path.parent / base / name).resolve()
            if candidate.is_file() and candidate not in seen:
                seen.add(candidate)
                sources.append(candidate)
                break
    return sources


def robot_sha256(robot: str | Path) -> str | None:
    """The sha256 of every file the robot compiles from (built-in name or path), None if one
    is missing: its MJCF file's own sha256 when it includes nothing, else that of each file's
    name (relative to the robot's folder) and bytes in turn. A run and an exported policy
    keep it, so that a robot file edited since is refused."""
    try:
        sources = robot_sources(robot)
        if len(sources) == 1:
            return hashlib.sha256(sources[0].read_bytes()).hexdigest()
        digest, folder = hashlib.sha256(), sources[0].parent
        for path in sources:
            digest.update(os.path.relpath(path, folder).encode() + b"\0")
            digest.update(hashlib.sha256(path.read_bytes()).digest())
        return digest.hexdigest()
    except (UserError, OSError):
        return None


def _collect_includes(robot: Path, name: str | None, sources: list, seen: set) -> None:
    part = _include_path(robot, robot.parent, name)
    if part in seen:
        return
    seen.add(part)
    sources.append(part)
    for include in ET.fromstring(part.read_text(encoding="utf-8")).iter("include"):
        _collect_includes(robot, include.get("file"), sources, seen)


def load_robot(robot: str | Path) -> RobotModel:
    """Load and validate a robot by built-in name or path (see assets/robots/README.md)."""
    path = resolve_robot_path(robot)
    try:
        xml = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise RobotContractError(
            path,
            f"not UTF-8 text (byte {err.object[err.start]:#04x} at offset {err.start})",
            "save the file as UTF-8",
        ) from None
    except OSError as err:
        raise RobotContractError(
            path, f"cannot be read ({err.strerror})", "pass a readable MJCF file"
        ) from None
    try:
        ET.fromstring(xml)
    except ET.ParseError as err:
        raise RobotContractError(path, f"malformed XML ({err})", "fix the XML syntax") from None
    xml = expand_includes(path, xml)
    try:
        spec = mujoco.MjSpec.from_string(xml)
        spec.modelfiledir = str(path.parent)
        model = spec.compile()
    except Exception as err:  # MuJoCo raises ValueError with its own message
        raise RobotContractError(
            path, f"MuJoCo cannot compile it ({str(err).strip()})", "fix the MJCF so it compiles"
        ) from None
    _check_contract(path, model)
    radius = float(model.numeric(RADIUS_NUMERIC).data[0])
    actuators = tuple(model.actuator(i).name for i in range(model.nu))
    low, high = model.actuator_ctrlrange[:, 0].copy(), model.actuator_ctrlrange[:, 1].copy()
    slides = {model.joint(n).id for n in ("x", "y")}
    joint_trn = model.actuator_trntype == int(mujoco.mjtTrn.mjTRN_JOINT)
    holonomic = bool(joint_trn.all() and set(model.actuator_trnid[:, 0]) <= slides)
    touches_floor = bool((model.geom_contype & FLOOR_BIT).any())
    if not holonomic and model.nu != 2:
        raise RobotContractError(
            path,
            f"a non-holonomic robot needs exactly 2 actuators (left, right wheel), "
            f"found {model.nu}",
            "drive the root slides x, y directly, or use two wheels",
        )
    if touches_floor and "z" not in _root_joints(model):
        raise RobotContractError(
            path,
            "a geom touches the floor (contype bit 4) but the root has no z slide",
            'add <joint name="z" type="slide" axis="0 0 1"/> to the root body so its '
            "weight presses it onto the floor",
        )
    return RobotModel(
        path.stem,
        path,
        radius,
        actuators,
        low,
        high,
        xml,
        holonomic=holonomic,
        touches_floor=touches_floor,
        observe_heading=_numeric(model, HEADING_NUMERIC) == 1.0,
        top_speed=_numeric(model, TOP_SPEED_NUMERIC),
        sha256=robot_sha256(path),
    )


def _numeric(model: mujoco.MjModel, name: str) -> float | None:
    try:
        return float(model.numeric(name).data[0])
    except KeyError:
        return None


def _root_joints(model: mujoco.MjModel) -> dict[str, int]:
    root = model.body(ROOT_BODY).id
    return {model.joint(j).name: j for j in range(model.njnt) if model.jnt_bodyid[j] == root}


def _check_contract(path: Path, model: mujoco.MjModel) -> None:
    top = [model.body(i) for i in range(1, model.nbody) if model.body_parentid[i] == 0]
    if len(top) != 1 or top[0].name != ROOT_BODY:
        found = ", ".join(repr(b.name) for b in top) or "none"
        raise RobotContractError(
            path,
            f"needs exactly one top-level body named {ROOT_BODY!r} (found {found})",
            f'put the whole robot under <body name="{ROOT_BODY}"> in <worldbody>',
        )
    root_joints = _root_joints(model)
    for name, (jtype, axis) in PLANAR_JOINTS.items():
        j = root_joints.get(name)
        if j is None or model.jnt_type[j] != int(jtype) or not np.allclose(model.jnt_axis[j], axis):
            kind = "slide" if jtype == mujoco.mjtJoint.mjJNT_SLIDE else "hinge"
            raise RobotContractError(
                path,
                f"not constrained to the plane: body {ROOT_BODY!r} lacks the {kind} joint "
                f"{name!r} with axis {' '.join(str(int(a)) for a in axis)}",
                "give the root body the joints x (slide 1 0 0), y (slide 0 1 0), "
                "yaw (hinge 0 0 1) and no free or ball joint",
            )
    z = root_joints.get("z")
    if z is not None and (
        model.jnt_type[z] != int(mujoco.mjtJoint.mjJNT_SLIDE)
        or not np.allclose(model.jnt_axis[z], (0, 0, 1))
    ):
        raise RobotContractError(
            path, "root joint 'z' must be a slide along 0 0 1", "fix its type and axis"
        )
    others = sorted(set(root_joints) - set(PLANAR_JOINTS) - {"z"})
    if others:
        raise RobotContractError(
            path,
            f"root body has extra joints {others}: it could leave the plane or tilt",
            "keep only x, y, yaw (and z for a floor-rolling robot) on the root; put wheels "
            "and other parts in child bodies",
        )
    extra = [
        model.joint(j).name
        for j in range(model.njnt)
        if model.jnt_type[j] in (int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL))
    ]
    if extra:
        raise RobotContractError(
            path,
            f"free or ball joints {extra} let it leave the plane",
            "remove them; the root's x, y, yaw joints are its only free motion",
        )
    if model.nu == 0:
        raise RobotContractError(
            path, "no actuators", "add <actuator> entries: each is one action component"
        )
    if not model.actuator_ctrllimited.all():
        raise RobotContractError(
            path,
            "an actuator has no ctrlrange",
            "give every actuator ctrlrange and "
            'ctrllimited="true": the action space is read from them',
        )
    _check_actuators(path, model)
    _check_radius(path, model)
    for kind, count in (
        ("body", model.nbody),
        ("geom", model.ngeom),
        ("site", model.nsite),
        ("joint", model.njnt),
        ("actuator", model.nu),
    ):
        for i in range(count):
            if kind == "body" and i == 0:
                continue  # the world body
            name = getattr(model, kind)(i).name
            if not name:
                raise RobotContractError(
                    path,
                    f"{kind} number {i} has no name",
                    "name every body, geom, site, joint and actuator (the scene addresses them "
                    "as agent_K/NAME)",
                )
            if name.startswith(SCENE_PREFIXES):
                raise RobotContractError(
                    path,
                    f"{kind} name {name!r} clashes with the scene's names",
                    f"rename it so it does not start with any of {', '.join(SCENE_PREFIXES)}",
                )


def _check_radius(path: Path, model: mujoco.MjModel) -> None:
    """A declared, positive footprint radius that encloses every geom in the plane."""
    fix = (
        'add <custom><numeric name="radius" data="R"/></custom> with R the radius of a circle '
        "enclosing the robot in the plane"
    )
    try:
        radius = model.numeric(RADIUS_NUMERIC).data
    except KeyError:
        raise RobotContractError(path, "footprint radius missing", fix) from None
    if len(radius) != 1:
        raise RobotContractError(
            path, f"footprint radius must be one number, got {len(radius)}", fix
        )
    if not radius[0] > 0:
        raise RobotContractError(
            path, f"footprint radius {radius[0]:g} is not positive", f"make R > 0: {fix}"
        )
    extent, geom = _planar_extent(model)
    if extent > radius[0] + FOOTPRINT_TOLERANCE:
        raise RobotContractError(
            path,
            f"footprint radius {radius[0]:g} is smaller than the robot: geom {geom!r} reaches "
            f"{extent:.4g} from the root in the plane",
            f'declare <numeric name="radius" data="{extent:.3g}"/> or more, so that robots '
            "spawn without overlapping",
        )


def _check_actuators(path: Path, model: mujoco.MjModel) -> None:
    """Control ranges and gears that mean a physical command, and a sane top speed."""
    for i in range(model.nu):
        name = model.actuator(i).name or f"number {i}"
        low, high = model.actuator_ctrlrange[i]
        gear = model.actuator_gear[i, 0]
        if not (np.isfinite([low, high]).all() and -CTRL_LIMIT <= low < high <= CTRL_LIMIT):
            raise RobotContractError(
                path,
                f"actuator {name!r} has ctrlrange {low:g} {high:g}, outside "
                f"[-{CTRL_LIMIT:g}, {CTRL_LIMIT:g}] or empty",
                'give it a physical range, e.g. ctrlrange="-1 1" with the force in gear',
            )
        if not (np.isfinite(gear) and 0 < abs(gear) <= CTRL_LIMIT):
            raise RobotContractError(
                path,
                f"actuator {name!r} has gear {gear:g}, outside (0, {CTRL_LIMIT:g}] in size",
                "give it a gear that maps a command to a physical force or speed",
            )
    declared = _numeric(model, TOP_SPEED_NUMERIC)
    if declared is not None and not 0 < declared <= MAX_TOP_SPEED:
        raise RobotContractError(
            path,
            f"declared {TOP_SPEED_NUMERIC} {declared:g} m/s is outside (0, {MAX_TOP_SPEED:g}]",
            "declare the speed per axis at full command, in m/s",
        )
    speed = _force_over_damping(model)
    if speed is not None and speed > MAX_TOP_SPEED:
        raise RobotContractError(
            path,
            f"full command gives a top speed of {speed:.3g} m/s (force over damping), above "
            f"{MAX_TOP_SPEED:g} m/s",
            "lower the gears or control ranges, or raise the damping of the x and y slides",
        )


def _force_over_damping(model: mujoco.MjModel) -> float | None:
    """Top speed per axis of a robot whose motors push the root slides against their
    damping; None when that does not describe it (no damping, other actuators)."""
    slides = {model.joint(n).id for n in ("x", "y") if _has_joint(model, n)}
    joint_trn = model.actuator_trntype == int(mujoco.mjtTrn.mjTRN_JOINT)
    motors = (model.actuator_gaintype == int(mujoco.mjtGain.mjGAIN_FIXED)) & (
        model.actuator_biastype == int(mujoco.mjtBias.mjBIAS_NONE)
    )
    if not (joint_trn.all() and motors.all() and set(model.actuator_trnid[:, 0]) <= slides):
        return None
    damping = min(model.dof_damping[model.jnt_dofadr[j]] for j in slides)
    if damping <= 0:
        return None
    bound = np.maximum(
        np.abs(model.actuator_ctrlrange[:, 0]), np.abs(model.actuator_ctrlrange[:, 1])
    )
    return float(np.max(np.abs(model.actuator_gear[:, 0]) * bound) / damping)


def _has_joint(model: mujoco.MjModel, name: str) -> bool:
    try:
        model.joint(name)
    except KeyError:
        return False
    return True


def _planar_extent(model: mujoco.MjModel) -> tuple[float, str]:
    """The largest distance in the plane from the root to any point of any geom (at the
    model's reference pose), and that geom's name. Every geom counts: the scene makes each
    one collide with the other robots."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    root = data.xpos[model.body(ROOT_BODY).id, :2]
    best, which = 0.0, ""
    for g in range(model.ngeom):
        reach = _geom_reach(model, g, data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3), root)
        if reach > best:
            best, which = reach, model.geom(g).name
    return best, which


def _geom_reach(model, g: int, centre: np.ndarray, rot: np.ndarray, root: np.ndarray) -> float:
    """Largest planar distance from ``root`` to geom ``g``: exact for spheres, capsules and
    boxes, the rims sampled finely for cylinders and ellipsoids, the vertices of meshes."""
    size, kind, t = model.geom_size[g], model.geom_type[g], mujoco.mjtGeom

    def reach(points: np.ndarray) -> float:
        return float(np.linalg.norm(points[:, :2] - root, axis=1).max())

    if kind == t.mjGEOM_SPHERE:
        return reach(centre[None]) + size[0]
    if kind == t.mjGEOM_CAPSULE:
        ends = centre + np.outer([1, -1], rot[:, 2] * size[1])
        return reach(ends) + size[0]
    angle = np.linspace(0.0, 2 * np.pi, 256, endpoint=False)
    if kind == t.mjGEOM_BOX:
        local = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * size
    elif kind == t.mjGEOM_CYLINDER:
        rim = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], 1) * size[0]
        local = np.concatenate([rim + [0, 0, size[1]], rim - [0, 0, size[1]]])
    elif kind == t.mjGEOM_ELLIPSOID:
        a, p = np.meshgrid(angle, np.linspace(0.0, np.pi, 129))
        unit = np.stack([np.sin(p) * np.cos(a), np.sin(p) * np.sin(a), np.cos(p)], -1)
        local = unit.reshape(-1, 3) * size
    elif kind == t.mjGEOM_MESH:
        mesh = model.geom_dataid[g]
        start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        local = model.mesh_vert[start : start + count].astype(float)
    else:
        return 0.0  # planes, height fields: no footprint of their own
    return reach(local @ rot.T + centre)
