"""Batched physics over many worlds of one scene, and the planar lidar.

``BatchSim`` wraps ``mujoco.batch.Batch``: every world is a state row, stepped in C on a
thread pool with the GIL released. Everything here reads and writes whole
``[num_worlds, ...]`` arrays; ids of MuJoCo objects are looked up by name once.
"""

from __future__ import annotations

import os

import mujoco
import mujoco.batch
import numpy as np

from swarm_mj.scene import HEIGHT, Scene


class SimViews:
    """The ids of a scene's named objects and the ``[num_worlds, ...]`` views the tasks read,
    over the state arrays ``qpos``, ``qvel``, ``ctrl``, ``mocap_pos`` and ``time`` that a
    backend binds (``BatchSim`` here, ``swarm_mj.warp_sim.WarpSim`` on MuJoCo Warp)."""

    scene: Scene
    model: mujoco.MjModel
    num_worlds: int
    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    mocap_pos: np.ndarray
    time: np.ndarray
    _warnings_seen: np.ndarray

    def _bind_names(self, scene: Scene) -> None:
        """Look up every named object the tasks use, once."""
        n = scene.n_agents
        robot = scene.robot
        self.agent_qpos = np.array(
            [[self._qpos_adr(f"agent_{k}/{j}") for j in ("x", "y")] for k in range(n)],
            dtype=np.intp,
        )  # [N, 2]
        self.agent_dof = np.array(
            [[self._dof_adr(f"agent_{k}/{j}") for j in ("x", "y")] for k in range(n)], dtype=np.intp
        )
        self.agent_yaw_qpos = np.array(
            [self._qpos_adr(f"agent_{k}/yaw") for k in range(n)], dtype=np.intp
        )
        members = scene.agent_robots
        ctrl = [
            [self.model.actuator(f"agent_{k}/{a}").id for a in members[k].actuators]
            for k in range(n)
        ]
        # [N, act_dim]; None for a mixed team whose kinds have different actuator counts
        self.agent_ctrl = (
            np.array(ctrl, dtype=np.intp) if len({len(c) for c in ctrl}) == 1 else None
        )
        self.agent_ctrl_of = [np.array(c, dtype=np.intp) for c in ctrl]
        """The actuator ids of agent k, for every agent (any team)."""
        if scene.props.evader:
            self.evader_qpos = np.array([self._qpos_adr(f"evader/{j}") for j in ("x", "y")])
            self.evader_dof = np.array([self._dof_adr(f"evader/{j}") for j in ("x", "y")])
            self.evader_yaw_qpos = self._qpos_adr("evader/yaw")
            self.evader_ctrl = np.array(
                [self.model.actuator(f"evader/{a}").id for a in robot.actuators]
            )
        self.obstacle_mocap = self._mocap_ids("obstacle", scene.props.n_obstacles)
        self.target_mocap = self._mocap_ids("target", scene.props.n_targets)
        if scene.props.flock_target:
            self.flock_target_mocap = int(self.model.body("flock_target").mocapid[0])

    def _qpos_adr(self, joint: str) -> int:
        return int(self.model.joint(joint).qposadr[0])

    def _dof_adr(self, joint: str) -> int:
        return int(self.model.joint(joint).dofadr[0])

    def _mocap_ids(self, stem: str, count: int) -> np.ndarray:
        return np.array(
            [self.model.body(f"{stem}_{k}").mocapid[0] for k in range(count)], dtype=np.intp
        )

    # --- state views (fresh arrays: callers may keep them) ---------------------------------
    def agent_pos(self) -> np.ndarray:
        """[W, N, 2] robot positions; the root slides start at the origin, so qpos is x, y."""
        return self.qpos[:, self.agent_qpos]

    def agent_vel(self) -> np.ndarray:
        return self.qvel[:, self.agent_dof]

    def agent_yaw(self) -> np.ndarray:
        return self.qpos[:, self.agent_yaw_qpos]

    def evader_pos(self) -> np.ndarray:
        return self.qpos[:, self.evader_qpos]

    def evader_vel(self) -> np.ndarray:
        return self.qvel[:, self.evader_dof]

    def evader_yaw(self) -> np.ndarray:
        """[W] evader heading."""
        return self.qpos[:, self.evader_yaw_qpos].copy()

    def obstacle_xy(self) -> np.ndarray:
        """[W, n_obstacles, 2] obstacle centres (mocap bodies)."""
        return self.mocap_pos[:, self.obstacle_mocap, :2]

    def target_xy(self) -> np.ndarray:
        """[W, n_targets, 2] target centres (mocap bodies)."""
        return self.mocap_pos[:, self.target_mocap, :2]

    def flock_target_xy(self) -> np.ndarray:
        """[W, 2] the flocking target's centre (a mocap body)."""
        return self.mocap_pos[:, self.flock_target_mocap, :2].copy()

    # --- what a backend implements (the env calls these) ----------------------------------
    @property
    def physics(self) -> np.ndarray:
        """[W, state size] float64: every world's physics state row."""
        raise NotImplementedError

    def set_physics(self, state: np.ndarray) -> None:
        """Write every world's state row (``physics``' shape)."""
        raise NotImplementedError

    def step(self, nstep: int) -> np.ndarray:
        """Advance every world by ``nstep`` substeps; return a [W] mask of diverged worlds."""
        raise NotImplementedError

    def reset(self, ids: np.ndarray) -> None:
        """Worlds ``ids`` back to the model's defaults; callers then write the positions."""
        raise NotImplementedError

    def lidar(
        self,
        origins: np.ndarray,
        directions: np.ndarray,
        geomgroup: np.ndarray,
        max_range: float,
    ) -> np.ndarray:
        """Planar ray cast of every world and robot: float32 [W, N, R] hit distances."""
        raise NotImplementedError


