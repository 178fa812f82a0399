"""The Warp backend measured: agreement with the C engine, and speed on a CPU or a GPU.

``python -m swarm_mj.warp_bench`` (``scripts/gpu_check.sh`` runs it on a GPU machine):

- ``--agreement``: every task and robot, both backends from the same seed and actions for
  ``--steps`` control steps: the largest robot-position gap (m) and the share of (world,
  step) pairs whose contact counts are equal.
- ``--device cpu`` (default): the control step of the C backend and of the Warp backend on
  Warp's CPU device, at each ``--sizes`` world count, end to end (``env.step``, and
  ``DeviceEnv.step`` where the task has device terms) and physics only, rounds interleaved
  (``bench.measure``: each figure the best of its rounds).
- ``--device cuda`` (or ``--sweep``, which on the CPU device is the GPU run's dry run): the
  Warp backend's env-steps/s at each size from 256 to 65,536 worlds, device-resident
  (``DeviceEnv.step``), through host copies (``env.step``) and physics only (the captured
  substeps replayed on the device), and VMAS's on the same GPU; it stops starting new sizes
  when ``--budget-s`` is spent.

Every line is printed as it is measured, so a run cut short still reports what it did.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from swarm_mj.bench import (
    EPISODE_STEPS,
    VMAS_PEERS,
    machine,
    measure,
    vmas_available,
    vmas_stepper,
)

Stepper = Callable[[], object]

GPU_SIZES = (256, 1024, 4096, 16384, 65536)
"""The world counts of a GPU run (the issue's 256 to 65,536)."""


def _say(line: str) -> None:
    print(line, flush=True)


def env_stepper(env: Any, seed: int = 0) -> Stepper:
    """``env.step`` with pre-drawn random actions (the figure is the env's cost)."""
    rng = np.random.default_rng(seed)
    pool = rng.uniform(-1, 1, (16, env.num_envs, env.n_agents, env.act_dim)).astype(np.float32)
    counter = iter(range(10**12))
    env.reset()

    def step() -> None:
        env.step(pool[next(counter) % len(pool)])

    return step


def device_stepper(env: Any, seed: int = 0) -> Stepper | None:
    """``DeviceEnv.step`` of a Warp env (``swarm_mj.device_env``: nothing leaves the
    device) with pre-drawn random actions on the device, or None for a task without
    device-resident terms."""
    import torch

    from swarm_mj.device_env import device_env_of

    dev = device_env_of(env)
    if dev is None:
        return None
    g = torch.Generator(device=dev.device).manual_seed(seed)
    shape = (16, env.num_envs, env.n_agents, env.act_dim)
    pool = torch.rand(shape, generator=g, device=dev.device) * 2 - 1
    counter = iter(range(10**12))
    dev.reset()
    sync = torch.cuda.synchronize if dev.device.type == "cuda" else lambda: None

    def step() -> None:
        dev.step(pool[next(counter) % len(pool)])
        sync()

    return step


def physics_stepper(env: Any, seed: int = 0) -> Stepper:
    """The env's physics alone, ``substeps`` per call, random controls: through
    ``mujoco.batch`` (C) or the captured Warp graph, replayed with no host copy but the
    controls' (Warp)."""
    rng = np.random.default_rng(seed)
    env.reset()
    sim, substeps = env.sim, env.config.substeps
    cols = sim.agent_ctrl.reshape(-1)
    pool = rng.uniform(-1, 1, (16, env.num_envs, len(cols)))
    counter = iter(range(10**12))
    if env.config.backend == "c":

        def c_step() -> None:
            sim.ctrl[:, cols] = pool[next(counter) % len(pool)]
            sim.batch.step(nstep=substeps)

        return c_step
    sim.ctrl[:, cols] = pool[0]
    sim.step(substeps)  # compiles and captures the graph
    wp, graph, device = sim._wp, sim._graphs[substeps], sim.device

    def warp_step() -> None:
        sim.ctrl[:, cols] = pool[next(counter) % len(pool)]  # robots that keep one command
        sim._push("ctrl")  # pile up on a wall: more contacts than the env's random walk
        wp.capture_launch(graph)
        if not device.is_cpu:
            wp.synchronize_device(device)

    return warp_step


MIXED_TEAMS: tuple[dict[str, int], ...] = ({"disc": 2, "square": 2}, {"disc": 2, "diffdrive": 2})
"""The mixed teams the agreement table adds to every task's single-kind rows."""


def _random_actions(env: Any, rng: np.random.Generator) -> Any:
    """Uniform actions within each kind's bounds: an array, or a dict by group."""
    if env.mixed:  # imported here: the recorder needs mcap, which a GPU check goes without
        from swarm_mj.record.writer import random_group_actions

        return random_group_actions(env, rng)
    space = env.action_space
    return rng.uniform(space.low, space.high, (env.num_envs, env.n_agents, 2)).astype(np.float32)


def agreement(
    task: str,
    robot: str | dict[str, int],
    num_envs: int = 8,
    steps: int = 40,
    seed: int = 3,
) -> tuple[float, float, float]:
    """(largest robot-position gap in m, share of equal contact counts, largest lidar gap in
    m) between the C and Warp backends: the first two over ``steps`` control steps of the
    same random actions, the lidar cast by both in the C engine's state after them;
    ``robot`` a built-in robot, or a mixed team ``{kind: count}``."""
    import swarm_mj

    team = {"robots": robot} if isinstance(robot, dict) else {"robot": robot}
    kw: dict[str, Any] = dict(num_envs=num_envs, seed=seed, max_steps=10**6, **team)
    c: Any = swarm_mj.make_env(task, **kw)  # Any: BatchSim's batch and WarpSim's counts
    w: Any = swarm_mj.make_env(task, backend="warp", **kw)
    c.reset()
    w.reset()
    rng = np.random.default_rng(seed + 2)
    gap, same = 0.0, 0
    for _ in range(steps):
        actions = _random_actions(c, rng)
        c.step(actions)
        w.step(actions)
        gap = max(gap, float(np.abs(w.agent_positions() - c.agent_positions()).max()))
        same += int((w.sim.contact_counts() == c.sim.batch.bind("ncon")).sum())
    w.set_state(c.get_state())  # the rays alone, not the trajectories' gap
    pos = c.sim.agent_pos()
    seen_c, seen_w = (
        e.sim.lidar(pos, e._rays, e._lidar_mask, e.config.lidar_range) for e in (c, w)
    )
    return gap, same / (steps * num_envs), float(np.abs(seen_w - seen_c).max())


def run_agreement(steps: int) -> None:
    from swarm_mj.robots import builtin_robots
    from swarm_mj.tasks import TASKS

    _say(f"\nAgreement, Warp (CPU device, float32) vs C (float64), {steps} control steps:")
    _say("| task | robot | max position gap (m) | equal contact counts | lidar gap (m) |")
    _say("|---|---|---:|---:|---:|")
    for task in sorted(TASKS):
        teams: list[str | dict[str, int]] = [*builtin_robots(), *MIXED_TEAMS]
        for robot in teams:
            gap, same, lidar = agreement(task, robot, steps=steps)
            name = (
                robot
                if isinstance(robot, str)
                else " + ".join(f"{n} {k}" for k, n in robot.items())
            )
            _say(f"| {task} | {name} | {gap:.1e} | {same:.1%} | {lidar:.1e} |")


def run_cpu(task: str, robot: str, sizes: list[int], seconds: float) -> None:
    """C and Warp (CPU device) control steps at each size, interleaved rounds."""
    import swarm_mj

    _say(f"\nCPU: {machine()}; task {task}, robot {robot}, 4 agents")
    _say(
        "| worlds | C env ms/step | Warp env ms/step | ratio | Warp device-resident ms/step "
        "| C physics ms | Warp physics ms |"
    )
    _say("|---:|---:|---:|---:|---:|---:|---:|")
    for n in sizes:
        backends = (
            ("c", "c"),
            ("warp", "warp"),
            ("dev", "warp"),
            ("c_phys", "c"),
            ("w_phys", "warp"),
        )
        envs = {
            name: swarm_mj.make_env(task, num_envs=n, seed=0, robot=robot, backend=backend)
            for name, backend in backends
        }
        steppers = {
            "c": (n, env_stepper(envs["c"])),
            "warp": (n, env_stepper(envs["warp"])),
            "c_phys": (n, physics_stepper(envs["c_phys"])),
            "w_phys": (n, physics_stepper(envs["w_phys"])),
        }
        on_device = device_stepper(envs["dev"])
        if on_device is not None:
            steppers["dev"] = (n, on_device)
        sps = measure(steppers, min_seconds=seconds, min_steps=20)
        ms = {k: 1e3 * n / v for k, v in sps.items()}
        dev_text = f"{ms['dev']:.1f}" if "dev" in ms else "- (no device terms)"
        _say(
            f"| {n} | {ms['c']:.1f} | {ms['warp']:.1f} | {ms['warp'] / ms['c']:.2f}x | "
            f"{dev_text} | {ms['c_phys']:.1f} | {ms['w_phys']:.1f} |"
        )


def vmas_gpu_stepper(scenario: str, num_envs: int, device: str) -> Stepper | None:
    """VMAS on ``device`` (``swarm_mj.bench.vmas_stepper``: random actions, done worlds
    reset), or None when VMAS or a CUDA torch is missing."""
    if not vmas_available():
        return None
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        return None
    return vmas_stepper(scenario, num_envs, 4, EPISODE_STEPS, device)[1]


def _checked_vmas_stepper(task: str, n: int, device: str) -> Stepper | None:
    """VMAS's peer of ``task`` on ``device``, stepped once; None (said) where it fails: the
    Warp columns do not depend on it."""
    if task not in VMAS_PEERS:
        return None
    try:
        vmas = vmas_gpu_stepper(VMAS_PEERS[task], n, device)
        if vmas is not None:
            vmas()
        return vmas
    except Exception as exc:
        _say(f"  (VMAS at {n} worlds failed, left out: {type(exc).__name__}: {exc})")
        return None


def _gpu_row(task: str, robot: str, device: str, n: int, seconds: float) -> str:
    """One size's row of ``run_gpu``'s table."""
    import swarm_mj

    kw: dict[str, Any] = dict(num_envs=n, seed=0, robot=robot, backend="warp", device=device)
    steppers = {
        "host": (n, env_stepper(swarm_mj.make_env(task, **kw))),
        "physics": (n, physics_stepper(swarm_mj.make_env(task, **kw))),
    }
    on_device = device_stepper(swarm_mj.make_env(task, **kw))
    if on_device is not None:
        steppers["env"] = (n, on_device)
    vmas = _checked_vmas_stepper(task, n, device)
    if vmas is not None:
        steppers["vmas"] = (n, vmas)
    # a quarter episode a round (no world resets on either side): 65,536 worlds fit
    sps = measure(steppers, min_seconds=seconds, min_steps=EPISODE_STEPS // 4)
    v, env = sps.get("vmas"), sps.get("env")
    ratio = f"{env / v:.2f}x" if v and env else "-"
    v_text = f"{v:,.0f}" if v else "- (no VMAS or no CUDA torch)"
    env_text = f"{env:,.0f}" if env else "- (no device terms)"
    return f"| {n} | {env_text} | {sps['host']:,.0f} | {sps['physics']:,.0f} | {v_text} | {ratio} |"


def run_gpu(task: str, robot: str, device: str, sizes: list[int], seconds: float, budget: float):
    """Warp env and physics env-steps/s on ``device``, and VMAS on the same device."""
    import swarm_mj
    from swarm_mj.warp_sim import load_warp

    wp, _ = load_warp()
    t = time.perf_counter()
    _say(f"\nGPU: {wp.get_device(device).name} ({device}); host {machine()}")
    _say(
        f"task {task}, robot {robot}, 4 agents. Device-resident: DeviceEnv.step, nothing "
        "leaves the device; host-copy env: env.step (numpy observations); physics: the "
        "captured graph alone."
    )
    warm = swarm_mj.make_env(task, num_envs=8, seed=0, robot=robot, backend="warp", device=device)
    env_stepper(warm)()
    _say(f"first build and step (kernel compile or cache load): {time.perf_counter() - t:.0f} s")
    start = time.perf_counter()  # the budget is the sizes' own, after the compile
    _say(
        "| worlds | Warp device-resident steps/s | Warp host-copy env steps/s "
        "| Warp physics steps/s | VMAS steps/s | device-resident / VMAS |"
    )
    _say("|---:|---:|---:|---:|---:|---:|")
    for n in sizes:
        if time.perf_counter() - start > budget:
            _say(f"| {n} | (not run: the {budget:.0f} s budget is spent) | | | | |")
            continue
        try:
            _say(_gpu_row(task, robot, device, n, seconds))
        except Exception as exc:  # out of memory at a large size, say: the rows before stand
            _say(f"| {n} | (failed: {type(exc).__name__}: {exc}) | | | | |")
    _say(f"the sizes took {time.perf_counter() - start:.0f} s")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m swarm_mj.warp_bench", description=__doc__)
    p.add_argument("--device", default="cpu", help="cpu (vs the C backend) or cuda[:N]")
    p.add_argument("--task", default="discovery")
    p.add_argument("--robot", default="disc")
    p.add_argument(
        "--sizes", type=int, nargs="+", help="world counts (default: 256; GPU 256..65536)"
    )
    p.add_argument("--seconds", type=float, default=1.5, help="timed seconds per figure")
    p.add_argument("--budget-s", type=float, default=420.0, help="GPU: no new size after this")
    p.add_argument("--agreement", action="store_true", help="also the agreement table (CPU)")
    p.add_argument("--steps", type=int, default=40, help="control steps of the agreement")
    p.add_argument(
        "--sweep",
        action="store_true",
        help="the GPU run's sweep (Warp vs VMAS) on --device; with cpu, a dry run of it",
    )
    args = p.parse_args(argv)
    if args.agreement:
        run_agreement(args.steps)
    if args.device == "cpu" and not args.sweep:
        run_cpu(args.task, args.robot, args.sizes or [256], args.seconds)
    else:
        sizes = args.sizes or list(GPU_SIZES)
        run_gpu(args.task, args.robot, args.device, sizes, args.seconds, args.budget_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
