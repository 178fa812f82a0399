"""Batched physics on MuJoCo Warp: ``WarpSim``, the same interface as ``sim.BatchSim``.

``make_env(..., backend="warp", device="cpu" | "cuda")`` steps its worlds here. The model is
the scene's own, put on a Warp device (``mujoco_warp.put_model``) with two option changes
that MuJoCo Warp needs (see ``warp_model``); each world's state lives in one
``mujoco_warp.Data`` of ``num_worlds`` worlds, in float32.

On Warp's CPU device ``qpos``, ``qvel``, ``ctrl``, ``mocap_pos`` and ``time`` are numpy views
of the Warp arrays themselves (no copies), so the tasks' numpy code reads and writes the
device state directly. On a CUDA device they are host mirrors, copied to the device before a
step, a ray cast or a state read and back after a step, a reset or a state write: correct,
but the copies cost what the device-resident path (``*_on_device`` below, which
``swarm_mj.device_env.DeviceEnv`` steps) saves.

A control step's ``nstep`` physics substeps are captured once as a Warp graph and replayed
(``wp.ScopedCapture`` / ``wp.capture_launch``): the Python launch overhead of the hundred or
so kernels of a step goes, and the results are those of plain calls.
"""

from __future__ import annotations

import contextlib
import copy
import os
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, no_type_check

import mujoco
import numpy as np

from swarm_mj.errors import UserError
from swarm_mj.scene import HEIGHT, Scene
from swarm_mj.sim import SimViews

PINS = {"mujoco": "4.2.0", "mujoco-warp": "4.2.0", "warp-lang": "1.20.1"}
"""The versions the Warp backend is tested with (the ``warp`` extra of pyproject.toml).
MuJoCo Warp reads MuJoCo's compiled model, so the two must be the same release."""

INSTALL_HINT = "pip install 'swarm-mj[warp]'"

STATE_SIG = int(mujoco.mjtState.mjSTATE_INTEGRATION)
"""The physics state ``env.get_state`` keeps: the same rows as ``mujoco.batch``'s."""


class WarpBackendError(UserError):
    """The Warp backend cannot start: the extra is missing, versions skew, a bad device."""


def _version(package: str) -> str | None:
    try:
        return version(package)
    except PackageNotFoundError:
        return None


def check_versions() -> None:
    """Raise ``WarpBackendError`` naming the pins unless mujoco-warp and warp-lang are
    installed and mujoco-warp is the same release as mujoco."""
    pins = ", ".join(f"{k}=={v}" for k, v in PINS.items())
    have = {k: _version(k) for k in PINS}
    missing = [k for k in ("mujoco-warp", "warp-lang") if have[k] is None]
    if missing:
        module = "mujoco_warp" if "mujoco-warp" in missing else "warp"
        raise WarpBackendError(
            f"backend='warp' needs {' and '.join(missing)}, which are not installed: "
            f"{INSTALL_HINT} (tested with {pins})"
        ) from ModuleNotFoundError(f"No module named {module!r}", name=module)
    if have["mujoco-warp"] != have["mujoco"]:
        raise WarpBackendError(
            f"backend='warp' needs mujoco-warp of the same release as mujoco, but mujoco is "
            f"{have['mujoco']} and mujoco-warp {have['mujoco-warp']} (put_model fails across "
            f"releases): {INSTALL_HINT} installs the tested pins {pins}"
        )


def kernel_cache_dir() -> Path:
    """Where compiled Warp kernels are kept between runs: ``$SWARM_MJ_WARP_CACHE``, else
    ``$XDG_CACHE_HOME/swarm-mj/warp`` (``~/.cache/swarm-mj/warp``). Warp keeps one folder per
    its version inside; the first start compiles (about a minute on two cores), later ones
    load from here in about a second."""
    given = os.environ.get("SWARM_MJ_WARP_CACHE")
    if given:
        return Path(given).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "swarm-mj" / "warp"


