"""Transport's references without learning: a scripted pusher, the random policy, and the
physics figure behind the task.

``python -m training.experiments.transport_scripted references`` plays the pilot's 100
evaluation episodes (``eval_seed`` 12345, 4 disc robots, one world each, the current
version's rules) with two policies and writes each episode's success (the payload's centre
reached the goal) to ``results/pilot/<version>/references.json``; ``table`` rebuilds the
README's table from that file alone (from v3 the file also holds each reward term's mean
episode sum). ``--rules N`` plays former version N's rules (its ``former_versions``
overrides) and reads or writes that version's file. The reward terms do not change what a
scripted policy does (v2 and v3 added only reward terms), so v1's to v3's successes are the
same episodes'; v4's lighter payload changes the physics, so its successes are its own:

- ``random``: uniform-random forces, the pilot's random reference;
- ``push``: every robot drives round the payload to a point behind it (as seen from the
  goal), its own lateral place along the back face by its agent index, then pushes towards
  the goal. It reads only its own observation (position, the payload and the goal relative
  to it), so a learnt no-comms policy can do as well.

``physics`` prints the one-robot-cannot table (``swarm_mj.tasks.transport.push_table``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from training.config import TrainConfig

EVAL_SEED = TrainConfig.eval_seed
EPISODES = 100
POLICIES = ("random", "push")
PILOTS = Path(__file__).resolve().parents[2] / "results" / "pilot"


def version_name(rules_version: int | None = None) -> str:
    """``transport-vN`` of former version N, or of this code's version (None)."""
    from swarm_mj.tasks.transport import Transport

    return f"transport-v{rules_version}" if rules_version else Transport.version


def references_path(rules_version: int | None = None) -> Path:
    """A version's ``references.json`` (``results/pilot/<version>/``)."""
    return PILOTS / version_name(rules_version) / "references.json"


def version_rules(rules_version: int | None = None) -> dict:
    """The config overrides that give former version N's rules ({} for this code's)."""
    from swarm_mj.tasks.transport import Transport

    return dict(Transport.former_versions[rules_version]) if rules_version else {}


REFERENCES = references_path()
"""This code's version's references."""


def push_actions(env, obs: np.ndarray) -> np.ndarray:
    """The scripted pusher's actions [W, N, act_dim] from the observation alone."""
    from swarm_mj.tasks.pursuit import _differential

    f, c = env.obs_fields, env.task.config
    pos = obs[..., f["pos"]].astype(np.float64)
    payload = pos + obs[..., f["slot"]]
    goal = pos + obs[..., f["goal"]]
    ahead = goal - payload
    ahead /= np.maximum(np.linalg.norm(ahead, axis=-1, keepdims=True), 1e-9)
    across = np.stack([-ahead[..., 1], ahead[..., 0]], -1)
    rel = pos - payload
    along, side = (rel * ahead).sum(-1), (rel * across).sum(-1)
    n, r = env.n_agents, env.robot.radius
    place = (np.arange(n) - (n - 1) / 2) * (2 * c.payload_half_size / max(n, 1))
    clear = c.payload_half_size * np.sqrt(2) + r + 0.05
    behind = along < -(c.payload_half_size + 0.5 * r)
    # behind the payload: push along the goal direction, holding its place on the face
    push = ahead + 2.0 * (place - side)[..., None] * across
    # elsewhere: round the payload on the nearer side, to a point behind it
    sign = np.where(side >= 0, 1.0, -1.0)[..., None]
    waypoint = np.where(
        (along < -0.5 * c.payload_half_size)[..., None],
        payload - clear * ahead + place[None, :, None] * across,
        payload + clear * (sign * across - 0.5 * ahead),
    )
    direction = np.where(behind[..., None], push, waypoint - pos)
    if env.robot.holonomic:
        return direction / np.maximum(np.abs(direction).max(-1, keepdims=True), 1e-9)
    yaw = np.arctan2(obs[..., f["heading"]][..., 1], obs[..., f["heading"]][..., 0])
    w, k = yaw.shape
    return _differential(direction.reshape(-1, 2), yaw.reshape(-1)).reshape(w, k, 2)


