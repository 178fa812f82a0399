"""Transport (``transport-v4``): push a heavy box into a goal region together.

A contact-rich task that the physics makes cooperative: the payload rests on the floor
under gravity and Coulomb friction holds it, so that one robot at full force cannot move it
from rest and two or three pushing together can. Every rule of this version:

=================  ============================================================
Payload            a box of 0.32 x 0.32 x 0.1 m (``payload_half_size`` 0.16,
                   ``payload_half_height`` 0.05) on planar joints (x, y, yaw) and a
                   vertical slide, so its weight presses it onto the floor. Floor
                   friction 0.5 (``floor_friction``, a contact pair: MuJoCo would
                   take the floor's 1 otherwise); its contacts with robots and
                   walls are frictionless (a push is a normal force). Its mass
                   makes the friction limit ``strength`` 1.5 times one robot's
                   full push F: mass = 1.5 F / (0.5 g) (v1-v3: 1.7). F is the
                   largest actuator force (gear times control bound: disc 1 N,
                   square 2 N, so 0.306 kg and 0.612 kg) of a holonomic robot,
                   and the traction bound of a wheeled one (its weight times the
                   largest friction of its floor contacts: diffdrive 1.0 kg x
                   9.81 x 1.2 = 11.8 N, so 3.60 kg). Of a mixed team, the
                   strongest kind's F
Solver             elliptic friction cones, ``impratio`` 10, 10 noslip iterations,
                   in Transport's scenes only (the other tasks keep MuJoCo's
                   defaults), so that static friction holds; gravity on (the
                   floating robots have no vertical joint: it does not act on them)
Goal               a flat disc of radius 0.15 (``goal_radius``), non-colliding,
                   unseen by the lidar, its centre 0.6 (``goal_distance``) from the
                   payload's start in a random direction (the first of 16 evenly
                   spread from a random angle whose centre lies within 0.7 of the
                   arena centre on each axis)
Spawn              robots and the payload (footprint radius 0.16 sqrt 2) without
                   overlap (``spawn.grid_spawn``), the payload's heading uniform;
                   its cells fit the payload, so at most 15 robots
Observation slot   payload centre minus own position (world frame)
Extra field        ``goal``: goal centre minus own position, after the shared layout
Lidar sees         walls and the payload
Reward (global)    ``progress``: 1 (``progress_weight``) times the previous minus the
                   current distance from the payload's centre to the goal's
                   ``success``: +1 (``success_reward``) on the step the payload's
                   centre comes within the goal radius
                   ``approach``: 0.25 (``approach_weight``) times, summed over the
                   robots, the previous minus the current distance from the robot's
                   centre to the push face (v1: none). The push face is the segment
                   where a robot's centre touches the payload from the side away
                   from the goal, with the payload's footprint turned square to the
                   goal direction: the points c - (h + r) u + s u_perp, s in [-h, h]
                   (c the payload's centre, u the unit vector from it to the goal's
                   centre, h the payload's half size, r the robot's footprint
                   radius). Both distances are taken after the step, so the face
                   moves with the payload and the goal; distances are taken after a
                   reset, which earns nothing. The term telescopes: its episode sum
                   is 0.25 times the robots' summed distances at the start minus at
                   the end, at most 0.25 times their starting sum
                   ``push``: 0.0015 (``push_weight``) times, summed over the robots,
                   each one's goal-ward push (v1, v2: none): 0 unless the robot's
                   centre is outside the payload's footprint (turned with the
                   payload) by at most its footprint radius + 0.01 m
                   (``TOUCH_TOLERANCE``); then the component of its commanded
                   drive into the payload along the contact normal n (at least
                   0), times the component of -n towards the goal's centre (at
                   least 0), paid whether or not the payload moves. The drive is
                   the step's controls as a world-frame vector of length at most
                   1: a holonomic robot's actuator forces over its full push F
                   (a diagonal command, longer than 1, counts as a unit push
                   along its direction); a wheeled robot's mean wheel command
                   along its heading, a command, not a force (its velocity-servo
                   wheels, stalled against the payload, reach the traction limit
                   F at about half command). A frictionless contact transmits
                   only the normal push, so for a holonomic robot pushing
                   straight this is the share of F that drives the payload
                   goal-wards
Termination        success; otherwise the time limit
=================  ============================================================

The claim, measured (``python -m training.experiments.transport_scripted physics``, the
physics tests in
``tests/test_transport.py``): pushing along x at full force for 5 s from rest, one robot
at the middle of the payload's face creeps it 1.8 mm (disc), 16 mm (square), 30 mm
(diffdrive, a steady 6 mm/s): MuJoCo's soft contacts let a payload creep under a push
below the friction limit, and the nearer the limit the faster (under v3's 1.7: 0.8, 12
and 7 mm). Three robots side by side move it 0.84 m (to the wall), two 0.47-0.84 m (v3:
0.29-0.84). One robot pushing diagonally (both force components at full, 1.41 of a full
push) near a corner creeps it further: its push then also turns the box, and turning
about a corner takes less force than sliding it (under v3, up to 30 mm for the square in
5 s).

Starting point: VMAS ``transport`` (agents push a package of 50 times their mass to a
goal); VMAS has drag but no static friction, so one agent alone can creep its package.

Version history (each version is piloted with no comms, seeds 0 and 1, the ``default``
budget, results in ``results/pilot/<version>/``; ``training.experiments.transport_pilot``):

- v1, the first. Its pilot failed: over the 100 evaluation episodes the no-comms policies
  succeeded in 0.00 and 0.04 of them, the random policy in 0.00, short of the +0.25 the
  pass rule asks; a scripted pusher succeeds in 0.60. The only dense reward was the
  payload's progress, and one robot cannot move the payload, so nothing rewarded a robot
  until two pushed together.
- v2: the ``approach`` shaping term, weight 0.25, beside ``progress`` and ``success``
  (as Pursuit's ``approach`` came in ``pursuit-v6``), so that each robot is rewarded for
  closing on the payload's push face before any pushing pays. Its weight keeps the team's
  whole approach (0.25 times the summed starting distances to the push face) below what
  progress and success pay for a delivery (0.45 of progress from 0.6 to the goal's edge,
  and 1): on the pilot's 100 evaluation episodes 4 disc robots start 4.33 m from the push
  face in sum on average (at most 1.08 of approach), and the scripted pusher earns 1.02 of
  approach, 0.33 of progress and 0.60 of success per episode. Once robots sit on the face
  their approach stays near 0 while progress pays 1 per metre the payload moves, four
  times what one robot's metre of approach pays. The physics, the observation and every
  other rule are v1's; v1 stays available
  (``make_env("transport", approach_weight=0.0)``, ``swarm_mj/Transport-v1``). The
  pilot measures successes (the ``success`` term's episode sums), not the return.
  Its pilot (pre-registered with v1's rule, run with the default preset of lr 2e-3)
  failed: both seeds succeeded in 0.00 of the 100 evaluation episodes (random 0.00). The
  policies learnt the shaping (``approach`` 0.77 and 0.84 per episode, random 0.02) but
  not the push (``progress`` -0.001 and -0.003; the scripted pusher 0.33).
- v3: the ``push`` term, weight 0.0015, beside v2's terms, so that a robot on the push
  face is paid for pushing before the payload moves: under v2 a robot there earned
  nothing by pushing until a second one pushed at the same time, and the pilot's robots
  waited at the face. One robot pushing alone all episode (it cannot move the payload)
  earns 0.0015 x 200 = 0.3 of it, well below the success reward of 1; the team's most
  (every robot at a full goal-ward push on all 200 steps: 1.2 for 4 robots) is out of
  reach without a delivery, since two robots pushing together move the payload. On the
  pilot's 100 evaluation episodes the scripted pusher earns 0.17 of push per episode,
  the random policy 0.001. Physics, observation and every other rule are v2's; v2 stays
  available (``push_weight=0.0``, ``swarm_mj/Transport-v2``). Its pilot at 2M env steps
  failed: both seeds succeeded in 0.00 of the evaluation episodes (random 0.00); the
  robots had not yet learnt to reach the payload. So did its pilot at 7.4M env steps (the
  default's equivalent of 2M): 0.00 and 0.00; the robots reached the face (``approach``
  0.86 per episode) but pushed little (``push`` 0.033 and 0.000; ``docs/experiments.md``).
- v4: a lighter payload, ``strength`` 1.5 (v1-v3: 1.7), so that two robots move it at 75%
  of their full push each (85% under v3) and three at 50%: v3's robots reached the push
  face but rarely pushed hard enough together. One robot still cannot move it from rest,
  not even pushing diagonally (1.41); the creep of one robot's push rises (the figures
  above). The scripted pusher succeeds in 0.73 of the pilot's evaluation episodes (v3's
  0.60), random in 0.00. Every other rule is v3's; v3 stays available (``strength=1.7``,
  ``swarm_mj/Transport-v3``). Its pilot at 2M env steps failed: seed 0 succeeded in 0.24
  of the evaluation episodes (the margin is random's 0.00 + 0.25), seed 1 in 0.00. Its
  pilot at 7.4M env steps (the default's equivalent of 2M) passed: both seeds succeeded
  in 0.96 of them (``docs/experiments.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from swarm_mj.config import Range, at_least, between, non_negative, positive
from swarm_mj.robots import FLOOR_BIT, RobotModel
from swarm_mj.scene import ARENA_HALF, Payload, SceneProps
from swarm_mj.tasks.base import Task, TaskConfig, register_task

PAYLOAD_HALF_SIZE = 0.16
PAYLOAD_HALF_HEIGHT = 0.05
FLOOR_FRICTION = 0.5
STRENGTH = 1.5
FORMER_STRENGTH = 1.7
"""v1-v3's friction limit over one robot's push."""
NOSLIP_ITERATIONS = 10
IMPRATIO = 10.0
GOAL_RADIUS = 0.15
GOAL_DISTANCE = 0.6
GOAL_BOUND = 0.7
GOAL_CANDIDATES = 16
PROGRESS_WEIGHT = 1.0
SUCCESS_REWARD = 1.0
APPROACH_WEIGHT = 0.25
PUSH_WEIGHT = 0.0015
TOUCH_TOLERANCE = 0.01
"""A robot whose centre is within its footprint radius plus this of the payload touches it."""
GRAVITY = 9.81
SETTLE_SECONDS = 0.5
"""``push_test`` lets the payload settle onto the floor this long before it pushes."""
FLOOR_DEFAULT_FRICTION = 1.0
"""The floor geom's friction (MuJoCo's default): a wheel's contact takes the larger."""


