"""Command line: ``python -m training.experiments EXPERIMENT --budget B --out DIR``."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from swarm_mj.errors import run_reporting
from swarm_mj.outputs import check_writable
from training.experiments import CHECKS, EXPERIMENTS, SUITES
from training.experiments.common import (
    BUDGETS,
    ExperimentError,
    append_event,
    git_committer,
    resolve_budget,
    run_jobs,
    update_manifest,
)
from training.experiments.estimate import time_box


def _seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated ints, got {text!r}") from None
    if not seeds:
        raise argparse.ArgumentTypeError("give at least one seed")
    return seeds


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m training.experiments",
        description="Run the paper's experiments (and limited links) as resumable job sweeps, "
        "or turn a results folder into figures and tables.",
    )
    parser.add_argument("command", choices=[*EXPERIMENTS, *CHECKS, *SUITES, "all", "report"])
    parser.add_argument(
        "--budget",
        choices=BUDGETS,
        default="short",
        help="smoke: ~1 min per experiment (tests); short: the whole suite in ~90 min on 2 "
        "cores; paper: 12M env steps, seeds 0-4 (default: short)",
    )
    parser.add_argument(
        "--out",
        default="logs/experiments",
        help="results parent folder; the budget's runs go to OUT/BUDGET; an absolute path inside "
        "the working folder is written relative to it (default: %(default)s)",
    )
    parser.add_argument(
        "--seeds", type=_seeds, default=None, help="e.g. 0,1,2 (default: the budget's)"
    )
    parser.add_argument("--ray", action="store_true", help="run the jobs as Ray tasks")
    parser.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="an existing Ray cluster (implies --ray); the results folder must be shared",
    )
    parser.add_argument(
        "--figures",
        default=None,
        metavar="DIR",
        help="report: also copy the PNG figures here (e.g. logs/figures)",
    )
    parser.add_argument(
        "--docs",
        default="docs",
        metavar="DIR",
        help="report --budget decisive: write DIR/results.md and DIR/figures/ (default: "
        "%(default)s)",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch and physics threads of each job run here (default: every core); run two "
        "invocations with --threads 1 and disjoint --seeds to use two cores for two jobs",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=1,
        metavar="N",
        help="run N jobs at once in local processes, one core each (default 1: one after "
        "another with every core); 2 uses both cores of a 2-core machine without Ray",
    )
    parser.add_argument(
        "--table",
        action="store_true",
        help="a check (precision): print its table from the finished jobs instead of running",
    )
    parser.add_argument(
        "--plan",
        action="store_true",
        help="a suite (decisive): print its stages and the compute estimate, run nothing",
    )
    parser.add_argument(
        "--commit",
        action="store_true",
        help="git-commit each finished job's compact results as it finishes (results/ in "
        "a checkout), so a session that ends loses none",
    )
    parser.add_argument(
        "--hours",
        type=float,
        default=None,
        metavar="H",
        help="a time box: start only the jobs expected to end within H hours (the speeds of "
        "--plan's estimate), let the running ones finish, then exit; a later start goes on",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="report --budget decisive: replace a page (and figures) under --docs that this "
        "report did not make from --out; report --figures DIR: replace the PNGs in DIR",
    )
    parser.add_argument("--quiet", action="store_true", help="only warnings and errors")
    return parser


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time (pytest swaps it between tests)."""

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def _configure_logging(level: int) -> None:
    """Progress lines of this package only; the root logger (and others' chatter) is left alone."""
    logger = logging.getLogger("training.experiments")
    if not any(isinstance(h, _StderrHandler) for h in logger.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("%(asctime)s %(message)s", datefmt="%H:%M:%S"))
        logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False


def main(argv: list[str] | None = None) -> int:
    """Exit status 0 when every job finished, 1 when some failed, 2 on a usage error or a
    failure of the machine (one line, no traceback), 130 on Ctrl-C."""
    args = build_parser().parse_args(argv)
    _configure_logging(logging.WARNING if args.quiet else logging.INFO)
    # ExperimentError, a bad config or codec of a job, a full disk: one line
    return run_reporting("training.experiments", lambda: _main(args))


def relative_to_cwd(path: Path) -> Path:
    """``--out`` given as an absolute path inside the working folder, as the same folder
    relative to it: a job's files name one another by these paths (a codec's checkpoint,
    the codec a run reads), and committed results must not hold this machine's paths.
    A path outside the working folder stays as it is."""
    if not path.is_absolute():
        return path
    try:
        return path.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        return path


