"""Env throughput, side by side with VMAS: the code behind ``swarm-mj bench``.

Every figure is env-steps/s = num_envs x control steps / seconds, end to end with random
actions: actions in, physics, lidar, observations, rewards, resets and respawns out. The
physics-only ceiling steps the same compiled model through ``mujoco.batch`` with random
controls and nothing else, so ``ceiling fraction`` is the share of time left to physics.
Each figure is the best of interleaved rounds (``ROUNDS``).

``backend`` and ``device`` pick the physics as ``make_env`` does: the C engine (the default)
or MuJoCo Warp on Warp's CPU device or a GPU (docs/warp.md), where the physics-only ceiling
replays the captured Warp graph of a control step's substeps with the controls pushed to the
device, and VMAS runs on the same device.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from swarm_mj.errors import ConfigError, UserError

VMAS_PEERS = {"discovery": "discovery", "flocking": "flocking", "transport": "transport"}
"""swarm-mj task -> VMAS scenario; Pursuit-Evasion has no VMAS scenario. VMAS's
``transport`` (one package, drag but no static friction) is Transport's peer."""


@dataclass
class Row:
    """One measured configuration."""

    task: str
    robot: str
    num_envs: int
    n_agents: int
    steps_per_s: float
    """swarm-mj env-steps/s, end to end."""
    physics_steps_per_s: float | None = None
    """Physics-only ceiling on the same model, env-steps/s."""
    vmas_steps_per_s: float | None = None
    """VMAS env-steps/s on the same num_envs and n_agents, when measured."""

    @property
    def ceiling_fraction(self) -> float | None:
        return None if not self.physics_steps_per_s else self.steps_per_s / self.physics_steps_per_s

    @property
    def vmas_ratio(self) -> float | None:
        return None if not self.vmas_steps_per_s else self.steps_per_s / self.vmas_steps_per_s

    def to_dict(self) -> dict:
        return {
            **asdict(self),
            "ceiling_fraction": self.ceiling_fraction,
            "vmas_ratio": self.vmas_ratio,
        }


def steps_per_second(num_envs: int, steps: int, seconds: float) -> float:
    """The env-steps/s of ``steps`` control steps of ``num_envs`` worlds in ``seconds``."""
    if seconds <= 0:
        raise ValueError("seconds must be positive")
    return num_envs * steps / seconds


ROUNDS = 3
"""Each figure is the best of this many rounds, and the rounds of swarm-mj, its physics
ceiling and VMAS alternate: a burst of load from a neighbour then costs one round of one of
them, not a whole figure, and never favours one side."""
EPISODE_STEPS = 200
"""Episode length on both sides (swarm-mj's default ``max_steps``, passed to VMAS too).
Every round runs at least this many steps, so each round pays for one reset of every world:
at 1024 worlds a time limit alone would end a round before any episode did."""

Stepper = Callable[[], object]
"""One call steps some worlds once (its result is ignored)."""


def _timed(step: Stepper, min_seconds: float, min_steps: int) -> tuple[int, float]:
    """Call ``step`` until both minimums are met; return (calls, seconds)."""
    calls, start = 0, time.perf_counter()
    while True:
        step()
        calls += 1
        elapsed = time.perf_counter() - start
        if calls >= min_steps and elapsed >= min_seconds:
            return calls, elapsed


def measure(
    steppers: dict[str, tuple[int, Stepper]],
    min_seconds: float = 1.5,
    min_steps: int = EPISODE_STEPS,
    rounds: int = ROUNDS,
) -> dict[str, float]:
    """Env-steps/s of each ``name -> (num_envs, step)``: ``rounds`` interleaved rounds (after
    a warm-up) of at least ``min_seconds / rounds`` and ``min_steps`` calls each, keeping
    each one's best round."""
    for _, step in steppers.values():
        for _ in range(3):  # warm-up: caches, first allocations
            step()
    best = dict.fromkeys(steppers, 0.0)
    for _ in range(rounds):
        for name, (num_envs, step) in steppers.items():
            calls, seconds = _timed(step, min_seconds / rounds, min_steps)
            best[name] = max(best[name], steps_per_second(num_envs, calls, seconds))
    return best


def physics_call(env: Any) -> Stepper:
    """One control step of ``env``'s physics alone, with whatever controls ``env.sim.ctrl``
    holds: ``mujoco.batch`` (C), or the captured Warp graph with the controls pushed to the
    device, waited for on a GPU (Warp)."""
    sim, substeps = env.sim, env.config.substeps
    if env.config.backend == "c":
        return lambda: sim.batch.step(nstep=substeps)
    sim.step(substeps)  # compiles and captures the graph
    wp, graph, device = sim._wp, sim._graphs[substeps], sim.device

    def warp_step() -> None:
        sim._push("ctrl")
        wp.capture_launch(graph)
        if not device.is_cpu:
            wp.synchronize_device(device)

    return warp_step