@dataclass(frozen=True)
class TransportConfig(TaskConfig):
    """Transport's constants; every field can be overridden in ``make_env``."""

    lidar_sees: tuple[str, ...] = ("walls", "payload")
    """What the lidar rays hit."""
    payload_half_size: float = PAYLOAD_HALF_SIZE
    """Half the side of the payload's square footprint (m)."""
    payload_half_height: float = PAYLOAD_HALF_HEIGHT
    """Half the payload's height (m)."""
    floor_friction: float = FLOOR_FRICTION
    """Sliding friction between the payload and the floor."""
    strength: float = STRENGTH
    """The payload's friction limit over one robot's full push: above 1, one robot cannot
    move it from rest (above 1.41 not even pushing diagonally); below 2, two can."""
    noslip_iterations: int = NOSLIP_ITERATIONS
    """MuJoCo's noslip passes in Transport's scenes."""
    impratio: float = IMPRATIO
    """MuJoCo's frictional-to-normal impedance ratio in Transport's scenes (elliptic cones)."""
    goal_radius: float = GOAL_RADIUS
    """The payload's centre within this distance of the goal's centre is a success."""
    goal_distance: float = GOAL_DISTANCE
    """Distance from the payload's start to the goal's centre."""
    progress_weight: float = PROGRESS_WEIGHT
    """Weight of the ``progress`` term (metres of approach to the goal)."""
    success_reward: float = SUCCESS_REWARD
    """The ``success`` term on the step of a success."""
    approach_weight: float = APPROACH_WEIGHT
    """Weight of the ``approach`` shaping term (metres each robot closes on the payload's
    push face; v1: 0, no such term)."""
    push_weight: float = PUSH_WEIGHT
    """Weight of the ``push`` term, per robot and control step, at a full push into the
    payload straight towards the goal (v1 and v2: 0, no such term)."""

    field_ranges: ClassVar[dict[str, Range]] = {
        "payload_half_size": between(0.02, 0.5),
        "payload_half_height": between(0.01, 0.2),
        "floor_friction": positive,
        "strength": positive,
        "noslip_iterations": at_least(0),
        "impratio": Range(1.0, float("inf")),
        "goal_radius": positive,
        "goal_distance": between(0.0, 2 * GOAL_BOUND),
        "progress_weight": non_negative,
        "success_reward": non_negative,
        "approach_weight": non_negative,
        "push_weight": non_negative,
    }


