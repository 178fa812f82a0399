"""``swarm-mj``: the command-line front door.

Commands that need the learning code (pretrain, train, evaluate, export) import ``training``
inside the command, so the library stays importable without it; they parse their own
arguments. This is the one module of ``swarm_mj`` that may import ``training``: it also
hands ``record --policy CHECKPOINT`` its policy loader. Every ``UserError``, and every
failure of the machine (a full disk, a name too long), becomes one line on stderr and exit
status 2; Ctrl-C exits 130 with one line (``swarm_mj.errors.run_reporting``).
"""

from __future__ import annotations

import argparse
import importlib
import sys

import numpy as np

from swarm_mj import flags
from swarm_mj.errors import UserError, run_reporting

# command -> "module[:function]" whose function(argv) (default main) runs it
DELEGATED = {
    "record": "swarm_mj.cli:main_record",
    "replay": "swarm_mj.record.cli:main_replay",
    "pretrain": "training.pretrain",
    "train": "training.train",
    "evaluate": "training.evaluate",
    "export": "training.export",
}


def main_record(argv: list[str]) -> int:
    """``swarm-mj record``, with the trainer's policy loader for ``--policy CHECKPOINT``."""
    from swarm_mj.record.cli import main_record as record

    def load_policy(path: str, env):
        if str(path).endswith(".onnx"):  # an exported policy runs without the trainer
            from swarm_mj.deploy import load_policy as load_exported

            return load_exported(path, env)
        from training.evaluate import load_policy as load

        return load(path, env)

    return record(argv, load_policy=load_policy)