def env_steppers(
    task: str,
    num_envs: int,
    n_agents: int,
    robot: str = "disc",
    backend: str = "c",
    device: str = "cpu",
) -> dict[str, tuple[int, Stepper]]:
    """``env`` (end to end) and ``physics`` (the same compiled model through
    ``mujoco.batch``, or Warp's captured graph, with random controls only) steppers, each on
    its own worlds."""
    from swarm_mj import make_env

    rng = np.random.default_rng(0)
    engine = dict(backend=backend, device=device)
    env = make_env(task, num_envs=num_envs, n_agents=n_agents, robot=robot, seed=0, **engine)
    env.reset()
    if env.mixed:
        return _team_steppers(task, num_envs, env, rng)
    # pre-drawn actions, so the figure is the env's cost, not the random generator's
    pool = rng.uniform(-1, 1, size=(16, num_envs, n_agents, env.act_dim)).astype(np.float32)
    env_counter = iter(range(10**12))

    def env_step():
        env.step(pool[next(env_counter) % len(pool)])

    ceiling = make_env(task, num_envs=num_envs, n_agents=n_agents, robot=robot, seed=0, **engine)
    ceiling.reset()  # physics only: no observation, reward or reset work
    sim, physics = ceiling.sim, physics_call(ceiling)
    assert sim.agent_ctrl is not None  # one robot kind: every agent has the same actuators
    ctrl_cols = sim.agent_ctrl.reshape(-1)
    flat = pool.reshape(len(pool), num_envs, -1)
    physics_counter = iter(range(10**12))

    def physics_step():
        sim.ctrl[:, ctrl_cols] = flat[next(physics_counter) % len(flat)]
        physics()

    return {"env": (num_envs, env_step), "physics": (num_envs, physics_step)}


def _team_steppers(task: str, num_envs: int, env, rng) -> dict[str, tuple[int, Stepper]]:
    """``env_steppers`` of a mixed team: per-group action dicts, drawn beforehand."""
    from swarm_mj import make_env

    pool = [
        {
            g: rng.uniform(-1, 1, (num_envs, len(idx), env.act_dims[g])).astype(np.float32)
            for g, idx in env.groups.items()
        }
        for _ in range(16)
    ]
    env_counter = iter(range(10**12))

    def env_step():
        env.step(pool[next(env_counter) % len(pool)])

    engine = dict(backend=env.config.backend, device=env.config.device)
    ceiling = make_env(task, num_envs=num_envs, robot=env.config.robot, seed=0, **engine)
    ceiling.reset()
    sim, physics = ceiling.sim, physics_call(ceiling)
    cols = np.concatenate([sim.agent_ctrl_of[k] for idx in env.groups.values() for k in idx])
    flat = [np.concatenate([a[g].reshape(num_envs, -1) for g in env.groups], 1) for a in pool]
    physics_counter = iter(range(10**12))

    def physics_step():
        sim.ctrl[:, cols] = flat[next(physics_counter) % len(flat)]
        physics()

    return {"env": (num_envs, env_step), "physics": (num_envs, physics_step)}


def team_summary(team: Row, alone: dict[str, Row], counts: dict[str, int]) -> str:
    """A mixed team's cost per agent-step against each kind alone (a team of one kind of
    the same size) and against the kinds' weighted mean (each kind's share of the agents)."""
    cost = 1.0 / (team.steps_per_s * team.n_agents)
    kind_cost = {k: 1.0 / (r.steps_per_s * r.n_agents) for k, r in alone.items()}
    mean = sum(counts[k] * kind_cost[k] for k in counts) / sum(counts.values())
    each = ", ".join(f"x{cost / kind_cost[k]:.2f} of {k} alone" for k in counts)
    return (
        f"{team.task} {team.robot}: cost per agent-step {each}; x{cost / mean:.2f} of the "
        "kinds' weighted mean"
    )


def team_counts(team: str) -> dict[str, int]:
    """Robot kind (model name) -> agents of it, of a team string."""
    from swarm_mj.robots import resolve_robot_path
    from swarm_mj.team import team_members

    counts: dict[str, int] = {}
    for member in team_members(team):
        name = resolve_robot_path(member).stem
        counts[name] = counts.get(name, 0) + 1
    return counts


def vmas_available() -> bool:
    try:
        import vmas  # noqa: F401
    except ImportError:
        return False
    return True