def _drive_map(
    model: mujoco.MjModel, actuators: np.ndarray, robot: RobotModel, force: float
) -> np.ndarray:
    """The matrix that takes one robot's controls to its drive in units of its full push
    ``force`` (``push_force``): [act_dim, 2] world-frame force of a holonomic robot (each
    actuator's gear along its root slide, x or y); [2, 1] the mean of a wheeled robot's two
    wheel commands over their bound (its forward drive, along its heading)."""
    if not robot.holonomic:
        bound = np.maximum(np.abs(robot.ctrl_low), np.abs(robot.ctrl_high))
        return (0.5 / bound)[:, None]
    matrix = np.zeros((len(actuators), 2))
    for row, a in enumerate(actuators):  # each drives the root slide x or y (the contract)
        axis = model.joint(int(model.actuator_trnid[a, 0])).name.rsplit("/", 1)[-1]
        matrix[row, "xy".index(axis)] = model.actuator_gear[a, 0] / force
    return matrix


def push_force(robot: RobotModel) -> float:
    """One robot's full push (N): the largest actuator force of a holonomic robot (gear
    times control bound), the traction bound of a wheeled one (weight times the largest
    sliding friction of its floor contacts, the floor's 1 included)."""
    model = robot.spec().compile()
    if robot.holonomic:
        bound = np.maximum(np.abs(robot.ctrl_low), np.abs(robot.ctrl_high))
        return float(np.max(np.abs(model.actuator_gear[:, 0]) * bound))
    floor = (model.geom_contype & FLOOR_BIT).astype(bool) & (model.geom_condim > 1)
    friction = max(FLOOR_DEFAULT_FRICTION, float(model.geom_friction[floor, 0].max(initial=0)))
    mass = float(model.body_subtreemass[model.body("base").id])
    return friction * mass * GRAVITY


