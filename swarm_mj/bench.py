"""Env throughput, side by side with VMAS: the code behind ``swarm-mj bench``.

Every figure is env-steps/s = num_envs x control steps / seconds, end to end with random
actions: actions in, physics, lidar, observations, rewards, resets and respawns out. The
physics-only ceiling steps the same compiled model through ``mujoco.batch`` with random
controls and nothing else, so ``ceiling fraction`` is the share of time left to physics.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np

VMAS_PEERS = {"discovery": "discovery", "flocking": "flocking"}
"""swarm-mj task -> VMAS scenario; Pursuit-Evasion has no VMAS scenario."""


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


def _timed(step, min_seconds: float, min_steps: int) -> tuple[int, float]:
    """Call ``step`` until both minimums are met; return (calls, seconds)."""
    for _ in range(3):  # warm-up: caches, first allocations
        step()
    calls, start = 0, time.perf_counter()
    while True:
        step()
        calls += 1
        elapsed = time.perf_counter() - start
        if calls >= min_steps and elapsed >= min_seconds:
            return calls, elapsed


def bench_env(
    task: str,
    num_envs: int,
    n_agents: int,
    robot: str = "disc",
    min_seconds: float = 2.0,
    min_steps: int = 20,
) -> tuple[float, float]:
    """(env-steps/s end to end, physics-only env-steps/s) for one configuration."""
    from swarm_mj import make_env

    env = make_env(task, num_envs=num_envs, n_agents=n_agents, robot=robot, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    # pre-drawn actions, so the figure is the env's cost, not the random generator's
    pool = rng.uniform(-1, 1, size=(16, num_envs, n_agents, env.act_dim)).astype(np.float32)
    counter = iter(range(10**12))

    def env_step():
        env.step(pool[next(counter) % len(pool)])

    calls, seconds = _timed(env_step, min_seconds, min_steps)
    sps = steps_per_second(num_envs, calls, seconds)

    env.reset()  # physics only: the same batch, controls written, no observation or reward
    sim, substeps = env.sim, env.config.substeps
    ctrl_cols = sim.agent_ctrl.reshape(-1)
    flat = pool.reshape(len(pool), num_envs, -1)

    def physics_step():
        sim.ctrl[:, ctrl_cols] = flat[next(counter) % len(flat)]
        sim.batch.step(nstep=substeps)

    calls, seconds = _timed(physics_step, min_seconds, min_steps)
    return sps, steps_per_second(num_envs, calls, seconds)


def vmas_available() -> bool:
    try:
        import vmas  # noqa: F401
    except ImportError:
        return False
    return True


def bench_vmas(
    scenario: str,
    num_envs: int,
    n_agents: int,
    max_steps: int = 200,
    min_seconds: float = 2.0,
    min_steps: int = 20,
) -> float:
    """VMAS env-steps/s on the CPU with random continuous actions and episode resets."""
    import torch
    import vmas

    env = vmas.make_env(
        scenario,
        num_envs=num_envs,
        device="cpu",
        continuous_actions=True,
        seed=0,
        n_agents=n_agents,
        max_steps=max_steps,
    )
    env.reset()
    gen = torch.Generator().manual_seed(0)
    shape = (num_envs, env.get_agent_action_size(env.agents[0]))
    pool = [[torch.rand(shape, generator=gen) * 2 - 1 for _ in env.agents] for _ in range(16)]
    counter = iter(range(10**12))

    def step():
        _, _, dones, _ = env.step(pool[next(counter) % len(pool)])
        if dones.any():
            for i in torch.nonzero(dones).flatten().tolist():
                env.reset_at(i)

    calls, seconds = _timed(step, min_seconds, min_steps)
    return steps_per_second(num_envs, calls, seconds)


def peak_memory_mib(
    task: str, num_envs: int, n_agents: int, robot: str = "disc", steps: int = 100
) -> float:
    """Peak resident memory (MiB) of a fresh process that builds and steps one env."""
    code = (
        "import resource, numpy as np, swarm_mj\n"
        f"env = swarm_mj.make_env({task!r}, num_envs={num_envs}, n_agents={n_agents}, "
        f"robot={robot!r}, seed=0)\n"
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
) -> dict:
    """Measure everything asked for, print it, and return the JSON-ready result."""
    if vs_vmas and not vmas_available():
        raise RuntimeError("--vs-vmas needs VMAS: pip install -e '.[bench]'")
    out(f"machine: {machine()}")
    throughput: list[Row] = []
    for task in tasks:
        for n in num_envs:
            sps, phys = bench_env(task, n, 4, robot, min_seconds)
            row = Row(task, robot, n, 4, sps, phys)
            if vs_vmas and task in VMAS_PEERS:
                row.vmas_steps_per_s = bench_vmas(VMAS_PEERS[task], n, 4, min_seconds=min_seconds)
            throughput.append(row)
            out(format_rows([row]).splitlines()[-1])
    scaling: list[Row] = []
    for task in tasks:
        for k in agents:
            sps, phys = bench_env(task, 64, k, robot, min_seconds)
            row = Row(task, robot, 64, k, sps, phys)
            if vs_vmas and task in VMAS_PEERS:
                row.vmas_steps_per_s = bench_vmas(VMAS_PEERS[task], 64, k, min_seconds=min_seconds)
            scaling.append(row)
    out("\nthroughput, 4 agents:\n" + format_rows(throughput))
    if scaling:
        out("\nscaling over n_agents at num_envs 64:\n" + format_rows(scaling))
        for task in tasks:
            out(f"{task}:\n" + scaling_summary([r for r in scaling if r.task == task]))
    per_robot: list[Row] = []
    robot_envs = 256 if 256 in num_envs else max(num_envs)
    for task in tasks if robots else []:
        for name in robots:
            sps, phys = bench_env(task, robot_envs, 4, name, min_seconds)
            per_robot.append(Row(task, name, robot_envs, 4, sps, phys))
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
    result = {
        "machine": machine(),
        "robot": robot,
        "throughput": [r.to_dict() for r in throughput],
        "scaling": [r.to_dict() for r in scaling],
        "per_robot": [r.to_dict() for r in per_robot],
    }
    if memory:
        biggest = max(num_envs)
        mem = {t: peak_memory_mib(t, biggest, 4, robot) for t in tasks}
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