def vmas_stepper(
    scenario: str,
    num_envs: int,
    n_agents: int,
    max_steps: int = EPISODE_STEPS,
    device: str = "cpu",
) -> tuple[int, Stepper]:
    """A VMAS stepper on ``device`` (the CPU, or the GPU the Warp backend runs on): random
    continuous actions, done worlds reset (all at once with the batched ``reset`` when all
    are done, as TorchRL's VMAS wrapper does)."""
    import torch
    import vmas

    gpu = device != "cpu"
    if gpu and not torch.cuda.is_available():
        raise UserError(
            f"--vs-vmas on --device {device} needs a CUDA build of torch; this torch "
            f"({torch.__version__}) has no CUDA device"
        )
    env = vmas.make_env(
        scenario,
        num_envs=num_envs,
        device=device,
        continuous_actions=True,
        seed=0,
        n_agents=n_agents,
        max_steps=max_steps,
    )
    env.reset()
    gen = torch.Generator(device=device).manual_seed(0)
    shape = (num_envs, env.get_agent_action_size(env.agents[0]))
    pool = [
        [torch.rand(shape, generator=gen, device=device) * 2 - 1 for _ in env.agents]
        for _ in range(16)
    ]
    counter = iter(range(10**12))

    def step():
        _, _, dones, _ = env.step(pool[next(counter) % len(pool)])
        if dones.all():
            env.reset()
        elif dones.any():
            for i in torch.nonzero(dones).flatten().tolist():
                env.reset_at(i)
        if gpu:
            torch.cuda.synchronize(device)

    return num_envs, step


def measure_row(
    task: str,
    num_envs: int,
    n_agents: int,
    robot: str,
    vs_vmas: bool,
    min_seconds: float,
    backend: str = "c",
    device: str = "cpu",
) -> Row:
    """One row: swarm-mj, its ceiling and (for tasks VMAS has) VMAS on the same device,
    rounds interleaved."""
    steppers = env_steppers(task, num_envs, n_agents, robot, backend, device)
    if vs_vmas and task in VMAS_PEERS:
        steppers["vmas"] = vmas_stepper(VMAS_PEERS[task], num_envs, n_agents, device=device)
    sps = measure(steppers, min_seconds)
    return Row(task, robot, num_envs, n_agents, sps["env"], sps["physics"], sps.get("vmas"))


def peak_memory_mib(
    task: str,
    num_envs: int,
    n_agents: int,
    robot: str = "disc",
    steps: int = 100,
    backend: str = "c",
    device: str = "cpu",
) -> float:
    """Peak resident memory (MiB) of a fresh process that builds and steps one env (host
    memory only: a GPU's own memory is not counted)."""
    code = (
        "import resource, numpy as np, swarm_mj\n"
        f"env = swarm_mj.make_env({task!r}, num_envs={num_envs}, n_agents={n_agents}, "
        f"robot={robot!r}, seed=0, backend={backend!r}, device={device!r})\n"
        "env.reset(); rng = np.random.default_rng(0)\n"
        f"for _ in range({steps}):\n"
        f"    env.step(rng.uniform(-1, 1, ({num_envs}, {n_agents}, env.act_dim)))\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1]) / 1024  # Linux reports KiB


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if "model name" in line)
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}"


def format_rows(rows: list[Row]) -> str:
    """A markdown table of the rows."""

    def fmt(x, spec):
        return "-" if x is None else format(x, spec)

    lines = [
        "| task | robot | num_envs | n_agents | swarm-mj steps/s | VMAS steps/s | ratio "
        "| physics-only steps/s | ceiling fraction |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r.task} | {r.robot} | {r.num_envs} | {r.n_agents} | {r.steps_per_s:,.0f} | "
            f"{fmt(r.vmas_steps_per_s, ',.0f')} | {fmt(r.vmas_ratio, '.1f')}x | "
            f"{fmt(r.physics_steps_per_s, ',.0f')} | {fmt(r.ceiling_fraction, '.2f')} |"
        )
    return "\n".join(lines).replace("| -x |", "| - |")


def scaling_summary(rows: list[Row]) -> str:
    """Cost per agent-step relative to the smallest team: <= 1 means at most linear growth."""
    base = rows[0]
    out = []
    for r in rows:
        per_agent = (base.steps_per_s * base.n_agents) / (r.steps_per_s * r.n_agents)
        out.append(
            f"  n_agents {r.n_agents:>3}: {r.steps_per_s:>9,.0f} env-steps/s, cost per "
            f"agent-step x{per_agent:.2f} of n_agents {base.n_agents}"
        )
    return "\n".join(out)