_BEFORE_V4 = {"strength": FORMER_STRENGTH}
"""What v4 changed: the friction limit."""


@register_task
class Transport(Task):
    name = "transport"
    version = "transport-v4"
    former_versions = {
        1: {"approach_weight": 0.0, "push_weight": 0.0, **_BEFORE_V4},
        2: {"push_weight": 0.0, **_BEFORE_V4},
        3: dict(_BEFORE_V4),
    }
    """v1's rules: neither shaping term; v2's: no ``push`` term; v3's: the heavier payload
    (each version changed nothing else)."""
    Config = TransportConfig
    config: TransportConfig
    state_attrs = ("_prev_dist", "_prev_gap")
    extra_fields = {"goal": 2}

    @property
    def slot_bound(self) -> float:
        return 2 * ARENA_HALF

    @property
    def extra_bounds(self) -> dict[str, float]:
        return {"goal": 2 * ARENA_HALF}

    @property
    def payload_mass(self) -> float:
        """kg: the friction limit is ``strength`` times the strongest robot's push."""
        c = self.config
        force = max(push_force(r) for r in {id(r): r for r in self.robots}.values())
        return c.strength * force / (c.floor_friction * GRAVITY)

    def props(self) -> SceneProps:
        c = self.config
        payload = Payload(
            half_size=c.payload_half_size,
            half_height=c.payload_half_height,
            mass=self.payload_mass,
            friction=c.floor_friction,
            noslip_iterations=c.noslip_iterations,
            impratio=c.impratio,
        )
        return SceneProps(payload=payload, goal_radius=c.goal_radius)

    def _spawn_kinds(self, props=None):
        footprint = self.config.payload_half_size * np.sqrt(2)
        return [*super()._spawn_kinds(props), ("payload", 1, footprint)]

    def bind(self, sim):
        super().bind(sim)
        m = sim.model
        self._payload_qpos = np.array(
            [m.joint(f"payload/{j}").qposadr[0] for j in ("x", "y", "yaw")], dtype=np.intp
        )
        self._payload_dof = np.array(
            [m.joint(f"payload/{j}").dofadr[0] for j in ("x", "y", "yaw", "z")], dtype=np.intp
        )
        self._goal_mocap = int(m.body("goal").mocapid[0])
        self._prev_dist = np.zeros(sim.num_worlds)
        self._prev_gap = np.zeros((sim.num_worlds, self.n_agents))
        forces = {id(r): push_force(r) for r in self.robots}  # one compile per kind
        self._drive = [
            _drive_map(m, sim.agent_ctrl_of[k], r, forces[id(r)]) for k, r in enumerate(self.robots)
        ]

    # --- state views ----------------------------------------------------------------------
    def payload_xy(self) -> np.ndarray:
        """[W, 2] the payload's centre."""
        return self.sim.qpos[:, self._payload_qpos[:2]]

    def payload_yaw(self) -> np.ndarray:
        """[W] the payload's heading."""
        return self.sim.qpos[:, self._payload_qpos[2]].copy()

    def goal_xy(self) -> np.ndarray:
        """[W, 2] the goal's centre."""
        return self.sim.mocap_pos[:, self._goal_mocap, :2].copy()

    def _distance(self) -> np.ndarray:
        return np.linalg.norm(self.payload_xy() - self.goal_xy(), axis=-1)

    def push_gaps(self) -> np.ndarray:
        """[W, N] each robot's centre distance to the payload's push face (the segment
        where its centre touches the payload from the side away from the goal, the
        footprint square to the goal direction)."""
        h, centre = self.config.payload_half_size, self.payload_xy()
        ahead = self.goal_xy() - centre
        ahead /= np.maximum(np.linalg.norm(ahead, axis=-1, keepdims=True), 1e-9)
        across = np.stack([-ahead[:, 1], ahead[:, 0]], -1)
        rel = self.sim.agent_pos() - centre[:, None]  # [W, N, 2]
        along = (rel * ahead[:, None]).sum(-1) + h + self.agent_radii
        side = np.maximum(np.abs((rel * across[:, None]).sum(-1)) - h, 0.0)
        return np.hypot(along, side)

    def drives(self) -> np.ndarray:
        """[W, N, 2] each robot's commanded drive (the controls now in ``sim.ctrl``) as a
        world-frame vector of length at most 1: a holonomic robot's actuator forces over its
        full push, a wheeled one's mean wheel command along its heading (the module's
        docstring says what each means)."""
        ctrl, yaw = self.sim.ctrl, self.sim.agent_yaw()
        out = np.empty((self.sim.num_worlds, self.n_agents, 2))
        for k, (ids, matrix) in enumerate(zip(self.sim.agent_ctrl_of, self._drive, strict=True)):
            forward = ctrl[:, ids] @ matrix  # [W, 2] world-frame, or [W, 1] along the heading
            if forward.shape[1] == 1:
                forward = forward * np.stack([np.cos(yaw[:, k]), np.sin(yaw[:, k])], -1)
            out[:, k] = forward
        norm = np.linalg.norm(out, axis=-1, keepdims=True)
        return out / np.maximum(norm, 1.0)

    def pushes(self) -> np.ndarray:
        """[W, N] each robot's goal-ward push on the payload (``drives`` units): 0 unless it
        touches the payload; then its drive's component into the payload along
        the contact normal (at least 0) times that normal's component towards the goal
        (at least 0). A robot whose centre is inside the footprint is not touching."""
        h, centre, yaw = self.config.payload_half_size, self.payload_xy(), self.payload_yaw()
        cos, sin = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        rel = self.sim.agent_pos() - centre[:, None]  # [W, N, 2]
        local = np.stack(
            [cos * rel[..., 0] + sin * rel[..., 1], -sin * rel[..., 0] + cos * rel[..., 1]], -1
        )
        out = local - np.clip(local, -h, h)  # from the footprint's nearest point, box frame
        gap = np.linalg.norm(out, axis=-1)
        normal_local = out / np.maximum(gap, 1e-9)[..., None]
        normal = np.stack(  # outward, world frame
            [
                cos * normal_local[..., 0] - sin * normal_local[..., 1],
                sin * normal_local[..., 0] + cos * normal_local[..., 1],
            ],
            -1,
        )
        ahead = self.goal_xy() - centre
        ahead /= np.maximum(np.linalg.norm(ahead, axis=-1, keepdims=True), 1e-9)
        touching = (gap > 0) & (gap <= self.agent_radii + TOUCH_TOLERANCE)
        into = np.clip(-(self.drives() * normal).sum(-1), 0.0, 1.0)
        goalward = np.maximum(-(normal * ahead[:, None]).sum(-1), 0.0)
        return touching * into * goalward

    # --- hooks ----------------------------------------------------------------------------
    def reset(self, ids, rng):
        placed = self.place(ids, rng)
        sim, start = self.sim, placed["payload"][:, 0]
        rows = ids[:, None]
        sim.qpos[rows, self._payload_qpos[:2]] = start
        sim.qpos[ids, self._payload_qpos[2]] = rng.uniform(-np.pi, np.pi, len(ids))
        sim.qvel[rows, self._payload_dof] = 0.0
        first = rng.uniform(0.0, 2 * np.pi, len(ids))
        angles = first[:, None] + np.arange(GOAL_CANDIDATES) * (2 * np.pi / GOAL_CANDIDATES)
        step = self.config.goal_distance * np.stack([np.cos(angles), np.sin(angles)], -1)
        candidates = start[:, None] + step  # [M, K, 2]
        inside = (np.abs(candidates) <= GOAL_BOUND).all(axis=-1)
        pick = inside.argmax(axis=1)  # the first inside (the centre is always reachable)
        goal = np.clip(candidates[np.arange(len(ids)), pick], -GOAL_BOUND, GOAL_BOUND)
        sim.mocap_pos[ids, self._goal_mocap, :2] = goal
        self._prev_dist[ids] = self._distance()[ids]
        self._prev_gap[ids] = self.push_gaps()[ids]

    def reward(self):
        c, dist = self.config, self._distance()
        success = dist <= c.goal_radius
        terms = {
            "progress": (c.progress_weight * (self._prev_dist - dist)).astype(np.float32),
            "success": (c.success_reward * success).astype(np.float32),
        }
        events = {"successes": success.astype(np.int64), "_dist": dist}
        if c.approach_weight > 0:
            gap = self.push_gaps()
            closer = (self._prev_gap - gap).sum(axis=1)
            terms["approach"] = (c.approach_weight * closer).astype(np.float32)
            events["_gap"] = gap
        if c.push_weight > 0:
            terms["push"] = (c.push_weight * self.pushes().sum(axis=1)).astype(np.float32)
        return terms, events

    def update(self, events, rng):
        self._prev_dist = events["_dist"]
        if "_gap" in events:
            self._prev_gap = events["_gap"]

    def terminated(self):
        return self._distance() <= self.config.goal_radius

    def slot(self):
        return self.payload_xy()[:, None] - self.sim.agent_pos()

    def extra_obs(self) -> dict[str, np.ndarray]:
        return {"goal": self.goal_xy()[:, None] - self.sim.agent_pos()}