def load_warp() -> tuple[Any, Any]:
    """``(warp, mujoco_warp)``, versions checked, Warp initialised with the kernel cache in
    ``kernel_cache_dir()`` (unless Warp was already initialised, or ``WARP_CACHE_PATH``
    names another folder) and its info messages off."""
    check_versions()
    import warp as wp

    if wp._src.context.runtime is None:  # not yet initialised: the cache can still move
        if not os.environ.get("WARP_CACHE_PATH"):
            wp.config.kernel_cache_dir = str(kernel_cache_dir())
        wp.config.log_level = wp.LOG_WARNING  # no banner, no line per kernel module loaded
        wp.init()
    import mujoco_warp as mjw

    return wp, mjw


def warp_model(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of the scene's model with the options MuJoCo Warp needs; the C backend's
    model is untouched.

    - ``mjDSBL_MIDPHASE`` cleared: ``put_model`` refuses it (the scene sets it for speed in
      C; it changes no contact).
    - ``mjDSBL_NATIVECCD`` set: with Warp's default convex path box-box contacts (the
      ``square`` robot against walls and other squares) are missed at times, 0.27 m of
      position error over 300 steps; with the fallback path 5.3e-4 m.
    """
    out = copy.copy(model)
    out.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)
    out.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_NATIVECCD)
    return out


# --- a planar lidar kernel --------------------------------------------------------------------
PLANAR_GEOMS = (
    int(mujoco.mjtGeom.mjGEOM_PLANE),
    int(mujoco.mjtGeom.mjGEOM_SPHERE),
    int(mujoco.mjtGeom.mjGEOM_CYLINDER),
    int(mujoco.mjtGeom.mjGEOM_BOX),
)
"""Geom types ``planar_lidar`` casts against; a lidar that sees any other type (a mesh, a
capsule, ...) uses ``mujoco_warp.rays``, which knows every type."""


def lidar_geoms(model: mujoco.MjModel, geomgroup: np.ndarray) -> np.ndarray | None:
    """The geoms a ray of ``geomgroup`` can hit, by ``mj_ray``'s own rules (its group is
    seen, it is not transparent, static geoms included), or None when one of them is of a
    type ``planar_lidar`` does not cast against."""
    group = np.clip(model.geom_group, 0, mujoco.mjNGROUP - 1)
    seen = np.asarray(geomgroup, dtype=bool)[group]
    matid = model.geom_matid
    alpha = model.geom_rgba[:, 3].copy()
    material = matid >= 0
    alpha[material] = model.mat_rgba[matid[material], 3]
    ids = np.nonzero(seen & (alpha != 0))[0]
    if not np.isin(model.geom_type[ids], PLANAR_GEOMS).all():
        return None
    return ids.astype(np.int32)


_KERNELS: dict[str, Any] = {}


def planar_lidar_kernel(wp: Any) -> Any:
    """A Warp kernel casting each (world, ray) against a short list of geoms, with
    ``mj_ray``'s formulas for planes, spheres, cylinders and boxes (the nearest hit at a
    distance >= 0, a ray from inside a geom hitting its far side): ``mujoco_warp.rays``
    loops over every geom of the model through its general per-type dispatch, which on
    Warp's CPU device costs four times the C engine's cast."""
    if "planar" in _KERNELS:
        return _KERNELS["planar"]

    @wp.func
    def quad(a: float, b: float, c: float) -> float:
        # the smallest x >= 0 of a x^2 + 2 b x + c = 0, or -1
        det = b * b - a * c
        if det < 1.0e-15 or a < 1.0e-15:
            return -1.0
        det = wp.sqrt(det)
        x0 = (-b - det) / a
        if x0 >= 0.0:
            return x0
        x1 = (-b + det) / a
        if x1 >= 0.0:
            return x1
        return -1.0

    @wp.func
    def nearer(best: float, x: float) -> float:
        if x >= 0.0 and (best < 0.0 or x < best):
            return x
        return best

    @wp.func
    def cast(kind: int, size: wp.vec3, p: wp.vec3, v: wp.vec3) -> float:
        # p, v: the ray in the geom's frame
        best = float(-1.0)  # noqa: UP018 (Warp: a variable, not a constant)
        if kind == 0:  # plane: hit from its front side only, within its size if given
            if v[2] > -1.0e-15:
                return -1.0
            x = -p[2] / v[2]
            hx = p[0] + x * v[0]
            hy = p[1] + x * v[1]
            if (size[0] <= 0.0 or wp.abs(hx) <= size[0]) and (
                size[1] <= 0.0 or wp.abs(hy) <= size[1]
            ):
                best = x
        elif kind == 2:  # sphere
            best = quad(wp.dot(v, v), wp.dot(p, v), wp.dot(p, p) - size[0] * size[0])
        elif kind == 5:  # cylinder: the side, then both caps
            a = v[0] * v[0] + v[1] * v[1]
            b = v[0] * p[0] + v[1] * p[1]
            c = p[0] * p[0] + p[1] * p[1] - size[0] * size[0]
            x = quad(a, b, c)
            if x >= 0.0 and wp.abs(p[2] + x * v[2]) <= size[1]:
                best = nearer(best, x)
            if wp.abs(v[2]) >= 1.0e-15:
                for side in range(2):
                    h = size[1] * (2.0 * float(side) - 1.0)
                    x = (h - p[2]) / v[2]
                    hx = p[0] + x * v[0]
                    hy = p[1] + x * v[1]
                    if x >= 0.0 and hx * hx + hy * hy <= size[0] * size[0]:
                        best = nearer(best, x)
        elif kind == 6:  # box: each face
            for i in range(3):
                if wp.abs(v[i]) >= 1.0e-15:
                    for side in range(2):
                        x = (size[i] * (2.0 * float(side) - 1.0) - p[i]) / v[i]
                        inside = x >= 0.0
                        for j in range(3):
                            if j != i and wp.abs(p[j] + x * v[j]) > size[j]:
                                inside = False
                        if inside:
                            best = nearer(best, x)
        return best

    @wp.func
    def unrotate(q: wp.quat, v: wp.vec3) -> wp.vec3:
        # v in the frame of the MuJoCo-ordered (w, x, y, z) quaternion q, as MuJoCo Warp
        # stores them (Warp's own quat order is x, y, z, w)
        s = q[0]
        u = wp.vec3(-q[1], -q[2], -q[3])
        return 2.0 * wp.dot(u, v) * u + (s * s - wp.dot(u, u)) * v + 2.0 * s * wp.cross(u, v)

    @wp.kernel
    @no_type_check  # Warp reads the annotations; mypy cannot (wp is a module at run time)
    def planar_lidar(
        geoms: wp.array(dtype=int),
        geom_type: wp.array(dtype=int),
        geom_size: wp.array2d(dtype=wp.vec3),
        geom_xpos: wp.array2d(dtype=wp.vec3),
        geom_xquat: wp.array2d(dtype=wp.quat),
        pnt: wp.array2d(dtype=wp.vec3),
        vec: wp.array2d(dtype=wp.vec3),
        dist: wp.array2d(dtype=float),
    ):
        world, ray = wp.tid()
        origin = pnt[world, ray]
        direction = vec[world, ray]
        best = float(-1.0)  # noqa: UP018 (Warp: a variable, not a constant)
        for k in range(geoms.shape[0]):
            g = geoms[k]
            q = geom_xquat[world, g]
            p = unrotate(q, origin - geom_xpos[world, g])
            v = unrotate(q, direction)
            size = geom_size[world % geom_size.shape[0], g]
            best = nearer(best, cast(geom_type[g], size, p, v))
        dist[world, ray] = best

    _KERNELS["planar"] = planar_lidar
    return planar_lidar


CONTACTS_PER_BODY = 8
"""Contacts a moving body (a robot, the evader, the payload) is given room for per world: a
wheeled robot's wheels and casters on the floor and its touches with walls, obstacles and
other robots. The most seen in the built-in tasks: 28 contacts, 97 constraint rows in a
world of 5 diffdrive robots (pursuit, 64 worlds x 60 random steps, C engine)."""


def buffer_sizes(scene: Scene) -> tuple[int, int]:
    """``(nconmax, njmax)`` per world for ``mujoco_warp.make_data``: MuJoCo Warp keeps fixed
    contact and constraint buffers, and a world that overflows them is reported diverged
    (``WarpSim.step``) rather than stepped wrongly. Room for ``CONTACTS_PER_BODY`` contacts
    per moving body, each of the scene's widest constraint (its cone and largest condim)."""
    model = scene.model
    moving = scene.n_agents + int(scene.props.evader) + int(scene.props.payload is not None)
    nconmax = max(48, CONTACTS_PER_BODY * moving)
    condim = int(max(model.geom_condim.max(initial=1), model.pair_dim.max(initial=1)))
    pyramidal = model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    rows = 2 * (condim - 1) if pyramidal and condim > 1 else condim
    return nconmax, max(64, rows * nconmax)