def episode_terms(
    policy: str, seed: int = EVAL_SEED, robot: str = "disc", rules: dict | None = None
) -> dict[str, np.ndarray]:
    """Each reward term's sum over each of the ``EPISODES`` first episodes (one per world)
    played by the scripted ``policy``, and ``successes``: whether it ended in a success (1)
    or at the time limit (0); ``rules``: task config overrides (a former version's)."""
    import swarm_mj

    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}: choose one of {', '.join(POLICIES)}")
    env = swarm_mj.make_env(
        "transport", num_envs=EPISODES, n_agents=4, robot=robot, **(rules or {})
    )
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    sums: dict[str, np.ndarray] = {"successes": np.zeros(EPISODES)}
    open_ = np.ones(EPISODES, dtype=bool)
    for _ in range(env.config.max_steps):
        if policy == "random":
            action = rng.uniform(-1.0, 1.0, (EPISODES, env.n_agents, env.act_dim))
        else:
            action = push_actions(env, obs)
        obs, _, terminated, truncated, info = env.step(action.astype(np.float32))
        sums["successes"] += open_ * info["events"]["successes"]
        for name, values in info["reward_terms"].items():
            sums[name] = sums.get(name, np.zeros(EPISODES)) + open_ * values
        open_ &= ~(terminated | truncated)
    return sums


def successes(
    policy: str, seed: int = EVAL_SEED, robot: str = "disc", rules: dict | None = None
) -> np.ndarray:
    """Whether each of the ``EPISODES`` first episodes played by the scripted ``policy``
    ended in a success (1) or at the time limit (0) (``episode_terms``' ``successes``)."""
    return episode_terms(policy, seed, robot, rules)["successes"]


def references(rules_version: int | None = None) -> dict:
    """Both policies' per-episode successes under a version's rules (None: this code's),
    as ``references.json`` holds them."""
    import mujoco

    rules = version_rules(rules_version)
    played = {p: episode_terms(p, rules=rules) for p in POLICIES}
    return {
        "task": version_name(rules_version),
        "episodes": EPISODES,
        "eval_seed": EVAL_SEED,
        "n_agents": 4,
        "robot": "disc",
        "mujoco": mujoco.__version__,
        "successes": {p: sums["successes"].astype(int).tolist() for p, sums in played.items()},
        "term_means": {
            p: {t: round(float(v.mean()), 4) for t, v in sums.items() if t != "successes"}
            for p, sums in played.items()
        },
    }


def table(path: Path = REFERENCES) -> list[str]:
    """The references' table, from ``path`` alone."""
    from training.evaluate import mean_interval

    data = json.loads(Path(path).read_text())
    terms = data.get("term_means", {})  # the mean episode sum of each reward term (from v3)
    names = sorted(next(iter(terms.values()), {}))
    lines = [
        f"Scripted references on {data['task']}, {data['episodes']} episodes of eval_seed "
        f"{data['eval_seed']}, {data['n_agents']} {data['robot']} robots"
        + (" (reward terms: the mean episode sum)" if names else ""),
        "",
        "| policy | success rate [95% interval] |" + "".join(f" {n} |" for n in names),
        "|---|---|" + "---:|" * len(names),
    ]
    for policy, values in data["successes"].items():
        mean, low, high = mean_interval(np.asarray(values, dtype=float))
        sums = "".join(f" {terms[policy][n]:.3f} |" for n in names)
        lines.append(f"| {policy} | {mean:.2f} [{max(low, 0):.2f}, {min(high, 1):.2f}] |{sums}")
    return lines


def main(argv: list[str] | None = None) -> int:
    from swarm_mj.tasks.transport import Transport

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=["references", "table", "physics"])
    parser.add_argument(
        "--rules",
        type=int,
        choices=sorted(Transport.former_versions),
        help="play former version N's rules (and read or write its references.json)",
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="references.json (default: the version's)"
    )
    args = parser.parse_args(argv)
    out = args.out or references_path(args.rules)
    if args.command == "physics":
        from swarm_mj.tasks.transport import push_table

        print("\n".join(push_table()))
        return 0
    if args.command == "references":
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(references(args.rules), indent=1) + "\n")
    print("\n".join(table(out)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