# --- the physics claim, measured ---------------------------------------------------------------
@dataclass(frozen=True)
class PushResult:
    """What ``push_test`` measured."""

    moved: float
    """How far the payload's centre moved (m)."""
    penetration: dict[str, float]
    """Deepest penetration (m) of the payload into the floor, a robot and a wall."""
    gap_to_wall: float
    """Distance from the payload's east face to the east wall's inner face at the end (m):
    negative if it went into the wall."""


def push_test(
    robot: str = "disc",
    n_agents: int = 1,
    seconds: float = 5.0,
    *,
    start_x: float = 0.0,
    **rules,
) -> PushResult:
    """Push the payload along +x at full force for ``seconds`` from rest: ``n_agents``
    robots side by side behind its west face (the middle of the face for one robot), the
    payload's centre at (``start_x``, 0), square to the axes, the goal out of its way,
    after 0.5 s at rest to settle onto the floor. Plain ``mj_step`` on Transport's compiled
    scene, at the env's physics step; ``rules`` are ``TransportConfig`` fields (a former
    version's ``strength``, say)."""
    from swarm_mj.env import make_env

    env = make_env("transport", n_agents=n_agents, robot=robot, seed=0, nthread=1, **rules)
    env.reset()
    sim, task = env.sim, env.task
    assert isinstance(task, Transport) and sim.agent_ctrl is not None  # one robot kind
    model, half = env.scene.model, task.config.payload_half_size
    data = mujoco.MjData(model)
    data.qpos[:] = env.sim.qpos[0]
    data.qvel[:] = 0.0
    data.mocap_pos[:] = env.sim.mocap_pos[0]
    data.qpos[task._payload_qpos] = [start_x, 0.0, 0.0]
    data.mocap_pos[task._goal_mocap, :2] = [-0.7, 0.7]
    r = env.robot.radius
    spacing = max(2 * r + 0.004, min(2 * half / 3, 2 * r + 0.05))
    for k in range(n_agents):
        data.qpos[sim.agent_qpos[k]] = [
            start_x - half - r - 0.002,
            (k - (n_agents - 1) / 2) * spacing,
        ]
        data.qpos[sim.agent_yaw_qpos[k]] = 0.0
    push = [1.0, 0.0] if env.robot.holonomic else [1.0, 1.0]  # along x, wheels forward
    geoms = {
        "floor": {model.geom("arena/floor").id},
        "robot": {g for g in range(model.ngeom) if model.geom(g).name.startswith("agent_")},
        "wall": {model.geom(f"arena/wall_{s}").id for s in ("north", "south", "east", "west")},
    }
    hull = model.geom("payload/hull").id
    deepest = dict.fromkeys(geoms, 0.0)
    for _ in range(round(SETTLE_SECONDS / model.opt.timestep)):
        mujoco.mj_step(model, data)
    x0 = data.qpos[task._payload_qpos[:2]].copy()
    for _ in range(round(seconds / model.opt.timestep)):
        data.ctrl[sim.agent_ctrl.reshape(-1)] = np.tile(push, n_agents)
        mujoco.mj_step(model, data)
        for c in data.contact[: data.ncon]:
            if hull not in (c.geom1, c.geom2):
                continue
            other = c.geom2 if c.geom1 == hull else c.geom1
            for kind, ids in geoms.items():
                if other in ids:
                    deepest[kind] = max(deepest[kind], -float(c.dist))
    xy = data.qpos[task._payload_qpos[:2]]
    return PushResult(
        moved=float(np.linalg.norm(xy - x0)),
        penetration=deepest,
        gap_to_wall=float(ARENA_HALF - (xy[0] + half)),
    )


def push_table(seconds: float = 5.0) -> list[str]:
    """The one-robot-cannot figures (the README's table): the payload's displacement after
    ``seconds`` of full-force pushing from rest, by robot and team size."""
    lines = [
        f"Payload moved by {seconds:g} s of full-force pushing from rest ({Transport.version}, "
        f"mujoco {mujoco.__version__})",
        "",
        "| robot | payload mass | 1 robot | 2 robots | 3 robots | 1 / 3 |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for robot in ("disc", "square", "diffdrive"):
        moved = [push_test(robot, n, seconds).moved for n in (1, 2, 3)]
        mass = payload_mass(robot)
        cells = " | ".join(f"{1000 * m:.1f} mm" for m in moved)
        lines.append(f"| {robot} | {mass:.3g} kg | {cells} | {100 * moved[0] / moved[2]:.1f}% |")
    return lines


def payload_mass(robot: str) -> float:
    """The payload's mass (kg) for a team of ``robot`` under the default config."""
    from swarm_mj.robots import load_robot

    return STRENGTH * push_force(load_robot(robot)) / (FLOOR_FRICTION * GRAVITY)