def _main(args) -> int:
    budget = resolve_budget(args.budget, args.seeds)
    root = relative_to_cwd(Path(args.out)) / budget.name
    if args.command == "report" and budget.name in SUITES:
        from training.experiments.decisive_report import write

        path = write(root, budget, Path(args.docs))
        logging.getLogger("training.experiments").info("report written to %s", path)
        return 0
    if args.command == "report":
        from training.experiments.report import write_report

        if args.figures:  # before the figures are drawn, not after
            check_writable(args.figures, what="--figures folder", folder=True)
            earlier = sorted(Path(args.figures).glob("*.png"))
            if earlier and not args.force:
                raise ExperimentError(
                    f"--figures {args.figures} already holds {earlier[0].name} (and "
                    f"{len(earlier) - 1} more); choose an empty folder or pass --force"
                )
        path = write_report(root, Path(args.figures) if args.figures else None)
        logging.getLogger("training.experiments").info("report written to %s", path)
        return 0
    if args.table:
        if args.command not in CHECKS:
            raise ExperimentError(f"--table applies to {', '.join(CHECKS)}")
        print("\n".join(CHECKS[args.command].table(root, budget)))
        return 0
    if args.threads is not None and args.threads < 1:
        raise ExperimentError(f"--threads must be >= 1, got {args.threads}")
    if args.jobs < 1:
        raise ExperimentError(f"--jobs must be >= 1, got {args.jobs}")
    if args.jobs > 1 and args.threads not in (None, 1):
        raise ExperimentError("--jobs runs each job on one thread; drop --threads")
    if args.hours is not None and not args.hours > 0:
        raise ExperimentError(f"--hours must be > 0, got {args.hours}")
    args.deadline = None if args.hours is None else time.time() + args.hours * 3600
    if not args.plan:  # a look writes nothing; a run writes under --out alone
        check_writable(root, what="--out results folder", folder=True)
    if args.command in SUITES:
        return _run_suite(SUITES[args.command], budget, root, args)
    if args.plan:
        raise ExperimentError(f"--plan applies to {', '.join(SUITES)}")
    names = list(EXPERIMENTS) if args.command == "all" else [args.command]
    jobs, modules = [], {**EXPERIMENTS, **CHECKS}
    for name in names:
        if hasattr(modules[name], "check"):  # a check may refuse a folder before any work
            modules[name].check(root, budget)
        experiment_jobs = modules[name].jobs(budget, budget.seeds)
        update_manifest(root, budget, name, experiment_jobs)
        jobs += experiment_jobs
    t0 = time.time()
    append_event(root, event="invocation", command=args.command, seeds=budget.seeds)
    # a single check may order its own jobs (the pilot: the deciding runs first)
    seed_major = len(names) > 1 or getattr(modules[names[0]], "SEED_MAJOR", True)
    outcome = _run(jobs, root, args, seed_major)
    append_event(
        root,
        event="invocation_end",
        command=args.command,
        wall_s=time.time() - t0,
        done=len(outcome.done),
        skipped=len(outcome.skipped),
        failed=len(outcome.failed),
        deferred=len(outcome.deferred),
    )
    summary = (
        f"{args.command} ({budget.name}): {len(outcome.done)} run, {len(outcome.skipped)} "
        f"skipped, {len(outcome.failed)} failed, {len(outcome.blocked)} blocked, "
        f"{len(outcome.deferred)} left for a later start -> {root}"
    )
    print(summary, file=sys.stderr)
    for name, error in outcome.failed.items():
        print(f"  failed: {name}: {error}", file=sys.stderr)
    return 0 if outcome.ok else 1


def _run(jobs, root: Path, args, seed_major: bool):
    """``run_jobs`` with the command line's scheduling flags."""
    fits = None if args.deadline is None else time_box(root, jobs, args.deadline)
    return run_jobs(
        jobs,
        root,
        use_ray=args.ray or args.ray_address is not None,
        ray_address=args.ray_address,
        threads=args.threads,
        workers=args.jobs,
        seed_major=seed_major,
        on_done=git_committer(root) if args.commit else None,
        fits=fits,
    )


def _run_suite(module, budget, root: Path, args) -> int:
    """Plan, print the estimate, run what the plan holds; again until a plan adds nothing
    (a finished stage can add the next one's jobs)."""
    if not budget.extension:
        raise ExperimentError(f"{module.NAME} needs its own budget: --budget {module.NAME}")
    workers = 1 if args.ray or args.ray_address else args.jobs

    def describe_plan() -> list:
        jobs = module.plan(root, budget, budget.seeds)
        print(f"{module.NAME} ({root}):", file=sys.stderr)
        print(
            "\n".join(module.describe(root, budget, budget.seeds, jobs, workers)), file=sys.stderr
        )
        return jobs

    if args.plan:  # a look only: nothing is written
        describe_plan()
        return 0
    t0, totals = time.time(), {"done": 0, "skipped": 0, "failed": 0, "deferred": 0}
    append_event(root, event="invocation", command=module.NAME, seeds=budget.seeds)
    while True:
        jobs = describe_plan()
        if not module.unfinished(root, jobs):
            break
        update_manifest(root, budget, module.NAME, jobs)
        outcome = _run(jobs, root, args, seed_major=False)
        totals["done"] += len(outcome.done)
        totals["failed"] += len(outcome.failed)
        totals["deferred"] = len(outcome.deferred)
        for name, error in outcome.failed.items():
            print(f"  failed: {name}: {error}", file=sys.stderr)
        if not outcome.ok or not outcome.done:  # a time box that starts nothing ends too
            break
    if totals["deferred"]:
        print(
            f"{module.NAME}: --hours {args.hours:g} is up; {totals['deferred']} job(s) of "
            "this plan left for a later start (the same command goes on)",
            file=sys.stderr,
        )
    append_event(
        root, event="invocation_end", command=module.NAME, wall_s=time.time() - t0, **totals
    )
    return 0 if not totals["failed"] else 1


if __name__ == "__main__":
    sys.exit(main())
