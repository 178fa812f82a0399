"""``swarm-mj record`` and ``swarm-mj replay``: argparse front ends of this package.

``main_record(argv)`` and ``main_replay(argv)`` return the exit status: 0 on success, 1
when ``--verify`` finds a deviation, 2 on a problem the user can fix (an existing output
file, a foreign, corrupt or cut-off recording, a bad option), reported as one line on
stderr. A cut-off recording (its writer was killed) is still summarised, verified and
rendered as far as it was recovered, then reported as exit status 2.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from swarm_mj import flags
from swarm_mj.episodes import PolicyLoader
from swarm_mj.errors import UserError
from swarm_mj.record.reader import Recording, RecordingError, read_recording


class UsageError(UserError):
    """Bad input: printed as one line, exit status 2."""


# --- record -----------------------------------------------------------------------------------
def record_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm-mj record",
        description="Record episodes of a policy to one MCAP file (Foxglove can open it).",
    )
    parser.add_argument("--task", default="discovery", help="registered task name")
    parser.add_argument("--episodes", type=int, default=3, help="episodes per world")
    parser.add_argument(
        "--policy",
        default="random",
        metavar="random|CHECKPOINT",
        help="uniform random actions, or a checkpoint of swarm-mj train",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the env and the policy")
    parser.add_argument("--out", required=True, metavar="FILE.mcap", help="the file to write")
    parser.add_argument("--num-envs", type=int, default=1, help="worlds recorded at once")
    parser.add_argument(
        "--n-agents", type=int, default=None, help="robots per world (default 4, or the team's)"
    )
    parser.add_argument(
        "--robot",
        default="disc",
        help="built-in robot name or MJCF path, or a mixed team: disc:2,diffdrive:2",
    )
    parser.add_argument("--max-steps", type=int, default=None, help="episode length")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other env or task setting (VALUE read as JSON if it "
        "parses), e.g. --set n_targets=3; repeatable",
    )
    parser.add_argument("--force", action="store_true", help="overwrite an existing --out")
    parser.add_argument(
        "--no-scene", action="store_true", help="leave out the Foxglove scene (smaller, faster)"
    )
    flags.add_engine_flags(parser)  # the recording names them; replay rebuilds the same
    return parser


def _settings(pairs: list[str]) -> dict[str, Any]:
    settings = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise UsageError(f"--set {pair!r}: expected KEY=VALUE")
        try:
            settings[key] = json.loads(text)
        except json.JSONDecodeError:
            settings[key] = text
    return settings


def load_checkpoint_policy(path: Path, env: Any, loader: PolicyLoader | None):
    """The policy of a checkpoint through ``loader`` (``swarm_mj.episodes.PolicyLoader``),
    which the front door (``swarm_mj/cli.py``) hands in, so that this library never imports
    the trainer; without one only ``--policy random`` works."""
    if loader is None:
        raise UsageError(
            f"--policy {path}: loading a checkpoint needs the training code; run it as "
            "`swarm-mj record`, or use --policy random"
        )
    try:
        return loader(str(path), env)
    except Exception as err:  # the training module's own errors: one line
        raise UsageError(f"--policy {path}: cannot load it ({err})") from None


def main_record(argv: list[str] | None = None, load_policy: PolicyLoader | None = None) -> int:
    """``swarm-mj record``; ``load_policy`` loads ``--policy CHECKPOINT`` (see above)."""
    import swarm_mj
    from swarm_mj.record.writer import check_output, random_policy, record_episodes

    args = record_parser().parse_args(argv)
    try:
        if args.episodes < 1:
            raise UsageError(f"--episodes must be at least 1, not {args.episodes}")
        check_output(args.out, args.force)  # before any work: a file we may and can write
        settings = {"backend": args.backend, "device": args.device, **_settings(args.set)}
        if args.max_steps is not None:
            settings["max_steps"] = args.max_steps
        env = swarm_mj.make_env(
            args.task,
            num_envs=args.num_envs,
            n_agents=args.n_agents,
            robot=args.robot,
            seed=args.seed,
            **settings,
        )
        if args.policy == "random":
            policy = random_policy(env, args.seed)
        else:
            checkpoint = Path(args.policy)
            if not checkpoint.exists():
                raise UsageError(f"--policy {args.policy}: no such checkpoint (or use random)")
            policy = load_checkpoint_policy(checkpoint, env, load_policy)
        result = record_episodes(
            env,
            policy,
            args.episodes,
            args.out,
            args.seed,
            force=args.force,
            scene=not args.no_scene,
        )
    except (UserError, FileExistsError, ValueError, TypeError) as err:
        print(f"swarm-mj record: error: {err}", file=sys.stderr)
        return 2
    size = result.path.stat().st_size
    mean = f"{np.mean(result.returns):.3f}" if result.returns else "-"
    print(
        f"recorded {len(result.returns)} episodes ({result.steps} steps x {env.num_envs} "
        f"world(s)) of {args.task} to {result.path} ({size / 1e6:.2f} MB); mean return "
        f"{mean}"
    )
    return 0


# --- replay -----------------------------------------------------------------------------------
def replay_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm-mj replay",
        description="Summarise a recording; optionally render it or re-simulate it exactly.",
    )
    parser.add_argument("file", metavar="FILE.mcap")
    parser.add_argument(
        "--render",
        metavar="OUT",
        help="PNG frames into the folder OUT, or an MP4 if OUT ends in .mp4",
    )
    parser.add_argument("--world", type=int, default=0, help="the world to render")
    parser.add_argument(
        "--episode",
        type=int,
        action="append",
        default=None,
        help="render only this episode id (repeatable)",
    )
    parser.add_argument("--size", type=int, default=480, help="frame width and height")
    parser.add_argument(
        "--force",
        action="store_true",
        help="replace an existing --render MP4 or the frames already in its folder",
    )
    parser.add_argument(
        "--verify",
        action="store_true",
        help="re-simulate every episode; exit 1 unless every deviation is 0",
    )
    return parser


def _config_line(settings: dict[str, Any]) -> str:
    return " ".join(f"{k}={json.dumps(v)}" for k, v in settings.items())


def summary(rec: Recording) -> list[str]:
    """The replay summary: file state, run, episodes, topics, attachments, metadata."""
    from swarm_mj.record.replay import episode_counts

    m, config = rec.metadata, rec.config
    env_cfg = config["env"]
    state = (
        f"complete ({rec.file_size:,} bytes, {rec.chunks} chunks)"
        if rec.complete
        else f"INCOMPLETE. {rec.lost()}"
    )
    lines = [
        f"{rec.path}: swarm-mj recording, {state}",
        f"task        {m['task']} ({m['task_version']}), robot {m['robot']}, "
        f"{m['num_envs']} world(s) x {m['n_agents']} agents, seed {m['seed']}, "
        f"control_dt {m['control_dt']} s",
        "versions    " + ", ".join(f"{k} {v}" for k, v in rec.versions.items()),
        f"created     {m.get('created', '?')}",
    ]
    counts = episode_counts(rec)
    lines.append(
        f"episodes    {len(rec.episodes)} ("
        + (", ".join(f"{v} {k}" for k, v in counts.items()) or "none")
        + f"), "
        f"{len(rec.steps)} control steps of {m['num_envs']} world(s), "
        f"{len(rec.resets)} reset(s)"
    )
    if rec.episodes:
        lines.append("  episode  world  steps     return  end                label")
        shown = rec.episodes if len(rec.episodes) <= 40 else rec.episodes[:20] + rec.episodes[-20:]
        for i, e in enumerate(shown):
            if len(shown) < len(rec.episodes) and i == 20:
                lines.append(f"  ... {len(rec.episodes) - 40} more episodes ...")
            ret = f"{e.episode_return:10.3f}" if e.episode_return is not None else f"{'-':>10}"
            end = e.reason if e.ended else "cut off (lost)"
            label = e.label or "-"
            if e.iteration is not None:
                label += f" @ iteration {e.iteration}"
            lines.append(f"  {e.episode:7d}  {e.world:5d}  {e.steps:5d} {ret}  {end:<17}  {label}")
    lines.append("topics")
    grouped: dict[str, list] = {}  # the per-world views, one line per kind
    for info in rec.channels.values():
        kind = re.fullmatch(r"/world_\d+/(\w+)", info.topic)
        key = f"/world_W/{kind[1]}" if kind else info.topic
        grouped.setdefault(key, []).append(info)
    for topic, infos in grouped.items():
        info, count = infos[0], sum(i.messages for i in infos)
        worlds = f", {len(infos)} worlds" if topic.startswith("/world_W/") else ""
        lines.append(
            f"  {topic:<17} {info.schema_name:<26} {count:7d} messages "
            f"({info.message_encoding}{worlds})"
        )
    lines.append(
        "attachments "
        + ", ".join(f"{name} ({len(data):,} bytes)" for name, data in rec.attachments.items())
    )
    lines.append(f"config      env: {_config_line(env_cfg)}")
    lines.append(f"            task: {_config_line(config['task'])}")
    keys = [k for k in m if k not in ("config", "versions")]
    lines.append(
        f"metadata    {', '.join(keys)}"
        + (f"; extra: {_config_line(rec.extra)}" if rec.extra else "")
    )
    return lines


def check_render_output(out: str | Path, force: bool = False) -> Path:
    """Raise ``RecordingError`` unless frames (a folder) or an MP4 (a file) can be written
    to ``out``: checked before the recording is read, by writing and removing a probe. An
    existing MP4, or frames already in the folder, are replaced only with ``force``."""
    out = Path(out)
    mp4 = out.suffix.lower() == ".mp4"
    folder = out.parent if mp4 else out
    if not mp4 and out.exists() and not out.is_dir():
        raise RecordingError(f"--render {out} is a file; give a folder for PNG frames or an .mp4")
    earlier = [out] if mp4 and out.exists() else sorted(folder.glob("episode_*/frame_*.png"))
    if earlier and not force:
        raise RecordingError(
            f"--render {out}: {earlier[0]} exists; choose a new output or pass --force"
        )
    probe = folder / f".swarm-mj-write-test-{os.getpid()}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise RecordingError(
            f"--render {out}: cannot write to {folder} ({err.strerror or err}); choose a "
            "folder you can write"
        ) from None
    return out


def main_replay(argv: list[str] | None = None) -> int:
    args = replay_parser().parse_args(argv)
    status = 0
    try:
        if args.render:
            check_render_output(args.render, args.force)  # before any work
        rec = read_recording(args.file)
        print("\n".join(summary(rec)))
        if args.verify:
            from swarm_mj.record.replay import verify

            report = verify(rec)
            print(
                f"verify: re-simulated {report.steps} steps from {report.segments} state "
                "snapshot(s) with the attached model"
            )
            for note in report.notes:
                print(f"  note: {note}")
            width = max((len(k) for k in report.deviations), default=8)
            print(f"  {'quantity':<{width}}  max |deviation|")
            for name in sorted(report.deviations):
                print(f"  {name:<{width}}  {report.deviations[name]:.6g}")
            if report.steps == 0:
                print("verify: nothing re-simulated", file=sys.stderr)
                status = 1
            elif report.exact:
                print("verify: exact: every deviation is 0")
            else:
                bad = sorted(k for k, v in report.deviations.items() if v != 0)
                print(
                    f"verify: NOT exact: {len(bad)} quantities deviate ({', '.join(bad[:6])}"
                    f"{', ...' if len(bad) > 6 else ''})"
                )
                status = 1
        if args.render:
            from swarm_mj.record.replay import render

            try:
                paths = render(
                    rec,
                    args.render,
                    world=args.world,
                    episodes=args.episode,
                    width=args.size,
                    height=args.size,
                )
            except RecordingError:
                raise
            except OSError as err:  # the folder became unwritable (full disk, ...)
                raise RecordingError(
                    f"--render {args.render}: writing a frame failed ({err.strerror or err})"
                ) from None
            except Exception as err:  # no usable OpenGL
                raise RecordingError(
                    f"rendering failed ({type(err).__name__}: {err}); headless rendering "
                    "needs EGL or OSMesa (MUJOCO_GL=egl or MUJOCO_GL=osmesa)"
                ) from None
            what = (
                f"{len(paths)} PNG frames under {args.render}"
                if not str(args.render).lower().endswith(".mp4")
                else f"{args.render}"
            )
            print(f"render: wrote {what} (world {args.world})")
    except RecordingError as err:
        print(f"swarm-mj replay: error: {err}", file=sys.stderr)
        return 2
    if not rec.complete:
        what = "recovered data" if rec.data_complete else "intact chunks recovered"
        state = "damaged" if rec.damaged else "incomplete"
        print(
            f"swarm-mj replay: error: {rec.path} is {state} ({rec.problem}); the above "
            f"is from the {what}",
            file=sys.stderr,
        )
        return 2
    return status


if __name__ == "__main__":
    command = sys.argv[1] if len(sys.argv) > 1 else ""
    mains = {"record": main_record, "replay": main_replay}
    if command not in mains:
        print("usage: python -m swarm_mj.record.cli record|replay ARGS", file=sys.stderr)
        sys.exit(2)
    sys.exit(mains[command](sys.argv[2:]))