class BatchSim(SimViews):
    """``num_worlds`` copies of a compiled scene, with named views the tasks use."""

    def __init__(self, scene: Scene, num_worlds: int, nthread: int | None = None):
        self.scene = scene
        self.model = scene.model
        self.num_worlds = num_worlds
        if nthread is None:
            nthread = min(os.cpu_count() or 1, num_worlds)
        self.batch = mujoco.batch.Batch(self.model, num_worlds, nthread=nthread)
        b = self.batch
        self.qpos, self.qvel, self.ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self.mocap_pos = b.bind("mocap_pos")
        self.time = b.bind("time")
        self._rays: tuple | None = None  # (key, origins, directions) of the last cast
        self._bind_names(scene)
        self._warnings_seen = np.zeros(num_worlds, dtype=np.int64)

    # --- the physics state of every world (env.get_state / set_state) ---------------------
    @property
    def physics(self) -> np.ndarray:
        """[W, mjSTATE_INTEGRATION size] float64: every world's state row (the live array)."""
        return self.batch.state

    def set_physics(self, state: np.ndarray) -> None:
        """Write every world's state row (``physics``' shape and dtype)."""
        self.batch.state[...] = state

    # --- stepping -------------------------------------------------------------------------
    def step(self, nstep: int) -> np.ndarray:
        """Advance every world by ``nstep`` substeps; return a [W] mask of diverged worlds.

        A world diverged when MuJoCo raised for it, raised a warning (it then resets the
        world itself, e.g. on a bad qacc), or left a non-finite state. Other worlds are
        unaffected: the batch runs each world independently.
        """
        failed = np.zeros(self.num_worlds, dtype=bool)
        try:
            self.batch.step(nstep=nstep)
        except mujoco.batch.SimulationError as err:
            failed[err.ids] = True
        warnings = self.batch.warning[:, :, 1].sum(axis=1)
        failed |= warnings > self._warnings_seen
        self._warnings_seen = warnings.astype(np.int64)
        failed |= ~np.isfinite(self.qpos).all(axis=1) | ~np.isfinite(self.qvel).all(axis=1)
        return failed

    def reset(self, ids: np.ndarray) -> None:
        """Back to the model's defaults; callers then write the new positions."""
        self.batch.reset(ids, stage=mujoco.mjtStage.mjSTAGE_NONE)
        self._warnings_seen[ids] = 0

    # --- lidar ----------------------------------------------------------------------------
    def lidar(
        self,
        origins: np.ndarray,
        directions: np.ndarray,
        geomgroup: np.ndarray,
        max_range: float,
    ) -> np.ndarray:
        """Planar ray cast, once for all worlds and robots.

        origins [W, N, 2], directions [R, 2] unit vectors in the world frame, geomgroup the
        mask of geom groups that the rays see. Returns float32 [W, N, R]: the hit distance
        from the origin, or ``max_range`` when nothing is hit within range.
        """
        w, n, _ = origins.shape
        r = directions.shape[0]
        pnt, vec = self._ray_buffers(w, n, directions)
        pnt[..., :2] = origins[:, :, None, :]
        dist, _ = self.batch.ray(pnt.reshape(w, n * r, 3), vec, geomgroup=geomgroup)
        dist[dist < 0] = max_range  # a miss
        np.minimum(dist, max_range, out=dist)
        return dist.reshape(w, n, r).astype(np.float32)

    def _ray_buffers(self, w: int, n: int, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins ``[W, N, R, 3]`` (z set) and directions ``[W, N*R, 3]``, kept for the
        next call with the same shape and directions: given whole and contiguous,
        ``Batch.ray`` copies neither."""
        key = (w, n, directions.tobytes())
        if self._rays is None or self._rays[0] != key:
            r = directions.shape[0]
            pnt = np.empty((w, n, r, 3))
            pnt[..., 2] = HEIGHT
            vec = np.zeros((w, n * r, 3))
            vec[..., :2] = np.tile(directions, (n, 1))
            self._rays = (key, pnt, vec)
        return self._rays[1], self._rays[2]


def lidar_directions(n_rays: int) -> np.ndarray:
    """``n_rays`` unit vectors evenly spread over the circle, the first along +x."""
    angles = np.arange(n_rays) * (2 * np.pi / n_rays)
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


def group_mask(*groups: int) -> np.ndarray:
    """The geomgroup array mujoco's ray functions take: 1 for each group seen."""
    mask = np.zeros(mujoco.mjNGROUP, dtype=np.uint8)
    mask[list(groups)] = 1
    return mask