class WarpSim(SimViews):
    """``num_worlds`` copies of a compiled scene on a Warp device, with ``BatchSim``'s
    named views, state arrays and methods (``step``, ``reset``, ``lidar``, ``physics``)."""

    def __init__(self, scene: Scene, num_worlds: int, device: str = "cpu"):
        wp, mjw = load_warp()
        self._wp, self._mjw = wp, mjw
        self.scene = scene
        self.model = scene.model
        self.num_worlds = num_worlds
        have = ", ".join(str(d) for d in wp.get_devices())
        if str(device).startswith("cuda") and not wp.is_cuda_available():
            # asked before wp.get_device, which would print Warp's driver errors first
            raise WarpBackendError(
                f"device={device!r} is not a Warp device here: Warp finds no NVIDIA GPU and "
                f"driver; devices: {have}"
            )
        try:
            self.device = wp.get_device(device)
        except (RuntimeError, ValueError) as exc:
            raise WarpBackendError(
                f"device={device!r} is not a Warp device here ({exc}); devices: {have}"
            ) from exc
        self.on_host = self.device.is_cpu
        """The host arrays are the device's memory (the CPU device): no copies, nothing lags.
        Tests set it False on the CPU device to hold the code to a GPU's copies and refusals
        (``tests/helpers.gpu_mirrors``)."""
        with wp.ScopedDevice(self.device):
            self.wmodel = mjw.put_model(warp_model(self.model))
            nconmax, njmax = buffer_sizes(scene)
            self.data = mjw.make_data(self.model, nworld=num_worlds, nconmax=nconmax, njmax=njmax)
            self._reset_mask = wp.zeros(num_worlds, dtype=bool)
            size = mujoco.mj_stateSize(self.model, STATE_SIG)
            self._state = wp.zeros((num_worlds, size), dtype=float)
        d = self.data
        self._fields = {
            "qpos": d.qpos,
            "qvel": d.qvel,
            "ctrl": d.ctrl,
            "mocap_pos": d.mocap_pos,
            "time": d.time,
        }
        views = {name: a.numpy() for name, a in self._fields.items()}  # CPU: views, no copy
        self.qpos, self.qvel, self.ctrl = views["qpos"], views["qvel"], views["ctrl"]
        self.mocap_pos, self.time = views["mocap_pos"], views["time"]
        self._graphs: dict[int, Any] = {}
        self._rays: dict[str, Any] | None = None
        self._device_ahead = False
        """Device-resident steps changed the state since the host arrays last followed it."""
        self._bind_names(scene)
        self._warnings_seen = np.zeros(num_worlds, dtype=np.int64)
        overflow = mjw.OverflowType
        self._fatal = int(
            overflow.NEFC
            | overflow.NJMAX_NNZ
            | overflow.BROADPHASE
            | overflow.NARROWPHASE
            | overflow.CCD
            | overflow.BADQACC
        )
        """Overflows that make a world's step wrong (a full contact or constraint buffer, a
        bad acceleration), as ``mujoco.batch``'s warnings do; not the solver's iteration
        limit."""

    # --- host mirrors (a CUDA device only) ------------------------------------------------
    def _push(self, *names: str) -> None:
        """Host arrays -> device (nothing to do on the CPU device: they are the same). Refused
        while device-resident steps have left the host arrays behind: the copy would undo
        them."""
        if self.on_host:
            return
        if self._device_ahead:
            raise WarpBackendError(
                "the device state is ahead of the host arrays (DeviceEnv stepped it): call "
                "DeviceEnv.pull_host() before env.step, env.get_state or a recording"
            )
        for name in names or tuple(self._fields):
            array = self._fields[name]
            host = self._wp.array(getattr(self, name), dtype=array.dtype, device=self.device)
            self._wp.copy(array, host)

    def _pull(self, *names: str) -> None:
        """Device arrays -> host mirrors."""
        if self.on_host:
            return
        for name in names or tuple(self._fields):
            getattr(self, name)[...] = self._fields[name].numpy()

    def torch_views(self) -> dict[str, Any]:
        """``qpos``, ``qvel``, ``ctrl``, ``mocap_pos`` ([W, nmocap, 3]) and ``time`` as torch
        tensors on the sim's device that share the Warp arrays' memory (``wp.to_torch``, no
        copy): the first piece of a device-resident rollout. On a GPU they are the device
        state, which the host mirrors (``qpos`` ...) only follow at a step, a reset or a
        state write."""
        wp = self._wp
        out = {name: wp.to_torch(array) for name, array in self._fields.items()}
        out["mocap_pos"] = out["mocap_pos"].reshape(self.num_worlds, -1, 3)
        return out

    # --- the physics state of every world (env.get_state / set_state) ---------------------
    @property
    def physics(self) -> np.ndarray:
        """[W, mjSTATE_INTEGRATION size] float64: every world's state row, laid out as
        ``mujoco.batch``'s (a fresh array; Warp keeps it in float32)."""
        self._push()
        with self._wp.ScopedDevice(self.device):
            self._mjw.get_state(self.wmodel, self.data, self._state, STATE_SIG)
        return self._state.numpy().astype(np.float64)

    def set_physics(self, state: np.ndarray) -> None:
        """Write every world's state row (rounded to float32): a C backend's state too."""
        wp = self._wp
        self._state.assign(wp.array(np.asarray(state, np.float32), device=self.device))
        with wp.ScopedDevice(self.device):
            self._mjw.set_state(self.wmodel, self.data, self._state, STATE_SIG)
        self._pull()

    # --- stepping -------------------------------------------------------------------------
    def step(self, nstep: int) -> np.ndarray:
        """Advance every world by ``nstep`` substeps; return a [W] mask of diverged worlds:
        a fatal overflow flagged for it (see ``_fatal``) or a non-finite state."""
        self._push()
        self._launch_substeps(nstep)
        self._pull("qpos", "qvel", "time")
        flags = self.data.overflow.numpy()
        failed = (flags & self._fatal) != 0
        failed |= ~np.isfinite(self.qpos).all(axis=1) | ~np.isfinite(self.qvel).all(axis=1)
        return failed

    def _launch_substeps(self, nstep: int, stream: Any = None) -> None:
        """Replay the captured graph of ``nstep`` substeps (on ``stream``, else the device's
        own); the first call for an ``nstep`` compiles and loads the kernels (a capture
        cannot), then records the substeps for every later call."""
        wp = self._wp
        graph = self._graphs.get(nstep)
        with wp.ScopedDevice(self.device):
            if graph is None:
                for _ in range(nstep):
                    self._mjw.step(self.wmodel, self.data)
                with wp.ScopedCapture(device=self.device) as capture:
                    for _ in range(nstep):
                        self._mjw.step(self.wmodel, self.data)
                self._graphs[nstep] = capture.graph
            else:
                wp.capture_launch(graph, stream=stream)

    def reset(self, ids: np.ndarray) -> None:
        """Back to the model's defaults (``mujoco_warp.reset_data`` of those worlds); callers
        then write the new positions."""
        mask = np.zeros(self.num_worlds, dtype=bool)
        mask[np.asarray(ids, dtype=np.intp)] = True
        wp = self._wp
        self._push()
        self._reset_mask.assign(wp.array(mask, dtype=bool, device=self.device))
        with wp.ScopedDevice(self.device):
            self._mjw.reset_data(self.wmodel, self.data, reset=self._reset_mask)
        self._pull()
        self._warnings_seen[ids] = 0

    # --- lidar ----------------------------------------------------------------------------
    def lidar(
        self,
        origins: np.ndarray,
        directions: np.ndarray,
        geomgroup: np.ndarray,
        max_range: float,
    ) -> np.ndarray:
        """Planar ray cast, once for all worlds and robots, as ``BatchSim.lidar``: float32
        [W, N, R] hit distances, ``max_range`` for a miss. The geoms' poses come from the
        current state (kinematics first: a step leaves them at its start)."""
        wp = self._wp
        w, n, _ = origins.shape
        r = directions.shape[0]
        rays = self._ray_buffers(w, n, directions, geomgroup)
        rays["pnt_host"][..., :2] = origins[:, :, None, :]
        rays["pnt"].assign(rays["pnt_host"].reshape(w, n * r, 3))
        self._push("qpos", "mocap_pos")
        with wp.ScopedDevice(self.device):
            wp.capture_launch(rays["graph"])
        dist = rays["dist"].numpy()
        dist[dist < 0] = max_range  # a miss
        np.minimum(dist, max_range, out=dist)
        return dist.reshape(w, n, r).astype(np.float32)

    def _ray_buffers(
        self, w: int, n: int, directions: np.ndarray, geomgroup: np.ndarray
    ) -> dict[str, Any]:
        """The device arrays and the captured kinematics + ray graph of a cast, kept for
        the next call with the same shape, directions and groups."""
        wp, mjw = self._wp, self._mjw
        key = repr((w, n, directions.tobytes(), np.asarray(geomgroup).tobytes()))
        if self._rays is not None and self._rays["key"] == key:
            return self._rays
        r = directions.shape[0]
        pnt_host = np.empty((w, n, r, 3), np.float32)
        pnt_host[..., 2] = HEIGHT
        vec = np.zeros((w, n * r, 3), np.float32)
        vec[..., :2] = np.tile(directions, (n, 1))
        groups = mjw._src.types.vec6(*(int(g) for g in np.asarray(geomgroup)[:6]))
        with wp.ScopedDevice(self.device):
            pnt = wp.array(pnt_host.reshape(w, n * r, 3), dtype=wp.vec3)
            vec_d = wp.array(vec, dtype=wp.vec3)
            exclude = wp.full(n * r, -1, dtype=int)
            dist = wp.zeros((w, n * r), dtype=float)
            geomid = wp.zeros((w, n * r), dtype=int)
            normal = wp.zeros((w, n * r), dtype=wp.vec3)

            geoms = lidar_geoms(self.model, geomgroup)
            planar = planar_lidar_kernel(wp)
            ids = wp.array(geoms if geoms is not None else np.zeros(0, np.int32), dtype=int)
            m, d = self.wmodel, self.data

            def cast() -> None:
                mjw.kinematics(m, d)
                if geoms is None:  # a geom type the planar kernel lacks: the general rays
                    mjw.rays(m, d, pnt, vec_d, groups, True, exclude, dist, geomid, normal)
                    return
                inputs = [ids, m.geom_type, m.geom_size, d.geom_xpos, d.geom_xquat, pnt, vec_d]
                wp.launch(planar, dim=(w, n * r), inputs=inputs, outputs=[dist])

            cast()  # compiles and loads the kernels, which a capture cannot
            with wp.ScopedCapture(device=self.device) as capture:
                cast()
        self._rays = {
            "key": key,
            "pnt_host": pnt_host,
            "pnt": pnt,
            "dist": dist,
            "geomid": geomid,
            "graph": capture.graph,
            "keep": (vec_d, exclude, normal, ids),  # the graph reads them
        }
        return self._rays

    def contact_counts(self) -> np.ndarray:
        """[W] contacts that the solver saw in each world's last substep (``ncon`` of
        ``mujoco.batch``)."""
        d = self.data
        nacon = min(int(d.nacon.numpy()[0]), d.naconmax)
        worlds = d.contact.worldid.numpy()[:nacon]
        constraint = int(self._mjw._src.types.ContactType.CONSTRAINT)
        solver = (d.contact.type.numpy()[:nacon] & constraint) != 0
        return np.bincount(worlds[solver], minlength=self.num_worlds)

    # --- the device-resident path (swarm_mj.device_env) -----------------------------------
    # No host mirror is read or written here: the state stays on the device, and torch reads
    # it through ``torch_views`` (on a GPU the host mirrors then lag until ``pull_host``).
    def torch_stream(self) -> Any:
        """The Warp stream of torch's current CUDA stream, so that Warp's launches and
        torch's operations on the same state run in order without a synchronisation; None on
        the CPU device (every launch there is synchronous)."""
        if self.device.is_cpu:
            return None
        return self._wp.stream_from_torch(self.device.alias)

    def step_on_device(self, nstep: int) -> Any:
        """``step`` without host copies: [W] torch bool tensor on the device, the diverged
        worlds (a fatal overflow or a non-finite state)."""
        self._device_ahead = True
        self._launch_substeps(nstep, self.torch_stream())
        views = self._device_views()
        failed = (views["overflow"] & self._fatal) != 0
        failed |= ~views["qpos"].isfinite().all(dim=1) | ~views["qvel"].isfinite().all(dim=1)
        return failed

    def reset_on_device(self, mask: Any) -> None:
        """``reset`` of the worlds where the [W] torch bool ``mask`` is set, on the device."""
        wp = self._wp
        self._device_ahead = True
        self._device_views()["reset_mask"].copy_(mask)
        stream = self.torch_stream()
        on_stream = wp.ScopedStream(stream) if stream is not None else contextlib.nullcontext()
        with wp.ScopedDevice(self.device), on_stream:
            self._mjw.reset_data(self.wmodel, self.data, reset=self._reset_mask)

    def lidar_on_device(
        self, origins: Any, directions: np.ndarray, geomgroup: np.ndarray, max_range: float
    ) -> Any:
        """``lidar`` from [W, N, 2] torch ``origins`` on the device: a float32 [W, N, R]
        torch tensor there, the same numbers as ``lidar`` of the same state."""
        w, n, _ = origins.shape
        r = directions.shape[0]
        rays = self._ray_buffers(w, n, directions, geomgroup)
        if "pnt_torch" not in rays:
            rays["pnt_torch"] = self._wp.to_torch(rays["pnt"]).view(w, n, r, 3)
            rays["dist_torch"] = self._wp.to_torch(rays["dist"]).view(w, n, r)
        rays["pnt_torch"][..., :2] = origins[:, :, None, :]
        with self._wp.ScopedDevice(self.device):
            self._wp.capture_launch(rays["graph"], stream=self.torch_stream())
        dist = rays["dist_torch"]
        return dist.where(dist >= 0, max_range).clamp_max(max_range)  # a miss reads max_range

    def pull_host(self) -> None:
        """Bring the host mirrors up to the device state (a GPU after device-resident steps;
        nothing to do on the CPU device), before ``physics``, a recording or ``env.step``."""
        self._pull()
        self._device_ahead = False

    def _device_views(self) -> dict[str, Any]:
        """torch views of the state, the overflow flags and the reset mask (made once)."""
        if not hasattr(self, "_torch"):
            wp = self._wp
            self._torch = self.torch_views()
            self._torch["overflow"] = wp.to_torch(self.data.overflow)
            self._torch["reset_mask"] = wp.to_torch(self._reset_mask)
        return self._torch