def cmd_info(args: argparse.Namespace) -> int:
    import mujoco
    import torch

    import swarm_mj
    from swarm_mj.robots import builtin_robots
    from swarm_mj.tasks import BUILTIN_TASKS, PLUGIN_ERRORS, TASKS

    print(f"swarm-mj {swarm_mj.__version__}")
    print(f"mujoco   {mujoco.__version__}")
    print(f"torch    {torch.__version__}")
    print("tasks:")
    for name, cls in sorted(TASKS.items()):
        doc = (sys.modules[cls.__module__].__doc__ or cls.__doc__ or "").strip()
        summary = doc.splitlines()[0] if doc else cls.version
        plugin = "" if name in BUILTIN_TASKS else f" (plugin: {cls.__module__})"
        print(f"  {name:<10} {summary}{plugin}")
    for _name, error in sorted(PLUGIN_ERRORS.items()):
        print(f"  broken plugin: {error}")
    print(f"robots:  {', '.join(builtin_robots())}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    """Random-policy episodes of every task (or one), with a summary per task."""
    import gymnasium as gym

    from swarm_mj import make_env
    from swarm_mj.tasks import TASKS

    if args.episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {args.episodes}")
    tasks = [args.task] if args.task else list(TASKS)
    for task in tasks:
        env = make_env(
            task,
            num_envs=args.num_envs,
            n_agents=args.n_agents,
            robot=args.robot,
            seed=args.seed,
            backend=args.backend,
            device=args.device,
        )
        rng = np.random.default_rng(args.seed)
        env.reset(seed=args.seed)
        returns: list[float] = []
        events: dict[str, int] = {}
        for _ in range(env.config.max_steps * args.episodes):
            space = env.action_space
            assert isinstance(space, gym.spaces.Box), "swarm-mj run draws continuous actions"
            actions = rng.uniform(
                space.low, space.high, size=(env.num_envs, env.n_agents, env.act_dim)
            )
            _, _, terminated, truncated, info = env.step(actions.astype(np.float32))
            for k, v in info["events"].items():
                events[k] = events.get(k, 0) + int(np.sum(v))
            done = terminated | truncated
            returns.extend(info["episode_return"][done].tolist())
        counts = ", ".join(f"{k} {v / len(returns):.2f}" for k, v in events.items())
        print(
            f"{task:<10} {len(returns)} random episodes: return {np.mean(returns):.3f} "
            f"+- {np.std(returns):.3f}; per episode: {counts}"
        )
    return 0


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def cmd_bench(args: argparse.Namespace) -> int:
    from swarm_mj import bench

    if args.vs_vmas and not bench.vmas_available():
        raise UserError("--vs-vmas needs VMAS, an optional extra: pip install -e '.[bench]'")
    if args.backend == "c" and args.device != "cpu":
        raise UserError(
            f"--device {args.device} needs --backend warp: the C engine runs on the CPU"
        )
    if args.json is not None:  # before the minutes of measuring, not after
        from swarm_mj.outputs import check_writable

        check_writable(args.json, what="--json file")
    tasks = [t for t in args.tasks.split(",") if t]
    bench.run(
        tasks,
        args.num_envs,
        args.agents,
        args.robot,
        [r for r in args.robots.split(",") if r],
        args.vs_vmas,
        args.seconds,
        args.json,
        memory=not args.no_memory,
        teams=[t for t in args.teams.split(";") if t],
        backend=args.backend,
        device=args.device,
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarm-mj", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("info", help="tasks, robot models and versions").set_defaults(fn=cmd_info)
    run = sub.add_parser("run", help="random-policy episodes per task, with a summary")
    run.add_argument("--task", default=None, help="one registered task (default: all)")
    run.add_argument("--episodes", type=int, default=1, help="episodes per world")
    run.add_argument("--num-envs", type=int, default=8)
    run.add_argument("--n-agents", type=int, default=4)
    run.add_argument("--robot", default="disc", help="built-in robot name or MJCF path")
    run.add_argument("--seed", type=int, default=0)
    flags.add_engine_flags(run)
    run.set_defaults(fn=cmd_run)
    bench = sub.add_parser("bench", help="env throughput (env-steps/s), optionally vs VMAS")
    bench.add_argument("--tasks", default="discovery,flocking,pursuit")
    bench.add_argument(
        "--num-envs",
        type=_int_list,
        default=[1, 32, 256, 1024],
        help="comma-separated world counts (4 agents each)",
    )
    bench.add_argument(
        "--agents",
        type=_int_list,
        default=[4, 8, 16, 32],
        help="scaling series over n_agents at num_envs 64",
    )
    bench.add_argument("--robot", default="disc", help="robot of the main table")
    bench.add_argument(
        "--robots",
        default="disc,square,diffdrive",
        help="per-robot-model series at num_envs 256 ('' to skip)",
    )
    bench.add_argument(
        "--teams",
        default="disc:2,diffdrive:2",
        help="mixed teams at num_envs 256, ';'-separated, each against its kinds alone "
        "('' to skip)",
    )
    bench.add_argument(
        "--seconds",
        type=float,
        default=1.5,
        help="minimum time per figure, over its rounds (each round also runs >= 1 episode)",
    )
    bench.add_argument("--vs-vmas", action="store_true", help="measure VMAS in the same run")
    bench.add_argument("--json", default=None, metavar="PATH", help="write the rows as JSON")
    bench.add_argument("--no-memory", action="store_true", help="skip the peak-memory probe")
    flags.add_engine_flags(bench)
    bench.set_defaults(fn=cmd_bench)
    for name, module in DELEGATED.items():
        sub.add_parser(name, add_help=False, help=f"see `swarm-mj {name} --help` ({module})")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in DELEGATED:
        module_name, _, function = DELEGATED[argv[0]].partition(":")

        def delegated() -> int:  # its import too: a Ctrl-C during it is one line
            entry = getattr(importlib.import_module(module_name), function or "main")
            return entry(argv[1:])

        # what the command did not report itself
        return run_reporting(f"swarm-mj {argv[0]}", delegated)
    args = build_parser().parse_args(argv)
    # bad input (unknown task, robot, config key): one line, no traceback
    return run_reporting(
        f"swarm-mj {args.command}", lambda: args.fn(args), user_errors=(ValueError, TypeError)
    )


if __name__ == "__main__":
    sys.exit(main())