def _mixed_rows(
    tasks: list[str],
    teams: Sequence[str],
    num_envs: int,
    min_seconds: float,
    out,
    engine: dict[str, str],
) -> list[dict]:
    """Mixed-team rows at ``num_envs``, each beside its kinds alone (a one-kind team of the
    same size), measured in the same interleaved rounds as the team (``measure``), so that
    a drift of a shared machine's speed moves both sides of the ratio alike."""
    results, rows = [], []
    for task in tasks if teams else []:
        for team in teams:
            counts = team_counts(team)
            n = sum(counts.values())
            steppers = {}
            for name in (team, *counts):
                for part, stepper in env_steppers(task, num_envs, n, name, **engine).items():
                    steppers[f"{name}/{part}"] = stepper
            sps = measure(steppers, min_seconds)
            row, *kinds = (
                Row(task, name, num_envs, n, sps[f"{name}/env"], sps[f"{name}/physics"])
                for name in (team, *counts)
            )
            alone = dict(zip(counts, kinds, strict=True))
            rows.append(row)
            summary = team_summary(row, alone, counts)
            results.append(
                {
                    **row.to_dict(),
                    "alone": {k: r.to_dict() for k, r in alone.items()},
                    "summary": summary,
                }
            )
    if rows:
        out(f"\nmixed teams at num_envs {num_envs}:\n" + format_rows(rows))
        for r in results:
            out(r["summary"])
    return results


def run(
    tasks: list[str],
    num_envs: list[int],
    agents: list[int],
    robot: str,
    robots: list[str],
    vs_vmas: bool,
    min_seconds: float,
    json_path: str | None,
    memory: bool,
    out=print,
    teams: Sequence[str] = (),
    backend: str = "c",
    device: str = "cpu",
) -> dict:
    """Measure everything asked for, print it, and return the JSON-ready result; every env
    on ``backend`` and ``device`` (``make_env``'s)."""
    if vs_vmas and not vmas_available():
        raise RuntimeError("--vs-vmas needs VMAS: pip install -e '.[bench]'")
    engine = dict(backend=backend, device=device)
    out(f"machine: {machine()}")
    if backend != "c":
        out(f"backend: {backend} on device {device} (docs/warp.md)")
    throughput: list[Row] = []
    for task in tasks:
        for n in num_envs:
            row = measure_row(task, n, 4, robot, vs_vmas, min_seconds, **engine)
            throughput.append(row)
            out(format_rows([row]).splitlines()[-1])
    scaling: list[Row] = []
    skipped: list[str] = []
    for task in tasks:
        for k in agents:
            try:
                scaling.append(measure_row(task, 64, k, robot, vs_vmas, min_seconds, **engine))
            except ConfigError as exc:  # more robots than the task can place (Transport: 15)
                skipped.append(f"{task} n_agents {k} skipped: {exc}")
    out("\nthroughput, 4 agents:\n" + format_rows(throughput))
    if scaling:
        out("\nscaling over n_agents at num_envs 64:\n" + format_rows(scaling))
        for task in tasks:
            rows = [r for r in scaling if r.task == task]
            if rows:
                out(f"{task}:\n" + scaling_summary(rows))
    for line in skipped:
        out(line)
    per_robot: list[Row] = []
    robot_envs = 256 if 256 in num_envs else max(num_envs)
    for task in tasks if robots else []:
        for name in robots:
            per_robot.append(measure_row(task, robot_envs, 4, name, False, min_seconds, **engine))
    if per_robot:
        out(f"\nper robot model at num_envs {robot_envs}, 4 agents:\n" + format_rows(per_robot))
        for task in tasks:
            rows = [r for r in per_robot if r.task == task]
            out(
                f"{task}: "
                + ", ".join(
                    f"{r.robot} costs x{rows[0].steps_per_s / r.steps_per_s:.2f} of {rows[0].robot}"
                    for r in rows
                )
            )
    mixed = _mixed_rows(tasks, teams, robot_envs, min_seconds, out, engine)
    result: dict[str, Any] = {
        "machine": machine(),
        "backend": backend,
        "device": device,
        "robot": robot,
        "throughput": [r.to_dict() for r in throughput],
        "scaling": [r.to_dict() for r in scaling],
        "per_robot": [r.to_dict() for r in per_robot],
    }
    if mixed:
        result["mixed_teams"] = mixed
    if skipped:
        result["skipped"] = skipped
    if memory:
        biggest = max(num_envs)
        mem = {
            t: peak_memory_mib(t, biggest, 4, robot, backend=backend, device=device) for t in tasks
        }
        out(
            f"\npeak resident memory at num_envs {biggest}, 4 agents: "
            + ", ".join(f"{t} {m:.0f} MiB" for t, m in mem.items())
        )
        result["peak_memory_mib"] = {"num_envs": biggest, **mem}
    if json_path:
        with open(json_path, "w") as f:
            json.dump(result, f, indent=2)
        out(f"wrote {json_path}")
    return result
